"""Bad input is rejected with ValueError / TypeError naming the parameter, and leaves the env usable."""

from __future__ import annotations

import math
import re
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from conftest import CARTPOLE, DEFAULT_LIMIT, DIM, ENV_IDS, PENDULUM

from oasmc_gym import OasmcCartPoleEnv, OasmcPendulumEnv, gym_to_paper_order, paper_to_gym_order

ENV_CLASS = {PENDULUM: OasmcPendulumEnv, CARTPOLE: OasmcCartPoleEnv}
#: The disturbance kinds the docstrings document.
DOCUMENTED_KINDS = ("sine", "constant", "step", "impulse", "white_noise", "ou", "random_sine")


def mentions(message: str, name: str) -> bool:
    """`name` appears in `message` as a whole identifier (so 'm' does not match 'must')."""
    return re.search(rf"(?<![A-Za-z0-9_]){re.escape(name)}(?![A-Za-z0-9_])", message) is not None


def indefinite_q(n):
    q = np.eye(n)
    q[0, 1] = q[1, 0] = 2.0  # eigenvalues 3 and -1 in the leading block
    return q.tolist()


def nan_q(n):
    q = np.eye(n)
    q[1, 1] = math.nan
    return q.tolist()


# (kwargs, exception, names the message must contain), for both envs.
COMMON_CASES = [
    ({"dt": 0}, ValueError, ["dt"]),
    ({"dt": -0.01}, ValueError, ["dt"]),
    ({"dt": math.nan}, ValueError, ["dt"]),
    ({"dt": math.inf}, ValueError, ["dt"]),
    ({"dt": "0.01"}, TypeError, ["dt"]),
    ({"substeps": 0}, ValueError, ["substeps"]),
    ({"substeps": -2}, ValueError, ["substeps"]),
    ({"substeps": 1.5}, TypeError, ["substeps"]),
    ({"integrator": "rk45"}, ValueError, ["integrator", "rk45"]),
    ({"Q": "indefinite"}, ValueError, ["Q"]),
    ({"Q": [1.0, 2.0, 3.0]}, ValueError, ["Q"]),
    ({"Q": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]}, ValueError, ["Q"]),
    ({"Q": "nan"}, ValueError, ["Q"]),
    ({"Q": "asymmetric"}, ValueError, ["Q"]),
    ({"Q": "text"}, TypeError, ["Q"]),
    ({"R": 0}, ValueError, ["R"]),
    ({"R": -1}, ValueError, ["R"]),
    ({"R": math.nan}, ValueError, ["R"]),
    ({"R": [1.0, 2.0]}, ValueError, ["R"]),
    ({"disturbance": {"kind": "sin"}}, ValueError, ["disturbance", "sin"]),
    ({"disturbance": {"kind": "sine", "amp": 1}}, ValueError, ["disturbance", "amp"]),
    ({"disturbance": {"kind": "sine", "amplitude": math.inf}}, ValueError, ["disturbance", "amplitude"]),
    ({"disturbance": {"kind": "sine", "amplitude": math.nan}}, ValueError, ["disturbance", "amplitude"]),
    ({"disturbance": {"kind": "white_noise", "std": -1.0}}, ValueError, ["disturbance", "std"]),
    ({"disturbance": {"kind": "ou", "std": -0.5, "tau": 0.2}}, ValueError, ["disturbance", "std"]),
    ({"disturbance": {"kind": "ou", "std": 0.5, "tau": 0.0}}, ValueError, ["disturbance", "tau"]),
    ({"disturbance": {"kind": "random_sine", "amplitude_low": 0.0}}, ValueError, ["disturbance", "amplitude_high"]),
    (
        {"disturbance": {"kind": "random_sine", "amplitude_low": 2.0, "amplitude_high": 1.0}},
        ValueError,
        ["disturbance", "amplitude_low", "amplitude_high"],
    ),
    (
        {"disturbance": {"kind": "random_sine", "amplitude_low": 0.0, "amplitude_high": 1.0, "frequency_low": 0.0}},
        ValueError,
        ["disturbance", "frequency_low"],
    ),
    (
        {"disturbance": {"kind": "random_sine", "amplitude_low": 0.0, "amplitude_high": 1.0, "amplitude": 1.0}},
        ValueError,
        ["disturbance", "amplitude"],
    ),
    ({"disturbance": 42}, TypeError, ["disturbance"]),
    ({"disturbance": {"amplitude": 1.0}}, ValueError, ["disturbance", "kind"]),
    ({"disturbance": [{"kind": "constant", "value": 1.0}, {"kind": "sin"}]}, ValueError, ["disturbance", "sin"]),
    ({"param_ranges": {"mass": (1.0, 2.0)}}, ValueError, ["param_ranges", "mass"]),
    ({"param_ranges": {"m": (-1.0, 1.0)}}, ValueError, ["param_ranges", "m"]),
    ({"param_ranges": {"m": (2.0, 1.0)}}, ValueError, ["param_ranges", "m"]),
    ({"param_ranges": {"m": (0.5, math.nan)}}, ValueError, ["param_ranges", "m"]),
    ({"param_ranges": {"m": 1.0}}, TypeError, ["param_ranges", "m"]),
    ({"fall_penalty": -1.0}, ValueError, ["fall_penalty"]),
    ({"fall_penalty": "big"}, ValueError, ["fall_penalty"]),
    ({"horizon_steps": -1}, ValueError, ["horizon_steps"]),
    ({"max_speed": 0.0}, ValueError, ["max_speed"]),
    ({"max_speed": math.nan}, ValueError, ["max_speed"]),
]

