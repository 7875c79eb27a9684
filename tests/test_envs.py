"""Behaviour of the Gymnasium envs ``OasmcPendulum-v0`` and ``OasmcCartPole-v0``.

Expected values are derived independently in numpy from the documented
equations (the env docstrings, the paper's eqs. (27), (42), (43)), never
copied from the package's own output.
"""

from __future__ import annotations

import copy
import math
import pickle
import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from conftest import (
    CARTPOLE,
    DEFAULT_DT,
    DEFAULT_LIMIT,
    DEFAULT_PARAMS,
    DEFAULT_Q,
    DEFAULT_R,
    DIM,
    ENV_IDS,
    LIMIT_KW,
    PENDULUM,
    TIME_LIMIT,
    calm_state,
    wrap,
)
from gymnasium import spaces

import oasmc_gym
from oasmc_gym import (
    PAPER_CARTPOLE_STATE,
    PAPER_PENDULUM_STATE,
    OasmcCartPoleEnv,
    OasmcPendulumEnv,
    gym_to_paper_order,
    paper_to_gym_order,
)

# --------------------------------------------------------------------------
# Independent reference models (numpy)
# --------------------------------------------------------------------------


def pendulum_rhs(x, u, d, p):
    """Eq. (27) with the physical damping b/(m l²) and torque u/(m l²)."""
    th, w = x
    inertia = p["m"] * p["l"] ** 2
    return np.array([w, -(p["g"] / p["l"]) * np.sin(th) - p["b"] / inertia * w + u / inertia + d])


def cartpole_rhs(x, u, d, p, model="rigid_rod"):
    """Lagrange's equations of a cart (M) with a pole (m, centre at l = L/2, inertia I about it).

    (M+m) ẍ + m l cosθ θ̈ − m l sinθ θ̇² = u,   m l cosθ ẍ + (I + m l²) θ̈ − m g l sinθ = 0,
    solved numerically; θ from upright, positive toward +x. d is added to θ̈.
    """
    g, big_m, m, length = p["g"], p["M"], p["m"], p["L"]
    l = length / 2.0
    inertia = m * length**2 / 12.0 if model == "rigid_rod" else 0.0
    _, v, th, w = x
    s, c = np.sin(th), np.cos(th)
    mass = np.array([[big_m + m, m * l * c], [m * l * c, inertia + m * l * l]])
    force = np.array([u + m * l * s * w * w, m * g * l * s])
    xdd, thdd = np.linalg.solve(mass, force)
    return np.array([v, xdd, w, thdd + d])


def rhs_for(env_id, params=None, model="rigid_rod"):
    p = dict(DEFAULT_PARAMS[env_id], **(params or {}))
    if env_id == PENDULUM:
        return lambda x, u, d: pendulum_rhs(x, u, d, p)
    return lambda x, u, d: cartpole_rhs(x, u, d, p, model)


def default_disturbance(env_id):
    """The documented default d(t): 2 sin t (pendulum), 0.2 sin t (cart-pole)."""
    amp = 2.0 if env_id == PENDULUM else 0.2
    return lambda t: amp * math.sin(t)


def integrate(rhs, x, u, t0, dt, substeps, dist, method="rk4"):
    """`substeps` fixed steps of Euler or classical RK4 over one control period, u held."""
    h = dt / substeps
    x = np.array(x, dtype=np.float64)
    for j in range(substeps):
        t = t0 + j * h
        if method == "euler":
            x = x + h * rhs(x, u, dist(t))
        else:
            k1 = rhs(x, u, dist(t))
            k2 = rhs(x + 0.5 * h * k1, u, dist(t + 0.5 * h))
            k3 = rhs(x + 0.5 * h * k2, u, dist(t + 0.5 * h))
            k4 = rhs(x + h * k3, u, dist(t + h))
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def assert_state_close(env_id, actual, expected, rtol=1e-9, atol=1e-11):
    """States equal up to rounding, the pendulum's angle compared modulo 2π."""
    actual = np.asarray(actual, dtype=np.float64).copy()
    expected = np.asarray(expected, dtype=np.float64).copy()
    if env_id == PENDULUM:
        assert abs(wrap(actual[0] - expected[0])) <= atol + rtol * abs(expected[0])
        actual[0] = expected[0] = 0.0
    np.testing.assert_allclose(actual, expected, rtol=rtol, atol=atol)


def act(a: float) -> np.ndarray:
    return np.array([a], dtype=np.float32)


def applied_input(a, limit):
    """u = clip(a, -1, 1) · limit, with the action as the float32 the env receives."""
    return float(np.clip(float(np.float32(np.asarray(a).reshape(-1)[0])), -1.0, 1.0)) * limit


def q_matrix(env_id, q):
    n = DIM[env_id]
    q = np.asarray(q, dtype=np.float64)
    if q.ndim == 0:
        return float(q) * np.eye(n)
    if q.ndim == 1:
        return np.diag(q)
    return q


def stage_cost(e, q, r, u, dt):
    e = np.asarray(e, dtype=np.float64)
    return -(e @ q @ e + r * u * u) * dt


# --------------------------------------------------------------------------
# 1. Registration and time limits
# --------------------------------------------------------------------------

ENV_CLASS = {PENDULUM: OasmcPendulumEnv, CARTPOLE: OasmcCartPoleEnv}


def test_make_registered_ids(env_id, make):
    """`import oasmc_gym` registers both ids with the documented classes and time limits."""
    env = make(env_id)
    assert type(env.unwrapped) is ENV_CLASS[env_id]
    assert env.spec.id == env_id
    assert env.spec.max_episode_steps == TIME_LIMIT[env_id]
    obs, _ = env.reset(seed=0)
    assert obs.shape == (DIM[env_id],)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_make_with_module_prefix_in_fresh_interpreter(env_id, tmp_path):
    """`gymnasium.make("oasmc_gym:<id>")` works in a fresh interpreter that never imported oasmc_gym."""
    code = f"""
import sys
import gymnasium
assert "oasmc_gym" not in sys.modules, "oasmc_gym imported too early"
env = gymnasium.make("oasmc_gym:{env_id}")
assert "oasmc_gym" in sys.modules
assert type(env.unwrapped).__name__ == "{ENV_CLASS[env_id].__name__}"
assert env.spec.max_episode_steps == {TIME_LIMIT[env_id]}
obs, info = env.reset(seed=0)
obs, r, term, trunc, info = env.step(env.action_space.sample())
assert obs.shape == ({DIM[env_id]},)
print("OK")
"""
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith("OK")


def test_time_limit_truncates_exactly(env_id, make):
    """The registered TimeLimit truncates at exactly 1000 (pendulum) / 2000 (cart-pole) steps."""
    env = make(env_id, disturbance=None)
    n = DIM[env_id]
    obs, _ = env.reset(seed=0, options={"state": [0.0] * n})
    limit = TIME_LIMIT[env_id]
    zero = act(0.0)
    for k in range(1, limit):
        obs, _, term, trunc, _ = env.step(zero)
        assert not term and not trunc, f"episode ended early at step {k}"
    # The undisturbed equilibrium stays exactly at 0 (else the test premise fails).
    assert np.array_equal(obs, np.zeros(n, np.float32))
    obs, _, term, trunc, info = env.step(zero)
    assert trunc and not term
    assert info["t"] == limit * DEFAULT_DT


