"""Property-based tests (hypothesis): hostile inputs either work or raise ValueError/TypeError
with a message, never abort, never return NaN silently, and a rejected call leaves the env usable."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import textwrap
import threading

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import oasmc_gym
import oasmc_gym.sb3
import oasmc_gym.vector
from oasmc_gym import OasmcCartPoleEnv, OasmcPendulumEnv
from oasmc_gym.control import CONTROLLERS
from oasmc_gym.vector import OasmcCartPoleVectorEnv, OasmcPendulumVectorEnv

SETTINGS = settings(
    max_examples=int(__import__("os").environ.get("HYPOTHESIS_EXAMPLES", "60")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)

nasty_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 1e-308, 1e308, -1e308, 1e30, 1.0, 0.1]),
)
nasty_values = st.one_of(
    nasty_floats,
    st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from([10**400, -(10**400), [10**400]]),  # ints beyond float64
    st.none(),
    st.booleans(),
    st.text(max_size=5),
    st.lists(st.floats(allow_nan=True), max_size=3),
)


def assert_usable(env) -> None:
    """After whatever happened, the env resets and steps to finite, in-space observations."""
    obs, _ = env.reset(seed=0)
    assert obs in env.observation_space
    obs, reward, _terminated, _truncated, _info = env.step(np.zeros(1, dtype=np.float32))
    assert obs in env.observation_space and math.isfinite(reward)


def check_step_output(env, out) -> None:
    obs, reward, terminated, _truncated, info = out
    assert obs.dtype == np.float32 and np.all(np.isfinite(obs))
    assert obs in env.observation_space
    assert not math.isnan(reward), "a NaN reward must never be returned"
    if info["diverged"]:
        assert terminated


@SETTINGS
@given(
    cls=st.sampled_from([OasmcPendulumEnv, OasmcCartPoleEnv]),
    name=st.sampled_from(
        [
            "g",
            "m",
            "dt",
            "substeps",
            "max_speed",
            "Q",
            "R",
            "b",
            "l",
            "M",
            "L",
            "fall_penalty",
            "horizon_steps",
            "integrator",
            "model",
        ]
    ),
    value=nasty_values,
)
@pytest.mark.slow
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
    kind=st.sampled_from(["sine", "constant", "step", "impulse", "white_noise", "ou", "random_sine", "bogus"]),
    params=st.dictionaries(
        st.sampled_from(
            ["amplitude", "frequency", "phase", "value", "time", "duration", "std", "tau", "junk"]
            + [f"{k}_{end}" for k in ("amplitude", "frequency", "phase") for end in ("low", "high")]
        ),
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
@given(
    cls=st.sampled_from([OasmcPendulumEnv, OasmcCartPoleEnv]),
    action=st.one_of(
        nasty_values,
        st.lists(nasty_floats, min_size=0, max_size=3),
        st.builds(lambda xs: np.asarray(xs, dtype=np.float32), st.lists(nasty_floats, min_size=0, max_size=3)),
        st.builds(
            lambda xs: np.asarray(xs, dtype=np.float64).reshape(-1, 1), st.lists(nasty_floats, min_size=1, max_size=2)
        ),
    ),
)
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
    options=st.dictionaries(
        st.sampled_from(["state", "low", "high", "other"]),
        st.one_of(nasty_values, st.lists(nasty_floats, min_size=1, max_size=5)),
        max_size=2,
    ),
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
    key=st.sampled_from(
        [
            "lam",
            "k1",
            "phi",
            "psi1",
            "psi2",
            "k1_min",
            "k1_max",
            "phi_min",
            "phi_max",
            "gain",
            "switching",
            "mode",
            "equivalent",
            "R",
        ]
    ),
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
    env = oasmc_gym.OasmcCartPoleEnv(
        disturbance={"kind": "constant", "value": 1e38}, integrator="euler", substeps=1000, dt=1.0
    )
    tr = oasmc_gym.rollout(env, CONTROLLERS["zero"].from_env(env), steps=10, state=[0.0, 0.0, 0.1, 0.0])
    assert tr.terminated and tr.diverged
    for f in ("x", "reward", "s_true", "s", "u_cmd", "d"):
        assert np.all(np.isfinite(getattr(tr, f))), f


def test_rollout_whose_surface_overflows_is_refused():
    """g = 1e308 overflows the cart-pole surface's coefficients: the rollout refuses
    (ValueError naming the state) instead of returning NaN in s_true."""
    env = oasmc_gym.OasmcCartPoleEnv(g=1e308, integrator="euler", substeps=1, dt=1.0, disturbance=None)
    with pytest.raises(ValueError, match=r"x = \[0.0, 0.0, 0.1, 0.0\] at t = 0 .*non-finite sliding variable"):
        oasmc_gym.rollout(env, CONTROLLERS["zero"].from_env(env), steps=10, state=[0.0, 0.0, 0.1, 0.0])


# ---------------------------------------------------------------------------
# Every public entry point under a per-call deadline: a call that does not
# return within CALL_TIMEOUT seconds fails the test (a hang), rather than
# hanging the suite.

CALL_TIMEOUT = 20.0
#: Small vector sizes the hostile tests may build (larger valid sizes are slow,
#: not wrong); the huge and negative ones must be refused at once.
nasty_counts = st.one_of(
    st.integers(min_value=-3, max_value=4),
    st.sampled_from([2**20 + 1, 2**63, 2**64, -(2**64), 10**400]),
    nasty_floats,
    st.sampled_from([None, True, "2", [2]]),
)


def bounded(fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` in a worker thread, failing the test if it has not
    returned after CALL_TIMEOUT s; its exception (if any) is re-raised here."""
    result: dict = {}

    def run():
        try:
            result["value"] = fn(*args, **kwargs)
        except BaseException as exc:  # re-raised in the caller's thread
            result["error"] = exc

    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(CALL_TIMEOUT)
    if worker.is_alive():
        pytest.fail(f"{getattr(fn, '__name__', fn)}{args} did not return within {CALL_TIMEOUT} s")
    if "error" in result:
        raise result["error"]
    return result["value"]