SPECIFIC_CASES = [
    (PENDULUM, {"m": 0}, ValueError, ["m"]),
    (PENDULUM, {"m": -1}, ValueError, ["m"]),
    (PENDULUM, {"l": 0}, ValueError, ["l"]),
    (PENDULUM, {"b": -1}, ValueError, ["b"]),
    (PENDULUM, {"g": math.nan}, ValueError, ["g"]),
    (PENDULUM, {"g": math.inf}, ValueError, ["g"]),
    (PENDULUM, {"m": "1"}, TypeError, ["m"]),
    (PENDULUM, {"m": True}, TypeError, ["m"]),
    (PENDULUM, {"max_torque": 0}, ValueError, ["max_torque"]),
    (PENDULUM, {"max_torque": math.nan}, ValueError, ["max_torque"]),
    (
        PENDULUM,
        {"reference": {"kind": "constant", "value": 0.5, "coordinate": 1}},
        ValueError,
        ["reference", "coordinate"],
    ),
    (PENDULUM, {"init_low": (1.0, 1.0), "init_high": (0.0, 0.0)}, ValueError, ["init_low"]),
    (CARTPOLE, {"M": 0}, ValueError, ["M"]),
    (CARTPOLE, {"m": 0}, ValueError, ["m"]),
    (CARTPOLE, {"L": -0.5}, ValueError, ["L"]),
    (CARTPOLE, {"g": -9.8}, ValueError, ["g"]),
    (CARTPOLE, {"model": "rod"}, ValueError, ["model", "rod"]),
    (CARTPOLE, {"max_force": -1}, ValueError, ["max_force"]),
    (CARTPOLE, {"max_force": 0}, ValueError, ["max_force"]),
    (CARTPOLE, {"x_threshold": -1.0}, ValueError, ["x_threshold"]),
    (CARTPOLE, {"theta_threshold": math.nan}, ValueError, ["theta_threshold"]),
    (
        CARTPOLE,
        {"reference": {"kind": "constant", "value": 0.5, "coordinate": 1}},
        ValueError,
        ["reference", "coordinate"],
    ),
    (CARTPOLE, {"reference": {"kind": "ramp"}}, ValueError, ["reference", "ramp"]),
]

CASES = [(e, kw, exc, names) for e in ENV_IDS for kw, exc, names in COMMON_CASES] + SPECIFIC_CASES


def case_id(case):
    env_id, kwargs, _, _ = case
    return f"{'pend' if env_id == PENDULUM else 'cart'}-{kwargs!r}"


def resolve(env_id, kwargs):
    """Expand the symbolic Q values to matrices of the env's dimension."""
    n = DIM[env_id]
    named = {
        "indefinite": indefinite_q(n),
        "nan": nan_q(n),
        "asymmetric": (np.eye(n) + np.triu(np.ones((n, n)), 1)).tolist(),
        "text": "a",
    }
    out = dict(kwargs)
    if isinstance(out.get("Q"), str):
        out["Q"] = named[out["Q"]]
    return out