# --------------------------------------------------------------------------
# 2. Environment checkers
# --------------------------------------------------------------------------

CHECKER_CONFIGS = {
    "default": {},
    "noise+ranges+reference": {
        "disturbance": [{"kind": "sine", "amplitude": 0.5}, {"kind": "white_noise", "std": 0.3}],
        "param_ranges": {"m": (0.5, 1.5)},
        "reference": {"kind": "sine", "amplitude": 0.2, "frequency": 1.0},
    },
}


@pytest.mark.parametrize("config", list(CHECKER_CONFIGS), ids=list(CHECKER_CONFIGS))
def test_gymnasium_and_sb3_checkers_pass_without_warnings(env_id, config, make):
    """Gymnasium's and SB3's env checkers accept both envs and emit no warning at all."""
    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = make(env_id, **CHECKER_CONFIGS[config])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped)
        sb3_check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []


# --------------------------------------------------------------------------
# 3. Spaces
# --------------------------------------------------------------------------


def test_spaces(env_id, make):
    """Observation: float32 Box with the documented finite bounds; action: Box(-1, 1, (1,), float32)."""
    env = make(env_id)
    obs_space = env.observation_space
    assert isinstance(obs_space, spaces.Box)
    assert obs_space.dtype == np.float32
    assert obs_space.shape == (DIM[env_id],)
    assert np.all(np.isfinite(obs_space.low)) and np.all(np.isfinite(obs_space.high))
    np.testing.assert_array_equal(obs_space.low, -obs_space.high)
    # Documented: pendulum [π, 2·max_speed]; cart-pole 2·[x_threshold, max_speed, theta_threshold, max_speed].
    expected = [math.pi, 100.0] if env_id == PENDULUM else [20.0, 100.0, math.pi, 100.0]
    np.testing.assert_array_equal(obs_space.high, np.asarray(expected, dtype=np.float32))
    assert env.action_space == spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)


def test_observation_bounds_follow_kwargs(make):
    """The cart-pole's observation bounds are twice x_threshold, max_speed, theta_threshold."""
    env = make(CARTPOLE, x_threshold=3.0, max_speed=10.0, theta_threshold=0.5)
    np.testing.assert_array_equal(env.observation_space.high, np.float32([6.0, 20.0, 1.0, 20.0]))
    env = make(PENDULUM, max_speed=7.0)
    np.testing.assert_array_equal(env.observation_space.high, np.float32([math.pi, 14.0]))


def test_observations_are_float32_inside_the_space(env_id, make, rng):
    """reset/step observations are float32 arrays of the right shape contained in the space."""
    env = make(env_id)
    obs, _ = env.reset(seed=1)
    seen = [obs]
    for _ in range(400):
        obs, _, term, trunc, _ = env.step(rng.uniform(-1, 1, size=1).astype(np.float32))
        seen.append(obs)
        if term or trunc:
            obs, _ = env.reset()
            seen.append(obs)
    for obs in seen:
        assert isinstance(obs, np.ndarray) and obs.dtype == np.float32
        assert obs.shape == (DIM[env_id],)
        assert env.observation_space.contains(obs), obs


# --------------------------------------------------------------------------
# 4. Keyword arguments
# --------------------------------------------------------------------------

PLANT_CASES = [
    (PENDULUM, {"g": 9.81}),
    (PENDULUM, {"l": 0.7}),
    (PENDULUM, {"m": 1.7}),
    (PENDULUM, {"b": 0.3}),
    (CARTPOLE, {"g": 9.81}),
    (CARTPOLE, {"M": 2.5}),
    (CARTPOLE, {"m": 0.35}),
    (CARTPOLE, {"L": 0.9}),
    (CARTPOLE, {"model": "point_mass"}),
]
PROBE_STATE = {PENDULUM: [0.8, -1.2], CARTPOLE: [0.1, -0.3, 0.25, 0.6]}


@pytest.mark.parametrize(("env_id", "kwargs"), PLANT_CASES, ids=[f"{e}-{k}" for e, k in PLANT_CASES])
def test_plant_kwargs_reach_params_and_dynamics(env_id, kwargs, make):
    """Each plant kwarg shows in nominal_params and changes the step exactly as the reference model says."""
    env = make(env_id, **kwargs)
    ref = make(env_id)
    model = kwargs.get("model", "rigid_rod")
    params = {k: v for k, v in kwargs.items() if k != "model"}
    expected_params = dict(DEFAULT_PARAMS[env_id], **params)
    assert env.unwrapped.nominal_params == expected_params
    assert env.unwrapped.true_params == expected_params
    if env_id == CARTPOLE:
        assert env.unwrapped.model == model
        assert ref.unwrapped.model == "rigid_rod"
    assert ref.unwrapped.nominal_params == DEFAULT_PARAMS[env_id]

    x0 = PROBE_STATE[env_id]
    a = 0.4
    for e in (env, ref):
        e.reset(seed=0, options={"state": x0})
        e.step(act(a))
    new, old = env.unwrapped.state, ref.unwrapped.state
    assert np.max(np.abs(new - old)) > 1e-6, "the kwarg did not change the dynamics"
    u = applied_input(a, DEFAULT_LIMIT[env_id])
    expected = integrate(rhs_for(env_id, params, model), x0, u, 0.0, DEFAULT_DT, 10, default_disturbance(env_id))
    assert_state_close(env_id, new, expected)


STEP_CASES = [("rk4", 0.01, 10), ("euler", 0.01, 10), ("rk4", 0.02, 3), ("euler", 0.05, 1)]


@pytest.mark.parametrize(("integrator", "dt", "substeps"), STEP_CASES)
def test_steps_match_reference_integration(env_id, integrator, dt, substeps, make, rng):
    """Every step equals an independent numpy Euler/RK4 of the documented ODE (dt, substeps, d(t) timing)."""
    env = make(env_id, integrator=integrator, dt=dt, substeps=substeps)
    assert env.unwrapped.dt == dt
    rhs, dist = rhs_for(env_id), default_disturbance(env_id)
    limit = DEFAULT_LIMIT[env_id]
    for _ in range(4):
        env.reset(seed=0, options={"state": calm_state(env_id, rng)})
        for k in range(8):
            x = env.unwrapped.state.copy()
            a = rng.uniform(-1, 1, size=1).astype(np.float32)
            _, _, term, _, info = env.step(a)
            u = applied_input(a, limit)
            assert info["u"] == u
            expected = integrate(rhs, x, u, k * dt, dt, substeps, dist, integrator)
            assert_state_close(env_id, env.unwrapped.state, expected)
            if term:
                break


