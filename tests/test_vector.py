"""The native vector envs (``gymnasium.make_vec``'s ``vector_entry_point``) and their SB3 ``VecEnv``.

The reference for every equivalence check is Gymnasium itself: a
``SyncVectorEnv`` over ``gymnasium.make`` single envs (or a single
``gymnasium.make`` env), compared bit for bit, never values copied from the
package's own output.
"""

from __future__ import annotations

import copy
import functools
import pickle
import re
import warnings
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pytest
import stable_baselines3 as sb3
import torch
from conftest import CARTPOLE, DIM, ENV_IDS, LIMIT_KW, PENDULUM, TIME_LIMIT
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.utils.env_match import check_environments_match
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.vector.utils import batch_space
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.vec_env import VecEnv, VecMonitor, VecNormalize

import oasmc_gym  # noqa: F401  (registers the ids)
import oasmc_gym.sb3 as osb3
from oasmc_gym.control import OASMC
from oasmc_gym.vector import OasmcCartPoleVectorEnv, OasmcPendulumVectorEnv, OasmcVectorEnv

VECTOR_CLS = {PENDULUM: OasmcPendulumVectorEnv, CARTPOLE: OasmcCartPoleVectorEnv}
OU = {"kind": "ou", "std": 0.3, "tau": 0.5}
RANDOM_SINE = {
    PENDULUM: {"kind": "random_sine", "amplitude_low": 0.0, "amplitude_high": 10.0, "frequency_high": 20.0},
    CARTPOLE: {"kind": "random_sine", "amplitude_low": 0.0, "amplitude_high": 1.0, "frequency_low": 0.3},
}
RANGES = {PENDULUM: {"m": (0.5, 1.5), "b": (1.0, 3.0)}, CARTPOLE: {"m": (0.05, 0.2), "M": (0.8, 1.2)}}
#: Measurement noise (std per observed coordinate).
NOISE = {PENDULUM: [0.02, 0.1], CARTPOLE: [0.01, 0.05, 0.01, 0.05]}
STEP_NAMES = ("obs", "rewards", "terminated", "truncated", "info")

torch.set_num_threads(1)


# -- helpers -------------------------------------------------------------------
def assert_same(a, b, where: str = "") -> None:
    """Recursive bit-for-bit equality of batched data (dicts, object arrays, arrays, scalars)."""
    if isinstance(a, dict) or isinstance(b, dict):
        assert isinstance(a, dict) and isinstance(b, dict), f"{where}: {type(a)} vs {type(b)}"
        assert sorted(a) == sorted(b), f"{where}: keys {sorted(a)} vs {sorted(b)}"
        for k in a:
            assert_same(a[k], b[k], f"{where}[{k!r}]")
        return
    if isinstance(a, (tuple, list)) or isinstance(b, (tuple, list)):
        assert isinstance(a, (tuple, list)) and isinstance(b, (tuple, list)), f"{where}: {type(a)} vs {type(b)}"
        assert len(a) == len(b), f"{where}: length {len(a)} vs {len(b)}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
        return
    if a is None or b is None:
        assert a is None and b is None, f"{where}: {a!r} vs {b!r}"
        return
    a_arr, b_arr = np.asarray(a), np.asarray(b)
    assert a_arr.shape == b_arr.shape, f"{where}: shape {a_arr.shape} vs {b_arr.shape}"
    if a_arr.dtype == object or b_arr.dtype == object:
        assert a_arr.dtype == b_arr.dtype == object, f"{where}: dtype {a_arr.dtype} vs {b_arr.dtype}"
        for i, (x, y) in enumerate(zip(a_arr.ravel(), b_arr.ravel(), strict=True)):
            assert_same(x, y, f"{where}[{i}]")
        return
    assert a_arr.dtype == b_arr.dtype, f"{where}: dtype {a_arr.dtype} vs {b_arr.dtype}"
    assert np.array_equal(a_arr, b_arr) and a_arr.tobytes() == b_arr.tobytes(), f"{where}:\n{a_arr}\nvs\n{b_arr}"


def sync_env(env_id: str, n: int, mode, per_env_kwargs=None, **kwargs) -> SyncVectorEnv:
    """Gymnasium's own SyncVectorEnv over `gymnasium.make` single envs."""
    per = per_env_kwargs or [{}] * n
    fns = [functools.partial(gym.make, env_id, **{**kwargs, **per[i]}) for i in range(n)]
    return SyncVectorEnv(fns, autoreset_mode=mode)


def random_actions(rng: np.random.Generator, n: int) -> np.ndarray:
    """float32 actions (n, 1), partly outside [-1, 1] so clipping is exercised too."""
    return rng.uniform(-1.2, 1.2, (n, 1)).astype(np.float32)


def run_against(vec, ref, steps: int, seed, rng: np.random.Generator, disabled: bool = False, masked_every: int = 0):
    """Steps `vec` and `ref` with the same random actions, asserting every output equal.

    With `disabled`, finished sub-envs are reset through `reset_mask` in both;
    with `masked_every`, a random subset is also reset (with a seed list mixing
    ints and None) every that many steps. Returns (terminations, truncations).
    """
    n = vec.num_envs
    assert_same(vec.reset(seed=seed), ref.reset(seed=seed), "reset")
    n_term = n_trunc = 0
    for k in range(steps):
        if masked_every and k % masked_every == masked_every - 1:
            mask = rng.random(n) < 0.5
            mask[rng.integers(n)] = True
            seeds = [int(s) if rng.random() < 0.5 else None for s in rng.integers(0, 10_000, n)]
            assert_same(
                vec.reset(seed=seeds, options={"reset_mask": mask.copy()}),
                ref.reset(seed=list(seeds), options={"reset_mask": mask.copy()}),
                f"random masked reset before step {k}",
            )
        a = random_actions(rng, n)
        out_v, out_r = vec.step(a), ref.step(a)
        for name, x, y in zip(STEP_NAMES, out_v, out_r, strict=True):
            assert_same(x, y, f"step {k} {name}")
        term, trunc = out_r[2], out_r[3]
        n_term += int(term.sum())
        n_trunc += int((trunc & ~term).sum())
        if disabled and (term | trunc).any():
            mask = term | trunc
            assert_same(
                vec.reset(options={"reset_mask": mask.copy()}),
                ref.reset(options={"reset_mask": mask.copy()}),
                f"masked reset after step {k}",
            )
    return n_term, n_trunc


def run_record(vec, steps: int, seed: int, rng_seed: int = 0):
    """Every output of `steps` random-action steps (Disabled: finished sub-envs reset by mask)."""
    rng = np.random.default_rng(rng_seed)
    out = [vec.reset(seed=seed)]
    disabled = vec.metadata["autoreset_mode"] == AutoresetMode.DISABLED
    for _ in range(steps):
        r = vec.step(random_actions(rng, vec.num_envs))
        out.append(r)
        if disabled and (r[2] | r[3]).any():
            out.append(vec.reset(options={"reset_mask": r[2] | r[3]}))
    return out


