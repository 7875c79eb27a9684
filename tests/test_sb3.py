"""Stable-Baselines3 integration: PPO trains on the envs in-process and in subprocesses."""

from __future__ import annotations

import math

import numpy as np
import pytest

# The `rl` extra; the test extra always installs it, so a missing SB3 fails here (never a skip).
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import SubprocVecEnv

torch.set_num_threads(1)

PPO_KW = dict(n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")


def assert_actions_in_space(actions, space, n_envs):
    assert actions.shape == (n_envs, *space.shape)
    for a in actions:
        assert space.contains(a.astype(space.dtype)), a


def test_ppo_trains_on_dummy_vec_env():
    """PPO learns for a few rollouts on 4 in-process pendulums; predict gives in-space actions."""
    venv = make_vec_env("oasmc_gym:OasmcPendulum-v0", n_envs=4, seed=0)
    try:
        model = PPO("MlpPolicy", venv, **PPO_KW)
        params_before = [p.detach().clone() for p in model.policy.parameters()]
        model.learn(total_timesteps=512)
        assert model.num_timesteps == 512
        changed = any(not torch.equal(a, b) for a, b in zip(params_before, model.policy.parameters(), strict=True))
        assert changed, "PPO did not update the policy"
        obs = venv.reset()
        assert obs.shape == (4, 2) and obs.dtype == np.float32
        for deterministic in (True, False):
            actions, _ = model.predict(obs, deterministic=deterministic)
            assert_actions_in_space(actions, venv.action_space, 4)
        _, rewards, _, _ = venv.step(actions)
        assert np.all(np.isfinite(rewards)) and np.all(rewards <= 0)
    finally:
        venv.close()


@pytest.mark.slow
def test_ppo_trains_on_subproc_vec_env():
    """PPO runs with SubprocVecEnv (spawned workers import oasmc_gym through the 'oasmc_gym:' id)."""
    venv = make_vec_env(
        "oasmc_gym:OasmcPendulum-v0",
        n_envs=2,
        seed=0,
        vec_env_cls=SubprocVecEnv,
        vec_env_kwargs={"start_method": "spawn"},
    )
    try:
        model = PPO("MlpPolicy", venv, **PPO_KW)
        model.learn(total_timesteps=256)
        assert model.num_timesteps == 256
        obs = venv.reset()
        actions, _ = model.predict(obs, deterministic=True)
        assert_actions_in_space(actions, venv.action_space, 2)
        _, rewards, _, _ = venv.step(actions)
        assert np.all(np.isfinite(rewards)) and np.all(rewards <= 0)
    finally:
        venv.close()


def test_evaluate_policy_on_cartpole():
    """evaluate_policy runs two full cart-pole episodes; returns are finite and negative, lengths within the limit."""
    venv = make_vec_env("oasmc_gym:OasmcCartPole-v0", n_envs=1, seed=0)
    try:
        model = PPO("MlpPolicy", venv, **PPO_KW)
        rewards, lengths = evaluate_policy(model, venv, n_eval_episodes=2, return_episode_rewards=True)
        assert len(rewards) == len(lengths) == 2
        assert all(math.isfinite(r) and r < 0 for r in rewards)
        assert all(1 <= n <= 2000 for n in lengths)
        mean, std = evaluate_policy(model, venv, n_eval_episodes=2)
        assert math.isfinite(mean) and math.isfinite(std) and mean < 0
    finally:
        venv.close()


def test_native_vec_env_shares_one_empty_info_and_refuses_writes_into_it():
    """Sub-envs with nothing to report share one empty info dict (no dict per sub-env per step); finished
    sub-envs get their own; a write into the shared dict is refused at the next step, naming the keys."""
    import oasmc_gym.sb3

    venv = oasmc_gym.sb3.make_vec_env("OasmcCartPole-v0", n_envs=16, seed=0, max_episode_steps=5, monitor=False)
    venv.reset()
    actions = np.zeros((16, 1))
    for step in range(1, 6):
        _, _, dones, infos = venv.step(actions)
        if step < 5:
            assert not dones.any() and len({id(i) for i in infos}) == 1 and infos[0] == {}
    assert dones.all() and len({id(i) for i in infos}) == 16
    assert all(i["TimeLimit.truncated"] and i["terminal_observation"].shape == (4,) for i in infos)
    _, _, _, infos = venv.step(actions)
    infos[3]["mine"] = 1  # a consumer writing into a shared entry
    with pytest.raises(RuntimeError, match=r"written into \(keys \['mine'\]\).*copy an entry"):
        venv.step(actions)
    _, _, _, infos = venv.step(actions)  # the next step works again, with a clean shared dict
    assert infos[0] == {}
    venv.close()