def test_integrators_differ_and_converge_with_substeps(env_id, make):
    """rk4 and euler give different trajectories whose gap shrinks ~linearly (Euler is 1st order) with substeps."""
    x0 = PROBE_STATE[env_id]
    actions = np.sin(np.arange(50) * 0.3).astype(np.float32) * 0.5

    def final_state(integrator, substeps):
        env = make(env_id, integrator=integrator, substeps=substeps)
        env.reset(seed=0, options={"state": x0})
        for a in actions:
            _, _, term, _, _ = env.step(act(a))
            assert not term
        return env.unwrapped.state.copy()

    gaps = []
    for s in (1, 10, 100):
        gaps.append(np.max(np.abs(final_state("rk4", s) - final_state("euler", s))))
    assert gaps[0] > 1e-4, "euler and rk4 should differ visibly at one substep"
    assert gaps[0] > gaps[1] > gaps[2]
    assert gaps[1] / gaps[2] > 5.0 and gaps[0] / gaps[1] > 3.0, gaps
    # RK4 itself is converged at 10 substeps.
    assert np.max(np.abs(final_state("rk4", 10) - final_state("rk4", 100))) < 1e-7


@pytest.mark.parametrize("action", [0.3, -0.7, 1.0, -1.0, 1.5, -3.0, 0.0, 1e6])
def test_actuator_limit_scales_and_saturates(env_id, action, make):
    """info['u'] = action·limit for |action| <= 1, saturating at ±limit beyond; the plant sees the saturated u."""
    limit = 7.5
    env = make(env_id, **{LIMIT_KW[env_id]: limit})
    assert env.unwrapped.max_input == limit
    assert getattr(env.unwrapped, LIMIT_KW[env_id]) == limit
    x0 = PROBE_STATE[env_id]
    env.reset(seed=0, options={"state": x0})
    _, _, _, _, info = env.step(act(action))
    expected_u = float(np.clip(float(np.float32(action)), -1.0, 1.0)) * limit
    assert info["u"] == expected_u
    assert abs(info["u"]) <= limit
    expected = integrate(rhs_for(env_id), x0, expected_u, 0.0, DEFAULT_DT, 10, default_disturbance(env_id))
    assert_state_close(env_id, env.unwrapped.state, expected)


# --------------------------------------------------------------------------
# 5. Reward
# --------------------------------------------------------------------------

FULL_Q = {
    PENDULUM: [[2.0, 0.5], [0.5, 1.0]],
    CARTPOLE: [[2.0, 0.3, 0.0, 0.1], [0.3, 1.0, 0.2, 0.0], [0.0, 0.2, 3.0, -0.4], [0.1, 0.0, -0.4, 0.5]],
}
DIAG_Q = {PENDULUM: [4.0, 0.25], CARTPOLE: [1.5, 0.1, 5.0, 0.2]}
REWARD_CASES = ["default", "Q_scalar", "Q_diagonal", "Q_matrix", "R", "dt", "limit"]


def reward_kwargs(env_id, case):
    return {
        "default": {},
        "Q_scalar": {"Q": 2.5},
        "Q_diagonal": {"Q": DIAG_Q[env_id]},
        "Q_matrix": {"Q": FULL_Q[env_id]},
        "R": {"R": 0.37},
        "dt": {"dt": 0.02},
        "limit": {LIMIT_KW[env_id]: 7.5},
    }[case]


@pytest.mark.parametrize("case", REWARD_CASES)
def test_reward_is_sampled_lqr_cost(env_id, case, make, rng):
    """reward = -(xᵀQx + R u²)·dt from the pre-step state, for Q scalar/diagonal/matrix, R, dt, limit."""
    kwargs = reward_kwargs(env_id, case)
    env = make(env_id, **kwargs)
    q = q_matrix(env_id, kwargs.get("Q", DEFAULT_Q[env_id]))
    r = kwargs.get("R", DEFAULT_R)
    dt = kwargs.get("dt", DEFAULT_DT)
    limit = kwargs.get(LIMIT_KW[env_id], DEFAULT_LIMIT[env_id])
    np.testing.assert_array_equal(env.unwrapped.Q, q)
    np.testing.assert_array_equal(env.unwrapped.R, [[r]])
    assert env.unwrapped.dt == dt
    checked = 0
    for _ in range(10):
        env.reset(options={"state": calm_state(env_id, rng)})
        for _ in range(5):
            x = env.unwrapped.state.copy()
            assert x.dtype == np.float64
            a = rng.uniform(-1.5, 1.5, size=1).astype(np.float32)
            _, reward, term, _, _info = env.step(a)
            assert not term
            u = applied_input(a, limit)
            assert reward == pytest.approx(stage_cost(x, q, r, u, dt), rel=1e-12)
            checked += 1
    assert checked == 50


REFERENCE_CASES = [
    (PENDULUM, {"kind": "constant", "value": 0.5}, lambda t: [0.5, 0.0]),
    (CARTPOLE, {"kind": "constant", "value": 0.5}, lambda t: [0.5, 0.0, 0.0, 0.0]),
    (CARTPOLE, {"kind": "constant", "value": 0.5, "coordinate": 2}, lambda t: [0.0, 0.0, 0.5, 0.0]),
    (
        PENDULUM,
        {"kind": "sine", "amplitude": 0.4, "frequency": 2.0, "phase": 0.1, "offset": 0.2},
        lambda t: [0.2 + 0.4 * math.sin(2 * t + 0.1), 0.8 * math.cos(2 * t + 0.1)],
    ),
]


@pytest.mark.parametrize(
    ("env_id", "reference", "x_ref"), REFERENCE_CASES, ids=["pend-const", "cart-x", "cart-theta", "pend-sine"]
)
def test_reward_tracks_reference(env_id, reference, x_ref, make, rng):
    """With a reference, e = x − x_ref(t_k) (pendulum angle wrapped) and info['x_ref'] is x_ref(t)."""
    env = make(env_id, reference=reference)
    q = q_matrix(env_id, DEFAULT_Q[env_id])
    limit = DEFAULT_LIMIT[env_id]
    _, info = env.reset(seed=0)
    np.testing.assert_allclose(info["x_ref"], x_ref(0.0), rtol=0, atol=1e-15)
    starts = [calm_state(env_id, rng) for _ in range(6)]
    if env_id == PENDULUM:
        starts.append(np.array([-3.0, 0.5]))  # θ − 0.5 < −π: the error must be wrapped
    for x0 in starts:
        env.reset(options={"state": x0})
        for k in range(1, 6):
            x = env.unwrapped.state.copy()
            a = rng.uniform(-1, 1, size=1).astype(np.float32)
            _, reward, term, _, info = env.step(a)
            assert not term
            e = x - np.asarray(x_ref((k - 1) * DEFAULT_DT))
            if env_id == PENDULUM:
                e[0] = wrap(e[0])
            u = applied_input(a, limit)
            assert reward == pytest.approx(stage_cost(e, q, DEFAULT_R, u, DEFAULT_DT), rel=1e-12)
            np.testing.assert_allclose(info["x_ref"], x_ref(k * DEFAULT_DT), rtol=0, atol=1e-14)
    xr, _ = env.unwrapped.reference_at(1.3)
    np.testing.assert_allclose(xr, x_ref(1.3), rtol=0, atol=1e-14)


# --------------------------------------------------------------------------
# 6. Info
# --------------------------------------------------------------------------

INFO_KEYS = {"t", "u", "d", "x_ref", "diverged"}