class OneEnvAdapter(gym.Env):
    """A 1-env OasmcVectorEnv (autoreset Disabled) presented as a single `gymnasium.Env`.

    Resets after the first go through `reset_mask` (and a seed list), so
    `check_environments_match` exercises the masked-reset path too.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, env_id: str, **kwargs) -> None:
        self.vec = gym.make_vec(env_id, num_envs=1, autoreset_mode=AutoresetMode.DISABLED, **kwargs)
        self.observation_space = self.vec.single_observation_space
        self.action_space = self.vec.single_action_space
        self.render_mode = None
        self._started = False

    @staticmethod
    def _unbatch(info):
        out = {}
        for k, v in info.items():
            if k.startswith("_"):
                assert v.shape == (1,) and v[0], f"info mask {k} = {v}"
                continue
            x = v[0]
            out[k] = x.copy() if isinstance(x, np.ndarray) else (bool(x) if k == "diverged" else float(x))
        return out

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if self._started:
            obs, info = self.vec.reset(
                seed=None if seed is None else [seed], options={"reset_mask": np.ones(1, dtype=bool)}
            )
        else:
            obs, info = self.vec.reset(seed=seed)
            self._started = True
        return obs[0].copy(), self._unbatch(info)

    def step(self, action):
        obs, rew, term, trunc, info = self.vec.step(np.asarray(action)[None])
        return obs[0].copy(), float(rew[0]), bool(term[0]), bool(trunc[0]), self._unbatch(info)


# -- construction, spaces, dtypes ------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_make_vec_returns_native_vector_env(env_id):
    """make_vec uses the id's vector_entry_point: our OasmcVectorEnv subclass, NextStep declared by default."""
    vec = gym.make_vec(env_id, num_envs=3)
    assert type(vec) is VECTOR_CLS[env_id] and isinstance(vec, OasmcVectorEnv)
    assert vec.num_envs == 3
    assert vec.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    for mode in AutoresetMode:
        for spelled in (mode, mode.value):
            v = gym.make_vec(env_id, num_envs=2, autoreset_mode=spelled)
            assert isinstance(v.metadata["autoreset_mode"], AutoresetMode)
            assert v.metadata["autoreset_mode"] is mode
    prefixed = gym.make_vec(f"oasmc_gym:{env_id}", num_envs=2)
    assert type(prefixed) is VECTOR_CLS[env_id]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_spaces_are_batched_single_spaces(env_id):
    """The single spaces are the single env's; the batch spaces are batch_space of them."""
    n = 5
    vec = gym.make_vec(env_id, num_envs=n)
    single = gym.make(env_id)
    assert vec.single_observation_space == single.observation_space
    assert vec.single_action_space == single.action_space
    assert vec.observation_space == batch_space(single.observation_space, n)
    assert vec.action_space == batch_space(single.action_space, n)
    assert vec.observation_space.shape == (n, DIM[env_id]) and vec.action_space.shape == (n, 1)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_output_dtypes_and_shapes(env_id):
    """obs float32 (N, obs_dim) inside the batch space, rewards float64 (N,), flags bool (N,), info arrays with
    masks."""
    n = 4
    vec = gym.make_vec(env_id, num_envs=n)
    obs, info = vec.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (n, DIM[env_id])
    assert vec.observation_space.contains(obs)
    obs, rew, term, trunc, info = vec.step(vec.action_space.sample())
    assert obs.dtype == np.float32 and obs.shape == (n, DIM[env_id])
    assert vec.observation_space.contains(obs)
    assert rew.dtype == np.float64 and rew.shape == (n,)
    assert term.dtype == np.bool_ and term.shape == (n,)
    assert trunc.dtype == np.bool_ and trunc.shape == (n,)
    for key in ("t", "u", "d"):
        assert info[key].dtype == np.float64 and info[key].shape == (n,)
    assert info["x_ref"].shape == (n, DIM[env_id])
    assert info["diverged"].dtype == np.bool_
    for key in ("t", "u", "d", "x_ref", "diverged"):
        assert info[f"_{key}"].dtype == np.bool_ and info[f"_{key}"].all()


def test_x_ref_without_a_reference_is_one_read_only_zero_array():
    """Without a reference every step's info["x_ref"] is the same read-only zeros (no buffer per step), also after
    pickling; with one it is the reference, fresh each step."""
    vec = gym.make_vec(CARTPOLE, num_envs=3)
    vec.reset(seed=0)
    a = np.zeros((3, 1), dtype=np.float32)
    first = vec.step(a)[4]["x_ref"]
    for env in (vec, pickle.loads(pickle.dumps(vec))):
        x_ref = env.step(a)[4]["x_ref"]
        assert x_ref.dtype == np.float64 and x_ref.shape == (3, 4) and not x_ref.any()
        assert not x_ref.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            x_ref[0, 0] = 1.0
    assert vec.step(a)[4]["x_ref"] is first
    tracked = gym.make_vec(CARTPOLE, num_envs=3, reference={"kind": "constant", "value": 0.5})
    tracked.reset(seed=0)
    x_ref = tracked.step(a)[4]["x_ref"]
    assert np.array_equal(x_ref[:, 0], [0.5] * 3) and x_ref is not tracked.step(a)[4]["x_ref"]


FULL_KWARGS = {
    PENDULUM: dict(
        g=9.0,
        l=1.3,
        m=0.7,
        b=1.5,
        dt=0.02,
        substeps=4,
        integrator="euler",
        disturbance=[{"kind": "sine", "amplitude": 1.0, "frequency": 2.0, "phase": 0.3}, OU],
        reference={"kind": "sine", "amplitude": 0.5, "frequency": 1.0, "phase": 0.0, "offset": 0.1},
        max_torque=12.0,
        Q=[2.0, 0.5],
        R=0.3,
        max_speed=30.0,
        init_low=(-1.0, -1.0),
        init_high=(1.0, 1.0),
        fall_penalty=5.0,
    ),
    CARTPOLE: dict(
        g=9.5,
        M=1.2,
        m=0.15,
        L=0.6,
        model="point_mass",
        dt=0.02,
        substeps=3,
        integrator="rk4",
        disturbance={"kind": "white_noise", "std": 0.2},
        reference={"kind": "constant", "value": 0.5},
        max_force=30.0,
        Q=np.diag([1.0, 0.1, 2.0, 0.1]),
        R=0.5,
        x_threshold=4.0,
        theta_threshold=0.8,
        max_speed=20.0,
        fall_penalty="auto",
        horizon_steps=300,
    ),
}


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_accepts_single_env_keyword_arguments(env_id):
    """Every single-env keyword (plant params, dt, substeps, integrator, disturbance, limits, Q, R, ...) is accepted
    and acts the same."""
    kw = FULL_KWARGS[env_id]
    vec = gym.make_vec(env_id, num_envs=3, autoreset_mode="SameStep", max_episode_steps=150, **kw)
    single = gym.make(env_id, **kw).unwrapped
    tmpl = vec.single_env
    assert tmpl.nominal_params == single.nominal_params
    assert tmpl.dt == single.dt == kw["dt"]
    assert tmpl.max_input == single.max_input == kw[LIMIT_KW[env_id]]
    assert np.array_equal(tmpl.Q, single.Q) and np.array_equal(tmpl.R, single.R)
    assert vec.single_observation_space == single.observation_space
    ref = sync_env(env_id, 3, "SameStep", max_episode_steps=150, **kw)
    n_term, n_trunc = run_against(vec, ref, 400, 11, np.random.default_rng(3))
    assert n_term + n_trunc > 0


