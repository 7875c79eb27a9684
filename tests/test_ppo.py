"""The PPO baseline (oasmc_gym.bench.ppo): hyperparameters, training, shipped policies."""

from __future__ import annotations

import math

import numpy as np
import pytest

import stable_baselines3  # noqa: E402,F401 - the `rl` extra; the test extra installs it (a failure, not a skip)

import gymnasium as gym  # noqa: E402
import torch  # noqa: E402
from stable_baselines3.common.evaluation import evaluate_policy  # noqa: E402

import oasmc_gym  # noqa: E402
from oasmc_gym.bench import ppo  # noqa: E402
from oasmc_gym.control import LQR  # noqa: E402

torch.set_num_threads(1)

ENV_IDS = ppo.ENV_IDS
DIM = {"OasmcPendulum-v0": 2, "OasmcCartPole-v0": 4}

#: Choices that must say why (most differ from SB3's / VecNormalize's / the env's defaults).
MUST_HAVE_REASONS = (
    "gamma",
    "gae_lambda",
    "n_steps",
    "batch_size",
    "learning_rate",
    "log_std_init",
    "net_arch",
    "n_envs",
    "total_timesteps",
    "norm_reward",
    "clip_reward",
    "fall_penalty",
    "init_box",
    "seeds",
)


# -- hyperparameters -----------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_hyperparams_load_with_reasons(env_id):
    hp = ppo.load_hyperparams(env_id)
    for table in ("ppo", "policy", "vecnormalize", "env", "eval", "reason"):
        assert isinstance(hp[table], dict), table
    for key in ("gamma", "gae_lambda", "n_steps", "batch_size", "n_epochs", "learning_rate", "clip_range", "ent_coef"):
        assert key in hp["ppo"], key
    assert "net_arch" in hp["policy"] and ("log_std_init" in hp["policy"] or hp["ppo"].get("use_sde"))
    assert "clip_reward" in hp["vecnormalize"] and "norm_reward" in hp["vecnormalize"]
    for key in ("dt", "substeps", "init_low", "init_high", "max_episode_steps", "horizon_steps", "disturbance"):
        assert key in hp["env"], key
    assert hp["env"]["dt"] == 0.01 and hp["env"]["substeps"] == 10  # the benchmark's control period
    assert len(hp["seeds"]) >= 3 and len(set(hp["seeds"])) == len(hp["seeds"])
    assert hp["n_envs"] >= 1 and hp["total_timesteps"] > 0
    # The horizon 1/(1 - gamma) covers at least 2 s at 100 Hz (RL_NOTES: horizon vs control rate).
    assert 1.0 / (1.0 - hp["ppo"]["gamma"]) * hp["env"]["dt"] >= 2.0 - 1e-9
    for key in MUST_HAVE_REASONS:
        reason = hp["reason"].get(key)
        assert isinstance(reason, str) and reason.strip(), f"no reason for {key!r}"
    # Held-out learning-curve seeds never collide with the training sub-env seeds.
    ev = hp["eval"]
    assert ev["seed_start"] > max(hp["seeds"]) + hp["n_envs"]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_training_fall_penalty_beats_the_cost_of_staying_up(env_id):
    """RL_NOTES, termination incentive: a constant training penalty must exceed what staying up costs
    from the training starts (here: LQR's episode cost, 50 seeded starts of the training box)."""
    hp = ppo.load_hyperparams(env_id)
    penalty = hp["env"]["fall_penalty"]
    if penalty == "auto":
        return  # the env's remaining-horizon penalty: never cheaper than staying up by construction
    kwargs = {k: v for k, v in hp["env"].items() if k not in ("max_episode_steps", "fall_penalty")}
    res = ppo.evaluate(LQR.from_env(gym.make(env_id)), env_id, list(range(50)), kwargs)
    assert not any(r.terminated for r in res)
    assert penalty > 3.0 * max(r.cost for r in res)


def test_hyperparams_are_fresh_copies():
    a = ppo.load_hyperparams("OasmcCartPole-v0")
    a["ppo"]["gamma"] = 0.0
    assert ppo.load_hyperparams("oasmc_gym:OasmcCartPole-v0")["ppo"]["gamma"] != 0.0


