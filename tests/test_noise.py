"""Measurement noise (``obs_noise_std``): what the agent or controller observes, and what it leaves alone."""

from __future__ import annotations

import copy
import math
import pickle

import gymnasium as gym
import numpy as np
import pytest
from conftest import CARTPOLE, ENV_IDS, PENDULUM

import oasmc_gym  # noqa: F401  (registers the ids)
from oasmc_gym import rollout
from oasmc_gym.control import LQR, OASMC

STD = {PENDULUM: np.array([0.02, 0.1]), CARTPOLE: np.array([0.01, 0.05, 0.02, 0.05])}
WHITE = {"kind": "white_noise", "std": 0.5}


def run(
    env: gym.Env, actions: np.ndarray, seed: int, state: list[float] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(observations, true states, rewards, disturbances) under a fixed action sequence, up to the episode's end."""
    obs, info = env.reset(seed=seed, options=None if state is None else {"state": state})
    core = env.unwrapped
    o, x, r, d = [obs], [core.state.copy()], [], [info["d"]]
    for a in actions:
        obs, rew, term, trunc, info = env.step(np.array([a], dtype=np.float32))
        o.append(obs)
        x.append(core.state.copy())
        r.append(rew)
        d.append(info["d"])
        if term or trunc:
            break
    return np.array(o), np.array(x), np.array(r), np.array(d)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_noise_changes_only_the_observation(env_id):
    """Same seed and actions with and without noise: identical true states, rewards and (random) disturbances."""
    actions = np.random.default_rng(0).uniform(-0.05, 0.05, 300)
    kw = {"disturbance": WHITE, "max_episode_steps": 10_000}
    clean = run(gym.make(env_id, **kw), actions, seed=4)
    noisy = run(gym.make(env_id, obs_noise_std=STD[env_id], **kw), actions, seed=4)
    for a, b in zip(clean[1:], noisy[1:], strict=True):
        assert np.array_equal(a, b)
    # Without noise the observation is the (float32) state; with it, it is not.
    assert np.array_equal(clean[0], clean[1].astype(np.float32))
    assert not np.array_equal(noisy[0], clean[0])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_noise_statistics(env_id):
    """obs − state is zero-mean Gaussian with the given std per coordinate, white in time and uncorrelated across
    coordinates."""
    std = STD[env_id]
    # No gravity, no input, no disturbance, at rest at the origin: the state stays 0,
    # far from the observation bounds (no clipping) and the angle wrap.
    env = gym.make(env_id, obs_noise_std=std, disturbance=None, g=0.0, max_episode_steps=100_000)
    n = 20_000
    o, x, _, _ = run(env, np.zeros(n), seed=1, state=[0.0] * len(std))
    assert not x.any()
    e = o.astype(np.float64) - x
    assert e.shape == (n + 1, len(std))
    se = std / math.sqrt(n)
    assert np.all(np.abs(e.mean(axis=0)) < 5 * se)
    assert np.allclose(e.std(axis=0), std, rtol=0.03)
    z = e / std
    # Kurtosis of a Gaussian is 3 (a uniform's would be 1.8).
    assert np.allclose((z**4).mean(axis=0), 3.0, atol=0.25)
    corr = np.corrcoef(z.T)
    assert np.all(np.abs(corr - np.eye(len(std))) < 0.05)
    lag1 = [np.corrcoef(z[:-1, i], z[1:, i])[0, 1] for i in range(len(std))]
    assert np.all(np.abs(lag1) < 0.05)


def test_noise_only_on_coordinates_with_a_std():
    """A zero std leaves that coordinate exact (the float32 of the state)."""
    env = gym.make(CARTPOLE, obs_noise_std=[0.0, 0.0, 0.01, 0.0])
    o, x, _, _ = run(env, np.zeros(50), seed=2)
    for i in (0, 1, 3):
        assert np.array_equal(o[:, i], x[:, i].astype(np.float32))
    assert np.all(o[:, 2] != x[:, 2].astype(np.float32))


def test_scalar_std_broadcasts():
    a = gym.make(PENDULUM, obs_noise_std=0.05)
    b = gym.make(PENDULUM, obs_noise_std=[0.05, 0.05])
    assert np.array_equal(a.unwrapped.obs_noise_std, [0.05, 0.05])
    assert np.array_equal(run(a, np.zeros(20), 3)[0], run(b, np.zeros(20), 3)[0])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_noise_is_seeded(env_id):
    """The noise repeats with the seed and changes with it, from one and the same initial state."""
    env = gym.make(env_id, obs_noise_std=STD[env_id])
    x0 = [0.1] * len(STD[env_id])

    def noise(seed: int) -> np.ndarray:
        o, x, _, _ = run(env, np.zeros(100), seed=seed, state=x0)
        return o.astype(np.float64) - x

    a, b, c = noise(5), noise(5), noise(6)
    assert np.array_equal(a, b)
    assert not np.any(a == c)  # independent samples: no coordinate repeats


def test_noisy_pendulum_angle_stays_wrapped_and_in_bounds():
    """Near θ = ±π the noisy angle is wrapped into [−π, π) and clipped to the observation box."""
    env = gym.make(PENDULUM, obs_noise_std=[0.5, 0.1], disturbance=None, m=1.0, g=0.0, b=0.0)
    obs, _ = env.reset(seed=0, options={"state": [math.pi - 1e-3, 0.0]})
    seen = [obs]
    for _ in range(500):
        obs, *_ = env.step(np.zeros(1, dtype=np.float32))
        seen.append(obs)
    seen = np.array(seen)
    assert all(env.observation_space.contains(o) for o in seen)
    # Both sides of the wrap are observed.
    assert (seen[:, 0] > 2.5).any() and (seen[:, 0] < -2.5).any()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_pickle_and_deepcopy_continue_the_noise_stream(env_id):
    env = gym.make(env_id, obs_noise_std=STD[env_id]).unwrapped
    env.reset(seed=9)
    for _ in range(10):
        env.step(np.zeros(1, dtype=np.float32))
    for clone in (pickle.loads(pickle.dumps(env)), copy.deepcopy(env)):
        a = [env.step(np.zeros(1, dtype=np.float32))[0] for _ in range(20)]
        b = [clone.step(np.zeros(1, dtype=np.float32))[0] for _ in range(20)]
        assert np.array_equal(np.array(a), np.array(b))
        env.reset(seed=9)
        for _ in range(10):
            env.step(np.zeros(1, dtype=np.float32))


@pytest.mark.parametrize(
    "value, exc, match",
    [
        (-0.1, ValueError, r"obs_noise_std\[0\] = -0.1 is invalid: must be in \[0, obs_high\[0\]"),
        (float("nan"), ValueError, r"obs_noise_std\[0\] = NaN"),
        (float("inf"), ValueError, r"obs_noise_std\[0\] = inf"),
        (1e9, ValueError, r"must be in \[0, obs_high"),
        ([0.1, 0.1, 0.1], ValueError, r"obs_noise_std must be a number or have shape \(2,\)"),
        ("0.1", TypeError, r"obs_noise_std must be a number"),
    ],
)
def test_bad_noise_is_a_clear_error(value, exc, match):
    with pytest.raises(exc, match=match):
        gym.make(PENDULUM, obs_noise_std=value)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_controllers_see_the_noise_and_s_true_is_the_true_surface(env_id):
    """In a rollout the controller's s comes from the noisy observation; s_true is its surface at the true state."""
    env = gym.make(env_id, obs_noise_std=STD[env_id])
    ctrl = OASMC.from_env(env)
    tr = rollout(env, ctrl, steps=200, seed=3)
    expect = [ctrl.surface(t, x) for t, x in zip(tr.t[:-1], tr.x[:-1], strict=True)]
    assert np.array_equal(tr.s_true, expect)
    assert np.abs(tr.s - tr.s_true).max() > 1e-3  # the measurement noise reaches the controller
    clean = rollout(gym.make(env_id), OASMC.from_env(env), steps=200, seed=3)
    # Without noise the two agree up to the float32 rounding of the observation.
    assert np.allclose(clean.s, clean.s_true, rtol=1e-5, atol=1e-5)


def test_noise_degrades_lqr_gracefully():
    """LQR on the cart-pole still balances under mild measurement noise, at a higher cost than without."""
    kw = {"max_episode_steps": 1000}
    costs = {}
    for std in (0.0, 0.01):
        env = gym.make(CARTPOLE, obs_noise_std=std, **kw)
        tr = rollout(env, LQR.from_env(env), seed=0)
        assert not tr.terminated
        costs[std] = -tr.reward.sum()
    assert costs[0.01] > costs[0.0]