# -- equivalence with Gymnasium's SyncVectorEnv -------------------------------------
#: Pendulum settings under which random actions exceed the speed limit (terminations).
FAST_PENDULUM = dict(max_speed=6.0, max_torque=100.0)
EQUIV_CASES = {
    # cart-pole under random actions falls within tens of steps: many terminations.
    "cartpole-ou-ranges": (CARTPOLE, None, dict(disturbance=OU, param_ranges=RANGES[CARTPOLE])),
    # a short limit (with the fall-penalty horizon given explicitly): terminations and truncations.
    "cartpole-limit40": (CARTPOLE, 40, dict(disturbance=OU, param_ranges=RANGES[CARTPOLE], horizon_steps=40)),
    # the pendulum case: make_vec(..., max_episode_steps=50) vs make(..., max_episode_steps=50).
    "pendulum-limit50": (PENDULUM, 50, dict(disturbance=OU, param_ranges=RANGES[PENDULUM])),
    # a strong actuator and a low speed limit make the pendulum terminate too.
    "pendulum-speed-limit": (
        PENDULUM,
        60,
        dict(disturbance=OU, param_ranges=RANGES[PENDULUM], horizon_steps=60, **FAST_PENDULUM),
    ),
    # measurement noise: its own stream, drawn at every reset (autoresets too) and step.
    "cartpole-noise-limit40": (CARTPOLE, 40, dict(disturbance=OU, obs_noise_std=NOISE[CARTPOLE], horizon_steps=40)),
    "pendulum-noise-limit50": (
        PENDULUM,
        50,
        dict(disturbance=OU, param_ranges=RANGES[PENDULUM], obs_noise_std=NOISE[PENDULUM]),
    ),
    # a sine drawn per episode (the robust agents' domain randomization) beside the masses.
    "cartpole-random-sine": (
        CARTPOLE,
        40,
        dict(disturbance=RANDOM_SINE[CARTPOLE], param_ranges=RANGES[CARTPOLE], horizon_steps=40),
    ),
}


#: Sub-env counts of the equivalence tests with the steps each runs: a few sub-envs step one by one; from 8
#: sub-envs that share a configuration on, the core steps them together in SIMD lanes (64 fill one chunk of
#: lanes; 70 add a short run that steps one by one).
EQUIV_SIZES = {4: 2000, 70: 250}