def test_unknown_env_id_raises():
    with pytest.raises(ValueError, match="unknown env id"):
        ppo.load_hyperparams("CartPole-v1")
    with pytest.raises(ValueError, match="unknown env id"):
        ppo.load_policy("CartPole-v1")


# -- training --------------------------------------------------------------------
TINY = {
    "n_envs": 4,
    "ppo.n_steps": 128,
    "ppo.batch_size": 128,
    "ppo.n_epochs": 1,
    "eval.every": 1024,
    "eval.n_episodes": 2,
}


def test_train_writes_model_stats_checkpoints_and_curve(tmp_path):
    res = ppo.train(
        "OasmcPendulum-v0", seed=0, total_timesteps=2048, out_dir=tmp_path, checkpoint_every=1024, overrides=TINY
    )
    assert res.total_timesteps == 2048
    for p in (res.model_path, res.vecnormalize_path, res.best_model_path, res.best_vecnormalize_path):
        assert p.is_file() and p.parent == tmp_path, p
    assert len(res.checkpoints) == 2
    for m, s in res.checkpoints:
        assert m.is_file() and s.is_file()
    assert res.learning_curve_csv.is_file() and res.learning_curve_json.is_file()
    import csv
    import json

    rows = list(csv.DictReader(res.learning_curve_csv.open()))
    assert [int(r["timesteps"]) for r in rows] == [0, 1024, 2048]
    assert all(math.isfinite(float(r["mean_cost"])) for r in rows)
    assert json.loads(res.learning_curve_json.read_text())["validation_seeds"] == [10_000, 10_001]
    assert (tmp_path / "train_info.json").is_file()
    # The result loads back as a policy (directory and explicit zip) with the same actions.
    obs = np.array([[0.5, -1.0], [-2.0, 0.3]], dtype=np.float32)
    a1, _ = ppo.load_policy("OasmcPendulum-v0", tmp_path).predict(obs)
    a2, _ = ppo.load_policy("OasmcPendulum-v0", tmp_path / "model.zip").predict(obs)
    np.testing.assert_array_equal(a1, a2)
    ppo.load_policy("OasmcPendulum-v0", res.best_model_path)
    ppo.load_policy("OasmcPendulum-v0", res.checkpoints[0][0])


def test_train_callback_is_called(tmp_path):
    from stable_baselines3.common.callbacks import BaseCallback

    class Count(BaseCallback):
        calls = 0

        def _on_step(self) -> bool:
            Count.calls += 1
            return True

    ppo.train("OasmcCartPole-v0", 0, 512, tmp_path, checkpoint_every=0, callback=Count(), overrides=TINY)
    assert Count.calls == 512 // TINY["n_envs"]
    assert not (tmp_path / "checkpoints").exists()


# -- shipped policies --------------------------------------------------------------
@pytest.fixture(scope="module", params=ENV_IDS)
def shipped(request):
    return request.param, ppo.load_policy(request.param)


def test_shipped_policy_files_are_small():
    for env_id in ENV_IDS:
        for p in ppo.shipped_policy_paths(env_id):
            assert p.is_file(), p
            assert p.stat().st_size < 2_000_000, p


def test_shipped_policy_predict_shapes_and_range(shipped):
    env_id, policy = shipped
    n = DIM[env_id]
    env = gym.make(env_id)
    obs, _ = env.reset(seed=123)
    a, state = policy.predict(obs)
    assert a.shape == (1,) and a.dtype == np.float32 and state is None
    assert env.action_space.contains(a)
    rng = np.random.default_rng(0)
    batch = rng.uniform(-1, 1, size=(7, n)).astype(np.float32) * env.observation_space.high / 4
    acts, _ = policy.predict(batch, episode_start=np.ones(7, dtype=bool))
    assert acts.shape == (7, 1) and acts.dtype == np.float32
    assert np.all(acts >= -1.0) and np.all(acts <= 1.0)
    # Far outside the training distribution the action is still clipped to [-1, 1].
    big, _ = policy.predict(np.full((2, n), 1e3, dtype=np.float32))
    assert np.all(np.abs(big) <= 1.0)
    # Batched and single predictions agree; deterministic is the default.
    np.testing.assert_allclose(policy.predict(batch[3])[0], acts[3], rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="observation must have shape"):
        policy.predict(np.zeros(n + 1))