def assert_finite_info(info) -> None:
    """Every numeric value of a step's or reset's info is finite."""
    for key, value in info.items():
        arr = np.asarray(value)
        if arr.dtype.kind == "f":
            assert np.all(np.isfinite(arr)), (key, value)


VECTORS = {"pendulum": OasmcPendulumVectorEnv, "cartpole": OasmcCartPoleVectorEnv}
FINITE_STATES = st.lists(nasty_floats.filter(math.isfinite), min_size=4, max_size=4)


@SETTINGS
@given(
    plant=st.sampled_from(sorted(VECTORS)),
    key=st.sampled_from(["num_envs", "max_episode_steps", "num_threads", "horizon_steps"]),
    value=nasty_counts,
)
def test_vector_env_sizes_work_or_raise_fast(plant, key, value):
    """Sizes of a vector env: a working batch, or a ValueError/TypeError naming the size, within the deadline."""
    kwargs = {"num_envs": 2, key: value}
    try:
        vec = bounded(VECTORS[plant], **kwargs)
    except (ValueError, TypeError) as exc:
        assert key in str(exc), str(exc)
        return
    obs, _info = bounded(vec.reset, seed=0)
    assert np.all(np.isfinite(obs))
    obs, rew, _term, _trunc, _info = bounded(vec.step, np.zeros((vec.num_envs, 1)))
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))


@SETTINGS
@given(
    seed=st.one_of(
        nasty_values, st.integers(min_value=0, max_value=2**70), st.integers(min_value=0, max_value=2**62).map(np.int64)
    ),
    actions=st.one_of(
        nasty_values,
        st.lists(nasty_floats, min_size=0, max_size=3),
        st.builds(lambda xs: np.asarray(xs).reshape(-1, 1), st.lists(nasty_floats, min_size=2, max_size=2)),
    ),
)
def test_vector_env_reset_and_step_work_or_raise(seed, actions):
    """Seeds and actions of a vector env: finite outputs, or a ValueError/TypeError; the batch stays usable."""
    vec = OasmcCartPoleVectorEnv(2, disturbance={"kind": "ou", "std": 1e38, "tau": 1e300})
    try:
        obs, info = bounded(vec.reset, seed=seed)
    except (ValueError, TypeError) as exc:
        assert "seed" in str(exc).lower(), str(exc)
        obs, info = vec.reset(seed=0)
    assert np.all(np.isfinite(obs))
    assert_finite_info(info)
    try:
        obs, rew, _term, _trunc, info = bounded(vec.step, actions)
    except (ValueError, TypeError) as exc:
        assert "action" in str(exc), str(exc)
    else:
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
        assert_finite_info(info)
    obs, rew, *_ = vec.step(np.zeros((2, 1)))
    assert np.all(np.isfinite(rew))