@pytest.mark.parametrize("n", list(EQUIV_SIZES), ids=[f"n{n}" for n in EQUIV_SIZES])
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
@pytest.mark.parametrize("case", sorted(EQUIV_CASES))
def test_bit_identical_to_sync_vector_env(case, mode, n):
    """Obs, rewards, flags, info (+ masks, final_obs/final_info) equal SyncVectorEnv's bit for bit through
    autoresets and masked resets, with few sub-envs (2000 steps) and with enough for the SIMD lanes."""
    env_id, limit, kw = EQUIV_CASES[case]
    lim = {} if limit is None else {"max_episode_steps": limit}
    vec = gym.make_vec(env_id, num_envs=n, autoreset_mode=mode, **lim, **kw)
    ref = sync_env(env_id, n, mode, **lim, **kw)
    n_term, n_trunc = run_against(
        vec,
        ref,
        EQUIV_SIZES[n],
        123,
        np.random.default_rng(7),
        disabled=mode == AutoresetMode.DISABLED,
        masked_every=97,
    )
    if env_id == CARTPOLE or "speed" in case:
        assert n_term >= 10, n_term
    if limit is not None:
        assert n_trunc >= 10, n_trunc


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_make_vec_time_limit_matches_gymnasium_make(env_id):
    """make_vec(id, max_episode_steps=K) equals make_vec(..., vectorization_mode="sync"), i.e. gymnasium.make(id,
    max_episode_steps=K), incl. fall penalties."""
    n, limit = 4, 50
    kw = dict(max_episode_steps=limit, disturbance=OU)
    if env_id == PENDULUM:
        kw.update(FAST_PENDULUM)  # so the pendulum terminates too (and pays the fall penalty)
    vec = gym.make_vec(env_id, num_envs=n, **kw)
    ref = gym.make_vec(env_id, num_envs=n, vectorization_mode="sync", **kw)
    assert isinstance(ref, SyncVectorEnv)
    n_term, _ = run_against(vec, ref, 1000, 5, np.random.default_rng(2))
    assert n_term > 0


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_check_environments_match_single_env(env_id):
    """A 1-env vector (Disabled, masked resets) passes gymnasium's check_environments_match against
    gymnasium.make(id)."""
    kw = dict(disturbance=OU, param_ranges=RANGES[env_id])
    env_a = OneEnvAdapter(env_id, **kw)
    env_b = gym.make(env_id, **kw)
    steps = 2500 if env_id == PENDULUM else 3000  # pendulum: truncations at 1000; cart-pole: many falls
    check_environments_match(env_a, env_b, num_steps=steps, seed=17)
    # exact (the check above compares arrays with a tolerance): a replay with fresh envs
    env_a, env_b = OneEnvAdapter(env_id, **kw), gym.make(env_id, **kw)
    env_a.action_space.seed(3)
    assert_same(env_a.reset(seed=4), env_b.reset(seed=4), "reset")
    for k in range(1200):
        act = env_a.action_space.sample()
        ra, rb = env_a.step(act), env_b.step(act)
        assert_same(ra[:4], rb[:4], f"step {k}")
        assert_same(ra[4], rb[4], f"step {k} info")
        if ra[2] or ra[3]:
            assert_same(env_a.reset(), env_b.reset(), f"reset after {k}")


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_adapted_vector_env_passes_env_checkers(env_id):
    """The 1-env adapter passes gymnasium's and SB3's check_env without warnings (seeded masked resets are
    deterministic)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(OneEnvAdapter(env_id), skip_render_check=True)
        sb3_check_env(OneEnvAdapter(env_id))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sub_env_equals_single_env_with_seed_plus_i(env_id):
    """Sub-env i equals gymnasium.make(id) reset with seed + i, step for step, through NextStep autoresets."""
    n, kw = 3, dict(disturbance=OU, param_ranges=RANGES[env_id], **(FAST_PENDULUM if env_id == PENDULUM else {}))
    vec = gym.make_vec(env_id, num_envs=n, max_episode_steps=60, horizon_steps=60, **kw)
    singles = [gym.make(env_id, max_episode_steps=60, horizon_steps=60, **kw) for _ in range(n)]
    obs, _ = vec.reset(seed=40)
    for i, e in enumerate(singles):
        o, _ = e.reset(seed=40 + i)
        assert_same(obs[i], o, f"reset {i}")
        assert vec.true_params(i) == e.unwrapped.true_params
    rng = np.random.default_rng(0)
    pending = [False] * n
    ends = 0
    for k in range(500):
        a = random_actions(rng, n)
        obs, rew, term, trunc, _ = vec.step(a)
        for i, e in enumerate(singles):
            if pending[i]:
                o, _ = e.reset()
                r, te, tr = 0.0, False, False
                pending[i] = False
            else:
                o, r, te, tr, _ = e.step(a[i])
                pending[i] = te or tr
                ends += te or tr
            assert_same(obs[i], o, f"step {k} env {i}")
            assert rew[i] == r and term[i] == te and trunc[i] == tr, (k, i)
            assert vec.true_params(i) == e.unwrapped.true_params
            assert np.array_equal(vec.states[i], e.unwrapped.state)
    assert ends >= n


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_gymnasium_vector_wrappers_match_sync(mode):
    """Gymnasium's vector wrappers (ClipAction, NormalizeReward, RecordEpisodeStatistics, DictInfoToList) act as on
    SyncVectorEnv."""
    from gymnasium.wrappers import vector as vw

    def wrap(env):
        return vw.DictInfoToList(vw.RecordEpisodeStatistics(vw.NormalizeReward(vw.ClipAction(env))))

    def strip_wall_time(out):
        for info in out[4]:
            if "episode" in info:
                info["episode"].pop("t")
        return out

    vec = wrap(gym.make_vec(CARTPOLE, num_envs=3, autoreset_mode=mode, disturbance=OU))
    ref = wrap(sync_env(CARTPOLE, 3, mode, disturbance=OU))
    assert_same(vec.reset(seed=0), ref.reset(seed=0))
    rng = np.random.default_rng(0)
    episodes = 0
    for k in range(500):
        a = rng.uniform(-2, 2, (3, 1)).astype(np.float32)
        out = strip_wall_time(vec.step(a))
        assert_same(out, strip_wall_time(ref.step(a)), f"step {k}")
        episodes += sum("episode" in info for info in out[4])
    assert episodes >= 10


# -- autoreset modes ----------------------------------------------------------------
def _step_until_done(vec, rng, max_steps=500):
    for _ in range(max_steps):
        out = vec.step(random_actions(rng, vec.num_envs))
        if (out[2] | out[3]).any():
            return out
    raise AssertionError("no episode ended")


def test_next_step_autoreset_semantics():
    """NextStep: the step after done returns the reset obs with reward 0, flags False, t=u=0, and ignores the action."""
    vec = gym.make_vec(CARTPOLE, num_envs=6, autoreset_mode="NextStep", disturbance=OU)
    vec.reset(seed=2)
    rng = np.random.default_rng(1)
    _, _, term, trunc, _ = _step_until_done(vec, rng)
    done = term | trunc
    twin = copy.deepcopy(vec)
    manual = copy.deepcopy(vec)
    a = random_actions(rng, 6)
    b = a.copy()
    b[done] = -a[done] + 0.5  # different actions for the resetting sub-envs only
    obs, rew, term2, trunc2, info = vec.step(a)
    obs_b, rew_b, *_ = twin.step(b)
    assert np.array_equal(obs, obs_b) and np.array_equal(rew, rew_b), "a NextStep autoreset must ignore the action"
    assert np.all(rew[done] == 0.0) and not term2[done].any() and not trunc2[done].any()
    assert np.all(info["t"][done] == 0.0) and np.all(info["u"][done] == 0.0)
    assert np.all(info["t"][~done] > 0.0)
    assert np.array_equal(obs[done], vec.states[done].astype(np.float32))
    assert "final_obs" not in info
    # a manual masked reset clears the pending autoreset: the next step is a real step
    manual.reset(options={"reset_mask": done.copy()})
    _, rew_m, _, _, info_m = manual.step(a)
    assert np.all(info_m["t"][done] == 0.01) and np.all(rew_m[done] != 0.0)


def test_same_step_autoreset_semantics():
    """SameStep: the done step returns the reset obs; final_obs/final_info (masked by _final_obs) hold the terminal
    step."""
    n = 6
    vec = gym.make_vec(CARTPOLE, num_envs=n, autoreset_mode="SameStep", disturbance=OU)
    vec.reset(seed=2)
    rng = np.random.default_rng(1)
    saw_final = False
    for _ in range(300):
        obs, rew, term, trunc, info = vec.step(random_actions(rng, n))
        done = term | trunc
        if not done.any():
            assert "final_obs" not in info and "final_info" not in info
            continue
        saw_final = True
        assert np.array_equal(info["_final_obs"], done) and np.array_equal(info["_final_info"], done)
        fo = info["final_obs"]
        assert fo.dtype == object and fo.shape == (n,)
        for i in range(n):
            if done[i]:
                assert fo[i].dtype == np.float32 and fo[i].shape == (4,)
                assert not np.array_equal(fo[i], obs[i])
                assert info["final_info"]["t"][i] > 0.0 and info["t"][i] == 0.0
                assert np.array_equal(obs[i], vec.states[i].astype(np.float32))
            else:
                assert fo[i] is None
                assert info["t"][i] > 0.0
        fi = info["final_info"]
        for key in ("t", "u", "d", "x_ref", "diverged"):
            assert np.array_equal(fi[f"_{key}"], done)
        assert np.all(rew[done] != 0.0)  # the terminal step's reward, not the reset's 0
    assert saw_final


def test_disabled_mode_requires_masked_reset():
    """Disabled: stepping a finished sub-env raises ValueError (nothing moves); reset_mask resets only masked
    sub-envs."""
    n = 4
    vec = gym.make_vec(CARTPOLE, num_envs=n, autoreset_mode=AutoresetMode.DISABLED, disturbance=OU)
    vec.reset(seed=9)
    rng = np.random.default_rng(4)
    obs, _, term, trunc, _ = _step_until_done(vec, rng)
    done = term | trunc
    states = vec.states.copy()
    with pytest.raises(ValueError, match=rf"sub-env {int(np.flatnonzero(done)[0])}\b"):
        vec.step(np.zeros((n, 1)))
    assert np.array_equal(vec.states, states), "a refused step must not move any sub-env"
    obs2, info = vec.reset(options={"reset_mask": done.copy()})
    assert np.array_equal(obs2[~done], obs[~done]), "unmasked sub-envs keep their observation"
    assert np.array_equal(vec.states[~done], states[~done]), "unmasked sub-envs keep their state"
    assert not np.array_equal(vec.states[done], states[done])
    assert np.array_equal(info["_t"], done) and np.all(info["t"][done] == 0.0)
    vec.step(np.zeros((n, 1)))  # usable again
    # the unmasked sub-envs continued their episode (their clock did not restart)
    _obs3, _, _, _, info3 = vec.step(np.zeros((n, 1)))
    assert np.all(info3["t"][~done] > info3["t"][done])


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_max_episode_steps_truncation_in_batch(mode):
    """make_vec(..., max_episode_steps=7) truncates every sub-env at exactly 7 steps (then autoresets per mode)."""
    n = 3
    vec = gym.make_vec(PENDULUM, num_envs=n, autoreset_mode=mode, max_episode_steps=7)
    vec.reset(seed=0)
    truncs = []
    for k in range(1, 25):
        _, _, term, trunc, _info = vec.step(np.zeros((n, 1)))
        assert not term.any()
        truncs.append(k if trunc.all() else None if not trunc.any() else -1)
        if mode == AutoresetMode.DISABLED and trunc.any():
            vec.reset(options={"reset_mask": trunc.copy()})
    got = [k for k in truncs if k is not None]
    expected = [7, 15, 23] if mode == AutoresetMode.NEXT_STEP else [7, 14, 21]
    assert got == expected


def test_no_time_limit_with_minus_one():
    """max_episode_steps=-1 removes the time limit: no truncation past the registered 1000 steps."""
    vec = gym.make_vec(PENDULUM, num_envs=2, max_episode_steps=-1)
    vec.reset(seed=0)
    for _ in range(TIME_LIMIT[PENDULUM] + 200):
        _, _, term, trunc, info = vec.step(np.zeros((2, 1)))
        assert not trunc.any() and not term.any()
    assert np.allclose(info["t"], (TIME_LIMIT[PENDULUM] + 200) * 0.01)
    default = gym.make_vec(PENDULUM, num_envs=1)
    default.reset(seed=0)
    flags = [default.step(np.zeros((1, 1)))[3][0] for _ in range(TIME_LIMIT[PENDULUM])]
    assert flags[-1] and not any(flags[:-1]), "the registered limit applies by default"


@pytest.mark.parametrize("bad", [0, -2])
def test_bad_max_episode_steps(bad):
    """max_episode_steps of 0 or < -1 is a ValueError."""
    with pytest.raises(ValueError, match="max_episode_steps"):
        gym.make_vec(PENDULUM, num_envs=2, max_episode_steps=bad)


# -- seeds ----------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_seed_forms(env_id):
    """int seed -> seed + i; list of seeds (None entries continue their stream); seed None gives distinct sub-envs."""
    n = 3
    vec = gym.make_vec(env_id, num_envs=n)
    obs, _ = vec.reset(seed=10)
    singles = [gym.make(env_id) for _ in range(n)]
    for i, e in enumerate(singles):
        assert_same(obs[i], e.reset(seed=10 + i)[0])
    obs, _ = vec.reset(seed=[5, None, 99])
    assert_same(obs[0], singles[0].reset(seed=5)[0])
    assert_same(obs[1], singles[1].reset()[0])  # None: the stream seeded with 11 continues
    assert_same(obs[2], singles[2].reset(seed=99)[0])
    obs, _ = vec.reset()
    for i, e in enumerate(singles):
        assert_same(obs[i], e.reset()[0])
    with pytest.raises(ValueError):
        vec.reset(seed=[1, 2])
    a, _ = gym.make_vec(env_id, num_envs=n).reset()
    b, _ = gym.make_vec(env_id, num_envs=n).reset()
    assert not np.array_equal(a, b), "unseeded vector envs must draw fresh seeds"
    assert len({row.tobytes() for row in a}) == n, "unseeded sub-envs must differ from each other"


def test_masked_reset_with_seed_seeds_only_masked():
    """reset(seed=s, options={"reset_mask": m}) seeds masked sub-envs with s + i, as SyncVectorEnv does."""
    n = 4
    vec = gym.make_vec(CARTPOLE, num_envs=n, autoreset_mode="Disabled")
    ref = sync_env(CARTPOLE, n, "Disabled")
    assert_same(vec.reset(seed=1), ref.reset(seed=1))
    mask = np.array([False, True, False, True])
    assert_same(
        vec.reset(seed=50, options={"reset_mask": mask.copy()}), ref.reset(seed=50, options={"reset_mask": mask.copy()})
    )
    rng = np.random.default_rng(0)
    for k in range(50):
        a = random_actions(rng, n) * 0.1
        out_v, out_r = vec.step(a), ref.step(a)
        assert_same(out_v, out_r, f"step {k}")
        if (out_r[2] | out_r[3]).any():
            break


def test_core_seeds_match_gymnasiums_generator():
    """The core derives a seed's RNG seed as Gymnasium's np_random does, bit for bit: many
    small seeds, seeds around 2**32 and 2**64, and beyond 64 bits (the Python path)."""
    from oasmc_gym import _core
    from oasmc_gym.vector import rust_seed, rust_seeds

    small = np.arange(0, 5000, dtype=np.uint64)
    assert [int(v) for v in _core.gymnasium_core_seeds(small)] == [rust_seed(int(s)) for s in small]
    edges = [2**32 - 1, 2**32, 2**32 + 1, 2**48 + 12345, 2**63 - 1, 2**63, 2**64 - 2, 2**64 - 1]
    assert [int(v) for v in rust_seeds(edges)] == [rust_seed(s) for s in edges]
    assert [int(v) for v in rust_seeds([2**64, 2**70 + 3])] == [rust_seed(2**64), rust_seed(2**70 + 3)]


def test_large_batch_built_in_one_call_equals_single_envs():
    """N = 65536 sub-envs sharing one configuration are built from one env in one call;
    a sample of them (first, last, random) equals single envs seeded seed + i, over resets,
    steps and an autoreset."""
    n = 65536
    vec = gym.make_vec(CARTPOLE, num_envs=n)
    obs, _ = vec.reset(seed=123)
    sample = [0, 1, 7, 8, 4095, 40000, n - 2, n - 1]
    singles = {i: gym.make(CARTPOLE) for i in sample}
    for i, e in singles.items():
        assert_same(obs[i], e.reset(seed=123 + i)[0], f"reset[{i}]")
    rng = np.random.default_rng(0)
    ended = {i: False for i in sample}
    autoresets = 0
    for k in range(60):
        a = random_actions(rng, n)
        o, r, term, trunc, _ = vec.step(a)
        for i, e in singles.items():
            if ended[i]:  # NextStep: this step was the reset
                want = e.reset()[0]
                assert_same(o[i], want, f"autoreset[{i}] step {k}")
                ended[i] = False
                autoresets += 1
                continue
            wo, wr, wt, wu, _ = e.step(a[i])
            assert_same((o[i], r[i], term[i], trunc[i]), (wo, wr, wt, wu), f"step {k} sub-env {i}")
            ended[i] = bool(wt or wu)
    assert autoresets > 0, "random actions drop the pole within 60 steps: the autoreset is compared too"
    # Seeds that would pass 2**64 for the last sub-envs take the per-seed Python path.
    small = gym.make_vec(CARTPOLE, num_envs=3)
    obs, _ = small.reset(seed=2**64 - 2)
    for i in range(3):
        assert_same(obs[i], gym.make(CARTPOLE).reset(seed=2**64 - 2 + i)[0])


# -- per-sub-env parameters and domain randomization -------------------------------------
@pytest.mark.parametrize(("n", "run"), [(4, 1), (64, 16)], ids=["n4-runs1", "n64-runs16"])
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_per_env_kwargs_match_single_envs(mode, n, run):
    """per_env_kwargs (mass, disturbance phase, actuator limit per sub-env): sub-env i equals a single env built
    with those kwargs, for sub-envs that each have their own and for runs of 16 that share one (SIMD lanes)."""
    per = [
        {"m": 0.5 + 0.25 * b, "disturbance": {"kind": "sine", "amplitude": 3.0, "frequency": 2.0, "phase": 0.7 * b}}
        for b in (i // run for i in range(n))
    ]
    for i in range(3 * run, 4 * run):
        per[i]["max_torque"] = 5.0
    kw = dict(max_episode_steps=80, b=1.0)
    vec = gym.make_vec(PENDULUM, num_envs=n, autoreset_mode=mode, per_env_kwargs=per, **kw)
    ref = sync_env(PENDULUM, n, mode, per_env_kwargs=per, **kw)
    _, n_trunc = run_against(vec, ref, 400 if n == 4 else 170, 3, np.random.default_rng(5))
    assert n_trunc >= n
    for i in range(n):
        assert vec.true_params(i)["m"] == per[i]["m"]


def test_per_env_kwargs_cartpole_plant_and_disturbance():
    """Cart-pole per_env_kwargs (pole mass, model, disturbance) equal the matching single envs through falls."""
    n = 3
    per = [{"m": 0.1}, {"m": 0.2, "model": "point_mass"}, {"m": 0.15, "disturbance": OU}]
    vec = gym.make_vec(CARTPOLE, num_envs=n, autoreset_mode="SameStep", per_env_kwargs=per)
    ref = sync_env(CARTPOLE, n, "SameStep", per_env_kwargs=per)
    n_term, _ = run_against(vec, ref, 600, 8, np.random.default_rng(6))
    assert n_term >= n


@pytest.mark.parametrize(
    "env_id, change",
    [(PENDULUM, {"max_speed": 10.0}), (CARTPOLE, {"x_threshold": 3.0}), (CARTPOLE, {"theta_threshold": 1.0})],
)
def test_per_env_kwargs_changing_observation_bounds_rejected(env_id, change):
    """per_env_kwargs that change the observation bounds are a ValueError (sub-envs share one space)."""
    with pytest.raises(ValueError, match=r"per_env_kwargs\[1\]"):
        gym.make_vec(env_id, num_envs=3, per_env_kwargs=[{}, change, {}])


@pytest.mark.parametrize("per", [[{}], [{}, {}, {}], {"m": 1.0}, []])
def test_per_env_kwargs_wrong_length_rejected(per):
    """per_env_kwargs must be a list of exactly num_envs dicts: anything else is a ValueError."""
    with pytest.raises(ValueError, match="per_env_kwargs"):
        gym.make_vec(PENDULUM, num_envs=2, per_env_kwargs=per)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_param_ranges_randomize_across_batch(env_id):
    """param_ranges: true_params(i) differ across sub-envs, lie in the ranges, are redrawn on autoreset; nominal
    stays."""
    n = 8
    ranges = RANGES[env_id]
    vec = gym.make_vec(env_id, num_envs=n, param_ranges=ranges, max_episode_steps=5)
    vec.reset(seed=0)
    first = [vec.true_params(i) for i in range(n)]
    for name, (lo, hi) in ranges.items():
        vals = [p[name] for p in first]
        assert len(set(vals)) == n, f"{name} must differ across sub-envs: {vals}"
        assert all(lo <= v <= hi for v in vals)
    nominal = vec.single_env.nominal_params
    for p in first:
        for k in p:
            if k not in ranges:
                assert p[k] == nominal[k]
    for _ in range(6):  # truncation at 5, autoreset at 6
        vec.step(np.zeros((n, 1)))
    again = [vec.true_params(i) for i in range(n)]
    assert all(a != b for a, b in zip(first, again, strict=True)), "a new episode draws new parameters"
    with pytest.raises((ValueError, IndexError)):
        vec.true_params(n)


# -- threads -----------------------------------------------------------------------------
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_threads_bit_identical(mode):
    """num_threads=2 and 3 give bit-identical results to 1 thread for N=257 over 300 steps with autoresets."""
    kw = dict(disturbance=OU, param_ranges=RANGES[CARTPOLE], max_episode_steps=40, autoreset_mode=mode)
    base = run_record(gym.make_vec(CARTPOLE, num_envs=257, num_threads=1, **kw), 300, seed=3)
    ends = sum(int((r[2] | r[3]).sum()) for r in base[1:])
    assert ends > 257
    for threads in (2, 3):
        vec = gym.make_vec(CARTPOLE, num_envs=257, num_threads=threads, **kw)
        assert vec.num_threads == threads
        assert_same(run_record(vec, 300, seed=3), base, f"{threads} threads")


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_bad_num_threads(bad):
    """num_threads must be an integer >= 1."""
    with pytest.raises(ValueError, match="num_threads"):
        gym.make_vec(PENDULUM, num_envs=2, num_threads=bad)


# -- reset options and bad input ------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_state_option_sets_exact_initial_states(env_id):
    """options={"state": (N, obs_dim)} sets exact states, as a single env's reset(options={"state": x}) does."""
    n = 3
    rng = np.random.default_rng(0)
    dim = DIM[env_id]
    states = rng.uniform(-0.2, 0.2, (n, dim))
    vec = gym.make_vec(env_id, num_envs=n)
    obs, info = vec.reset(seed=1, options={"state": states})
    assert np.array_equal(vec.states, states)
    assert_same(obs, states.astype(np.float32))
    assert np.all(info["t"] == 0.0)
    singles = [gym.make(env_id) for _ in range(n)]
    for i, e in enumerate(singles):
        o, _ = e.reset(seed=1 + i, options={"state": states[i]})
        assert_same(obs[i], o)
    a = np.full((n, 1), 0.3, dtype=np.float32)
    obs, rew, *_ = vec.step(a)
    for i, e in enumerate(singles):
        o, r, *_ = e.step(a[i])
        assert_same(obs[i], o)
        assert rew[i] == r
    # with a mask only masked rows are used
    before = vec.states.copy()
    mask = np.array([True, False, True])
    new = rng.uniform(-0.1, 0.1, (n, dim))
    vec.reset(options={"state": new, "reset_mask": mask})
    assert np.array_equal(vec.states[mask], new[mask])
    assert np.array_equal(vec.states[~mask], before[~mask])