def test_shipped_policy_normalizes_raw_observations(shipped):
    """predict(raw) == model.predict(VecNormalize.normalize_obs(raw)) with the frozen statistics."""
    from stable_baselines3.common.vec_env import VecNormalize

    from oasmc_gym.sb3 import make_vec_env

    env_id, policy = shipped
    _, stats_path = ppo.shipped_policy_paths(env_id)
    venv = make_vec_env(env_id, 1, monitor=False)
    stats = VecNormalize.load(str(stats_path), venv)
    stats.training = False
    obs = np.random.default_rng(1).normal(size=(5, DIM[env_id])).astype(np.float32)
    expected, _ = policy.model.predict(stats.normalize_obs(obs), deterministic=True)
    got, _ = policy.predict(obs)
    np.testing.assert_allclose(got, np.clip(expected, -1, 1), rtol=1e-6, atol=1e-7)
    venv.close()


def test_shipped_policy_with_sb3_evaluate_policy():
    """The policy takes raw observations, so SB3's evaluate_policy scores it on a plain env."""
    policy = ppo.load_policy("OasmcCartPole-v0")
    env = gym.make("OasmcCartPole-v0")
    env.reset(seed=20_000)
    mean, _ = evaluate_policy(policy, env, n_eval_episodes=1, deterministic=True, warn=False)
    assert -50.0 < mean <= 0.0  # balanced: no fall penalty (a fall costs ~5e4)


def test_shipped_cartpole_keeps_the_pole_up():
    """Measured: no falls on held-out seeds of the default reset distribution, cost near LQR's."""
    env_id = "OasmcCartPole-v0"
    policy = ppo.load_policy(env_id)
    seeds = list(range(20_000, 20_008))
    res = ppo.evaluate(policy, env_id, seeds)
    assert not any(r.terminated for r in res)
    assert all(r.truncated and r.steps == 2000 for r in res)
    assert all(abs(r.final_state[2]) < 0.05 and abs(r.final_state[0]) < 0.5 for r in res)
    lqr = ppo.evaluate(LQR.from_env(gym.make(env_id)), env_id, seeds)
    ppo_cost = np.mean([r.cost for r in res])
    lqr_cost = np.mean([r.cost for r in lqr])
    assert ppo_cost < 3.0 * lqr_cost, (ppo_cost, lqr_cost)


# -- evaluate() --------------------------------------------------------------------
def test_evaluate_matches_rollout_for_a_controller():
    env = gym.make("OasmcCartPole-v0")
    ctrl = LQR.from_env(env)
    res = ppo.evaluate(ctrl, "OasmcCartPole-v0", [7, 8, 9])
    for r in res:
        tr = oasmc_gym.rollout(env, ctrl, seed=r.seed)
        assert r.steps == tr.steps
        assert r.cost == pytest.approx(-float(tr.reward.sum()), rel=1e-12, abs=1e-12)
    summary = ppo.summarize(res)
    assert summary["n_episodes"] == 3 and summary["falls"] == 0
    # An exact initial state for every episode; a fall is flagged and costs the penalty.
    fall = ppo.evaluate(ctrl, "OasmcCartPole-v0", [0], states=[0.0, 0.0, 1.5, 0.0], max_episode_steps=50)
    assert fall[0].terminated and fall[0].cost > 1e3


# -- errors ------------------------------------------------------------------------
def test_missing_paths_raise_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="PPO model not found"):
        ppo.load_policy("OasmcCartPole-v0", tmp_path / "nope.zip")
    with pytest.raises(FileNotFoundError, match="no model.zip"):
        ppo.load_policy("OasmcCartPole-v0", tmp_path)
    # A model without its statistics is refused: the network expects normalized inputs.
    model_path, _ = ppo.shipped_policy_paths("OasmcCartPole-v0")
    (tmp_path / "lonely.zip").write_bytes(model_path.read_bytes())
    with pytest.raises(FileNotFoundError, match="VecNormalize statistics not found"):
        ppo.load_policy("OasmcCartPole-v0", tmp_path / "lonely.zip")


def test_model_of_another_env_is_refused():
    model_path, _ = ppo.shipped_policy_paths("OasmcCartPole-v0")
    with pytest.raises(ValueError, match="does not fit"):
        ppo.load_policy("OasmcPendulum-v0", model_path)