@SETTINGS
@given(
    n_envs=nasty_counts,
    key=st.sampled_from(["R", "Q", "max_force", "dt", "fall_penalty", "horizon_steps"]),
    value=nasty_values,
)
def test_sb3_vec_env_works_or_raises(n_envs, key, value):
    """The SB3 VecEnv: float32 rewards that are finite, or a ValueError/TypeError, within the deadline."""
    try:
        venv = bounded(oasmc_gym.sb3.make_vec_env, "OasmcCartPole-v0", n_envs=n_envs, env_kwargs={key: value})
    except (ValueError, TypeError) as exc:
        assert str(exc)
        return
    bounded(venv.reset)
    for _ in range(3):
        obs, rew, _done, _infos = bounded(venv.step, np.ones((venv.num_envs, 1)))
        assert rew.dtype == np.float32 and np.all(np.isfinite(rew)), rew
        assert np.all(np.isfinite(obs))


@SETTINGS
@given(
    name=st.sampled_from(list(CONTROLLERS)),
    plant=st.sampled_from([OasmcPendulumEnv, OasmcCartPoleEnv]),
    x=FINITE_STATES,
    t=nasty_floats,
    n=nasty_counts,
)
def test_controller_calls_are_finite_or_raise(name, plant, x, t, n):
    """predict/control/surface/reset of every controller at any finite state: a finite
    result or a ValueError naming what made it non-finite, never a silent 0 or NaN."""
    env = plant()
    ctrl = CONTROLLERS[name].from_env(env)
    x = np.asarray(x[: env.unwrapped._core.dim])
    before = ctrl.adaptive_state
    try:
        action, _ = bounded(ctrl.predict, x)
    except ValueError as exc:
        assert "observation[0]" in str(exc), str(exc)
        after = ctrl.adaptive_state  # a refused call leaves the adaptive state alone
        assert all(np.array_equal(before[k], after[k]) for k in before)
    else:
        assert action.dtype == np.float32 and np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1)
    for method in (ctrl.control, ctrl.surface):
        try:
            v = bounded(method, t, x)
        except ValueError as exc:
            assert re.search(r"\bt\b|\bx\b", str(exc)), str(exc)
        else:
            assert math.isfinite(v)
    try:
        bounded(ctrl.reset, n)
    except (ValueError, TypeError) as exc:
        assert "n_envs" in str(exc), str(exc)
    else:
        assert len(ctrl.adaptive_state["k1"]) == (1 if n is None else n)


@SETTINGS
@given(
    plant=st.sampled_from([OasmcPendulumEnv, OasmcCartPoleEnv]),
    state=FINITE_STATES,
    steps=st.one_of(nasty_counts, st.none()),
)
def test_rollout_is_finite_or_raises(plant, state, steps):
    """rollout from any finite state: finite arrays, or a ValueError/TypeError naming steps or the state."""
    env = plant()
    ctrl = CONTROLLERS["smc"].from_env(env)
    state = state[: env._core.dim]
    try:
        tr = bounded(oasmc_gym.rollout, env, ctrl, steps=steps, state=state, seed=0)
    except (ValueError, TypeError) as exc:
        assert re.search(r"steps|state|\bx\b", str(exc)), str(exc)
        return
    for f in ("t", "x", "action", "u", "d", "reward", "s", "s_true", "u_cmd", "k1", "phi"):
        assert np.all(np.isfinite(getattr(tr, f))), f


# ---------------------------------------------------------------------------
# The hardening issue's cases, one regression each.