@pytest.mark.parametrize(
    "options",
    [
        {"state": np.zeros(3)},
        {"state": np.zeros((3, 5))},
        {"state": np.zeros((2, 2))},
        {"state": np.zeros((4, 2))},
        {"state": 0.0},
        {"state": np.zeros((1, 3, 2))},
        {"bogus": 1},
        {"low": 0.0},
        {"reset_mask": np.ones(3, dtype=int)},
        {"reset_mask": np.ones(2, dtype=bool)},
        {"reset_mask": np.zeros(3, dtype=bool)},
        {"reset_mask": [True, True, True]},
    ],
    ids=lambda o: repr(o)[:40],
)
def test_bad_reset_options(options):
    """Wrong-shape states, unknown options and malformed reset masks are ValueErrors; the env stays usable."""
    vec = gym.make_vec(PENDULUM, num_envs=3)
    vec.reset(seed=0)
    states = vec.states.copy()
    with pytest.raises(ValueError):
        vec.reset(options=options)
    assert np.array_equal(vec.states, states)
    vec.step(np.zeros((3, 1)))


def test_non_finite_state_option_leaves_batch_untouched():
    """A non-finite row in options["state"] is a ValueError that resets no sub-env (like the single env, which stays
    put)."""
    vec = gym.make_vec(PENDULUM, num_envs=3)
    vec.reset(seed=0)
    vec.step(np.full((3, 1), 0.5))
    t = vec.step(np.zeros((3, 1)))[4]["t"].copy()
    states = vec.states.copy()
    bad = np.array([[0.1, 0.2], [np.nan, 0.0], [0.3, 0.4]])
    with pytest.raises(ValueError):
        vec.reset(options={"state": bad})
    assert np.array_equal(vec.states, states), f"a failed reset changed the states:\n{states}\n->\n{vec.states}"
    info = vec.step(np.zeros((3, 1)))[4]
    assert np.allclose(info["t"], t + 0.01), f"a failed reset restarted episodes: t {t} -> {info['t']}"