@pytest.mark.parametrize(("env_id", "kwargs", "exc", "names"), CASES, ids=[case_id(c) for c in CASES])
def test_bad_construction_is_rejected_naming_the_parameter(env_id, kwargs, exc, names):
    """A bad constructor argument raises the documented exception type, and the message names the parameter."""
    kwargs = resolve(env_id, kwargs)
    with pytest.raises(exc) as err:
        ENV_CLASS[env_id](**kwargs)
    message = str(err.value)
    missing = [n for n in names if not mentions(message, n)]
    assert not missing, f"message {message!r} does not name {missing}"
    # Through gymnasium.make the same exception type arrives.
    with pytest.raises(exc), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium's own render_mode warning
        gym.make(env_id, **kwargs)


def test_unknown_disturbance_kind_lists_the_allowed_kinds():
    """The error for an unknown disturbance kind lists every documented kind."""
    with pytest.raises(ValueError) as err:
        OasmcPendulumEnv(disturbance={"kind": "sin"})
    message = str(err.value)
    assert all(mentions(message, k) for k in DOCUMENTED_KINDS), message


def _same_steps_as(**reference):
    """The variant's env steps exactly like an env built with the plain Python spelling `reference`."""

    def check(env):
        twin = OasmcPendulumEnv(**reference)
        for e in (env, twin):
            e.reset(seed=0, options={"state": [0.5, 0.0]})
        a = np.full(1, 0.3, np.float32)
        for _ in range(5):
            env.step(a), twin.step(a)
            assert env.state.tobytes() == twin.state.tobytes()  # float64: the observations' rounding hides a lot

    return check


def _steps_by(dt):
    """The env's period is `dt`: a step from a reset advances time by it."""

    def check(env):
        assert env.dt == dt
        env.reset(seed=0)
        assert env.step(np.zeros(1, np.float32))[4]["t"] == dt

    return check


def _no_gravity_no_friction(env):
    """With g = b = 0 the drift is θ' = ω, ω' = 0: no gravity, no friction."""
    assert env.nominal_params["g"] == 0.0 and env.nominal_params["b"] == 0.0
    assert env.f([0.5, 1.5]).tolist() == [1.5, 0.0]


GOOD_VARIANTS = {
    "dt": ({"dt": 0.02}, _steps_by(0.02)),
    "Q-array": ({"Q": np.eye(2) * 2}, lambda env: np.array_equal(env.Q, 2 * np.eye(2))),
    "R-1x1": ({"R": np.array([[2.0]])}, lambda env: np.array_equal(env.R, [[2.0]])),
    # substeps=np.int64(3) is substeps=3, not the default 10 (whose states differ from the 13th digit on).
    "numpy-int-substeps": ({"substeps": np.int64(3)}, _same_steps_as(substeps=3)),
    "zero-g-b": ({"g": 0.0, "b": 0.0}, _no_gravity_no_friction),
}


@pytest.mark.parametrize("case", list(GOOD_VARIANTS))
def test_good_construction_variants_are_accepted(case):
    """Accepted spellings (numpy arrays, a (1, 1) R, a numpy int, zero g and b) construct an env that has the
    given values and steps with them (so the rejection tests are not vacuous)."""
    kwargs, check = GOOD_VARIANTS[case]
    env = OasmcPendulumEnv(**kwargs)
    env.reset(seed=0)
    obs = env.step(np.zeros(1, np.float32))[0]
    assert obs in env.observation_space
    assert check(env) in (None, True), f"{case}: the env does not have the value given"


# --------------------------------------------------------------------------
# step
# --------------------------------------------------------------------------

BAD_ACTIONS = [
    (np.array([np.nan], dtype=np.float32), ValueError),
    (np.array([np.inf]), ValueError),
    (np.array([-np.inf], dtype=np.float32), ValueError),
    (math.inf, ValueError),
    (math.nan, ValueError),
    ([math.nan], ValueError),
    (np.zeros(2, dtype=np.float32), ValueError),
    (np.zeros((1, 2), dtype=np.float32), ValueError),
    (np.zeros((2, 1), dtype=np.float32), ValueError),
    (np.zeros((1, 1), dtype=np.float32), ValueError),
    (np.zeros(0, dtype=np.float32), ValueError),
    ([0.1, 0.2], ValueError),
    ([], ValueError),
    ("a", TypeError),
    (None, TypeError),
    ([None], TypeError),
]