def test_info_keys_and_types(env_id, make):
    """reset and step infos carry t, u, d, x_ref (shape (N,)) and diverged (bool)."""
    env = make(env_id)
    _, info = env.reset(seed=0)
    assert set(info) >= INFO_KEYS
    assert info["t"] == 0.0
    _, _, _, _, info = env.step(act(0.1))
    assert set(info) >= INFO_KEYS
    assert isinstance(info["diverged"], bool) and info["diverged"] is False
    assert np.asarray(info["x_ref"]).shape == (DIM[env_id],)
    for key in ("t", "u", "d"):
        assert isinstance(info[key], float)


@pytest.mark.parametrize("dt", [0.01, 0.003])
def test_time_is_step_count_times_dt(env_id, dt):
    """info['t'] and env.t are exactly k·dt (no accumulated drift), here over 1234 steps."""
    env = ENV_CLASS[env_id](dt=dt, disturbance=None)
    env.reset(seed=0, options={"state": [0.0] * DIM[env_id]})
    zero = act(0.0)
    for k in range(1, 1235):
        _, _, term, _, info = env.step(zero)
        assert not term
        assert info["t"] == k * dt, k
    assert env.t == 1234 * dt
    running = 0.0
    for _ in range(1234):
        running += dt
    assert running != 1234 * dt  # the premise: an accumulated t += dt would fail this test


def test_pendulum_default_disturbance_is_2_sin_t(make):
    """The pendulum's default d is 2 sin t, reported at the start of each step."""
    env = make(PENDULUM)
    env.reset(seed=0, options={"state": [0.0, 0.0]})
    for k in range(1, 301):
        _, _, _, _, info = env.step(act(0.0))
        assert info["d"] == pytest.approx(2.0 * math.sin((k - 1) * DEFAULT_DT), abs=1e-14)
    for t in (0.0, 0.5, 1.7, 12.3):
        assert env.unwrapped.disturbance_at(t) == pytest.approx(2.0 * math.sin(t), abs=1e-14)


def test_cartpole_default_disturbance_is_0_2_sin_t(make):
    """The cart-pole's default d is 0.2 sin t."""
    env = make(CARTPOLE)
    env.reset(seed=0)
    for t in (0.0, 0.5, 1.7, 12.3):
        assert env.unwrapped.disturbance_at(t) == pytest.approx(0.2 * math.sin(t), abs=1e-15)


def test_summed_disturbance_list(env_id, make, rng):
    """A list of disturbance specs is summed: 0.3 + sin(2t), in info['d'] and disturbance_at."""
    spec = [{"kind": "constant", "value": 0.3}, {"kind": "sine", "amplitude": 1.0, "frequency": 2.0}]
    env = make(env_id, disturbance=spec)
    assert [d["kind"] for d in env.unwrapped.disturbance] == ["constant", "sine"]
    _, info = env.reset(seed=0, options={"state": [0.0] * DIM[env_id]})
    assert info["d"] == pytest.approx(0.3, abs=1e-15)
    for k in range(1, 101):
        _, _, term, _, info = env.step(act(0.0))
        t = (k - 1) * DEFAULT_DT
        assert info["d"] == pytest.approx(0.3 + math.sin(2 * t), abs=1e-14)
        if term:  # the cart-pole's pole falls under the constant push; enough steps were checked
            assert k > 20
            break
    for t in rng.uniform(0, 50, size=20):
        assert env.unwrapped.disturbance_at(float(t)) == pytest.approx(0.3 + math.sin(2 * t), abs=1e-13)


# --------------------------------------------------------------------------
# 7. Physics
# --------------------------------------------------------------------------

LINEARIZE_CASES = [
    (PENDULUM, {}),
    (PENDULUM, {"g": 9.3, "l": 0.7, "m": 1.9, "b": 0.4}),
    (CARTPOLE, {"model": "rigid_rod"}),
    (CARTPOLE, {"model": "point_mass"}),
    (CARTPOLE, {"model": "rigid_rod", "g": 9.81, "M": 1.7, "m": 0.35, "L": 0.8}),
    (CARTPOLE, {"model": "point_mass", "g": 9.81, "M": 1.7, "m": 0.35, "L": 0.8}),
]
LIN_IDS = ["pend-default", "pend-custom", "rod", "point", "rod-custom", "point-custom"]


def random_state(env_id, rng):
    if env_id == PENDULUM:
        return rng.uniform([-math.pi, -4.0], [math.pi, 4.0])
    return rng.uniform([-2.0, -2.0, -math.pi, -4.0], [2.0, 2.0, math.pi, 4.0])