@pytest.mark.parametrize("kwargs", [{"R": 1e100}, {"Q": 1e100}, {"max_force": 1e38}])
def test_sb3_refuses_rewards_beyond_float32(kwargs):
    """SB3 stores float32 rewards: a config whose reward can pass 3.4e38 is refused (it gave -inf)."""
    with pytest.raises(ValueError, match="float32"):
        oasmc_gym.sb3.make_vec_env("OasmcCartPole-v0", n_envs=1, env_kwargs=kwargs)
    env = OasmcCartPoleEnv(**kwargs)  # the Gymnasium env keeps its float64 reward
    env.reset(seed=0)
    assert math.isfinite(env.step(np.ones(1, dtype=np.float32))[1])


@pytest.mark.parametrize("cls", [OasmcPendulumEnv, OasmcCartPoleEnv])
def test_the_reward_bound_holds_at_the_observation_bounds(cls):
    """The bound the SB3 VecEnv checks is a bound: states at and beyond the
    observation bounds, full input, the penalty of a fall at t = 0."""
    env = cls(Q=3.0, R=2.0)
    step_bound, _ = env._reward_bound(None)
    high = env.observation_space.high.astype(np.float64)
    worst = 0.0
    for sign in (1.0, -1.0):
        for scale in (0.99, 1.0, 10.0, 1e300):
            env.reset(seed=0, options={"state": sign * scale * high})
            worst = max(worst, abs(env.step(np.array([sign], dtype=np.float32))[1]))
    assert 0.5 * step_bound < worst <= step_bound


def test_sb3_rewards_and_returns_are_finite_float32():
    venv = oasmc_gym.sb3.make_vec_env("OasmcCartPole-v0", n_envs=4, seed=0, max_episode_steps=20)
    venv.reset()
    for _ in range(60):
        _obs, rew, _done, infos = venv.step(np.ones((4, 1)))
        assert rew.dtype == np.float32 and np.all(np.isfinite(rew))
        for info in infos:
            if "episode" in info:
                assert math.isfinite(info["episode"]["r"])


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"reference": {"kind": "sine", "amplitude": 1e160, "frequency": 1e160}}, "reference.amplitude"),
        ({"reference": {"kind": "sine", "amplitude": 1e20, "frequency": 1e10}}, "reference.frequency"),
        ({"reference": [{"kind": "constant", "value": 1e38, "coordinate": 0}] * 2}, "reference"),
        ({"disturbance": [{"kind": "constant", "value": 1e308}] * 2}, "disturbance[0].value"),
        ({"disturbance": [{"kind": "constant", "value": 1e38}] * 2}, "disturbance"),
        ({"disturbance": {"kind": "ou", "std": 1e308}}, "disturbance.std"),
        ({"disturbance": {"kind": "white_noise", "std": 1e39}}, "disturbance.std"),
    ],
)
def test_references_and_disturbances_that_would_overflow_are_refused(kwargs, name):
    with pytest.raises(ValueError) as err:
        OasmcPendulumEnv(**kwargs)
    assert str(err.value).startswith(f"{name} = "), str(err.value)


def test_the_largest_accepted_references_and_disturbances_stay_finite():
    env = OasmcPendulumEnv(
        reference={"kind": "sine", "amplitude": 1e18, "frequency": 1e10},
        disturbance=[{"kind": "ou", "std": 5e37, "tau": 1e300}, {"kind": "constant", "value": 5e37}],
    )
    _obs, info = env.reset(seed=0)
    assert_finite_info(info)
    for _ in range(5):
        _obs, reward, terminated, _truncated, info = env.step(np.zeros(1, dtype=np.float32))
        assert math.isfinite(reward)
        assert_finite_info(info)
        if terminated:
            env.reset()


def test_a_law_that_overflows_raises_instead_of_acting_zero():
    pend = OasmcPendulumEnv()
    for name in ("smc", "oasmc"):
        ctrl = CONTROLLERS[name].from_env(pend)
        k1 = ctrl.adaptive_state["k1"].copy()
        with pytest.raises(ValueError, match=r"observation\[0\] = \[-2.75, -1e\+?308\].*non-finite control law"):
            ctrl.predict(np.array([-2.75, -1e308]))
        assert np.array_equal(ctrl.adaptive_state["k1"], k1)  # OASMC's k1 no longer jumps to k1_max
    cart = CONTROLLERS["smc"].from_env(OasmcCartPoleEnv())
    with pytest.raises(ValueError, match=r"x = \[0.0, 0.0, 0.0, -6.3e\+?166\].*non-finite control law"):
        cart.control(0, [0, 0, 0, -6.3e166])


