"""Episode metrics of the benchmark, each defined once, for every controller.

Every metric is computed from the *sampled* signals of a trajectory (see
:class:`oasmc_gym.rollout.Trajectory`), identically for a classical
controller and for a PPO agent, so the numbers of one table are comparable.

Sampling conventions (control period ``dt``, ``steps`` control steps):

* ``t`` and ``x`` have ``steps + 1`` samples, ``t[k] = t[0] + k·dt``; ``x[0]``
  is the initial state.
* ``u``, ``s`` and ``reward`` have ``steps`` samples. ``u[k]`` is the input
  *applied* (after saturation) and is piecewise constant: it holds on
  ``[t_k, t_k + dt)`` (zero-order hold). ``s[k]`` is the sliding variable at
  ``t_k``, before ``u[k]`` acts.
* Integrals over the episode are the exact integrals of the zero-order-hold
  input and the left-rectangle rule for the state, the same quadrature as the
  env's reward ``−(eᵀQe + Ru²)·dt`` (which uses ``x[k]`` and ``u[k]``). So
  ``ise`` and ``control_effort`` run over ``k = 0 … steps − 1`` and the final
  state ``x[steps]`` enters only the time-domain metrics (reaching, settling,
  success).
* Times are sample times: a reaching or settling time is the first sample
  ``t_k`` from which the signal stays inside its band, so its resolution is one
  period (the true crossing lies in ``(t_{k−1}, t_k]``).

Non-finite samples are not rejected: they propagate into the sums (``nan`` or
``inf``) and count as outside every band. Malformed input (mismatched
lengths, empty arrays, ``dt <= 0``, a negative band) raises ``ValueError``.

Only numpy is needed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "METRIC_INFO",
    "HF_CUTOFF_FRACTION",
    "SUCCESS_TOL",
    "SETTLE_BAND",
    "reaching_time",
    "settling_time",
    "chattering_energy",
    "total_variation",
    "high_frequency_share",
    "control_effort",
    "ise",
    "iae",
    "peak_input",
    "saturation_time",
    "episode_metrics",
    "mean_ci",
]

#: Default cutoff of :func:`high_frequency_share` in :func:`episode_metrics`,
#: as a fraction of the Nyquist frequency 1/(2·dt): 0.1 → 5 Hz at dt = 0.01 s,
#: 50 Hz at dt = 0.001 s.
HF_CUTOFF_FRACTION = 0.1
#: Default final-error tolerance of ``success`` in :func:`episode_metrics`
#: (Euclidean norm of x_T − x_ref, in state units).
SUCCESS_TOL = 0.1
#: Default relative band of ``settling_time_x`` in :func:`episode_metrics` (2 %).
SETTLE_BAND = 0.02

#: For each key of :func:`episode_metrics`: (unit, one-line formula). "u" is
#: the input's unit (N·m for the pendulum, N for the cart-pole), "x" the
#: state's (mixed units, Euclidean norm over the components).
METRIC_INFO: dict[str, tuple[str, str]] = {
    "cost": ("1", "−Σ_k reward_k (LQR stage cost Σ (eᵀQe + R u²)·dt, plus any fall penalty)"),
    "success": ("1", "1 if not terminated and ‖x_T − x_ref‖₂ <= success_tol, else 0"),
    "final_error": ("x", "‖x_T − x_ref‖₂ at the last sample"),
    "duration": ("s", "t_T − t_0 (shorter than the time limit if the episode terminated)"),
    "reaching_time_s": ("s", "first t_k with |s_j| <= eps_s for all j >= k (nan if never)"),
    "reaching_time_x": ("s", "first t_k with ‖x_j − x_ref‖₂ <= eps_x for all j >= k (nan if never)"),
    "settling_time_x": ("s", "first t_k with ‖x_j − x_ref‖₂ <= settle_band·‖x_0 − x_ref‖₂ for all j >= k"),
    "ise": ("x²·s", "Σ_{k<T} ‖x_k − x_ref‖₂² dt"),
    "iae": ("x·s", "Σ_{k<T} ‖x_k − x_ref‖₁ dt"),
    "control_effort": ("u²·s", "∫ u² dt = Σ_k u_k² dt (zero-order hold)"),
    "peak_input": ("u", "max_k |u_k|"),
    "saturation_time": ("s", "dt · #{k : |u_k| >= u_max (1 − rtol)}"),
    "chattering_energy": ("u²/s", "∫ u̇² dt ≈ Σ_k (u_{k+1} − u_k)² / dt"),
    "total_variation": ("u", "Σ_k |u_{k+1} − u_k|"),
    "high_frequency_share": ("1", "Σ_{f > cutoff} P(f) / Σ_{f > 0} P(f), P the one-sided power of u − mean(u)"),
    "compute_time_per_step": ("s", "controller wall time per control step (as passed in; nan if not measured)"),
}


# -- validation helpers ------------------------------------------------------


def _array(value: ArrayLike, name: str, *, ndim: tuple[int, ...] = (1, 2)) -> NDArray[np.float64]:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an array of real numbers, got {type(value).__name__}") from None
    if arr.ndim not in ndim:
        dims = " or ".join(f"{d}-D" for d in ndim)
        raise ValueError(f"{name} must be a {dims} array, got shape {arr.shape}")
    if arr.shape[0] == 0 or arr.size == 0:
        raise ValueError(f"{name} must not be empty, got shape {arr.shape}")
    return arr


def _positive(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive real number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return v


def _nonnegative(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number >= 0, got {value!r}") from None
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


def _times(t: ArrayLike, n: int, signal: str) -> NDArray[np.float64]:
    tt = _array(t, "t", ndim=(1,))
    if tt.shape[0] != n:
        raise ValueError(f"t and {signal} must have the same number of samples, got {tt.shape[0]} and {n}")
    if not np.all(np.isfinite(tt)):
        raise ValueError("t must be finite")
    if tt.shape[0] > 1 and not np.all(np.diff(tt) > 0.0):
        raise ValueError("t must be strictly increasing")
    return tt


def _row_norm(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """|a| for a 1-D signal, the Euclidean norm of each row for a 2-D one."""
    return np.abs(a) if a.ndim == 1 else np.sqrt(np.sum(a * a, axis=1))


# -- time-domain metrics -----------------------------------------------------


def reaching_time(t: ArrayLike, s: ArrayLike, eps: float) -> float:
    """First time after which the signal stays in the band |s| <= eps to the end.

    ``T_r = t_k`` with k the smallest index such that ``|s_j| <= eps`` for every
    ``j >= k``. ``s`` may be 1-D (|s| is the absolute value) or 2-D of shape
    (n, N) (|s| is the Euclidean norm of each row), so the reaching time of a
    state to a reference is ``reaching_time(t, x - x_ref, eps)``. A signal that
    enters the band, leaves it and enters again reaches at the *later* entry.

    Returns ``nan`` if the last sample is outside the band (never reached),
    ``t[0]`` if every sample is inside. Resolution: one sample (the true crossing
    lies between the last sample outside and ``T_r``). A non-finite sample
    counts as outside.

    Raises ValueError if t and s have different lengths, are empty, t is not
    strictly increasing, or eps < 0.
    """
    ss = _array(s, "s")
    tt = _times(t, ss.shape[0], "s")
    e = _nonnegative(eps, "eps")
    inside = _row_norm(ss) <= e  # nan compares False: outside
    if not inside[-1]:
        return math.nan
    outside = np.flatnonzero(~inside)
    k = 0 if outside.size == 0 else int(outside[-1]) + 1
    return float(tt[k])


def settling_time(t: ArrayLike, y: ArrayLike, band: float = SETTLE_BAND, final: ArrayLike | None = None) -> float:
    """Classical settling time: the reaching time of y to its final value, relative band.

    ``T_s = reaching_time(t, y − y_f, band · |y_f − y_0|)``: the first sample time
    from which ``|y(t) − y_f| <= band·|y_f − y_0|`` holds to the end, with
    ``y_f = final`` if given, else the last sample ``y[-1]``. ``band = 0.02`` is
    the 2 % settling time; for a first-order step response ``1 − e^{−t/τ}``
    it is ``τ ln 50 ≈ 3.91 τ``.

    ``y`` may also be 2-D (n, N): then |·| is the Euclidean norm of each row and
    ``final`` is a vector (N,) or a trajectory (n, N) (e.g. a reference), with
    ``y_f − y_0`` taken at the first sample. If ``y_0 = y_f`` the band is 0.

    Returns ``nan`` if it never settles (possible only with ``final`` given).
    Raises ValueError on mismatched shapes, empty input or band < 0.
    """
    yy = _array(y, "y")
    b = _nonnegative(band, "band")
    if final is None:
        yf = yy[-1]
    else:
        yf = np.asarray(final, dtype=np.float64)
        if yy.ndim == 1 and yf.shape not in ((), yy.shape):
            raise ValueError(f"final must be a number or have the shape of y {yy.shape}, got {yf.shape}")
        if yy.ndim == 2 and yf.shape not in ((), (yy.shape[1],), yy.shape):
            raise ValueError(
                f"final must be a number, a vector ({yy.shape[1]},) or have the shape of y {yy.shape}, got {yf.shape}"
            )
    yf0 = yf[0] if yf.ndim == yy.ndim else yf  # the final value at the first sample
    scale = float(np.linalg.norm(np.atleast_1d(yy[0] - yf0)))
    return reaching_time(t, yy - yf, b * scale)


# -- input metrics -----------------------------------------------------------


def _input(u: ArrayLike) -> NDArray[np.float64]:
    return _array(u, "u")


def chattering_energy(u: ArrayLike, dt: float) -> float:
    """Chattering energy ``∫ u̇² dt ≈ Σ_k (Δu_k)² / dt``, ``Δu_k = u_{k+1} − u_k``.

    The finite-difference estimate of the energy of the input's derivative
    (u̇ ≈ Δu/dt on each period, times dt). For a smooth input it converges to
    ∫ u̇² dt as dt → 0 (A²(2πf)²T/2 for A sin 2πft over whole periods). A
    *switching* input has no finite limit: each jump of size J contributes
    J²/dt, so for given jumps (a square wave of fixed frequency) the value
    scales as 1/dt, and for sliding-mode chattering that switches about every
    period (the number of jumps over a fixed horizon grows as 1/dt as well) as
    1/dt². Compare it only between runs at the same dt. 0 for a single
    sample. A 2-D u (steps, m) sums over the inputs. Units: u²/s.
    """
    uu = _input(u)
    h = _positive(dt, "dt")
    du = np.diff(uu, axis=0)
    return float(np.sum(du * du) / h)


def total_variation(u: ArrayLike) -> float:
    """Total variation ``Σ_k |u_{k+1} − u_k|`` (4A per period of A sin ωt). Units: u.

    Independent of dt for a given number of switchings; 0 for a single sample;
    a 2-D u (steps, m) sums over the inputs.
    """
    uu = _input(u)
    return float(np.sum(np.abs(np.diff(uu, axis=0))))


def high_frequency_share(u: ArrayLike, dt: float, cutoff_hz: float, *, window: str = "none") -> float:
    """Share of the input's power above ``cutoff_hz``, in [0, 1].

    With ``v = u − mean(u)`` (n samples) and ``V = numpy.fft.rfft(v)`` at the
    frequencies ``f_k = k/(n·dt)``, the one-sided power is
    ``P_k = w_k |V_k|² / n²`` with ``w_k = 2`` except ``w_0 = 1`` and, for even n,
    ``w_{n/2} = 1`` (the Nyquist bin), so that ``Σ_k P_k = mean(v²)`` (Parseval).
    The share is ``Σ_{f_k > cutoff} P_k / Σ_k P_k``. A sum of sinusoids of
    amplitudes a_i on whole periods of the window gives Σ_{f_i > cutoff} a_i² / Σ a_i².

    ``window="none"`` (default): rectangular, so the share is exactly a share of
    the signal's variance; a sinusoid that is not periodic in the window leaks
    power into neighbouring bins, which only matters for tones close to the
    cutoff. ``window="hann"``: v is multiplied by the periodic Hann window
    ``0.5 − 0.5 cos(2πk/n)`` first (less leakage; the shares are then of the
    windowed signal, as in ``scipy.signal.periodogram(window="hann")``).

    Returns 0 for a constant signal (no power), including a single sample. A
    2-D u (steps, m) pools the power of all inputs. Raises ValueError for dt <= 0,
    cutoff_hz < 0, an empty u or an unknown window.
    """
    uu = _input(u)
    h = _positive(dt, "dt")
    fc = _nonnegative(cutoff_hz, "cutoff_hz")
    if window not in ("none", "hann"):
        raise ValueError(f"window must be 'none' or 'hann', got {window!r}")
    n = uu.shape[0]
    v = uu - np.mean(uu, axis=0)
    scale = float(np.max(np.abs(uu))) if np.all(np.isfinite(uu)) else math.inf
    if not math.isfinite(scale):
        return math.nan
    # A constant signal leaves only rounding noise after removing the mean.
    if n < 2 or float(np.max(np.abs(v))) <= 1e-12 * scale:
        return 0.0
    if window == "hann":
        w = 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(n) / n)  # periodic Hann, as scipy's "hann"
        v = v * (w if v.ndim == 1 else w[:, None])
    spec = np.fft.rfft(v, axis=0)
    power = np.abs(spec) ** 2
    if power.ndim == 2:
        power = power.sum(axis=1)
    weight = np.full(power.shape[0], 2.0)
    weight[0] = 1.0
    if n % 2 == 0:
        weight[-1] = 1.0
    power = weight * power
    freqs = np.fft.rfftfreq(n, d=h)
    total = float(power.sum())
    if total <= 0.0:
        return 0.0
    return float(power[freqs > fc].sum() / total)


def control_effort(u: ArrayLike, dt: float) -> float:
    """Control effort ``∫ u² dt = Σ_k u_k² dt`` (exact under the zero-order hold). Units: u²·s."""
    uu = _input(u)
    h = _positive(dt, "dt")
    return float(np.sum(uu * uu) * h)


def ise(e: ArrayLike, dt: float) -> float:
    """Integral of squared error ``Σ_k ‖e_k‖₂² dt`` (left rectangle rule).

    ``e`` is 1-D (steps,) or 2-D (steps, N); pass the error at the samples
    t_0 … t_{T−1} (``x[:-1] − x_ref``) to match the reward's quadrature. Units: e²·s.
    """
    ee = _array(e, "e")
    h = _positive(dt, "dt")
    return float(np.sum(ee * ee) * h)


def iae(e: ArrayLike, dt: float) -> float:
    """Integral of absolute error ``Σ_k ‖e_k‖₁ dt`` (left rectangle rule; 1-D or (steps, N)). Units: e·s."""
    ee = _array(e, "e")
    h = _positive(dt, "dt")
    return float(np.sum(np.abs(ee)) * h)


def peak_input(u: ArrayLike) -> float:
    """Peak input ``max_k |u_k|``. Units: u."""
    return float(np.max(np.abs(_input(u))))


def saturation_time(u: ArrayLike, u_max: float, dt: float, rtol: float = 1e-9) -> float:
    """Time spent at the actuator limit: ``dt · #{k : |u_k| >= u_max (1 − rtol)}``. Units: s.

    ``u`` is the applied (saturated) input, so a saturated sample equals ±u_max
    up to rounding; ``rtol`` absorbs it. Raises ValueError for u_max <= 0,
    dt <= 0 or rtol outside [0, 1).
    """
    uu = _input(u)
    um = _positive(u_max, "u_max")
    h = _positive(dt, "dt")
    r = _nonnegative(rtol, "rtol")
    if r >= 1.0:
        raise ValueError(f"rtol must be in [0, 1), got {rtol!r}")
    return float(np.count_nonzero(np.abs(uu) >= um * (1.0 - r)) * h)


# -- one episode -------------------------------------------------------------


def _field(traj: Any, name: str, required: bool = True) -> Any:
    if isinstance(traj, Mapping):
        if name in traj:
            return traj[name]
    elif hasattr(traj, name):
        return getattr(traj, name)
    if required:
        raise ValueError(f"trajectory has no field {name!r} (needs t, x, u, reward, terminated; s optional)")
    return None


def episode_metrics(
    traj: Any,
    *,
    dt: float,
    u_max: float,
    eps_s: float = 0.01,
    eps_x: float = 0.01,
    cutoff_hz: float | None = None,
    x_ref: ArrayLike | None = None,
    compute_time_per_step: float | None = None,
    success_tol: float = SUCCESS_TOL,
    settle_band: float = SETTLE_BAND,
) -> dict[str, float]:
    """All the metrics of one episode, as a dict of floats keyed as in :data:`METRIC_INFO`.

    Args:
        traj: a :class:`~oasmc_gym.rollout.Trajectory` or any object or mapping
            with ``t`` (T+1,), ``x`` (T+1, N), ``u`` (T,) applied input,
            ``reward`` (T,), ``terminated`` and optionally ``s`` (T,) (None or
            missing: ``reaching_time_s`` is nan).
        dt: control period; must match the spacing of ``t`` (relative 1e-6).
        u_max: actuator limit (for ``saturation_time``).
        eps_s: band of ``reaching_time_s`` on |s|.
        eps_x: band of ``reaching_time_x`` on ‖x − x_ref‖₂.
        cutoff_hz: cutoff of ``high_frequency_share``; None:
            :data:`HF_CUTOFF_FRACTION` × Nyquist = 0.1/(2·dt).
        x_ref: the reference, a vector (N,) or a trajectory (T+1, N); None: 0.
        compute_time_per_step: controller wall time per step in seconds, copied
            to ``compute_time_per_step`` (nan if None).
        success_tol: ``success`` needs ‖x_T − x_ref‖₂ <= success_tol and no termination.
        settle_band: relative band of ``settling_time_x`` (2 %).

    The error samples are ``e_k = x_k − x_ref`` for k < T in ``ise``/``iae`` (the
    reward's quadrature) and all T+1 samples in the reaching and settling times;
    ``settling_time_x`` is :func:`settling_time` of x to ``x_ref`` (band relative
    to the initial error ‖x_0 − x_ref‖₂), ``reaching_time_x`` the absolute-band
    :func:`reaching_time`. ``cost = −Σ reward`` includes the env's fall penalty.
    """
    h = _positive(dt, "dt")
    um = _positive(u_max, "u_max")
    x = _array(_field(traj, "x"), "x", ndim=(1, 2))
    if x.ndim == 1:
        x = x[:, None]
    t = _times(_field(traj, "t"), x.shape[0], "x")
    steps = x.shape[0] - 1
    if steps < 1:
        raise ValueError("trajectory must have at least one step (t and x need >= 2 samples)")
    u = _input(_field(traj, "u"))
    reward = _array(_field(traj, "reward"), "reward", ndim=(1,))
    if u.shape[0] != steps:
        raise ValueError(f"u must have one sample per step ({steps} = len(x) − 1), got {u.shape[0]}")
    if reward.shape[0] != steps:
        raise ValueError(f"reward must have one sample per step ({steps} = len(x) − 1), got {reward.shape[0]}")
    spacing = np.diff(t)
    if not np.allclose(spacing, h, rtol=1e-6, atol=0.0):
        raise ValueError(f"dt = {h} does not match the spacing of t (from {spacing.min()} to {spacing.max()})")
    s_raw = _field(traj, "s", required=False)
    s = None if s_raw is None else _array(s_raw, "s", ndim=(1, 2))
    if s is not None and s.shape[0] != steps:
        raise ValueError(f"s must have one sample per step ({steps} = len(x) − 1), got {s.shape[0]}")
    terminated = bool(_field(traj, "terminated"))
    eps_s = _nonnegative(eps_s, "eps_s")  # validated even without s, so a bad value always fails
    eps_x = _nonnegative(eps_x, "eps_x")
    if x_ref is None:
        ref = np.zeros(x.shape[1])
    else:
        ref = np.asarray(x_ref, dtype=np.float64)
        if ref.shape not in ((x.shape[1],), x.shape) and not (ref.ndim == 0 and x.shape[1] == 1):
            raise ValueError(f"x_ref must have shape ({x.shape[1]},) or {x.shape}, got {ref.shape}")
    e = x - ref
    fc = HF_CUTOFF_FRACTION / (2.0 * h) if cutoff_hz is None else _nonnegative(cutoff_hz, "cutoff_hz")
    tol = _nonnegative(success_tol, "success_tol")
    final_error = float(np.linalg.norm(e[-1]))
    out = {
        "cost": float(-np.sum(reward)),
        "success": 1.0 if (not terminated and final_error <= tol) else 0.0,
        "final_error": final_error,
        "duration": float(t[-1] - t[0]),
        "reaching_time_s": math.nan if s is None else reaching_time(t[:-1], s, eps_s),
        "reaching_time_x": reaching_time(t, e, eps_x),
        "settling_time_x": settling_time(t, x, settle_band, final=ref),
        "ise": ise(e[:-1], h),
        "iae": iae(e[:-1], h),
        "control_effort": control_effort(u, h),
        "peak_input": peak_input(u),
        "saturation_time": saturation_time(u, um, h),
        "chattering_energy": chattering_energy(u, h),
        "total_variation": total_variation(u),
        "high_frequency_share": high_frequency_share(u, h, fc),
        "compute_time_per_step": math.nan if compute_time_per_step is None else float(compute_time_per_step),
    }
    return out


# -- across episodes ---------------------------------------------------------


def mean_ci(
    values: ArrayLike, level: float = 0.95, n_boot: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """Mean and bootstrap percentile confidence interval: ``(mean, lo, hi)``.

    ``nan`` values are *ignored* (dropped before everything, so n counts only
    the others); ±inf are kept. The interval is the ``(1 − level)/2`` and
    ``(1 + level)/2`` percentiles of the means of ``n_boot`` resamples with
    replacement, drawn by ``numpy.random.default_rng(seed)``: deterministic
    given the seed. With one value, ``lo = hi = mean``; with only nan values,
    ``(nan, nan, nan)``.

    Raises ValueError for an empty or non-1-D ``values``, ``level`` outside
    (0, 1) or ``n_boot < 1``.
    """
    v = _array(values, "values", ndim=(1,))
    try:
        lv = float(level)
    except (TypeError, ValueError):
        raise ValueError(f"level must be a number in (0, 1), got {level!r}") from None
    if not (0.0 < lv < 1.0):
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    if isinstance(n_boot, bool) or not isinstance(n_boot, (int, np.integer)) or n_boot < 1:
        raise ValueError(f"n_boot must be an integer >= 1, got {n_boot!r}")
    v = v[~np.isnan(v)]
    n = v.shape[0]
    if n == 0:
        return math.nan, math.nan, math.nan
    mean = float(np.mean(v))
    if n == 1:
        return mean, mean, mean
    rng = np.random.default_rng(seed)
    boot = np.empty(int(n_boot))
    chunk = max(1, 1_000_000 // n)  # bounds the index array to ~1e6 entries
    for start in range(0, int(n_boot), chunk):
        stop = min(int(n_boot), start + chunk)
        idx = rng.integers(0, n, size=(stop - start, n))
        boot[start:stop] = v[idx].mean(axis=1)
    alpha = (1.0 - lv) / 2.0
    lo, hi = np.quantile(boot, [alpha, 1.0 - alpha])
    return mean, float(lo), float(hi)