@pytest.mark.parametrize(
    "actions", [np.zeros((2, 1)), np.zeros((3, 2)), np.zeros(()), np.zeros((1, 3, 1)), np.zeros(4)], ids=str
)
def test_wrong_action_shape_rejected(actions):
    """Actions must be (N, 1) or (N,): other shapes are ValueErrors and nothing moves."""
    vec = gym.make_vec(CARTPOLE, num_envs=3)
    vec.reset(seed=0)
    states = vec.states.copy()
    with pytest.raises(ValueError):
        vec.step(actions)
    assert np.array_equal(vec.states, states)
    vec.step(np.zeros(3))  # (N,) accepted


@pytest.mark.parametrize(
    "layout",
    ["float32 (N,)", "float64 (N, 1)", "strided view", "reversed view", "fortran", "int", "float16", "list"],
)
def test_action_layouts_and_dtypes(layout):
    """Non-contiguous views, other numeric dtypes and lists step exactly like the contiguous float64 actions."""
    n = 5
    base = np.random.default_rng(1).uniform(-1.2, 1.2, (n, 3)).astype(np.float32)
    col = base[:, 1:2]
    ref_acts = np.ascontiguousarray(col, dtype=np.float64)
    acts = {
        "float32 (N,)": np.ascontiguousarray(col[:, 0]),
        "float64 (N, 1)": ref_acts.copy(),
        "strided view": col,
        "reversed view": base[::-1, 1:2],
        "fortran": np.asfortranarray(base)[:, 1:2],
        "int": np.array([[1], [-1], [0], [2], [-3]]),
        "float16": col.astype(np.float16),
        "list": col.tolist(),
    }[layout]
    if layout == "reversed view":
        ref_acts = np.ascontiguousarray(base[::-1, 1:2], dtype=np.float64)
    if layout == "int":
        ref_acts = np.array([[1.0], [-1.0], [0.0], [2.0], [-3.0]])
    if layout == "float16":
        ref_acts = col.astype(np.float16).astype(np.float64)
    vec = gym.make_vec(CARTPOLE, num_envs=n)
    vec.reset(seed=0)
    twin = copy.deepcopy(vec)
    for k in range(3):
        assert_same(vec.step(acts), twin.step(ref_acts), f"step {k}")