def twin_envs(make, env_id):
    """Two envs in the same state: one gets the bad call, the other is the control."""
    a, b = make(env_id), make(env_id)
    for env in (a, b):
        env.reset(seed=5)
        env.step(np.array([0.3], np.float32))
    return a, b


@pytest.mark.parametrize(("action", "exc"), BAD_ACTIONS, ids=[repr(a) for a, _ in BAD_ACTIONS])
def test_bad_action_is_rejected_and_env_still_works(env_id, action, exc, make):
    """A non-finite, wrongly shaped or non-numeric action raises, changes nothing, and the env steps on normally."""
    env, control = twin_envs(make, env_id)
    state, t = env.unwrapped.state.copy(), env.unwrapped.t
    with pytest.raises(exc) as err:
        env.step(action)
    assert mentions(str(err.value), "action"), str(err.value)
    np.testing.assert_array_equal(env.unwrapped.state, state)
    assert env.unwrapped.t == t
    good = np.array([-0.4], np.float32)
    got, want = env.step(good), control.step(good)
    assert got[0].tobytes() == want[0].tobytes()
    assert got[1:4] == want[1:4]


GOOD_ACTIONS = [
    [0.1],
    (0.1,),
    0.1,
    np.float64(0.1),
    np.float32(0.1),
    np.array(0.1),
    np.array([0.1], dtype=np.float64),
    np.array([0.1], dtype=np.float32),
    1,
    np.array([-1], dtype=np.int64),
    [2.5],
]


@pytest.mark.parametrize("action", GOOD_ACTIONS, ids=[f"{type(a).__name__}-{a!r}" for a in GOOD_ACTIONS])
def test_action_spellings_are_accepted(env_id, action, make):
    """Lists, tuples, Python/numpy scalars and 0-d/1-d arrays are accepted and apply clip(a)·limit."""
    env = make(env_id)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(action)
    expected = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -1.0, 1.0)) * DEFAULT_LIMIT[env_id]
    assert info["u"] == expected
    assert math.isfinite(reward)


# --------------------------------------------------------------------------
# reset
# --------------------------------------------------------------------------


def bad_resets(n):
    zeros = [0.0] * n
    return [
        ({"state": [math.nan, *zeros[1:]]}, ValueError, ["state"]),
        ({"state": [*zeros[1:], math.inf]}, ValueError, ["state"]),
        ({"state": [0.0] * (n + 1)}, ValueError, ["state"]),
        ({"state": [0.0] * (n - 1)}, ValueError, ["state"]),
        ({"state": 0.0}, ValueError, ["state"]),
        ({"state": "ab"}, TypeError, ["state"]),
        ({"foo": 1}, ValueError, ["foo"]),
        ({"low": [1.0] * n, "high": zeros}, ValueError, ["low"]),
        ({"low": 0.5, "high": -0.5}, ValueError, ["low"]),
        ({"low": [math.nan, *zeros[1:]]}, ValueError, ["low"]),
        ({"high": [math.inf] * n}, ValueError, ["high"]),
        ({"low": [0.0] * (n + 1)}, ValueError, ["low"]),
        ({"state": zeros, "low": zeros}, ValueError, ["state", "low"]),
    ]


RESET_CASES = [(e, *c) for e in ENV_IDS for c in bad_resets(DIM[e])]