@pytest.mark.parametrize("bad", [math.inf, -math.inf, math.nan])
def test_surface_refuses_non_finite_states(bad):
    ctrl = CONTROLLERS["smc"].from_env(OasmcCartPoleEnv())
    with pytest.raises(ValueError, match=r"x\[2\] = .* must be finite"):
        ctrl.surface(0.0, [0.0, 0.0, bad, 0.0])
    with pytest.raises(ValueError, match="non-finite sliding variable"):
        ctrl.surface(0.0, [0.0, 0.0, 0.0, 1e308 * 1.5])


def test_rollout_from_a_state_whose_surface_overflows_is_refused():
    env = OasmcCartPoleEnv()
    with pytest.raises(ValueError, match=r"x = \[0.0, 0.0, 2.0, 1e\+?308\].*non-finite sliding variable"):
        oasmc_gym.rollout(env, CONTROLLERS["smc"].from_env(env), steps=1, state=[0, 0, 2.0, 1e308])


def _fails_fast(code: str) -> dict:
    """Runs ``code`` (which prints a JSON result) in a fresh interpreter whose
    address space is capped at 4 GiB, so that a regression to an unbounded
    allocation fails (MemoryError or timeout) instead of swapping the machine."""
    prog = (
        "import resource, json\n"
        "resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))\n"
        "import numpy as np, gymnasium as gym, oasmc_gym, oasmc_gym.sb3\n"
        "out = {}\n" + textwrap.dedent(code) + "\nprint(json.dumps(out))\n"
    )
    done = subprocess.run([sys.executable, "-c", prog], capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_huge_batches_are_refused_before_any_allocation():
    out = _fails_fast(
        """
        import time
        cases = {
            "make_vec": lambda n: gym.make_vec("OasmcCartPole-v0", num_envs=n, vectorization_mode="vector_entry_point"),
            "sb3": lambda n: oasmc_gym.sb3.make_vec_env("OasmcCartPole-v0", n_envs=n),
        }
        for name, make in cases.items():
            for n in (2**64, 2**20 + 1):
                t0 = time.perf_counter()
                try:
                    make(n)
                    out[f"{name} {n}"] = ["built", 0.0]
                except Exception as exc:
                    out[f"{name} {n}"] = [f"{type(exc).__name__}: {exc}", time.perf_counter() - t0]
        """
    )
    for key, (what, seconds) in out.items():
        name = "n_envs" if key.startswith("sb3") else "num_envs"
        assert what.startswith(f"ValueError: {name} = "), (key, what)
        assert seconds < 1.0, (key, seconds)


def test_the_memory_estimate_is_refused_above_half_the_machine(monkeypatch):
    # A 16 MiB machine: half of it holds 1024 sub-envs of 8 KiB.
    monkeypatch.setattr(oasmc_gym.vector, "_physical_memory", lambda: 16 * 2**20)
    with pytest.raises(
        ValueError, match=r"num_envs = 1025 is invalid: its sub-envs need about 0.0 GiB, more than half"
    ):
        OasmcCartPoleVectorEnv(1025)
    with pytest.raises(ValueError, match=r"n_envs = 1025 is invalid"):
        oasmc_gym.sb3.make_vec_env("OasmcCartPole-v0", n_envs=1025)
    assert OasmcCartPoleVectorEnv(1024).num_envs == 1024


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: OasmcCartPoleEnv(horizon_steps=2**64), "horizon_steps"),
        (lambda: OasmcCartPoleVectorEnv(2, num_threads=2**64), "num_threads"),
        (lambda: OasmcCartPoleVectorEnv(2, max_episode_steps=2**64), "max_episode_steps"),
        (lambda: OasmcCartPoleEnv(g=10**400), "g"),
        (lambda: OasmcCartPoleEnv(fall_penalty=10**400), "fall_penalty"),
        (lambda: CONTROLLERS["oasmc"].from_env(OasmcCartPoleEnv()).reset(-5), "n_envs"),
        (lambda: CONTROLLERS["smc"].from_env(OasmcCartPoleEnv()).diagnostics_of(2**64), "i"),
        (
            lambda: oasmc_gym.rollout(OasmcCartPoleEnv(), CONTROLLERS["smc"].from_env(OasmcCartPoleEnv()), steps=2**64),
            "steps",
        ),
        (lambda: OasmcCartPoleVectorEnv(2).true_params(2**64), "i"),
    ],
)
def test_huge_integers_raise_value_errors_naming_the_parameter(call, name):
    """No bare OverflowError: each names its parameter."""
    with pytest.raises(ValueError) as err:
        call()
    assert str(err.value).startswith(f"{name} = "), str(err.value)