def test_bool_actions_rejected_like_single_env():
    """A bool action array is refused (the single env raises TypeError for it) instead of being read as full force."""
    single = gym.make(CARTPOLE)
    single.reset(seed=0)
    with pytest.raises(TypeError):
        single.step(np.ones(1, dtype=bool))
    vec = gym.make_vec(CARTPOLE, num_envs=3)
    vec.reset(seed=0)
    states = vec.states.copy()
    with pytest.raises((TypeError, ValueError)):
        vec.step(np.ones((3, 1), dtype=bool))
    assert np.array_equal(vec.states, states)


def test_step_outputs_are_fresh_arrays():
    """Arrays returned by step/reset are not reused buffers: later steps never change earlier results."""
    vec = gym.make_vec(CARTPOLE, num_envs=4, autoreset_mode="SameStep", max_episode_steps=5, num_threads=2)
    first_reset = vec.reset(seed=0)
    saved = copy.deepcopy(first_reset)
    outs, copies = [], []
    rng = np.random.default_rng(0)
    for _ in range(12):
        out = vec.step(random_actions(rng, 4))
        outs.append(out)
        copies.append(copy.deepcopy(out))
    vec.reset()
    assert_same(first_reset, saved, "reset output")
    for k, (out, cp) in enumerate(zip(outs, copies, strict=True)):
        assert_same(out, cp, f"step {k} output changed later")
    assert len({id(o[0]) for o in outs}) == len(outs)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_rejected_with_index(bad):
    """A NaN/inf action is a ValueError naming the sub-env index; nothing moves and the env continues identically."""
    vec = gym.make_vec(CARTPOLE, num_envs=4, disturbance=OU)
    vec.reset(seed=0)
    twin = copy.deepcopy(vec)
    acts = np.zeros((4, 1))
    acts[2, 0] = bad
    with pytest.raises(ValueError) as exc:
        vec.step(acts)
    assert re.search(r"actions\[2\]|sub-env 2\b|index 2\b", str(exc.value)), str(exc.value)
    rng = np.random.default_rng(0)
    for k in range(100):
        a = random_actions(rng, 4)
        assert_same(vec.step(a), twin.step(a), f"step {k} after the refused step")


@pytest.mark.parametrize("bad", [0, -3, 2.0, True, None])
def test_bad_num_envs(bad):
    """num_envs=0 (or a non-integer) is a ValueError."""
    with pytest.raises(ValueError, match="num_envs"):
        OasmcPendulumVectorEnv(bad)
    if bad == 0:
        with pytest.raises(ValueError, match="num_envs"):
            gym.make_vec(CARTPOLE, num_envs=0)


@pytest.mark.parametrize("bad", ["bogus", "nextstep", "", 3])
def test_bad_autoreset_mode(bad):
    """An unknown autoreset_mode is a ValueError listing the valid ones."""
    with pytest.raises(ValueError, match="autoreset_mode"):
        gym.make_vec(CARTPOLE, num_envs=2, autoreset_mode=bad)


# -- pickling ------------------------------------------------------------------------------
@pytest.mark.parametrize("disturbance", ["ou", "random_sine"])
@pytest.mark.parametrize("mode", list(AutoresetMode))
@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
def test_pickle_and_deepcopy_mid_episode(how, mode, disturbance):
    """A pickled / deep-copied vector env (mid-episode, with autoresets pending) continues identically, threads kept."""
    n = 5
    d = {"ou": OU, "random_sine": RANDOM_SINE[CARTPOLE]}[disturbance]
    kw = dict(disturbance=d, param_ranges=RANGES[CARTPOLE], max_episode_steps=30, autoreset_mode=mode, num_threads=2)
    vec = gym.make_vec(CARTPOLE, num_envs=n, **kw)
    vec.reset(seed=0)
    rng = np.random.default_rng(0)
    last = _step_until_done(vec, rng)  # some sub-envs just finished: NextStep resets them on the next step
    if mode == AutoresetMode.DISABLED:
        vec.reset(options={"reset_mask": last[2] | last[3]})
        last = None
    clone = pickle.loads(pickle.dumps(vec)) if how == "pickle" else copy.deepcopy(vec)
    assert type(clone) is type(vec) and clone.num_threads == 2 and clone.num_envs == n
    assert clone.metadata["autoreset_mode"] is mode
    assert np.array_equal(clone.states, vec.states)
    assert all(clone.true_params(i) == vec.true_params(i) for i in range(n))
    for k in range(200):
        a = random_actions(rng, n)
        out, out_c = vec.step(a), clone.step(a)
        assert_same(out, out_c, f"step {k}")
        if mode == AutoresetMode.DISABLED and (out[2] | out[3]).any():
            m = out[2] | out[3]
            assert_same(vec.reset(options={"reset_mask": m}), clone.reset(options={"reset_mask": m}))
    # unseeded resets continue the same RNG streams too
    assert_same(vec.reset(), clone.reset())


