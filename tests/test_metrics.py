"""The benchmark metrics (`oasmc_gym.bench.metrics`) against independently derived answers."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy import signal

import oasmc_gym
from oasmc_gym.bench import metrics as M
from oasmc_gym.control import OASMC, SMC

# -- a sinusoid A sin(2πft) sampled finely ---------------------------------------

A, F, PERIODS, DT_FINE = 1.5, 2.0, 6, 1e-4
T_SINE = PERIODS / F  # 3 s, whole periods


@pytest.fixture(scope="module")
def sine():
    n = round(T_SINE / DT_FINE)
    t = np.arange(n) * DT_FINE  # u[k] holds on [t_k, t_k + dt): the record covers [0, T)
    return t, A * np.sin(2 * np.pi * F * t)


def test_total_variation_of_a_sinusoid_is_4A_per_period(sine):
    _, u = sine
    assert M.total_variation(u) == pytest.approx(4 * A * PERIODS, rel=1e-3)


def test_chattering_energy_of_a_sinusoid(sine):
    # ∫ (Aω cos ωt)² dt over whole periods = A²ω²T/2
    _, u = sine
    expect = A**2 * (2 * np.pi * F) ** 2 * T_SINE / 2
    assert M.chattering_energy(u, DT_FINE) == pytest.approx(expect, rel=1e-3)


def test_control_effort_of_a_sinusoid(sine):
    _, u = sine
    assert M.control_effort(u, DT_FINE) == pytest.approx(A**2 * T_SINE / 2, rel=1e-9)


def test_peak_input():
    assert M.peak_input([0.5, -3.0, 2.0]) == 3.0
    assert M.peak_input(np.array([[1.0, -4.0], [2.0, 0.0]])) == 4.0


def test_chattering_energy_scales_as_one_over_dt_for_a_switching_input():
    # A ±1 square wave of 1 Hz over 2 s has 3 jumps of size 2, whatever the sampling:
    # TV = 6 each time, chattering energy = 3·2²/dt.
    for dt in (0.01, 0.001):
        half = round(0.5 / dt)
        u = np.where((np.arange(round(2.0 / dt)) // half) % 2 == 0, 1.0, -1.0)
        assert M.total_variation(u) == pytest.approx(6.0, rel=1e-12)
        assert M.chattering_energy(u, dt) == pytest.approx(12.0 / dt, rel=1e-12)


def test_input_metrics_of_a_constant_and_of_one_sample():
    u = np.full(100, 3.0)
    assert M.total_variation(u) == 0.0
    assert M.chattering_energy(u, 0.01) == 0.0
    assert M.high_frequency_share(u, 0.01, 1.0) == 0.0
    assert M.high_frequency_share(u + 1e-3, 0.01, 1.0) == 0.0  # rounding after removing the mean
    assert M.chattering_energy([2.0], 0.01) == 0.0
    assert M.high_frequency_share([2.0], 0.01, 1.0) == 0.0
    assert M.control_effort([2.0], 0.5) == 2.0


# -- power spectrum ---------------------------------------------------------------


@pytest.mark.parametrize("window", ["none", "hann"])
def test_high_frequency_share_of_two_tones(window):
    dt, T = 1e-3, 2.0
    t = np.arange(round(T / dt)) * dt
    a_lo, a_hi = 2.0, 0.5
    u = 3.0 + a_lo * np.sin(2 * np.pi * 1.0 * t) + a_hi * np.cos(2 * np.pi * 40.0 * t + 0.3)
    expect = a_hi**2 / (a_lo**2 + a_hi**2)
    # whole periods of both tones: no leakage past the cutoff (10 Hz), even with Hann
    assert M.high_frequency_share(u, dt, 10.0, window=window) == pytest.approx(expect, rel=1e-9)
    assert M.high_frequency_share(u, dt, 0.0, window=window) == pytest.approx(1.0, rel=1e-12)
    assert M.high_frequency_share(u, dt, 45.0, window=window) == pytest.approx(0.0, abs=1e-12)
    assert M.high_frequency_share(u, dt, 600.0, window=window) == 0.0  # above Nyquist (500 Hz)
    # "above" is strict: a tone exactly at the cutoff is not high-frequency
    assert M.high_frequency_share(u, dt, 40.0, window="none") == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("n", [1000, 1001])  # even n has a Nyquist bin, odd n not
@pytest.mark.parametrize("window", ["none", "hann"])
def test_high_frequency_share_matches_scipy_periodogram(n, window, rng):
    dt, cutoff = 0.01, 7.3
    u = np.cumsum(rng.normal(size=n)) + rng.normal(size=n)  # red noise: power at all frequencies
    f, p = signal.periodogram(u, fs=1 / dt, window="boxcar" if window == "none" else "hann", detrend="constant")
    expect = p[f > cutoff].sum() / p.sum()
    assert 0.0 < expect < 1.0
    assert M.high_frequency_share(u, dt, cutoff, window=window) == pytest.approx(expect, rel=1e-10)


def test_high_frequency_share_is_parseval_consistent(rng):
    # the share of the top half of the band from the one-sided power equals the
    # variance of the signal high-passed by zeroing the low FFT bins (independent route)
    dt, n = 0.002, 512
    u = rng.normal(size=n)
    v = u - u.mean()
    spec = np.fft.fft(v)
    f = np.fft.fftfreq(n, dt)
    cutoff = 60.0
    hp = np.fft.ifft(np.where(np.abs(f) > cutoff, spec, 0.0)).real
    assert M.high_frequency_share(u, dt, cutoff) == pytest.approx(np.sum(hp**2) / np.sum(v**2), rel=1e-10)


def test_high_frequency_share_pools_the_inputs_of_a_2d_u():
    dt = 1e-3
    t = np.arange(1000) * dt
    u = np.column_stack([np.sin(2 * np.pi * 2 * t), 3 * np.sin(2 * np.pi * 100 * t)])
    assert M.high_frequency_share(u, dt, 10.0) == pytest.approx(9 / 10, rel=1e-9)


# -- reaching and settling times ----------------------------------------------------


def test_reaching_time_returns_the_later_entry():
    t = np.arange(11) * 0.5
    s = np.array([3.0, 1.0, 0.05, 0.0, 0.2, 0.5, 0.09, 0.1, -0.1, 0.0, 0.01])
    # inside |s| <= 0.1 at k = 2, 3, left at 4-5, back in from k = 6 on (0.1 counts as inside)
    assert M.reaching_time(t, s, 0.1) == 3.0


def test_reaching_time_nan_when_never_and_t0_when_always():
    t = np.linspace(1.0, 2.0, 5)
    assert math.isnan(M.reaching_time(t, [5.0, 0.0, 0.0, 0.0, 0.2], 0.1))
    assert math.isnan(M.reaching_time(t, np.full(5, 2.0), 0.1))
    assert M.reaching_time(t, np.zeros(5), 0.1) == 1.0
    assert M.reaching_time(t, [1.0, 0.0, math.nan, 0.0, 0.0], 0.1) == 1.75  # nan counts as outside
    assert M.reaching_time(t, np.zeros(5), 0.0) == 1.0  # eps = 0 is allowed


def test_reaching_time_uses_the_euclidean_norm_of_rows():
    t = np.arange(4.0)
    x = np.array([[1.0, 1.0], [0.08, 0.08], [0.06, 0.08], [0.0, 0.01]])
    # row norms: 1.41, 0.113 (each component inside 0.1, the norm not), 0.1, 0.01
    assert M.reaching_time(t, x, 0.1) == 2.0


def test_reaching_time_of_a_decaying_exponential():
    tau, dt = 0.3, 1e-4
    t = np.arange(round(3.0 / dt)) * dt
    s = 2.0 * np.exp(-t / tau)
    # 2 e^{-t/τ} <= 0.01  ⇔  t >= τ ln 200
    assert M.reaching_time(t, s, 0.01) == pytest.approx(tau * math.log(200), abs=dt)


@pytest.mark.parametrize("gain, y0", [(1.0, 0.0), (-4.0, 2.5)])
def test_settling_time_of_a_first_order_step_response(gain, y0):
    tau, dt = 0.5, 1e-4
    t = np.arange(round(10 * tau / dt) + 1) * dt
    y = y0 + gain * (1 - np.exp(-t / tau))
    # with the true final value: e^{-t/τ} <= 0.02 ⇔ t >= τ ln 50
    assert M.settling_time(t, y, 0.02, final=y0 + gain) == pytest.approx(tau * math.log(50), abs=dt)
    # with the last sample as final value y_f = y0 + gain(1 − e^{-10}):
    # e^{-t/τ} − e^{-10} <= 0.02 (1 − e^{-10})
    r = math.exp(-10)
    t_star = -tau * math.log(0.02 * (1 - r) + r)
    ts = M.settling_time(t, y)
    assert ts == pytest.approx(t_star, abs=dt)
    assert ts >= t_star - 1e-12
    assert ts == pytest.approx(tau * math.log(50), rel=1e-3)
    assert M.settling_time(t, y, 0.05, final=y0 + gain) == pytest.approx(tau * math.log(20), abs=dt)


def test_settling_time_with_overshoot_uses_the_last_exit():
    # underdamped 2nd order: y = 1 − e^{−ζωt}(cos ω_d t + ζ/√(1−ζ²) sin ω_d t);
    # the exact answer is the last time |y − 1| crosses 0.02, found on a finer grid
    zeta, wn = 0.2, 4.0
    wd = wn * math.sqrt(1 - zeta**2)

    def y_of(t):
        return 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))

    fine = np.linspace(0, 12, 1_200_001)
    outside = np.flatnonzero(np.abs(y_of(fine) - 1) > 0.02)
    t_exact = fine[outside[-1]]
    dt = 1e-3
    t = np.arange(12001) * dt
    ts = M.settling_time(t, y_of(t), 0.02, final=1.0)
    assert ts == pytest.approx(t_exact, abs=dt + 1e-5)
    assert ts > 4.0 / (zeta * wn) * 0.8  # not the first entry into the band (~0.4 s)


def test_settling_time_of_a_state_relative_to_a_reference():
    t = np.arange(6.0)
    ref = np.array([1.0, -1.0])
    x = ref + np.outer([1.0, 0.5, 0.03, 0.01, 0.015, 0.0], [0.6, 0.8])  # ‖x − ref‖ = 1, 0.5, 0.03, ...
    assert M.settling_time(t, x, 0.02, final=ref) == 3.0
    assert M.settling_time(t, x, 0.02, final=np.tile(ref, (6, 1))) == 3.0
    assert M.settling_time(t, x, 0.02, final=ref) == M.reaching_time(t, x - ref, 0.02)


# -- integral errors and saturation ----------------------------------------------------


def test_ise_iae_of_an_exponential():
    e0, a, dt, n = 0.7, 1.3, 1e-3, 5000
    t = np.arange(n) * dt
    e = e0 * np.exp(-a * t)
    q2, q1 = math.exp(-2 * a * dt), math.exp(-a * dt)
    # left Riemann sums are geometric series
    assert M.ise(e, dt) == pytest.approx(e0**2 * dt * (1 - q2**n) / (1 - q2), rel=1e-12)
    assert M.iae(-e, dt) == pytest.approx(e0 * dt * (1 - q1**n) / (1 - q1), rel=1e-12)
    # and approximate the integrals to O(dt)
    T = n * dt
    assert M.ise(e, dt) == pytest.approx(e0**2 / (2 * a) * (1 - math.exp(-2 * a * T)), rel=2 * a * dt)
    assert M.iae(e, dt) == pytest.approx(e0 / a * (1 - math.exp(-a * T)), rel=a * dt)
    # 2-D: ‖e‖² sums the squares of the components, ‖e‖₁ their absolute values
    e2 = np.column_stack([e, -2 * e])
    assert M.ise(e2, dt) == pytest.approx(5 * M.ise(e, dt), rel=1e-12)
    assert M.iae(e2, dt) == pytest.approx(3 * M.iae(e, dt), rel=1e-12)


def test_saturation_time():
    u = np.array([20.0, -20.0, 19.99, 20.0 * (1 - 1e-12), 0.0, -20.0, 25.0])
    assert M.saturation_time(u, 20.0, 0.01) == pytest.approx(5 * 0.01)
    assert M.saturation_time(u, 20.0, 0.01, rtol=0.01) == pytest.approx(6 * 0.01)
    assert M.saturation_time(u, 20.0, 0.01, rtol=0.0) == pytest.approx(4 * 0.01)
    assert M.saturation_time(np.zeros(5), 20.0, 0.01) == 0.0


# -- one episode of the real envs ------------------------------------------------------

DT_FAST = 0.001
STEPS_FAST = 10_000  # 10 s, the paper's horizon


def _fast_pendulum() -> gym.Env:
    return gym.make("OasmcPendulum-v0", dt=DT_FAST, max_episode_steps=STEPS_FAST, horizon_steps=STEPS_FAST)


@pytest.fixture(scope="module")
def fast_runs():
    runs = {}
    for cls in (SMC, OASMC):
        env = _fast_pendulum()
        traj = oasmc_gym.rollout(env, cls.from_env(env), state=oasmc_gym.PAPER_PENDULUM_STATE)
        runs[cls.__name__] = (env, traj)
    yield runs
    for env, _ in runs.values():
        env.close()


def _metrics(env, traj, **kw):
    base = env.unwrapped
    return M.episode_metrics(traj, dt=base.dt, u_max=base.max_input, **kw)


def test_episode_metrics_keys_and_finite_values(fast_runs):
    for name, (env, traj) in fast_runs.items():
        m = _metrics(env, traj, compute_time_per_step=2e-6)
        assert list(m) == list(M.METRIC_INFO), name
        assert all(isinstance(v, float) for v in m.values())
        assert all(math.isfinite(v) for v in m.values()), (name, m)  # censored times are T, never nan
        assert m["duration"] == pytest.approx(10.0)
        assert m["compute_time_per_step"] == 2e-6
        assert 0.0 <= m["high_frequency_share"] <= 1.0
        assert m["success"] == 1.0  # ultimate bounds measured ~3e-3 and ~8e-3, tolerance 0.1
        assert m["falls"] == 0.0
        assert m["ultimate_bound"] == pytest.approx(M.ultimate_bound(traj.x))
        for key, flag in (
            ("reaching_time_s", "reached_s"),
            ("reaching_time_x", "reached_x"),
            ("settling_time_x", "settled_x"),
        ):
            assert m[flag] in (0.0, 1.0)
            assert 0.0 <= m[key] <= m["duration"]
            if m[flag] == 0.0:
                assert m[key] == m["duration"]  # censored at the horizon
        assert m["eps_s"] == pytest.approx(max(0.02 * abs(traj.s[0]), 1e-3))
        assert m["eps_x"] == pytest.approx(max(0.02 * np.linalg.norm(traj.x[0]), 1e-3))
    smc = _metrics(*fast_runs["SMC"])
    assert smc["reached_s"] == 1.0 and 0.2 < smc["reaching_time_s"] < 1.0  # SMC reaches s = 0 (~0.4 s)
    assert math.isnan(smc["compute_time_per_step"])


def test_episode_metrics_agree_with_the_reward(fast_runs):
    # reward = −(eᵀQe + R u²)·dt with Q = qI: cost = q·ise + R·control_effort (no termination)
    for env, traj in fast_runs.values():
        base = env.unwrapped
        q = float(base.Q[0, 0])
        assert np.allclose(base.Q, q * np.eye(2))
        m = _metrics(env, traj)
        assert not traj.terminated
        assert m["cost"] == pytest.approx(q * m["ise"] + float(np.squeeze(base.R)) * m["control_effort"], rel=1e-9)
        assert m["cost"] == pytest.approx(-traj.reward.sum(), rel=1e-12)
        assert m["peak_input"] <= base.max_input
        assert m["final_error"] == pytest.approx(np.linalg.norm(traj.x[-1]))
        assert m["high_frequency_share"] == M.high_frequency_share(traj.u, DT_FAST, 0.1 / (2 * DT_FAST))
        expect = M.reaching_time(traj.t, traj.x, m["eps_x"], M.min_dwell(10.0))
        if math.isnan(expect):
            assert (m["reaching_time_x"], m["reached_x"]) == (10.0, 0.0)
        else:
            assert (m["reaching_time_x"], m["reached_x"]) == (expect, 1.0)


def test_smc_chatters_far_more_than_oasmc_at_1khz(fast_runs):
    # measured (10 s, dt = 0.001): chattering energy 5.6e7 vs 68, total variation 1.4e4 vs 17.5,
    # high-frequency share 0.34 vs 0.0018; asserted with wide margins
    smc, oasmc = (_metrics(*fast_runs[n]) for n in ("SMC", "OASMC"))
    assert smc["chattering_energy"] > 1e3 * oasmc["chattering_energy"]
    assert smc["total_variation"] > 100 * oasmc["total_variation"]
    assert smc["high_frequency_share"] > 10 * oasmc["high_frequency_share"]
    assert smc["high_frequency_share"] > 0.1


def test_episode_metrics_of_the_brief_rollout_and_of_a_dict():
    env = gym.make("OasmcPendulum-v0")
    traj = oasmc_gym.rollout(env, SMC.from_env(env), state=oasmc_gym.PAPER_PENDULUM_STATE)
    m = _metrics(env, traj)
    assert list(m) == list(M.METRIC_INFO)
    assert all(math.isfinite(v) for k, v in m.items() if k != "compute_time_per_step")
    # a plain dict gives the same numbers; without s only the s metrics change (nan)
    d = traj.as_dict()
    assert _metrics(env, d) == pytest.approx(m, nan_ok=True)
    d.pop("s")
    m2 = _metrics(env, d)
    of_s = {k for k in m if k.startswith(("reaching_time_s", "reached_s", "eps_s"))}
    assert len(of_s) == 3 + 2 * len(M.REACH_CURVE_FRACTIONS)
    assert all(math.isnan(m2[k]) for k in of_s)
    assert {k: v for k, v in m2.items() if k not in of_s} == pytest.approx(
        {k: v for k, v in m.items() if k not in of_s}, nan_ok=True
    )
    env.close()


def test_episode_metrics_saturation_on_a_weak_actuator():
    env = gym.make("OasmcPendulum-v0", max_torque=3.0)
    traj = oasmc_gym.rollout(env, SMC.from_env(env), state=oasmc_gym.PAPER_PENDULUM_STATE)
    m = _metrics(env, traj)
    expect = np.count_nonzero(np.isclose(np.abs(traj.u), 3.0, rtol=1e-9, atol=0)) * env.unwrapped.dt
    assert expect > 0.0
    assert m["saturation_time"] == pytest.approx(expect)
    assert m["peak_input"] == pytest.approx(3.0)
    env.close()


def _synthetic(steps=50, dt=0.1, n=2, terminated=False, x_end=0.0):
    t = np.arange(steps + 1) * dt
    x = np.outer(np.exp(-t), np.ones(n))
    x[-1] = x_end
    return {
        "t": t,
        "x": x,
        "u": np.sin(t[:-1]),
        "s": x[:-1, 0],
        "reward": -np.ones(steps),
        "terminated": terminated,
    }


def test_episode_metrics_success_and_reference():
    tr = _synthetic()
    m = M.episode_metrics(tr, dt=0.1, u_max=1.0)
    assert m["success"] == 1.0 and m["cost"] == pytest.approx(50.0)
    assert M.episode_metrics(_synthetic(terminated=True), dt=0.1, u_max=1.0)["success"] == 0.0
    assert M.episode_metrics(_synthetic(x_end=0.09), dt=0.1, u_max=1.0)["success"] == 0.0  # ‖(.09,.09)‖ = .127
    assert M.episode_metrics(_synthetic(x_end=0.09), dt=0.1, u_max=1.0, success_tol=0.13)["success"] == 1.0
    # shifting x and the reference together changes nothing
    ref = np.array([0.5, -2.0])
    shifted = dict(tr, x=tr["x"] + ref)
    assert M.episode_metrics(shifted, dt=0.1, u_max=1.0, x_ref=ref) == pytest.approx(m, nan_ok=True)
    full_ref = np.tile(ref, (51, 1))
    assert M.episode_metrics(shifted, dt=0.1, u_max=1.0, x_ref=full_ref) == pytest.approx(m, nan_ok=True)


# -- censored reaching times, the ultimate bound, the Kaplan–Meier median -----------


def test_a_last_sample_dip_is_not_a_reaching():
    # the signal enters its band only at the last sample: without a dwell that is a
    # "reaching" at T; with the benchmark's minimum dwell it is censored at T
    t = np.arange(2001) * 0.01  # 20 s
    s = np.ones(2001)
    s[-1] = 0.0
    assert M.reaching_time(t, s, 0.01) == pytest.approx(20.0)
    assert math.isnan(M.reaching_time(t, s, 0.01, M.min_dwell(20.0)))
    assert M.censored_reaching_time(t, s, 0.01, horizon=20.0) == (20.0, False)


def test_minimum_dwell_is_one_second_or_a_tenth_of_the_horizon():
    assert M.min_dwell(5.0) == 1.0
    assert M.min_dwell(10.0) == 1.0
    assert M.min_dwell(20.0) == 2.0
    t = np.arange(2001) * 0.01
    s = np.where(t >= 18.5, 0.0, 1.0)  # inside for the last 1.5 s: reached only if the dwell is <= 1.5 s
    assert M.censored_reaching_time(t, s, 0.1, horizon=20.0) == (20.0, False)  # dwell 2 s
    assert M.censored_reaching_time(t, s, 0.1, horizon=20.0, dwell=1.0) == (pytest.approx(18.5), True)
    s2 = np.where(t >= 17.0, 0.0, 1.0)  # inside for the last 3 s
    assert M.censored_reaching_time(t, s2, 0.1, horizon=20.0) == (pytest.approx(17.0), True)


def test_episode_metrics_censor_a_fall_and_a_late_entry():
    tr = _synthetic(steps=200, dt=0.1)  # 20 s; x = e^{-t}, s = x1
    m = M.episode_metrics(tr, dt=0.1, u_max=1.0, bands={"s_rel": 0.02, "s_abs": 0.0})
    # |s| = e^{-t} <= 0.02 from t = ln 50 = 3.91 s, then stays: reached at the first sample after
    assert m["reached_s"] == 1.0 and m["reaching_time_s"] == pytest.approx(4.0)
    fell = M.episode_metrics(dict(tr, terminated=True), dt=0.1, u_max=1.0, horizon=30.0)
    assert (fell["reaching_time_s"], fell["reached_s"], fell["falls"], fell["success"]) == (30.0, 0.0, 1.0, 0.0)
    # an explicit band overrides the relative one, and a band nobody reaches censors at T
    never = M.episode_metrics(tr, dt=0.1, u_max=1.0, eps_s=0.0)
    assert (never["reaching_time_s"], never["reached_s"]) == (20.0, 0.0)


def test_curve_keys():
    assert M.curve_keys(0.1) == ("reaching_time_s_10pct", "reached_s_10pct")
    assert M.curve_keys(0.005) == ("reaching_time_s_0p5pct", "reached_s_0p5pct")


def test_reaching_curve_is_monotone_in_the_band():
    tr = _synthetic(steps=200, dt=0.1)
    m = M.episode_metrics(tr, dt=0.1, u_max=1.0)
    times = [m[M.curve_keys(f)[0]] for f in M.REACH_CURVE_FRACTIONS]
    assert times == sorted(times)  # a narrower band is reached later
    for f in M.REACH_CURVE_FRACTIONS:  # e^{-t} <= f from t = ln(1/f)
        assert m[M.curve_keys(f)[0]] == pytest.approx(math.ceil(round(math.log(1 / f) / 0.1, 9)) * 0.1)


def test_ultimate_bound_is_the_max_over_the_last_quarter():
    e = np.zeros((8, 2))
    e[5] = [3.0, 4.0]  # in the last quarter (samples 6, 7)? no: index 5 is before it
    assert M.ultimate_bound(e) == 0.0
    e[6] = [0.6, 0.8]
    assert M.ultimate_bound(e) == pytest.approx(1.0)
    assert M.ultimate_bound(e, fraction=0.5) == pytest.approx(5.0)
    assert M.ultimate_bound([1.0, -2.0]) == 2.0  # one sample at least
    with pytest.raises(ValueError, match="fraction"):
        M.ultimate_bound(e, fraction=1.5)


def test_km_median_with_censored_runs():
    T = 10.0
    # 5 runs: 3 reach (1, 2, 3 s), 2 censored at T: median is the 3rd smallest time
    assert M.km_median([1.0, T, 2.0, T, 3.0], [True, False, True, False, True]) == 3.0
    # 4 of 5 reach: still the 3rd smallest, not the mean of the reached ones (2.5)
    assert M.km_median([1.0, 2.0, 3.0, 4.0, T], [True, True, True, True, False]) == 3.0
    # 2 of 5 reach: fewer than half, the median is beyond the horizon
    assert math.isinf(M.km_median([1.0, 2.0, T, T, T], [True, True, False, False, False]))
    # even n: half reach exactly -> the n/2-th time (S drops to 1/2 there)
    assert M.km_median([1.0, 2.0, T, T], [True, True, False, False]) == 2.0
    # an early censoring (not at T) raises the later steps: 1 reach, then 1 censored at 1.5, then 2 reach
    # S(1) = 3/4, S(2) = 3/4 · 1/2 = 3/8 <= 1/2 -> median 2
    assert M.km_median([1.0, 1.5, 2.0, 3.0], [True, False, True, True]) == 2.0
    with pytest.raises(ValueError, match="same length"):
        M.km_median([1.0, 2.0], [True])


def test_km_median_ci_only_from_five_runs_and_open_when_few_reach():
    med, lo, hi = M.km_median_ci([1.0, 2.0, 3.0], [True, True, True])
    assert med == 2.0 and math.isnan(lo) and math.isnan(hi)
    times = [1.0, 1.1, 1.2, 1.3, 10.0, 10.0, 10.0, 10.0]
    reached = [True] * 4 + [False] * 4
    med, lo, hi = M.km_median_ci(times, reached)
    assert med == 1.3 and lo <= med and math.isinf(hi)  # half reach: some resamples have fewer
    assert M.km_median_ci(times, reached, seed=3) == M.km_median_ci(times, reached, seed=3)


def test_metric_info_is_complete():
    assert all(k == k.lower() and k.replace("_", "").isalnum() for k in M.METRIC_INFO)
    for unit, formula in M.METRIC_INFO.values():
        assert isinstance(unit, str) and unit
        assert isinstance(formula, str) and "\n" not in formula and formula


# -- confidence intervals ----------------------------------------------------------------


def test_mean_ci_contains_mean_and_is_deterministic(rng):
    v = rng.normal(3.0, 2.0, size=60)
    mean, lo, hi = M.mean_ci(v)
    assert mean == pytest.approx(v.mean())
    assert lo < mean < hi
    assert M.mean_ci(v) == (mean, lo, hi)
    assert M.mean_ci(v, seed=1) != (mean, lo, hi)
    assert M.mean_ci(list(v), n_boot=500, seed=3) == M.mean_ci(v, n_boot=500, seed=3)


def test_mean_ci_depends_on_the_values_not_their_order(rng):
    """Rows of a benchmark arrive in the order parallel cells finish: the same values in another
    order give the same bits (the bootstrap would otherwise resample other values by index)."""
    v = rng.lognormal(0.0, 2.0, size=40)
    shuffled = rng.permutation(v)
    assert not np.array_equal(v, shuffled)
    assert M.mean_ci(shuffled) == M.mean_ci(v) == M.mean_ci(v[::-1])
    assert M.mean_ci(np.append(shuffled, np.nan)) == M.mean_ci(v)


def test_mean_ci_width_matches_the_normal_theory_and_shrinks_with_n(rng):
    widths = {}
    for n in (25, 400):
        v = rng.normal(0.0, 1.0, size=n)
        _, lo, hi = M.mean_ci(v, n_boot=4000)
        widths[n] = hi - lo
        # percentile bootstrap ≈ 2·1.96·s/√n (ratio measured in [0.965, 1.025] over 30 seeds at n = 400;
        # the 97.5 % interval would be 14 % wider)
        assert widths[n] == pytest.approx(2 * 1.96 * v.std() / math.sqrt(n), rel=0.07 if n == 400 else 0.2)
    assert widths[400] < 0.5 * widths[25]  # ≈ 1/4 expected
    v = rng.normal(size=100)
    w80 = np.subtract(*M.mean_ci(v, level=0.8)[2:0:-1])
    w99 = np.subtract(*M.mean_ci(v, level=0.99)[2:0:-1])
    assert 0 < w80 < w99


def test_mean_ci_special_cases():
    assert M.mean_ci([4.2]) == (4.2, 4.2, 4.2)
    assert M.mean_ci([2.0, 2.0, 2.0]) == (2.0, 2.0, 2.0)
    assert M.mean_ci([1.0, math.nan, 2.0, 3.0]) == M.mean_ci([1.0, 2.0, 3.0])  # nan ignored
    assert M.mean_ci([math.nan, 5.0]) == (5.0, 5.0, 5.0)
    assert all(math.isnan(v) for v in M.mean_ci([math.nan, math.nan]))


# -- bad input ---------------------------------------------------------------------------

T5 = np.arange(5) * 0.1
BAD_CASES = [
    (lambda: M.reaching_time(T5, np.zeros(4), 0.1), "same number of samples"),
    (lambda: M.reaching_time(T5, np.zeros(5), -0.1), "eps"),
    (lambda: M.reaching_time([], [], 0.1), "empty"),
    (lambda: M.reaching_time(T5[::-1], np.zeros(5), 0.1), "increasing"),
    (lambda: M.reaching_time(T5, np.zeros((5, 2, 1)), 0.1), "s must be"),
    (lambda: M.settling_time(T5, np.zeros(5), band=-0.02), "band"),
    (lambda: M.settling_time(T5, np.zeros(6)), "same number of samples"),
    (lambda: M.settling_time(T5, np.zeros(5), final=np.zeros(3)), "final"),
    (lambda: M.chattering_energy(np.ones(5), 0.0), "dt"),
    (lambda: M.chattering_energy(np.ones(5), -0.01), "dt"),
    (lambda: M.chattering_energy(np.ones(5), math.nan), "dt"),
    (lambda: M.chattering_energy([], 0.01), "empty"),
    (lambda: M.total_variation([]), "empty"),
    (lambda: M.total_variation("abc"), "u must be"),
    (lambda: M.high_frequency_share(np.ones(5), 0.0, 1.0), "dt"),
    (lambda: M.high_frequency_share(np.ones(5), 0.01, -1.0), "cutoff_hz"),
    (lambda: M.high_frequency_share(np.ones(5), 0.01, 1.0, window="hamming"), "window"),
    (lambda: M.high_frequency_share([], 0.01, 1.0), "empty"),
    (lambda: M.control_effort(np.ones(5), -1.0), "dt"),
    (lambda: M.control_effort(np.zeros((0, 2)), 0.1), "empty"),
    (lambda: M.ise(np.ones(5), 0.0), "dt"),
    (lambda: M.iae([], 0.1), "empty"),
    (lambda: M.peak_input([]), "empty"),
    (lambda: M.saturation_time(np.ones(5), 0.0, 0.01), "u_max"),
    (lambda: M.saturation_time(np.ones(5), 1.0, 0.0), "dt"),
    (lambda: M.saturation_time(np.ones(5), 1.0, 0.01, rtol=1.0), "rtol"),
    (lambda: M.episode_metrics(dict(_synthetic(), u=np.zeros(49)), dt=0.1, u_max=1.0), "u must have"),
    (lambda: M.episode_metrics(dict(_synthetic(), reward=np.zeros(51)), dt=0.1, u_max=1.0), "reward must have"),
    (lambda: M.episode_metrics(dict(_synthetic(), s=np.zeros(3)), dt=0.1, u_max=1.0), "s must have"),
    (lambda: M.episode_metrics(dict(_synthetic(), t=np.arange(50) * 0.1), dt=0.1, u_max=1.0), "same number"),
    (lambda: M.episode_metrics(_synthetic(), dt=0.01, u_max=1.0), "does not match the spacing"),
    (lambda: M.episode_metrics(_synthetic(), dt=0.0, u_max=1.0), "dt"),
    (lambda: M.episode_metrics(_synthetic(), dt=0.1, u_max=-1.0), "u_max"),
    (lambda: M.episode_metrics(_synthetic(), dt=0.1, u_max=1.0, eps_s=-1.0), "eps_s"),
    (lambda: M.episode_metrics(_synthetic(), dt=0.1, u_max=1.0, eps_x=-1.0), "eps_x"),
    (lambda: M.episode_metrics(_synthetic(), dt=0.1, u_max=1.0, x_ref=np.zeros(3)), "x_ref"),
    (lambda: M.episode_metrics(_synthetic(), dt=0.1, u_max=1.0, cutoff_hz=-5.0), "cutoff_hz"),
    (lambda: M.episode_metrics({k: v for k, v in _synthetic().items() if k != "u"}, dt=0.1, u_max=1.0), "'u'"),
    (lambda: M.episode_metrics(dict(_synthetic(steps=0)), dt=0.1, u_max=1.0), "at least one step"),
    (lambda: M.mean_ci([]), "empty"),
    (lambda: M.mean_ci([1.0, 2.0], level=1.0), "level"),
    (lambda: M.mean_ci([1.0, 2.0], level=0.0), "level"),
    (lambda: M.mean_ci([1.0, 2.0], n_boot=0), "n_boot"),
    (lambda: M.mean_ci(np.ones((2, 2))), "values must be"),
]


@pytest.mark.parametrize("call, message", BAD_CASES, ids=[str(i) for i in range(len(BAD_CASES))])
def test_bad_input_raises_value_error(call, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        call()


def test_vectorized_bootstrap_km_medians_equal_the_grouped_estimate():
    """The bootstrap's all-at-once Kaplan–Meier medians equal the one-resample-at-a-time grouped estimate,
    ties (reachings before censorings at equal times) included."""
    from oasmc_gym.bench import metrics as m

    rng = np.random.default_rng(1)
    for _ in range(200):
        n = int(rng.integers(5, 40))
        times = np.round(rng.uniform(0, 10, n), int(rng.integers(0, 2)))
        ev = rng.uniform(size=n) < rng.uniform(0.2, 1.0)
        times[~ev] = 10.0
        idx = rng.integers(0, n, size=(100, n))
        want = np.array([m._km_median_sorted(times[i], ev[i]) for i in idx])
        np.testing.assert_array_equal(m._km_medians(times, ev, idx), want)
