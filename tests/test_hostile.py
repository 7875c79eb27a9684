"""Property-based tests (hypothesis): hostile inputs either work or raise ValueError/TypeError
with a message, never abort, never return NaN silently, and a rejected call leaves the env usable."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import oasmc_gym
from oasmc_gym import OasmcCartPoleEnv, OasmcPendulumEnv
from oasmc_gym.control import CONTROLLERS

SETTINGS = settings(max_examples=int(__import__("os").environ.get("HYPOTHESIS_EXAMPLES", "60")), deadline=None, suppress_health_check=[HealthCheck.too_slow])

nasty_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 1e-308, 1e308, -1e308, 1e30, 1.0, 0.1]),
)
nasty_values = st.one_of(
    nasty_floats,
    st.integers(min_value=-(2**70), max_value=2**70),
    st.none(),
    st.booleans(),
    st.text(max_size=5),
    st.lists(st.floats(allow_nan=True), max_size=3),
)


def assert_usable(env) -> None:
    """After whatever happened, the env resets and steps to finite, in-space observations."""
    obs, _ = env.reset(seed=0)
    assert obs in env.observation_space
    obs, reward, terminated, truncated, info = env.step(np.zeros(1, dtype=np.float32))
    assert obs in env.observation_space and math.isfinite(reward)


def check_step_output(env, out) -> None:
    obs, reward, terminated, truncated, info = out
    assert obs.dtype == np.float32 and np.all(np.isfinite(obs))
    assert obs in env.observation_space
    assert not math.isnan(reward), "a NaN reward must never be returned"
    if info["diverged"]:
        assert terminated


@SETTINGS
@given(
    cls=st.sampled_from([OasmcPendulumEnv, OasmcCartPoleEnv]),
    name=st.sampled_from(["g", "m", "dt", "substeps", "max_speed", "Q", "R", "b", "l", "M", "L", "fall_penalty",
                          "horizon_steps", "integrator", "model"]),
    value=nasty_values,
)
def test_constructor_values_work_or_raise(cls, name, value):
    """Any value for any keyword either builds a working env or raises ValueError/TypeError naming the parameter."""
    if cls is OasmcPendulumEnv and name in ("M", "L", "model"):
        name = "m"
    if cls is OasmcCartPoleEnv and name in ("b", "l"):
        name = "m"
    try:
        env = cls(**{name: value})
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        assert msg and (name in msg or name.lower() in msg.lower()), msg
        return
    assert_usable(env)


@SETTINGS
@given(
    kind=st.sampled_from(["sine", "constant", "step", "impulse", "white_noise", "ou", "bogus"]),
    params=st.dictionaries(
        st.sampled_from(["amplitude", "frequency", "phase", "value", "time", "duration", "std", "tau", "junk"]),
        nasty_values,
        max_size=4,
    ),
)
def test_disturbance_specs_work_or_raise(kind, params):
    """Random disturbance specs build an env that stays finite, or raise ValueError/TypeError."""
    try:
        env = OasmcPendulumEnv(disturbance={"kind": kind, **params})
    except (ValueError, TypeError) as exc:
        assert "disturbance" in str(exc), str(exc)
        return
    env.reset(seed=1)
    for _ in range(20):
        out = env.step(np.array([0.3], dtype=np.float32))
        check_step_output(env, out)
        if out[2]:
            break


@SETTINGS
@given(cls=st.sampled_from([OasmcPendulumEnv, OasmcCartPoleEnv]), action=st.one_of(
    nasty_values,
    st.lists(nasty_floats, min_size=0, max_size=3),
    st.builds(lambda xs: np.asarray(xs, dtype=np.float32), st.lists(nasty_floats, min_size=0, max_size=3)),
    st.builds(lambda xs: np.asarray(xs, dtype=np.float64).reshape(-1, 1), st.lists(nasty_floats, min_size=1, max_size=2)),
))
def test_actions_work_or_raise_and_leave_the_env_usable(cls, action):
    """Any action either steps (finite obs, no NaN reward) or raises ValueError/TypeError; the env stays usable."""
    env = cls()
    env.reset(seed=0)
    try:
        out = env.step(action)
    except (ValueError, TypeError) as exc:
        assert "action" in str(exc), str(exc)
    else:
        check_step_output(env, out)
    assert_usable(env)


@SETTINGS
@given(
    cls=st.sampled_from([OasmcPendulumEnv, OasmcCartPoleEnv]),
    options=st.dictionaries(st.sampled_from(["state", "low", "high", "other"]),
                            st.one_of(nasty_values, st.lists(nasty_floats, min_size=1, max_size=5)), max_size=2),
)
def test_reset_options_work_or_raise(cls, options):
    """Random reset options either reset to an in-space observation or raise ValueError/TypeError."""
    env = cls()
    try:
        obs, _ = env.reset(seed=0, options=options)
    except (ValueError, TypeError) as exc:
        assert str(exc)
    else:
        assert obs in env.observation_space
    assert_usable(env)


@SETTINGS
@given(seed=st.one_of(st.integers(min_value=-(2**70), max_value=2**70), st.floats(), st.text(max_size=3)))
def test_seeds_work_or_raise(seed):
    """Any integer seed >= 0 works (reproducibly); anything else raises ValueError/TypeError."""
    env = OasmcCartPoleEnv(disturbance={"kind": "white_noise", "std": 0.1})
    try:
        a, _ = env.reset(seed=seed)
    except (ValueError, TypeError) as exc:
        assert "seed" in str(exc).lower(), str(exc)
        assert_usable(env)
        return
    b, _ = env.reset(seed=seed)
    assert np.array_equal(a, b)


@SETTINGS
@given(
    name=st.sampled_from(list(CONTROLLERS)),
    key=st.sampled_from(["lam", "k1", "phi", "psi1", "psi2", "k1_min", "k1_max", "phi_min", "phi_max", "gain",
                         "switching", "mode", "equivalent", "R"]),
    value=nasty_values,
)
def test_controller_parameters_work_or_raise(name, key, value):
    """Any controller parameter either builds a controller whose actions are finite or raises ValueError/TypeError."""
    env = OasmcPendulumEnv()
    try:
        ctrl = CONTROLLERS[name].from_env(env, **{key: value})
    except (ValueError, TypeError) as exc:
        assert str(exc)
        return
    obs, _ = env.reset(seed=0)
    for _ in range(50):
        action, _ = ctrl.predict(obs)
        assert action.dtype == np.float32 and np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1)
        obs, *_ = env.step(action)


@pytest.mark.parametrize("cls", [OasmcPendulumEnv, OasmcCartPoleEnv])
def test_exploding_dynamics_end_cleanly(cls):
    """Absurd but finite parameters make the state blow up: the episode ends with a flag, never NaN."""
    kwargs = {"b": 1e308} if cls is OasmcPendulumEnv else {"g": 1e308}
    env = cls(integrator="euler", substeps=1, dt=1.0, disturbance=None, **kwargs)
    state = [0.0, 10.0] if cls is OasmcPendulumEnv else [0.0, 0.0, 0.1, 0.0]
    env.reset(seed=0, options={"state": state})
    for _ in range(5):
        out = env.step(np.array([1.0], dtype=np.float32))
        check_step_output(env, out)
        if out[2]:
            break
    assert out[2], "the exploding episode must terminate"


def test_rollout_of_a_diverging_episode_is_finite():
    """The Rust rollout of a diverging closed loop reports divergence and never returns NaN states."""
    env = oasmc_gym.OasmcCartPoleEnv(g=1e308, integrator="euler", substeps=1, dt=1.0, disturbance=None)
    tr = oasmc_gym.rollout(env, CONTROLLERS["zero"].from_env(env), steps=10, state=[0.0, 0.0, 0.1, 0.0])
    assert tr.terminated and np.all(np.isfinite(tr.x)) and np.all(np.isfinite(tr.reward))