@pytest.mark.parametrize(
    ("env_id", "options", "exc", "names"),
    RESET_CASES,
    ids=[f"{'pend' if e == PENDULUM else 'cart'}-{o!r}" for e, o, _, _ in RESET_CASES],
)
def test_bad_reset_options_are_rejected_and_env_still_works(env_id, options, exc, names, make):
    """Bad reset options raise naming the option, leave the episode untouched, and later resets/steps work."""
    env, control = twin_envs(make, env_id)
    state, t = env.unwrapped.state.copy(), env.unwrapped.t
    with pytest.raises(exc) as err:
        env.reset(options=options)
    message = str(err.value)
    missing = [n for n in names if not mentions(message, n)]
    assert not missing, f"message {message!r} does not name {missing}"
    np.testing.assert_array_equal(env.unwrapped.state, state)
    assert env.unwrapped.t == t
    a = np.array([0.2], np.float32)
    assert env.step(a)[0].tobytes() == control.step(a)[0].tobytes()
    assert env.reset(seed=8)[0].tobytes() == control.reset(seed=8)[0].tobytes()
    assert env.step(a)[0].tobytes() == control.step(a)[0].tobytes()


def test_reset_options_must_be_a_dict(make):
    """reset(options=<not a dict>) is a TypeError naming options."""
    env = make(PENDULUM)
    # A good reset first: gymnasium 1.4's PassiveEnvChecker breaks if the very first reset raises.
    env.reset(seed=1)
    with pytest.raises(TypeError) as err:
        env.reset(options=[("state", [0.0, 0.0])])
    assert mentions(str(err.value), "options")
    env.reset(seed=0)
    env.step(np.zeros(1, np.float32))


# --------------------------------------------------------------------------
# helpers and model accessors
# --------------------------------------------------------------------------


@pytest.mark.parametrize("helper", [paper_to_gym_order, gym_to_paper_order])
@pytest.mark.parametrize("v", [[1.0, 2.0, 3.0], [1.0] * 5])
def test_order_helpers_reject_wrong_length(helper, v):
    """The paper/gym reordering helpers need exactly 4 numbers."""
    with pytest.raises(ValueError):
        helper(v)


def test_model_accessors_reject_bad_input(env_id, make):
    """f, g, linearize, disturbance_at reject wrong-length states and non-finite numbers, naming them."""
    env = make(env_id).unwrapped
    n = DIM[env_id]
    for call in (env.f, env.g, env.linearize):
        with pytest.raises(ValueError) as err:
            call([0.0] * (n + 1))
        assert mentions(str(err.value), "x"), str(err.value)
    with pytest.raises(ValueError) as err:
        env.linearize([0.0] * n, math.nan)
    assert mentions(str(err.value), "u")
    with pytest.raises(ValueError) as err:
        env.disturbance_at(math.nan)
    assert mentions(str(err.value), "t")
    with pytest.raises(TypeError):
        env.disturbance_at("1.0")


# -- the core's limits: one table in Rust, read by the Python layer -------------------
def test_the_core_itself_enforces_its_limits():
    """Called on ``_core`` directly (no Python pre-check), every limit is a ValueError naming it."""
    from oasmc_gym._core import LIMITS, BatchCore, ControllerCore, EnvCore

    assert set(LIMITS) == {
        "MAX_SUBSTEPS",
        "MAX_NUM_ENVS",
        "MAX_THREADS",
        "MAX_STEPS",
        "MAX_CONTROLLER_ENVS",
        "MAX_ROLLOUT_STEPS",
        "DT_MIN",
        "DT_MAX",
        "MAX_INPUT",
        "MAX_WEIGHT",
        "MAX_OBS_HIGH",
        "MAX_REFERENCE",
        "MAX_DISTURBANCE",
    }
    big = LIMITS["MAX_STEPS"] + 1
    with pytest.raises(ValueError, match=rf"horizon_steps = {big} is invalid: must be an integer in \[0, "):
        EnvCore("pendulum", horizon_steps=big)
    with pytest.raises(ValueError, match=r"substeps = 100001 is invalid"):
        EnvCore("pendulum", substeps=LIMITS["MAX_SUBSTEPS"] + 1)
    env = EnvCore("pendulum")
    with pytest.raises(ValueError, match=r"horizon_steps .* is invalid"):
        env.horizon_steps = big
    assert env.horizon_steps == 0
    env.horizon_steps = LIMITS["MAX_STEPS"]
    assert env.horizon_steps == LIMITS["MAX_STEPS"]
    with pytest.raises(ValueError, match=r"max_episode_steps = .* is invalid: must be an integer in \[1, "):
        BatchCore([EnvCore("pendulum")], max_episode_steps=big)
    with pytest.raises(ValueError, match=r"num_threads = 1025 is invalid: must be in \[1, 1024\]"):
        BatchCore([EnvCore("pendulum")], num_threads=LIMITS["MAX_THREADS"] + 1)
    ctrl = ControllerCore(EnvCore("pendulum"), "lqr")
    with pytest.raises(ValueError, match=r"n = 10000001 is invalid"):
        ctrl.reset(LIMITS["MAX_CONTROLLER_ENVS"] + 1)


