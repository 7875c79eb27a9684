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
    "DEFAULT_BANDS",
    "REACH_CURVE_FRACTIONS",
    "BORDERLINE",
    "min_dwell",
    "band_of",
    "reaching_time",
    "censored_reaching_time",
    "ultimate_bound",
    "km_median",
    "km_median_ci",
    "curve_keys",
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
#: Default reaching bands: relative to the initial value (|s(0)| for s,
#: ‖x(0) − x_ref‖₂ for x), with an absolute floor, ``eps = max(rel·|v(0)|, abs)``.
#: A scenario may override them (``bands`` in its suite file).
DEFAULT_BANDS: dict[str, float] = {"s_rel": 0.02, "s_abs": 1e-3, "x_rel": 0.02, "x_abs": 1e-3}
#: Bands of the reaching curve, as fractions of |s(0)| (no floor): 10 % down to 0.1 %.
REACH_CURVE_FRACTIONS = (0.1, 0.05, 0.02, 0.01, 0.005, 0.002, 0.001)
#: A success is borderline when its ultimate bound lies within ±20 % of the tolerance.
BORDERLINE = 0.2

#: For each key of :func:`episode_metrics`: (unit, one-line formula). "u" is
#: the input's unit (N·m for the pendulum, N for the cart-pole), "x" the
#: state's (mixed units, Euclidean norm over the components).
METRIC_INFO: dict[str, tuple[str, str]] = {
    "cost": ("1", "−Σ_k reward_k (LQR stage cost Σ (eᵀQe + R u²)·dt, plus any fall penalty)"),
    "success": ("1", "1 if not terminated and ultimate_bound <= success_tol, else 0"),
    "falls": ("1", "1 if the episode terminated (fell, left the track, diverged), else 0"),
    "ultimate_bound": ("x", "max ‖x_k − x_ref‖₂ over the last quarter of the samples"),
    "final_error": ("x", "‖x_T − x_ref‖₂ at the last sample"),
    "duration": ("s", "t_T − t_0 (shorter than the time limit if the episode terminated)"),
    "reaching_time_s": ("s", "first t_k with |s_j| <= eps_s for all j >= k, dwell >= min_dwell; else T (censored)"),
    "reached_s": ("1", "1 if reaching_time_s is a reaching (not censored at T), else 0"),
    "reaching_time_x": ("s", "as reaching_time_s for ‖x − x_ref‖₂ <= eps_x (censored at T)"),
    "reached_x": ("1", "1 if reaching_time_x is a reaching, else 0"),
    "settling_time_x": ("s", "as reaching_time_x with the band settle_band·‖x_0 − x_ref‖₂ (censored at T)"),
    "settled_x": ("1", "1 if settling_time_x is a settling, else 0"),
    "eps_s": ("s", "the band of reaching_time_s used in this episode"),
    "eps_x": ("x", "the band of reaching_time_x used in this episode"),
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


def curve_keys(fraction: float) -> tuple[str, str]:
    """The row keys of one reaching-curve band.

    ``curve_keys(0.005) == ("reaching_time_s_0p5pct", "reached_s_0p5pct")``."""
    pct = f"{100.0 * fraction:g}".replace(".", "p")
    return f"reaching_time_s_{pct}pct", f"reached_s_{pct}pct"


for _f in REACH_CURVE_FRACTIONS:  # the reaching curve: one censored time per band f·|s_0|
    _time_key, _flag_key = curve_keys(_f)
    METRIC_INFO[_time_key] = ("s", f"reaching_time_s with the band {100 * _f:g} %·|s_0| (no floor)")
    METRIC_INFO[_flag_key] = ("1", f"1 if {_time_key} is a reaching, else 0")
del _f, _time_key, _flag_key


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


def reaching_time(t: ArrayLike, s: ArrayLike, eps: float, min_dwell: float = 0.0) -> float:
    """First time after which the signal stays in the band |s| <= eps to the end.

    ``T_r = t_k`` with k the smallest index such that ``|s_j| <= eps`` for every
    ``j >= k``, provided the dwell ``t[-1] − t_k`` is at least ``min_dwell``.
    ``s`` may be 1-D (|s| is the absolute value) or 2-D of shape
    (n, N) (|s| is the Euclidean norm of each row), so the reaching time of a
    state to a reference is ``reaching_time(t, x - x_ref, eps)``. A signal that
    enters the band, leaves it and enters again reaches at the *later* entry.

    Returns ``nan`` if the last sample is outside the band or the final stay is
    shorter than ``min_dwell`` (not reached), ``t[0]`` if every sample is
    inside. Resolution: one sample (the true crossing lies between the last
    sample outside and ``T_r``). A non-finite sample counts as outside.

    Raises ValueError if t and s have different lengths, are empty, t is not
    strictly increasing, or eps < 0 or min_dwell < 0.
    """
    ss = _array(s, "s")
    tt = _times(t, ss.shape[0], "s")
    e = _nonnegative(eps, "eps")
    dwell = _nonnegative(min_dwell, "min_dwell")
    inside = _row_norm(ss) <= e  # nan compares False: outside
    if not inside[-1]:
        return math.nan
    outside = np.flatnonzero(~inside)
    k = 0 if outside.size == 0 else int(outside[-1]) + 1
    if tt[-1] - tt[k] < dwell * (1.0 - 1e-12):
        return math.nan
    return float(tt[k])


def min_dwell(horizon: float) -> float:
    """The minimum final stay in a band that counts as reaching it: ``max(1 s, 10 % of the horizon)``.

    A run that enters its band only at the very end of the episode (the last
    sample dips under it) has not shown that it stays there.
    """
    return max(1.0, 0.1 * _positive(horizon, "horizon"))


def band_of(initial: float, rel: float, floor: float) -> float:
    """A reaching band relative to the initial value: ``max(rel · |initial|, floor)``."""
    r = _nonnegative(rel, "rel")
    f = _nonnegative(floor, "floor")
    v = abs(float(initial))
    return max(r * v, f) if math.isfinite(v) else f


def censored_reaching_time(
    t: ArrayLike, s: ArrayLike, eps: float, *, horizon: float, dwell: float | None = None
) -> tuple[float, bool]:
    """Reaching time as censored data: ``(time, reached)``.

    ``time`` is :func:`reaching_time` with the minimum dwell ``dwell`` (None:
    :func:`min_dwell` of ``horizon``) when the run reaches; otherwise the run is
    censored at ``horizon`` (``(horizon, False)``): it did not reach within the
    episode, which says only that its reaching time exceeds the horizon. A run
    that terminated early should be passed with its short ``t``; it is censored
    at ``horizon`` too (it cannot reach later).
    """
    T = _positive(horizon, "horizon")
    d = min_dwell(T) if dwell is None else _nonnegative(dwell, "dwell")
    r = reaching_time(t, s, eps, d)
    if math.isnan(r):
        return T, False
    return r, True


def ultimate_bound(e: ArrayLike, fraction: float = 0.25) -> float:
    """``max ‖e_k‖₂`` over the last ``fraction`` of the samples (at least one).

    The size of the set the state ends up in: for a loop that converges to a
    residual oscillation (an unmatched disturbance, a boundary layer, chattering)
    it is that oscillation's amplitude. Non-finite samples give ``nan`` or ``inf``.
    """
    ee = _array(e, "e")
    f = _positive(fraction, "fraction")
    if f > 1.0:
        raise ValueError(f"fraction must be in (0, 1], got {fraction!r}")
    norms = _row_norm(ee)
    tail = norms[-max(1, math.ceil(f * norms.shape[0])) :]
    if not np.all(np.isfinite(tail)):
        return math.inf if not np.any(np.isnan(tail)) else math.nan
    return float(tail.max())


def _km_median_sorted(times: NDArray[np.float64], events: NDArray[np.bool_]) -> float:
    n = times.shape[0]
    order = np.lexsort((~events, times))  # at equal times, events before censorings
    tt, ev = times[order], events[order]
    surv = 1.0
    at_risk = n
    i = 0
    while i < n:
        j = i
        d = 0
        while j < n and tt[j] == tt[i]:
            d += int(ev[j])
            j += 1
        if d:
            surv *= 1.0 - d / at_risk
            if surv <= 0.5 + 1e-12:
                return float(tt[i])
        at_risk -= j - i
        i = j
    return math.inf


def _km_medians(times: NDArray[np.float64], events: NDArray[np.bool_], idx: NDArray[np.int64]) -> NDArray[np.float64]:
    """Kaplan–Meier medians of the resamples ``times[idx[b]]`` (one row of ``idx`` each), all at once.

    The same estimate as :func:`_km_median_sorted`: sorted by time, reachings before censorings
    at equal times, each reaching multiplies S by 1 − 1/(runs still at risk). Within a group of d
    tied reachings the factors telescope to 1 − d/n_j, so S at the end of every group is the
    grouped estimate, and the first sample with S <= 1/2 lies in the group whose time is the median.
    """
    tt, ev = times[idx], events[idx]
    order = np.lexsort((~ev, tt), axis=-1)
    tt = np.take_along_axis(tt, order, axis=1)
    ev = np.take_along_axis(ev, order, axis=1)
    at_risk = idx.shape[1] - np.arange(idx.shape[1], dtype=np.float64)
    surv = np.cumprod(np.where(ev, 1.0 - 1.0 / at_risk, 1.0), axis=1)
    hit = surv <= 0.5 + 1e-12
    first = np.argmax(hit, axis=1)
    return np.where(hit.any(axis=1), tt[np.arange(tt.shape[0]), first], math.inf)


def km_median(times: ArrayLike, reached: ArrayLike) -> float:
    """Kaplan–Meier median of right-censored times; ``inf`` when fewer than half reach.

    ``times[i]`` is the reaching time of run i when ``reached[i]``, else the
    time it was censored at (the horizon). The Kaplan–Meier survival estimate
    S(t) = Π_{t_j <= t} (1 − d_j / n_j) (d_j reachings at t_j, n_j runs not yet
    reached or censored) gives the median min{t : S(t) <= 1/2}. With every
    censoring at the common horizon it is the ⌈n/2⌉-th smallest reaching time
    when at least half the runs reach, and ``inf`` (shown as "> T") otherwise.
    Averaging only the runs that reached would hide the others; this does not.
    """
    tt = _array(times, "times", ndim=(1,))
    ev = np.asarray(reached, dtype=bool)
    if ev.shape != tt.shape:
        raise ValueError(f"times and reached must have the same length, got {tt.shape[0]} and {ev.shape}")
    if not np.all(np.isfinite(tt)):
        raise ValueError("times must be finite (a censored run is censored at the horizon)")
    return _km_median_sorted(tt, ev)


def km_median_ci(
    times: ArrayLike, reached: ArrayLike, level: float = 0.95, n_boot: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """Kaplan–Meier median and bootstrap percentile interval ``(median, lo, hi)``.

    Runs are resampled with replacement ``n_boot`` times (``default_rng(seed)``);
    a resample in which fewer than half reach has median ``inf``, so ``hi`` is
    ``inf`` ("> T") when that happens in more than ``(1 − level)/2`` of them.
    With fewer than 5 runs the interval is not computed (``lo = hi = nan``).
    """
    med = km_median(times, reached)
    tt = np.asarray(times, dtype=np.float64)
    ev = np.asarray(reached, dtype=bool)
    n = tt.shape[0]
    if n < 5:
        return med, math.nan, math.nan
    rng = np.random.default_rng(seed)
    boot = _km_medians(tt, ev, rng.integers(0, n, size=(int(n_boot), n)))
    alpha = (1.0 - float(level)) / 2.0
    srt = np.sort(boot)
    lo = srt[math.floor(alpha * (n_boot - 1))]
    hi = srt[math.ceil((1.0 - alpha) * (n_boot - 1))]
    return med, float(lo), float(hi)


def settling_time(
    t: ArrayLike, y: ArrayLike, band: float = SETTLE_BAND, final: ArrayLike | None = None, min_dwell: float = 0.0
) -> float:
    """Classical settling time: the reaching time of y to its final value, relative band.

    ``T_s = reaching_time(t, y − y_f, band · |y_f − y_0|)``: the first sample time
    from which ``|y(t) − y_f| <= band·|y_f − y_0|`` holds to the end, with
    ``y_f = final`` if given, else the last sample ``y[-1]``. ``band = 0.02`` is
    the 2 % settling time; for a first-order step response ``1 − e^{−t/τ}``
    it is ``τ ln 50 ≈ 3.91 τ``.

    ``y`` may also be 2-D (n, N): then |·| is the Euclidean norm of each row and
    ``final`` is a vector (N,) or a trajectory (n, N) (e.g. a reference), with
    ``y_f − y_0`` taken at the first sample. If ``y_0 = y_f`` the band is 0.

    Returns ``nan`` if it never settles (possible only with ``final`` given) or
    its final stay is shorter than ``min_dwell`` (see :func:`reaching_time`).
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
    return reaching_time(t, yy - yf, b * scale, min_dwell)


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
    horizon: float | None = None,
    bands: Mapping[str, float] | None = None,
    eps_s: float | None = None,
    eps_x: float | None = None,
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
        horizon: the episode's time limit T (s), where runs that do not reach
            are censored; None: the duration of ``t`` (right for an episode that
            ran to its time limit). The minimum dwell is :func:`min_dwell` (T).
        bands: relative bands and floors (keys of :data:`DEFAULT_BANDS`; missing
            keys take the default): ``eps_s = max(s_rel·|s_0|, s_abs)``,
            ``eps_x = max(x_rel·‖x_0 − x_ref‖₂, x_abs)``.
        eps_s, eps_x: absolute bands instead (override ``bands``).
        cutoff_hz: cutoff of ``high_frequency_share``; None:
            :data:`HF_CUTOFF_FRACTION` × Nyquist = 0.1/(2·dt).
        x_ref: the reference, a vector (N,) or a trajectory (T+1, N); None: 0.
        compute_time_per_step: controller wall time per step in seconds, copied
            to ``compute_time_per_step`` (nan if None).
        success_tol: ``success`` needs ``ultimate_bound <= success_tol`` and no termination.
        settle_band: relative band of ``settling_time_x`` (2 %).

    Reaching and settling times are censored data: a run that does not stay in
    its band for the last :func:`min_dwell` (T) of the episode, or terminates,
    gets the time T and ``reached_* = 0``; never average such times, use
    :func:`km_median`. The error samples are ``e_k = x_k − x_ref`` for k < T in
    ``ise``/``iae`` (the reward's quadrature) and all T+1 samples in the
    reaching and settling times and the ultimate bound. ``cost = −Σ reward``
    includes the env's fall penalty. Each reaching-curve band ``f`` of
    :data:`REACH_CURVE_FRACTIONS` adds the two keys of :func:`curve_keys` (f)
    (band ``f·|s_0|``, no floor).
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
    b = _bands(bands)
    T = float(t[-1] - t[0]) if horizon is None else _positive(horizon, "horizon")
    dwell = min_dwell(T)
    if x_ref is None:
        ref = np.zeros(x.shape[1])
    else:
        ref = np.asarray(x_ref, dtype=np.float64)
        if ref.shape not in ((x.shape[1],), x.shape) and not (ref.ndim == 0 and x.shape[1] == 1):
            raise ValueError(f"x_ref must have shape ({x.shape[1]},) or {x.shape}, got {ref.shape}")
    e = x - ref
    s0 = math.nan if s is None else float(np.linalg.norm(np.atleast_1d(s[0])))
    es = band_of(s0, b["s_rel"], b["s_abs"]) if eps_s is None else _nonnegative(eps_s, "eps_s")
    ex = band_of(float(np.linalg.norm(e[0])), b["x_rel"], b["x_abs"]) if eps_x is None else _nonnegative(eps_x, "eps_x")
    fc = HF_CUTOFF_FRACTION / (2.0 * h) if cutoff_hz is None else _nonnegative(cutoff_hz, "cutoff_hz")
    tol = _nonnegative(success_tol, "success_tol")
    final_error = float(np.linalg.norm(e[-1]))
    bound = ultimate_bound(e)
    t_rel = t - t[0]

    def censored(sig: NDArray[np.float64], tt: NDArray[np.float64], eps: float) -> tuple[float, float]:
        if terminated:
            return T, 0.0
        r, ok = censored_reaching_time(tt, sig, eps, horizon=T, dwell=dwell)
        return r, float(ok)

    if s is None:
        rs, reached_s = math.nan, math.nan
    else:
        rs, reached_s = censored(s, t_rel[:-1], es)
    rx, reached_x = censored(e, t_rel, ex)
    settle_eps = _nonnegative(settle_band, "settle_band") * float(np.linalg.norm(e[0]))
    st, settled = censored(e, t_rel, settle_eps)
    out = {
        "cost": float(-np.sum(reward)),
        "success": 1.0 if (not terminated and bound <= tol) else 0.0,
        "falls": 1.0 if terminated else 0.0,
        "ultimate_bound": bound,
        "final_error": final_error,
        "duration": float(t[-1] - t[0]),
        "reaching_time_s": rs,
        "reached_s": reached_s,
        "reaching_time_x": rx,
        "reached_x": reached_x,
        "settling_time_x": st,
        "settled_x": settled,
        "eps_s": es if s is not None else math.nan,
        "eps_x": ex,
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
    for f in REACH_CURVE_FRACTIONS:
        if s is None:
            out[curve_keys(f)[0]], out[curve_keys(f)[1]] = math.nan, math.nan
        else:
            out[curve_keys(f)[0]], out[curve_keys(f)[1]] = censored(s, t_rel[:-1], f * s0)
    return out


def _bands(bands: Mapping[str, float] | None) -> dict[str, float]:
    out = dict(DEFAULT_BANDS)
    if bands is None:
        return out
    if not isinstance(bands, Mapping):
        raise ValueError(f"bands must be a mapping with keys {sorted(DEFAULT_BANDS)}, got {type(bands).__name__}")
    for k, v in bands.items():
        if k not in DEFAULT_BANDS:
            raise ValueError(f"bands: unknown key {k!r}; allowed: {', '.join(DEFAULT_BANDS)}")
        out[k] = _nonnegative(v, f"bands.{k}")
    return out


# -- across episodes ---------------------------------------------------------


def mean_ci(values: ArrayLike, level: float = 0.95, n_boot: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """Mean and bootstrap percentile confidence interval: ``(mean, lo, hi)``.

    ``nan`` values are *ignored* (dropped before everything, so n counts only
    the others); ±inf are kept. The interval is the ``(1 − level)/2`` and
    ``(1 + level)/2`` percentiles of the means of ``n_boot`` resamples with
    replacement, drawn by ``numpy.random.default_rng(seed)``: deterministic
    given the seed. The values are sorted first and the mean is ``math.fsum``'s,
    so the result depends on the values alone, not on the order they come in
    (a benchmark's rows arrive in the order parallel cells finish). With one
    value, ``lo = hi = mean``; with only nan values, ``(nan, nan, nan)``.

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
    v = np.sort(v[~np.isnan(v)])
    n = v.shape[0]
    if n == 0:
        return math.nan, math.nan, math.nan
    try:
        mean = math.fsum(v) / n
    except (OverflowError, ValueError):  # ±inf among the values, or a sum beyond the doubles' range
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