def test_numpy_integer_seeds_work_on_single_and_vector_envs():
    single = gym.make("OasmcCartPole-v0")
    a, _ = single.reset(seed=np.int64(5))
    b, _ = single.reset(seed=5)
    assert np.array_equal(a, b)
    vec = gym.make_vec("OasmcCartPole-v0", num_envs=2, vectorization_mode="vector_entry_point")
    va, _ = vec.reset(seed=np.int64(5))
    assert np.array_equal(va[0], a)


def test_sb3_errors_speak_of_its_api():
    venv = oasmc_gym.sb3.make_vec_env("OasmcCartPole-v0", n_envs=2)
    venv.reset()
    with pytest.raises(TypeError, match=r"OasmcSB3VecEnv.step\(actions\): actions must be an array of n_envs=2"):
        venv.step(None)
    with pytest.raises(ValueError, match=r"must have shape \(2, 1\) or \(2,\), got \(3,\)"):
        venv.step(np.zeros(3))
    with pytest.raises(RuntimeError, match=r"call venv.step\(actions\)"):
        venv.step_wait()
    _obs, rew, _done, _infos = venv.step(np.zeros((2, 1)))  # still usable
    assert np.all(np.isfinite(rew))


@pytest.mark.parametrize("env_id", ["CartPole-v1", "OasmcCartPole-v0"])
def test_gymnasium_env_checker_after_a_failed_first_reset(env_id):
    """What the README states: through gym.make's PassiveEnvChecker, a first
    reset() that raised leaves every later step() raising TypeError (after the
    step ran), Gymnasium's own envs too; without the checker the env is usable."""
    env = gym.make(env_id)
    # Gymnasium's error.Error for its own envs, our ValueError for ours.
    with pytest.raises((gym.error.Error, ValueError)):
        env.reset(seed=-1)
    env.reset(seed=0)
    with pytest.raises(TypeError, match="cannot unpack non-iterable NoneType"):
        env.step(env.action_space.sample())
    env = gym.make(env_id, disable_env_checker=True)
    with pytest.raises((gym.error.Error, ValueError)):
        env.reset(seed=-1)
    env.reset(seed=0)
    assert np.all(np.isfinite(env.step(env.action_space.sample())[0]))
    # With the checker, a refused first step or later reset leaves the env usable.
    env = gym.make(env_id)
    env.reset(seed=0)
    if env_id.startswith("Oasmc"):
        with pytest.raises(ValueError, match="action"):
            env.step(np.array([np.nan]))
    with pytest.raises((gym.error.Error, ValueError)):
        env.reset(seed=-1)
    for _ in range(2):
        assert np.all(np.isfinite(env.step(env.action_space.sample())[0]))
    vec = gym.make_vec("OasmcCartPole-v0", num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match="seed"):
        vec.reset(seed=-1)
    vec.reset(seed=0)
    assert np.all(np.isfinite(vec.step(np.zeros((2, 1)))[1]))


def test_sb3_refuses_episode_returns_beyond_float32():
    """VecMonitor sums a float32 return: with a time limit, the return's bound must fit too."""
    kwargs = {"R": 1e33, "horizon_steps": 1000}  # a step's bound about 5e37: fits
    assert oasmc_gym.sb3.make_vec_env("OasmcCartPole-v0", env_kwargs=kwargs, max_episode_steps=1000)
    with pytest.raises(ValueError, match=r"an episode's return can reach .* max_episode_steps = 100000"):
        oasmc_gym.sb3.make_vec_env("OasmcCartPole-v0", env_kwargs=kwargs, max_episode_steps=100_000)
    assert oasmc_gym.sb3.make_vec_env("OasmcCartPole-v0", env_kwargs=kwargs, max_episode_steps=-1)