def test_the_core_enforces_its_magnitude_limits_exactly():
    """Each exported magnitude limit is accepted and the next float above it refused, by ``_core``."""
    from oasmc_gym._core import LIMITS, EnvCore

    def up(v: float) -> float:
        return math.nextafter(v, math.inf)

    cases = {
        "MAX_INPUT": lambda v: EnvCore("pendulum", max_input=v),
        "MAX_WEIGHT": lambda v: EnvCore("pendulum", r=v),
        "MAX_OBS_HIGH": lambda v: EnvCore("pendulum", obs_high=[v, v]),
        "MAX_REFERENCE": lambda v: EnvCore("pendulum", reference={"kind": "constant", "value": v}),
        "MAX_DISTURBANCE": lambda v: EnvCore("pendulum", disturbance={"kind": "constant", "value": v}),
    }
    assert {k for k, v in LIMITS.items() if isinstance(v, float)} == set(cases) | {"DT_MIN", "DT_MAX"}
    for name, make in cases.items():
        limit = LIMITS[name]
        make(limit)
        with pytest.raises(ValueError, match="is invalid"):
            make(up(limit))
    # The step size: both ends accepted, the next float outside refused.
    for dt in (LIMITS["DT_MIN"], LIMITS["DT_MAX"]):
        assert EnvCore("pendulum", dt=dt).dt == dt
    for dt in (math.nextafter(LIMITS["DT_MIN"], 0.0), up(LIMITS["DT_MAX"])):
        with pytest.raises(ValueError, match=r"dt = .* is invalid"):
            EnvCore("pendulum", dt=dt)
    assert LIMITS["MAX_OBS_HIGH"] == float(np.finfo(np.float32).max)


def test_the_exported_parameter_ranges_are_what_the_core_enforces():
    """Per plant and parameter: the bounds of ``PLANTS[...]["param_bounds"]`` and just outside them."""
    from oasmc_gym._core import PLANTS, EnvCore

    for plant, info in PLANTS.items():
        ranges = info["param_bounds"]
        assert list(ranges) == info["param_names"]
        for p, (low, high, low_inclusive) in ranges.items():
            lowest = low if low_inclusive else math.nextafter(low, math.inf)
            below = math.nextafter(low, -math.inf) if low_inclusive else low
            for v in (lowest, 1.0, high):
                assert EnvCore(plant, params={p: v}).nominal_params[p] == v
            for v in (below, math.inf, math.nan):
                with pytest.raises(ValueError, match=rf"{p} = .* is invalid"):
                    EnvCore(plant, params={p: v})
    assert PLANTS["pendulum"]["param_bounds"]["m"] == (0.0, sys.float_info.max, False)
    assert PLANTS["pendulum"]["param_bounds"]["b"] == (0.0, sys.float_info.max, True)


def test_the_cores_plant_registry_is_what_the_envs_use():
    from oasmc_gym._core import PLANTS, EnvCore

    assert list(PLANTS) == ["pendulum", "cartpole"]
    for name, cls in (("pendulum", OasmcPendulumEnv), ("cartpole", OasmcCartPoleEnv)):
        info = PLANTS[name]
        core = EnvCore(name)
        assert info["dim"] == core.dim == len(info["state_names"]) == cls().observation_space.shape[0]
        assert tuple(info["state_names"]) == cls.state_names_default == tuple(core.state_names)
        assert core.plant == name
    assert PLANTS["cartpole"]["param_names"] == ["g", "M", "m", "L"]
    with pytest.raises(ValueError, match=r'unknown plant "acrobot": expected one of pendulum, cartpole'):
        EnvCore("acrobot")
    with pytest.raises(ValueError, match=r'unknown plant "acrobot"'):
        EnvCore.from_bytes("acrobot", EnvCore("pendulum").to_bytes())