# -- batched controllers ----------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_batched_oasmc_equals_separate_controllers(env_id):
    """OASMC.predict on (N, obs_dim) equals N separate controllers on N single envs, bit for bit, in closed loop with
    autoresets."""
    n, steps = 4, 300
    kw = dict(disturbance=OU, max_episode_steps=70, horizon_steps=70)
    vec = gym.make_vec(env_id, num_envs=n, autoreset_mode="SameStep", **kw)
    singles = [gym.make(env_id, **kw) for _ in range(n)]
    ctrl = OASMC.from_env(vec.single_env)
    ctrls = [OASMC.from_env(e) for e in singles]
    obs, _ = vec.reset(seed=21)
    obs_s = [e.reset(seed=21 + i)[0] for i, e in enumerate(singles)]
    starts = np.ones(n, dtype=bool)
    ends = 0
    for k in range(steps):
        acts, _ = ctrl.predict(obs, episode_start=starts)
        assert acts.shape == (n, 1) and acts.dtype == np.float32
        for i in range(n):
            a_i, _ = ctrls[i].predict(obs_s[i], episode_start=np.array([starts[i]]))
            assert_same(acts[i], a_i, f"step {k} action {i}")
        obs, rew, term, trunc, _ = vec.step(acts)
        starts = term | trunc
        ends += int(starts.sum())
        for i, e in enumerate(singles):
            o, r, te, tr, _ = e.step(acts[i])
            assert rew[i] == r and term[i] == te and trunc[i] == tr, (k, i)
            obs_s[i] = e.reset()[0] if te or tr else o
            assert_same(obs[i], obs_s[i], f"step {k} obs {i}")
    assert ends >= n
    state = ctrl.adaptive_state
    for i in range(n):
        single_state = ctrls[i].adaptive_state
        for key in state:
            assert np.asarray(state[key])[i] == np.asarray(single_state[key])[0], (key, i)


# -- stable-baselines3 ------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_ppo_learns(env_id):
    """oasmc_gym.sb3.make_vec_env gives a VecEnv that PPO (n_steps=64, batch 64, 1 epoch) learns on for 512 steps."""
    venv = osb3.make_vec_env(env_id, n_envs=4, seed=0)
    assert isinstance(venv, VecEnv) and isinstance(venv, VecMonitor)
    assert venv.num_envs == 4
    assert venv.observation_space == gym.make(env_id).observation_space
    assert venv.action_space == gym.make(env_id).action_space
    model = sb3.PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(512)
    assert model.num_timesteps == 512
    venv.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_terminal_observation_matches_sync_vector_env(env_id):
    """SB3 VecEnv: obs/rewards/dones, infos['terminal_observation'] and 'TimeLimit.truncated' match SyncVectorEnv
    (SameStep)."""
    n = 3
    kw = dict(disturbance=OU, horizon_steps=25)
    if env_id == PENDULUM:
        kw.update(FAST_PENDULUM)
    venv = osb3.make_vec_env(env_id, n_envs=n, seed=0, env_kwargs=kw, max_episode_steps=25, monitor=False)
    ref = sync_env(env_id, n, AutoresetMode.SAME_STEP, max_episode_steps=25, **kw)
    obs_r, _ = ref.reset(seed=0)
    assert_same(venv.reset(), obs_r, "reset")
    rng = np.random.default_rng(0)
    n_term = n_trunc = 0
    for k in range(600):
        a = random_actions(rng, n)
        obs, rew, dones, infos = venv.step(a)
        obs_r, rew_r, term, trunc, info_r = ref.step(a)
        assert_same(obs, obs_r, f"step {k} obs")
        assert_same(rew, rew_r.astype(np.float32), f"step {k} rewards")
        assert_same(dones, term | trunc, f"step {k} dones")
        assert isinstance(infos, list) and len(infos) == n
        for i in range(n):
            if dones[i]:
                assert info_r["t"][i] == 0.0  # the returned obs is the reset one
                assert_same(infos[i]["terminal_observation"], info_r["final_obs"][i], f"step {k} terminal obs {i}")
                assert infos[i]["TimeLimit.truncated"] is bool(trunc[i] and not term[i])
                n_term += bool(term[i])
                n_trunc += bool(trunc[i] and not term[i])
            else:
                assert "terminal_observation" not in infos[i]
                assert not infos[i].get("TimeLimit.truncated", False)
    assert n_term > 0 and n_trunc > 0


def test_sb3_seed_reproduces():
    """venv.seed(s) then reset() reproduces the same trajectory; seeds are s + i like the vector env's."""
    venv = osb3.make_vec_env(CARTPOLE, n_envs=3, monitor=False)
    assert list(venv.seed(5)) == [5, 6, 7]
    first = [venv.reset()]
    acts = np.random.default_rng(0).uniform(-1, 1, (100, 3, 1)).astype(np.float32)
    first += [venv.step(a)[:3] for a in acts]
    venv.seed(5)
    second = [venv.reset()] + [venv.step(a)[:3] for a in acts]
    assert_same(first, second)
    vec_obs, _ = gym.make_vec(CARTPOLE, num_envs=3).reset(seed=5)
    assert_same(first[0], vec_obs)
    # a reset without a new seed continues the streams (differs from the seeded start)
    assert not np.array_equal(venv.reset(), first[0])


def test_sb3_vec_normalize_wraps():
    """VecNormalize wraps the SB3 VecEnv: normalized finite obs, running stats updated, PPO runs on it."""
    venv = VecNormalize(osb3.make_vec_env(PENDULUM, n_envs=4, seed=0))
    obs = venv.reset()
    assert obs.shape == (4, 2) and np.all(np.isfinite(obs))
    rng = np.random.default_rng(0)
    for _ in range(50):
        obs, rew, _dones, _infos = venv.step(rng.uniform(-1, 1, (4, 1)))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
    assert venv.obs_rms.count > 50
    assert not np.array_equal(venv.get_original_obs(), obs)
    model = sb3.PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256)


def test_sb3_ids_and_errors():
    """'oasmc_gym:'-prefixed ids are accepted; an unknown id is a ValueError; a non-SameStep vector is refused."""
    for env_id in ENV_IDS:
        venv = osb3.make_vec_env(f"oasmc_gym:{env_id}", n_envs=2, seed=0)
        assert venv.reset().shape == (2, DIM[env_id])
    for bad in ("CartPole-v1", "oasmc_gym:Nope-v0", "OasmcPendulum-v1"):
        with pytest.raises(ValueError, match="unknown env id"):
            osb3.make_vec_env(bad, n_envs=2)
    with pytest.raises(ValueError, match=r"SAME_STEP|SameStep"):
        osb3.OasmcSB3VecEnv(gym.make_vec(PENDULUM, num_envs=2))
    venv = osb3.make_vec_env(CARTPOLE, n_envs=2, monitor=False)
    assert venv.get_attr("dt") == [0.01, 0.01]
    assert venv.env_is_wrapped(gym.Wrapper) == [False, False]