@pytest.mark.parametrize(("env_id", "kwargs"), LINEARIZE_CASES, ids=LIN_IDS)
def test_drift_and_gain_match_independent_model(env_id, kwargs, make, rng):
    """env.f(x) + env.g(x)·u equals the independently derived equations of motion (no disturbance)."""
    env = make(env_id, **kwargs)
    params = {k: v for k, v in kwargs.items() if k != "model"}
    rhs = rhs_for(env_id, params, kwargs.get("model", "rigid_rod"))
    for _ in range(10):
        x = random_state(env_id, rng)
        u = float(rng.uniform(-20, 20))
        f, g = env.unwrapped.f(x), env.unwrapped.g(x)
        assert f.shape == g.shape == (DIM[env_id],)
        np.testing.assert_allclose(f + g * u, rhs(x, u, 0.0), rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize(("env_id", "kwargs"), LINEARIZE_CASES, ids=LIN_IDS)
def test_linearize_matches_finite_differences(env_id, kwargs, make, rng):
    """linearize(x, u) equals central finite differences of f(x) + g(x)·u at random states and inputs."""
    env = make(env_id, **kwargs).unwrapped
    n = DIM[env_id]
    h = 1e-6
    for _ in range(8):
        x = random_state(env_id, rng)
        u = float(rng.uniform(-20, 20))
        a, b = env.linearize(x, u)
        assert a.shape == (n, n) and b.shape == (n, 1)

        def rhs(z, v=u):
            return env.f(z) + env.g(z) * v

        a_fd = np.empty((n, n))
        for j in range(n):
            dx = np.zeros(n)
            dx[j] = h
            a_fd[:, j] = (rhs(x + dx) - rhs(x - dx)) / (2 * h)
        b_fd = (rhs(x, u + h) - rhs(x, u - h)) / (2 * h)
        np.testing.assert_allclose(a, a_fd, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(b[:, 0], b_fd, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize(
    "params",
    [{}, {"g": 9.81, "M": 1.7, "m": 0.35, "L": 0.8}, {"g": 3.0, "M": 0.4, "m": 0.9, "L": 2.0}],
    ids=["paper", "custom1", "custom2"],
)
def test_cartpole_upright_linearization_is_eq_43(params, make):
    """The rigid-rod cart-pole's Jacobian at 0 is the paper's eq. (43) with independently computed a1..a4."""
    p = dict(DEFAULT_PARAMS[CARTPOLE], **params)
    g, big_m, m, length = p["g"], p["M"], p["m"], p["L"]
    inertia = m * length**2 / 12.0
    l = length / 2.0
    den = (m + big_m) * inertia + m * big_m * l**2
    a1 = m * (m + big_m) * g * l / den
    a2 = -(m**2) * g * l**2 / den
    a3 = -m * l / den
    a4 = (inertia + m * l**2) / den
    a_exp = np.array([[0, 1, 0, 0], [0, 0, a2, 0], [0, 0, 0, 1], [0, 0, a1, 0]], dtype=float)
    b_exp = np.array([[0.0], [a4], [0.0], [a3]])
    env = make(CARTPOLE, **params).unwrapped
    a, b = env.linearize()
    np.testing.assert_allclose(a, a_exp, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(b, b_exp, rtol=1e-12, atol=1e-14)
    a, b = env.linearize([0.0, 0.0, 0.0, 0.0], 0.0)
    np.testing.assert_allclose(a, a_exp, rtol=1e-12, atol=1e-14)
    assert a3 < 0  # pushing toward +x tips the pole toward −x


@pytest.mark.parametrize("params", [{}, {"g": 9.81, "l": 0.7, "m": 1.3, "b": 0.4}], ids=["paper", "custom"])
def test_pendulum_origin_linearization(params, make):
    """The pendulum's Jacobian at 0 is [[0, 1], [−g/l, −b/(m l²)]], B = [0, 1/(m l²)]."""
    p = dict(DEFAULT_PARAMS[PENDULUM], **params)
    a_exp = np.array([[0.0, 1.0], [-p["g"] / p["l"], -p["b"] / (p["m"] * p["l"] ** 2)]])
    b_exp = np.array([[0.0], [1.0 / (p["m"] * p["l"] ** 2)]])
    a, b = make(PENDULUM, **params).unwrapped.linearize()
    np.testing.assert_allclose(a, a_exp, rtol=1e-14, atol=0)
    np.testing.assert_allclose(b, b_exp, rtol=1e-14, atol=0)


@pytest.mark.parametrize("params", [{}, {"g": 9.81, "M": 1.7, "m": 0.35, "L": 0.8}], ids=["paper", "custom"])
def test_point_mass_is_corrected_eq_42(params, make, rng):
    """Point mass: ẍ and θ̈ equal eq. (42) with the corrected input sign of θ̈ (l = L/2)."""
    p = dict(DEFAULT_PARAMS[CARTPOLE], **params)
    big_m, m, g, l = p["M"], p["m"], p["g"], p["L"] / 2.0
    env = make(CARTPOLE, model="point_mass", **params).unwrapped
    for _ in range(10):
        x = random_state(CARTPOLE, rng)
        u = float(rng.uniform(-30, 30))
        s, c, w = math.sin(x[2]), math.cos(x[2]), x[3]
        thdd = ((big_m + m) * g * s - m * l * c * s * w**2 - c * u) / (big_m * l + m * l * s**2)
        xdd = (u + m * l * s * w**2 - m * g * c * s) / (big_m + m * s**2)
        dx = env.f(x) + env.g(x) * u
        assert dx[3] == pytest.approx(thdd, rel=1e-11, abs=1e-12)
        assert dx[1] == pytest.approx(xdd, rel=1e-11, abs=1e-12)
        assert dx[0] == x[1] and dx[2] == x[3]


@pytest.mark.parametrize("model", ["rigid_rod", "point_mass"])
def test_unactuated_cartpole_conserves_energy_and_momentum(model):
    """With u = d = 0 the cart-pole conserves energy and horizontal momentum until the pole falls."""
    env = OasmcCartPoleEnv(model=model, disturbance=None)
    p = DEFAULT_PARAMS[CARTPOLE]
    m, big_m, l = p["m"], p["M"], p["L"] / 2
    j = (m * p["L"] ** 2 / 12 if model == "rigid_rod" else 0.0) + m * l * l

    def energy(x):
        _, v, th, w = x
        return (
            0.5 * (big_m + m) * v * v + m * l * math.cos(th) * v * w + 0.5 * j * w * w + m * p["g"] * l * math.cos(th)
        )

    def momentum(x):
        return (big_m + m) * x[1] + m * l * math.cos(x[2]) * x[3]

    env.reset(options={"state": [0.0, 0.2, 0.3, -0.1]})
    e0, p0 = energy(env.state), momentum(env.state)
    steps = 0
    while True:
        _, _, term, _, _ = env.step(act(0.0))
        if term:
            break
        steps += 1
        assert energy(env.state) == pytest.approx(e0, rel=1e-9, abs=1e-10)
        assert momentum(env.state) == pytest.approx(p0, rel=1e-9, abs=1e-10)
    assert steps > 20


FALL_CASES = [("auto", None), ("auto", 3000), (0.0, None), (7.0, None)]


@pytest.mark.parametrize(("fall_penalty", "horizon_steps"), FALL_CASES, ids=["auto", "auto-h3000", "zero", "const7"])
def test_unactuated_cartpole_falls_with_penalty(fall_penalty, horizon_steps, make):
    """A pole released at θ = 0.3 falls; the terminating step costs the stage cost plus the documented penalty."""
    env = make(CARTPOLE, disturbance=None, fall_penalty=fall_penalty, horizon_steps=horizon_steps)
    env.reset(seed=0, options={"state": [0.0, 0.0, 0.3, 0.0]})
    q, r, dt, umax = np.eye(4), DEFAULT_R, DEFAULT_DT, DEFAULT_LIMIT[CARTPOLE]
    horizon = horizon_steps or TIME_LIMIT[CARTPOLE]
    for k in range(1, TIME_LIMIT[CARTPOLE] + 1):  # noqa: B007 - k is read after the loop (the step of the fall)
        x_prev = env.unwrapped.state.copy()
        _, reward, term, trunc, info = env.step(act(0.0))
        if term:
            break
        assert reward == pytest.approx(stage_cost(x_prev, q, r, 0.0, dt), rel=1e-12)
    else:
        pytest.fail("the unactuated pole did not fall")
    assert not trunc and not info["diverged"]
    x_t = env.unwrapped.state
    assert x_t[2] > math.pi / 2  # fell toward +x, past the threshold
    remaining = (horizon - k) * dt
    stage = stage_cost(x_prev, q, r, 0.0, dt)
    if fall_penalty == "auto":
        obs_high = np.array([20.0, 100.0, math.pi, 100.0])  # 2·[x_threshold, max_speed, theta_threshold, max_speed]
        e_t = np.clip(x_t, -obs_high, obs_high)
        penalty = (e_t @ q @ e_t + r * umax**2) * remaining
        assert reward < -(r * umax**2) * remaining
    else:
        penalty = fall_penalty
    assert reward == pytest.approx(stage - penalty, rel=1e-12)


TERMINATION_CASES = [
    (PENDULUM, {"max_speed": 5.0}, [0.0, 4.9], 1.0, 1, 5.0),
    (CARTPOLE, {"x_threshold": 1.0}, [0.99, 1.0, 0.0, 0.0], 0.0, 0, 1.0),
    (CARTPOLE, {"theta_threshold": 0.2}, [0.0, 0.0, 0.19, 0.5], 0.0, 2, 0.2),
    (CARTPOLE, {"max_speed": 3.0}, [0.0, 2.9, 0.0, 0.0], 1.0, 1, 3.0),
]


@pytest.mark.parametrize(
    ("env_id", "kwargs", "x0", "action", "index", "threshold"),
    TERMINATION_CASES,
    ids=["pend-speed", "cart-track", "cart-angle", "cart-speed"],
)
def test_thresholds_terminate(env_id, kwargs, x0, action, index, threshold, make):
    """The episode terminates on the first step whose state leaves its documented limit, and not before."""
    env = make(env_id, disturbance=None, **kwargs)
    env.reset(seed=0, options={"state": x0})
    for _ in range(200):
        _, _, term, _trunc, info = env.step(act(action))
        beyond = abs(env.unwrapped.state[index]) > threshold
        assert term == beyond
        if term:
            assert not info["diverged"]
            return
    pytest.fail("never terminated")


def test_undisturbed_pendulum_decays_to_rest():
    """With d = 0 and u = 0 the damped pendulum's energy never rises and the state decays toward 0."""
    env = OasmcPendulumEnv(disturbance=None)
    env.reset(options={"state": PAPER_PENDULUM_STATE})
    p = DEFAULT_PARAMS[PENDULUM]

    def energy(x):
        return 0.5 * p["m"] * p["l"] ** 2 * x[1] ** 2 + p["m"] * p["g"] * p["l"] * (1 - math.cos(x[0]))

    e_prev = energy(env.state)
    for _ in range(1000):
        env.step(act(0.0))
        e = energy(env.state)
        assert e <= e_prev + 1e-12
        e_prev = e
    # decay rate b/(2 m l²) = 1/s: after 10 s the amplitude is ~e^-10 of the initial one
    assert np.linalg.norm(env.state) < 1e-3


def test_frictionless_pendulum_conserves_energy():
    """With b = 0, u = 0, d = 0 the pendulum's energy is conserved (the integrator is accurate)."""
    env = OasmcPendulumEnv(b=0.0, disturbance=None)
    env.reset(options={"state": [2.0, 0.5]})
    p = DEFAULT_PARAMS[PENDULUM]

    def energy(x):
        return 0.5 * x[1] ** 2 + p["g"] * (1 - math.cos(x[0]))

    e0 = energy(env.state)
    for _ in range(1000):
        env.step(act(0.0))
    assert energy(env.state) == pytest.approx(e0, rel=1e-8)


@pytest.mark.parametrize("theta", [1e-10, -3e-9, 2e-6])
def test_small_angles_keep_full_precision(theta):
    """Near the equilibrium a step keeps θ to full relative precision (wrapping must not quantize it)."""
    env = OasmcPendulumEnv(disturbance=None)
    x0 = [theta, 0.0]
    env.reset(options={"state": x0})
    env.step(act(0.0))
    expected = integrate(rhs_for(PENDULUM), x0, 0.0, 0.0, DEFAULT_DT, 10, lambda t: 0.0)
    np.testing.assert_allclose(env.state, expected, rtol=1e-10, atol=0)


def test_pendulum_angle_stays_wrapped(make):
    """A spinning pendulum's θ observation stays in [−π, π] while the true angle travels many turns."""
    env = make(PENDULUM, disturbance=None)
    obs, _ = env.reset(seed=0, options={"state": [0.0, 0.0]})
    prev = obs[0]
    travel, wraps = 0.0, 0
    for _ in range(999):
        obs, _, term, _, _ = env.step(act(1.0))  # 20 N·m > m g l = 10 N·m: it spins
        assert not term
        assert -math.pi <= obs[0] <= math.pi
        assert env.observation_space.contains(obs)
        step = float(obs[0]) - float(prev)
        if abs(step) > math.pi:
            wraps += 1
        travel += wrap(step)
        prev = obs[0]
    assert wraps >= 5 and travel > 10 * math.pi
    obs, _ = env.reset(options={"state": [3 * math.pi + 0.25, 0.0]})
    assert -math.pi <= obs[0] <= math.pi
    assert obs[0] == pytest.approx(wrap(3 * math.pi + 0.25), abs=1e-6)


# --------------------------------------------------------------------------
# 8. Reset
# --------------------------------------------------------------------------


def test_reset_to_exact_state(env_id, make, rng):
    """options={'state': x0} starts exactly there (float32 observation, float64 state), at t = 0."""
    env = make(env_id)
    env.reset(seed=0)
    for _ in range(3):
        env.step(act(0.5))
    starts = [calm_state(env_id, rng) for _ in range(10)]
    # Angles well inside [-π, π) too, where a careless wrap (θ + π) mod 2π − π rounds.
    starts += [np.full(DIM[env_id], v) for v in (-0.3, 1e-3, 1e-10, -2.5e-7, 0.1)]
    for x0 in starts:
        obs, info = env.reset(options={"state": x0})
        np.testing.assert_array_equal(obs, x0.astype(np.float32))
        np.testing.assert_array_equal(env.unwrapped.state, x0)
        assert info["t"] == 0.0 and env.unwrapped.t == 0.0
    obs, _ = env.reset(options={"state": tuple(x0.tolist())})  # any sequence works
    np.testing.assert_array_equal(obs, x0.astype(np.float32))


def test_reset_with_low_high(env_id, make):
    """options={'low', 'high'} draws uniformly inside that box (arrays or scalars), for many seeds."""
    n = DIM[env_id]
    env = make(env_id)
    low = np.linspace(-0.3, 0.1, n)
    high = low + np.linspace(0.05, 0.4, n)
    draws = []
    for seed in range(200):
        env.reset(seed=seed, options={"low": low, "high": high})
        draws.append(env.unwrapped.state.copy())
    draws = np.array(draws)
    assert np.all(draws >= low) and np.all(draws <= high)
    width = high - low
    assert np.all(draws.min(0) < low + 0.1 * width) and np.all(draws.max(0) > high - 0.1 * width)
    for seed in range(50):
        _obs, _ = env.reset(seed=seed, options={"low": -0.01, "high": 0.02})
        assert np.all(env.unwrapped.state >= -0.01) and np.all(env.unwrapped.state <= 0.02)
    _obs, _ = env.reset(options={"low": low, "high": low})
    np.testing.assert_allclose(env.unwrapped.state, low, rtol=0, atol=1e-15)


def test_paper_states_and_order_helpers(make, rng):
    """PAPER_CARTPOLE_STATE is the paper's [-π/3, 0, 5, 0] reordered to [x, ẋ, θ, θ̇]; the helpers round-trip."""
    assert paper_to_gym_order([-math.pi / 3, 0.0, 5.0, 0.0]) == PAPER_CARTPOLE_STATE
    assert (5.0, 0.0, -math.pi / 3, 0.0) == PAPER_CARTPOLE_STATE  # cart at 5 m, θ = −π/3
    assert gym_to_paper_order(PAPER_CARTPOLE_STATE) == (-math.pi / 3, 0.0, 5.0, 0.0)
    assert tuple(PAPER_PENDULUM_STATE) == (-1.0, 1.0)
    for _ in range(10):
        v = tuple(rng.normal(size=4).tolist())
        assert gym_to_paper_order(paper_to_gym_order(v)) == v
        assert paper_to_gym_order(gym_to_paper_order(v)) == v
        theta, theta_dot, x, x_dot = v
        assert paper_to_gym_order(v) == (x, x_dot, theta, theta_dot)
    obs, _ = make(CARTPOLE).reset(options={"state": PAPER_CARTPOLE_STATE})
    np.testing.assert_array_equal(obs, np.float32([5.0, 0.0, -math.pi / 3, 0.0]))


DEFAULT_BOX = {
    PENDULUM: ([-math.pi, -2.0], [math.pi, 2.0]),
    CARTPOLE: ([-1.0, -0.5, -0.2, -0.5], [1.0, 0.5, 0.2, 0.5]),
}


def test_default_initial_distribution(env_id, make):
    """Default starts are uniform over the documented box: inside it, and filling it."""
    env = make(env_id)
    lo, hi = (np.array(v) for v in DEFAULT_BOX[env_id])
    draws = []
    for seed in range(300):
        obs, _ = env.reset(seed=seed)
        assert env.observation_space.contains(obs)
        draws.append(env.unwrapped.state.copy())
    draws = np.array(draws)
    assert np.all(draws >= lo) and np.all(draws <= hi)
    width = hi - lo
    assert np.all(draws.min(0) < lo + 0.05 * width) and np.all(draws.max(0) > hi - 0.05 * width)
    assert np.all(np.abs(draws.mean(0) - (lo + hi) / 2) < 0.1 * width)


# --------------------------------------------------------------------------
# 9. Seeding
# --------------------------------------------------------------------------

SEED_CONFIGS = {
    "default": {},
    "white_noise": {"disturbance": {"kind": "white_noise", "std": 0.5}},
    "ou": {"disturbance": {"kind": "ou", "std": 0.5, "tau": 0.2}},
    "random_sine": {
        "disturbance": {"kind": "random_sine", "amplitude_low": 0.1, "amplitude_high": 2.0, "frequency_high": 5.0}
    },
    "param_ranges": {"param_ranges": {"m": (0.5, 1.5)}},
}
ACTIONS = np.random.default_rng(7).uniform(-1, 1, size=(200, 1)).astype(np.float32)


def rollout(env, seed):
    """(obs bytes, reward, terminated, truncated, d, true m) along ACTIONS, resetting (unseeded) at episode ends."""
    obs, info = env.reset(seed=seed)
    out = [(obs.tobytes(), info["d"], env.unwrapped.true_params["m"])]
    for a in ACTIONS:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs.tobytes(), r, term, trunc, info["d"]))
        if term or trunc:
            obs, info = env.reset()
            out.append((obs.tobytes(), info["d"], env.unwrapped.true_params["m"]))
    return out


@pytest.mark.parametrize("config", list(SEED_CONFIGS))
def test_same_seed_same_trajectory(env_id, config, make):
    """reset(seed=s) reproduces the whole trajectory bitwise (same env twice, and a second env)."""
    env = make(env_id, **SEED_CONFIGS[config])
    first = rollout(env, 42)
    assert rollout(env, 42) == first
    assert rollout(make(env_id, **SEED_CONFIGS[config]), 42) == first
    assert rollout(env, 43) != first


@pytest.mark.parametrize("config", ["white_noise", "ou", "random_sine"])
def test_random_disturbance_depends_on_seed_only(env_id, config, make):
    """From one exact state, a random disturbance repeats under the same seed and differs under another."""
    env = make(env_id, **SEED_CONFIGS[config])
    x0 = [0.0] * DIM[env_id]

    def ds(seed):
        env.reset(seed=seed, options={"state": x0})
        return [env.step(act(0.0))[4]["d"] for _ in range(30)]

    a = ds(5)
    assert a == ds(5)
    assert a != ds(6)
    assert len(set(a)) > 25  # actually random, not constant


def test_random_sine_draws_one_sine_per_episode(env_id, make):
    """A random_sine is a sine whose amplitude, frequency and phase each episode draws within the
    given ranges (the frequency log-uniformly), held over the episode."""
    spec = {
        "kind": "random_sine",
        "amplitude_low": 0.5,
        "amplitude_high": 1.5,
        "frequency_low": 0.3,
        "frequency_high": 5.0,
        "phase_low": 0.0,
        "phase_high": 1.0,
    }
    env = make(env_id, disturbance=spec)
    assert env.unwrapped.disturbance == [spec]
    ts = np.linspace(0.0, 20.0, 4001)
    draws = []
    for seed in range(60):
        env.reset(seed=seed)
        d = np.array([env.unwrapped.disturbance_at(t) for t in ts])
        # ω ≥ 0.3 rad/s turns the sine through more than π in 20 s: its peak, the amplitude, is in d.
        amp = np.abs(d).max()
        assert 0.5 - 1e-4 <= amp <= 1.5 + 1e-9
        assert abs(d[0]) <= 1.5 * math.sin(1.0) + 1e-12 and d[0] >= 0.0  # φ in [0, 1]
        draws.append(d)
    # Different episodes, different sines; the same seed, the same one.
    assert len({d.tobytes() for d in draws}) == 60
    env.reset(seed=7)
    assert np.array_equal([env.unwrapped.disturbance_at(t) for t in ts], draws[7])
    # An unseeded reset draws a new one (the episode's RNG moves on).
    env.reset()
    assert not any(np.array_equal([env.unwrapped.disturbance_at(t) for t in ts], d) for d in draws[7:9])


def test_noise_statistics():
    """white_noise has the given std and no memory; ou has the given stationary std and lag-1 corr exp(−dt/τ)."""
    n = 20000
    for spec, check in [
        ({"kind": "white_noise", "std": 0.5}, lambda rho: abs(rho) < 0.05),
        ({"kind": "ou", "std": 0.5, "tau": 0.2}, lambda rho: abs(rho - math.exp(-DEFAULT_DT / 0.2)) < 0.02),
    ]:
        env = OasmcPendulumEnv(disturbance=spec)
        env.reset(seed=11, options={"state": [0.0, 0.0]})
        d = np.array([env.step(act(0.0))[4]["d"] for _ in range(n)])
        assert abs(d.mean()) < 0.1, spec
        assert d.std() == pytest.approx(0.5, rel=0.15), spec
        rho = np.corrcoef(d[:-1], d[1:])[0, 1]
        assert check(rho), (spec, rho)


def test_unseeded_resets_continue_the_seeded_stream(env_id, make):
    """reset() after reset(seed=s) continues one deterministic stream: same first seed, same later resets."""

    def resets(seed):
        env = make(env_id)
        obs = [env.reset(seed=seed)[0]]
        for _ in range(4):
            env.step(act(0.2))
            obs.append(env.reset()[0])
        return np.array(obs)

    a = resets(9)
    np.testing.assert_array_equal(a, resets(9))
    assert len({row.tobytes() for row in a}) == len(a), "unseeded resets repeated a start"
    assert not np.array_equal(a[1:], resets(10)[1:])


def test_param_ranges_randomize_true_plant(env_id, make):
    """param_ranges draws the true m per episode inside the range; nominal stays; the plant uses the true m."""
    env = make(env_id, param_ranges={"m": (0.5, 1.5)})
    nominal = DEFAULT_PARAMS[env_id]
    seen = []
    x0 = PROBE_STATE[env_id]
    for i in range(8):
        env.reset(seed=100 + i if i == 0 else None, options={"state": x0})
        true = env.unwrapped.true_params
        assert 0.5 <= true["m"] <= 1.5
        assert {k: v for k, v in true.items() if k != "m"} == {k: v for k, v in nominal.items() if k != "m"}
        assert env.unwrapped.nominal_params == nominal
        seen.append(true["m"])
        env.step(act(0.4))
        u = applied_input(0.4, DEFAULT_LIMIT[env_id])
        expected = integrate(rhs_for(env_id, {"m": true["m"]}), x0, u, 0.0, DEFAULT_DT, 10, default_disturbance(env_id))
        assert_state_close(env_id, env.unwrapped.state, expected)
    assert len(set(seen)) == len(seen)
    assert max(seen) - min(seen) > 0.2


# --------------------------------------------------------------------------
# 10. copy / pickle
# --------------------------------------------------------------------------

CLONERS = {"deepcopy": copy.deepcopy, "pickle": lambda e: pickle.loads(pickle.dumps(e))}
NOISY = [{"kind": "sine", "amplitude": 0.5}, {"kind": "white_noise", "std": 0.5}]


@pytest.mark.parametrize("level", ["wrapped", "unwrapped"])
@pytest.mark.parametrize("how", list(CLONERS))
def test_clone_mid_episode_continues_identically(env_id, how, level, make, rng):
    """A deepcopy/pickle taken mid-episode continues bitwise like the original, with a random disturbance."""
    env = make(env_id, disturbance=NOISY)
    if level == "unwrapped":
        env = env.unwrapped
    env.reset(seed=3)
    for _ in range(25):
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
        if term or trunc:
            env.reset()
    clone = CLONERS[how](env)
    assert clone is not env and clone.unwrapped is not env.unwrapped
    np.testing.assert_array_equal(clone.unwrapped.state, env.unwrapped.state)
    for a in rng.uniform(-1, 1, size=(100, 1)).astype(np.float32):
        o1, r1, te1, tr1, i1 = env.step(a)
        o2, r2, te2, tr2, i2 = clone.step(a)
        assert o1.tobytes() == o2.tobytes()
        assert (r1, te1, tr1, i1["d"], i1["t"]) == (r2, te2, tr2, i2["d"], i2["t"])
        if te1 or tr1:
            assert env.reset()[0].tobytes() == clone.reset()[0].tobytes()


@pytest.mark.parametrize("how", list(CLONERS))
def test_clone_is_independent(env_id, how, make):
    """Stepping a clone leaves the original untouched, and vice versa."""
    env = make(env_id, disturbance=NOISY)
    env.reset(seed=4)
    env.step(act(0.1))
    clone = CLONERS[how](env)
    state, t = env.unwrapped.state.copy(), env.unwrapped.t
    for _ in range(10):
        clone.step(act(0.9))
    np.testing.assert_array_equal(env.unwrapped.state, state)
    assert env.unwrapped.t == t
    clone_state, clone_t = clone.unwrapped.state.copy(), clone.unwrapped.t
    env.reset(seed=99)
    env.step(act(-0.9))
    np.testing.assert_array_equal(clone.unwrapped.state, clone_state)
    assert clone.unwrapped.t == clone_t


def test_clone_keeps_time_limit_count(make):
    """A pickled gymnasium.make env keeps its TimeLimit count: both copies truncate at step 1000."""
    env = make(PENDULUM)
    env.reset(seed=0)
    for _ in range(990):
        env.step(act(0.0))
    clone = pickle.loads(pickle.dumps(env))
    for k in range(10):
        t1 = env.step(act(0.0))[3]
        t2 = clone.step(act(0.0))[3]
        assert t1 == t2 == (k == 9)


# --------------------------------------------------------------------------
# 11. Divergence
# --------------------------------------------------------------------------

DIVERGE_CASES = [
    (PENDULUM, {"integrator": "euler", "dt": 1.0, "substeps": 1, "b": 1e308}, [0.0, 10.0]),  # b·θ̇ overflows
    (PENDULUM, {"integrator": "rk4", "dt": 1.0, "substeps": 1, "b": 1e308}, [0.0, 10.0]),
    (CARTPOLE, {"g": 1e308}, [0.0, 0.0, 0.1, 0.0]),  # θ̈ ~ 1e307, then θ̇² overflows within the step
    (CARTPOLE, {"g": 1e308, "integrator": "euler"}, [0.0, 0.0, 0.1, 0.0]),
]


@pytest.mark.parametrize(
    ("env_id", "kwargs", "x0"), DIVERGE_CASES, ids=["pend-euler", "pend-rk4", "cart-rk4", "cart-euler"]
)
def test_non_finite_state_ends_episode_flagged(env_id, kwargs, x0, make):
    """A step whose integration overflows terminates with diverged=True, a finite in-space obs and a finite reward."""
    # Premise, checked independently: one step of the documented integrator overflows from x0.
    params = {k: v for k, v in kwargs.items() if k in DEFAULT_PARAMS[env_id]}
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            x1 = integrate(
                rhs_for(env_id, params),
                x0,
                0.0,
                0.0,
                kwargs.get("dt", DEFAULT_DT),
                kwargs.get("substeps", 10),
                lambda t: 0.0,
                kwargs.get("integrator", "rk4"),
            )
        except np.linalg.LinAlgError:  # the mass matrix itself became non-finite
            x1 = np.array([np.nan])
    assert not np.all(np.isfinite(x1))
    env = make(env_id, disturbance=None, **kwargs)
    env.reset(seed=0, options={"state": x0})
    obs, reward, term, trunc, info = env.step(act(0.0))
    assert info["diverged"] is True
    assert term is True and not trunc
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
    np.testing.assert_array_equal(obs, np.float32(x0))  # documented: the last finite state
    assert np.all(np.isfinite(env.unwrapped.state))
    assert math.isfinite(reward) and reward < 0


def test_huge_max_speed_keeps_observations_finite():
    """A max_speed whose bound overflows float32 is rejected, or else observations and rewards stay finite."""
    try:
        env = OasmcPendulumEnv(integrator="euler", dt=1.0, substeps=1, b=1e300, max_speed=1e300, disturbance=None)
    except ValueError as e:
        assert "max_speed" in str(e)
        return
    assert np.all(np.isfinite(env.observation_space.high)), env.observation_space
    env.reset(seed=0, options={"state": [0.0, 10.0]})
    obs, reward, _term, _, info = env.step(act(0.0))
    assert np.all(np.isfinite(obs)) and math.isfinite(reward), (obs, reward, info)


def test_version_is_exposed():
    """oasmc_gym.__version__ is the package version string."""
    assert isinstance(oasmc_gym.__version__, str) and oasmc_gym.__version__.count(".") >= 1


@pytest.mark.parametrize("env_id", ["OasmcPendulum-v0", "OasmcCartPole-v0"])
def test_array_actions_are_read_without_numpy_deprecation_warnings(env_id):
    """A shape-(1,) action is read as an array, never through ``float(array)`` (a DeprecationWarning
    on every step with numpy 1.25-2.3, an error after); a parameter given as an array is a TypeError."""
    env = gymnasium.make(env_id)
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for a in (np.array([0.5], dtype=np.float32), np.array([0.5]), np.float32(0.5), 0.5, [0.5]):
            env.step(a)
    with pytest.raises(TypeError, match=r"dt must be a real number"):
        gymnasium.make(env_id, dt=np.array([0.01]))
    with pytest.raises(TypeError, match=r"amplitude must be a real number, got an array of shape \[1\]"):
        gymnasium.make(env_id, disturbance={"kind": "sine", "amplitude": np.array([0.2]), "frequency": 1.0})
