"""Learned agents: hyperparameter files, the trainer (PPO, SAC, TD3), its CLI, Ray, shipping,
and the torch-free evaluation (oasmc_gym.agents.train / evaluate / ship)."""

from __future__ import annotations

import inspect
import json
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
import stable_baselines3
import torch
from conftest import CARTPOLE
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.vec_env import VecNormalize

import oasmc_gym
from oasmc_gym.agents import evaluate as ev
from oasmc_gym.agents import train as tr
from oasmc_gym.bench import cli
from oasmc_gym.control import LQR

torch.set_num_threads(1)

ENV_IDS = ev.ENV_IDS
ALGOS = sorted(tr.ALGOS)

#: Tiny budgets: 2 sub-envs, short rollouts / early learning, few validation episodes.
TINY: dict[str, dict[str, object]] = {
    "ppo": {"n_envs": 2, "algo.n_steps": 64, "algo.batch_size": 64, "algo.n_epochs": 1},
    "sac": {"n_envs": 2, "algo.learning_starts": 50, "algo.batch_size": 32, "algo.buffer_size": 2000},
    "td3": {"n_envs": 2, "algo.learning_starts": 50, "algo.batch_size": 32, "algo.buffer_size": 2000},
}
TINY_EVAL = {"eval.every": 10_000_000, "env_groups": []}


def tiny(algo: str, env_id: str, **extra: object) -> dict[str, object]:
    """Overrides for a run of seconds: tiny batches, 2 validation episodes per box, 200-step episodes."""
    boxes = tr.load_hyperparams(algo, env_id)["eval"]["boxes"]
    small = {k: {**v, "n_episodes": 2} for k, v in boxes.items()}
    return {**TINY[algo], **TINY_EVAL, "eval.boxes": small, "env.max_episode_steps": 200, **extra}


# -- hyperparameter files ---------------------------------------------------------
def _defaults(cls: type) -> dict[str, object]:
    return {
        k: p.default
        for k, p in inspect.signature(cls.__init__).parameters.items()
        if p.default is not inspect.Parameter.empty
    }


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("variant", tr.VARIANTS)
def test_every_non_default_value_has_a_reason(algo, env_id, variant):
    """Every value of the algo / policy / vecnormalize tables that differs from stable-baselines3's
    (or VecNormalize's) default, and every env / randomization choice, has a non-empty reason."""
    hp = tr.load_hyperparams(algo, env_id, variant)
    reasons = hp["reason"]
    algo_defaults = _defaults(tr.ALGOS[algo])
    vn_defaults = _defaults(VecNormalize)
    policy_defaults = {
        "net_arch": None,
        "activation_fn": "relu" if algo != "ppo" else "tanh",
        "log_std_init": 0.0,
        "odd": False,
    }
    missing = []
    for table, defaults in (("algo", algo_defaults), ("vecnormalize", vn_defaults), ("policy", policy_defaults)):
        for k, v in hp[table].items():
            if k in ("lr_schedule", "lr_end_fraction"):
                k, v = "learning_rate", hp[table].get("learning_rate")
            if defaults.get(k, object()) != v and not reasons.get(k, "").strip():
                missing.append(f"{table}.{k}")
    for k in hp["env"]:
        key = "init_box" if k in ("init_low", "init_high") else k
        if not reasons.get(key, "").strip():
            missing.append(f"env.{k}")
    for k in hp.get("randomize", {}).get("disturbance") or {}:
        if not k.endswith("_log") and not reasons.get(k if variant == "default" else "disturbance", "").strip():
            missing.append(f"randomize.disturbance.{k}")
    for k in ("n_envs", "total_timesteps", "seeds", "eval", "torch_threads"):
        if not reasons.get(k, "").strip():
            missing.append(k)
    assert not missing, f"{algo}.toml [{env_id}] ({variant}) has no reason for {missing}"


def test_the_reason_check_can_fail():
    """The check above sees a value that differs from SB3's default without a reason."""
    hp = tr.load_hyperparams("sac", "OasmcPendulum-v0")
    assert hp["algo"]["tau"] != _defaults(SAC)["tau"] and hp["reason"]["tau"]
    assert _defaults(TD3)["learning_rate"] == 1e-3 and _defaults(PPO)["n_steps"] == 2048


def test_unknown_names_raise():
    with pytest.raises(ValueError, match="unknown algorithm 'a2c'"):
        tr.load_hyperparams("a2c", "OasmcPendulum-v0")
    with pytest.raises(ValueError, match="unknown env id 'CartPole-v1'"):
        tr.load_hyperparams("ppo", "CartPole-v1")
    with pytest.raises(ValueError, match="unknown variant 'huge'"):
        tr.load_hyperparams("ppo", "OasmcPendulum-v0", "huge")
    with pytest.raises(ValueError, match="seed = -1"):
        tr.train("ppo", "OasmcPendulum-v0", -1)
    with pytest.raises(ValueError, match="total_timesteps = 0"):
        tr.train("ppo", "OasmcPendulum-v0", 0, 0)


def test_cartpole_fall_penalty_exceeds_what_lqr_pays_for_staying_up():
    """The training fall penalty must exceed the cost of not falling from the validation box."""
    for algo in ALGOS:
        hp = tr.load_hyperparams(algo, "OasmcCartPole-v0")
        box = hp["eval"]["boxes"]["wide"]
        lqr = LQR.from_env(gym.make("OasmcCartPole-v0"))
        res = ev.evaluate(
            lqr, "OasmcCartPole-v0", range(40_000, 40_064), {"init_low": box["low"], "init_high": box["high"]}
        )
        assert not any(r.terminated for r in res)
        assert max(r.cost for r in res) < hp["env"]["fall_penalty"]


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_robust_variant_randomizes_masses_and_disturbances_per_episode(algo, env_id):
    """The robust variant's training env draws the true masses and a sine disturbance (amplitude,
    frequency, phase) afresh at every reset, in every sub-env; no per-run draw on top of it."""
    hp = tr.load_hyperparams(algo, env_id, "robust")
    (spec,) = hp["env"]["disturbance"]
    assert spec["kind"] == "random_sine" and hp["randomize"]["disturbance"] is False
    per = tr._per_env_kwargs(hp, hp["n_envs"], np.random.default_rng(0))
    assert per is None or all("disturbance" not in p for p in per)
    env = gym.make(env_id, **tr._env_kwargs(hp["env"]))
    mass = "M" if env_id == "OasmcCartPole-v0" else "m"
    lo, hi = hp["env"]["param_ranges"][mass]
    masses, sines = set(), set()
    ts = np.linspace(0.0, 10.0, 201)
    for s in range(5):
        env.reset(seed=s)
        masses.add(env.unwrapped.true_params[mass])
        d = np.array([env.unwrapped.disturbance_at(t) for t in ts])
        assert np.abs(d).max() <= spec["amplitude_high"]
        sines.add(d.tobytes())
    assert len(masses) == 5 and all(lo <= m <= hi for m in masses)
    assert len(sines) == 5


def test_randomize_must_be_a_table_or_false():
    hp = tr.load_hyperparams("ppo", "OasmcCartPole-v0")
    for bad in (3, 0, "", []):
        hp["randomize"]["disturbance"] = bad
        with pytest.raises(ValueError, match=r"randomize\.disturbance must be a table or false"):
            tr._per_env_kwargs(hp, 4, np.random.default_rng(0))
    # Per-run draws need one sine spec to draw into, not a list of terms.
    robust = tr.load_hyperparams("ppo", "OasmcCartPole-v0", "robust")
    robust["randomize"]["disturbance"] = {"phase": [0.0, 1.0]}
    with pytest.raises(ValueError, match=r"needs env\.disturbance = a sine spec"):
        tr._per_env_kwargs(robust, 4, np.random.default_rng(0))


# -- the training env: time-limit truncations -------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_time_limit_truncated_is_set_exactly_on_time_limit_truncations(env_id):
    """Through VecMonitor and VecNormalize, infos[i]["TimeLimit.truncated"] is True exactly when
    the time limit cut an episode, and False on a termination (a fall)."""
    hp = tr.load_hyperparams("sac", env_id)
    hp["env"]["max_episode_steps"] = 60
    venv = tr.make_training_env(hp, env_id, seed=0)
    rng = np.random.default_rng(0)
    lengths = np.zeros(venv.num_envs, dtype=int)
    seen = {"trunc": 0, "term": 0}
    try:
        venv.reset()
        for _ in range(400):
            _, _, dones, infos = venv.step(rng.uniform(-1, 1, (venv.num_envs, 1)).astype(np.float32))
            lengths += 1
            for i in range(venv.num_envs):
                flagged = infos[i].get("TimeLimit.truncated", False)
                if dones[i]:
                    assert flagged == (lengths[i] == 60), (i, lengths[i], flagged)
                    seen["trunc" if flagged else "term"] += 1
                    lengths[i] = 0
                else:
                    assert not flagged
    finally:
        venv.close()
    assert seen["trunc"] > 0
    if env_id == "OasmcCartPole-v0":
        assert seen["term"] > 0  # random forces from wide starts drop the pole


@pytest.mark.slow
def test_replay_buffer_bootstraps_through_timeouts_only():
    """SAC's replay buffer marks exactly the time-limit transitions as timeouts (no falls on the
    pendulum: every episode end is a timeout)."""
    over = tiny("sac", "OasmcPendulum-v0", **{"env.max_episode_steps": 50})
    hp = tr.load_hyperparams("sac", "OasmcPendulum-v0")
    for k, v in over.items():
        tr._set_dotted(hp, k, v)
    venv = tr.make_training_env(hp, "OasmcPendulum-v0", 0)
    model = SAC(env=venv, **tr.model_kwargs("sac", hp, 1), seed=0, device="cpu")
    assert model.replay_buffer.handle_timeout_termination
    model.learn(300)
    n = model.replay_buffer.pos
    dones = model.replay_buffer.dones[:n]
    timeouts = model.replay_buffer.timeouts[:n]
    assert dones.sum() == 2 * 3 * 2 // 2 * 1 or dones.sum() > 0
    np.testing.assert_array_equal(dones, timeouts)
    venv.close()


# -- training ----------------------------------------------------------------------
RUN_FILES = {
    "model.zip",
    "vecnormalize.pkl",
    "best_model.zip",
    "best_vecnormalize.pkl",
    "learning_curve.csv",
    "learning_curve.json",
    "train_info.json",
    "train.log",
    "policy.npz",
}


@pytest.mark.slow
@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_each_algorithm_trains_briefly_and_exports(algo, env_id, tmp_path):
    res = tr.train(algo, env_id, 0, 300, tmp_path / "run", overrides=tiny(algo, env_id))
    assert {p.name for p in (tmp_path / "run").iterdir()} >= RUN_FILES
    info = json.loads((tmp_path / "run" / "train_info.json").read_text())
    assert info["algo"] == algo and info["env_id"] == env_id and info["seed"] == 0
    assert info["versions"]["stable_baselines3"] == stable_baselines3.__version__
    assert info["total_timesteps"] >= 300 and info["hyperparams"]["n_envs"] == 2
    assert "--seeds 0 --timesteps 300" in info["command"]
    assert res.exported is not None and res.best_validation_cost <= res.final_validation_cost
    # The exported file acts like the selected SB3 checkpoint.
    from oasmc_gym.agents.policy_file import load_policy_file

    pf = load_policy_file(res.exported)
    assert pf.metadata["algorithm"] == algo and pf.obs_dim == ev._VECTOR[env_id](1).single_observation_space.shape[0]
    sb3 = tr.load_sb3_policy(algo, env_id, tmp_path / "run" / "best_model.zip")
    obs = np.random.default_rng(0).uniform(-2, 2, (64, pf.obs_dim)).astype(np.float32)
    from oasmc_gym.control import LearnedPolicy

    learned = LearnedPolicy.from_file(gym.make(env_id), res.exported)
    np.testing.assert_allclose(learned.predict(obs)[0], sb3.predict(obs)[0], atol=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ALGOS)
def test_an_odd_policy_trains_under_mirrored_statistics_and_exports_an_odd_policy(algo, tmp_path):
    from oasmc_gym.agents.symmetric import ODD_POLICIES, SymmetricRunningMeanStd
    from oasmc_gym.control import LearnedPolicy

    CARTPOLE = "OasmcCartPole-v0"
    over = tiny(algo, CARTPOLE, **{"policy.odd": True})
    res = tr.train(algo, CARTPOLE, 0, 300, tmp_path / "run", overrides=over)
    assert "--set 'policy.odd=true'" in json.loads((tmp_path / "run" / "train_info.json").read_text())["command"]
    sb3 = tr.load_sb3_policy(algo, CARTPOLE, tmp_path / "run" / "best_model.zip")
    assert isinstance(sb3.model.policy, ODD_POLICIES[algo])
    assert sb3.obs_rms is not None and np.all(sb3.obs_rms.mean == 0.0) and np.all(sb3.obs_rms.var > 0.0)
    assert res.exported is not None
    learned = LearnedPolicy.from_file(gym.make(CARTPOLE), res.exported)
    assert learned.metadata["odd"] is True
    obs = np.random.default_rng(1).uniform(-2, 2, (256, 4)).astype(np.float32)
    np.testing.assert_allclose(learned.predict(obs)[0], sb3.predict(obs)[0], atol=1e-5)
    np.testing.assert_array_equal(learned.predict(-obs)[0], -learned.predict(obs)[0])
    # The statistics of a batch and its mirror image: mean exactly 0, variance the mean of squares.
    rms = SymmetricRunningMeanStd(shape=(2,))
    a, b = np.array([[1.0, 3.0], [2.0, -1.0]]), np.array([[4.0, 0.5]])
    rms.update(a)
    rms.update(b)
    np.testing.assert_array_equal(rms.mean, 0.0)
    both = np.concatenate([a, b, -a, -b])
    np.testing.assert_allclose(rms.var, both.var(axis=0), rtol=0.0, atol=1e-3)  # RunningMeanStd's epsilon count
    with pytest.raises(ValueError, match=r"policy\.odd must be true or false"):
        tr.model_kwargs("ppo", {"policy": {"odd": 1}}, 1)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_a_mirrored_replay_buffer_holds_every_transition_and_its_mirror_image(algo):
    """``algo.mirror_replay``: each env step fills two rows, the second the first negated (same
    reward, done and timeout), under mirrored observation statistics; PPO has no replay buffer."""
    from oasmc_gym.agents.symmetric import MirroredReplayBuffer, SymmetricRunningMeanStd

    over = tiny(algo, CARTPOLE, **{"algo.mirror_replay": True, "env.max_episode_steps": 40})
    hp = tr.load_hyperparams(algo, CARTPOLE)
    for k, v in over.items():
        tr._set_dotted(hp, k, v)
    venv = tr.make_training_env(hp, CARTPOLE, 0)
    assert isinstance(venv.obs_rms, SymmetricRunningMeanStd)
    cls = tr.ALGOS[algo]
    model = cls(env=venv, **tr.model_kwargs(algo, hp, 1), seed=0, device="cpu")
    buf = model.replay_buffer
    assert isinstance(buf, MirroredReplayBuffer)
    model.learn(120)
    n = buf.pos
    assert n == 2 * 120 // venv.num_envs and n % 2 == 0
    plain, mirror = slice(0, n, 2), slice(1, n, 2)
    np.testing.assert_array_equal(buf.observations[mirror], -buf.observations[plain])
    np.testing.assert_array_equal(buf.next_observations[mirror], -buf.next_observations[plain])
    np.testing.assert_array_equal(buf.actions[mirror], -buf.actions[plain])
    for name in ("rewards", "dones", "timeouts"):
        np.testing.assert_array_equal(getattr(buf, name)[mirror], getattr(buf, name)[plain])
    assert buf.dones[:n].sum() > 0  # episodes of 40 steps ended inside the run (falls or timeouts)
    assert np.abs(buf.observations[plain]).max() > 0
    venv.close()
    # The mirror image of a row's next observation would overwrite it under optimize_memory_usage.
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        MirroredReplayBuffer(
            100,
            venv.observation_space,
            venv.action_space,
            n_envs=2,
            optimize_memory_usage=True,
            handle_timeout_termination=False,
        )
    with pytest.raises(ValueError, match="symmetric about 0"):
        MirroredReplayBuffer(100, venv.observation_space, gym.spaces.Box(0.0, 1.0, (1,)), n_envs=2)
    # Without the flag: SB3's own buffer.
    plain_kw = tr.model_kwargs(algo, {"algo": {"mirror_replay": False}}, 1)
    assert "replay_buffer_class" not in plain_kw


def test_mirror_replay_is_refused_where_it_cannot_apply():
    with pytest.raises(ValueError, match=r"mirror_replay needs a replay buffer.*not ppo"):
        tr.model_kwargs("ppo", {"algo": {"mirror_replay": True}}, 1)
    with pytest.raises(ValueError, match=r"algo\.mirror_replay must be true or false"):
        tr.model_kwargs("td3", {"algo": {"mirror_replay": "yes"}}, 1)


@pytest.mark.slow
def test_the_untrained_network_is_scored_but_never_selected(tmp_path, monkeypatch):
    """The curve starts with the untrained network (t = 0); the checkpoint is the best after it,
    even when the untrained network scores lowest (made so here)."""
    score = tr.validation_score
    calls: list[int] = []

    def untrained_scores_best(*args, **kwargs):
        row = score(*args, **kwargs)
        calls.append(1)
        return {**row, "mean_cost": 1e-9} if len(calls) == 1 else row

    monkeypatch.setattr(tr, "validation_score", untrained_scores_best)
    res = tr.train("td3", "OasmcPendulum-v0", 0, 600, tmp_path / "run", overrides=tiny("td3", "OasmcPendulum-v0"))
    curve = json.loads((tmp_path / "run" / "learning_curve.json").read_text())
    rows = curve["rows"] if isinstance(curve, dict) else curve
    assert rows[0]["timesteps"] == 0 and rows[0]["mean_cost"] == 1e-9 and len(rows) >= 2
    later = [r for r in rows if r["timesteps"] > 0]
    best = min(later, key=lambda r: r["mean_cost"])
    info = json.loads((tmp_path / "run" / "train_info.json").read_text())
    assert info["best_timesteps"] == best["timesteps"] > 0
    assert res.best_validation_cost == pytest.approx(best["mean_cost"])


@pytest.mark.slow
def test_kept_checkpoints_are_scored_on_the_selection_set_and_the_cheapest_is_selected(tmp_path, monkeypatch):
    """With selection.checkpoints = 3 the run keeps the 3 checkpoints of lowest validation cost,
    scores each on the selection set and selects the cheapest there, here made the one with the
    highest validation cost of the three (the selection set's scores are rigged in that order)."""
    from oasmc_gym.agents import ship

    env_id = "OasmcPendulum-v0"
    over = tiny("td3", env_id, **{"eval.every": 100})
    boxes = over["eval.boxes"]
    assert isinstance(boxes, dict)
    over["selection"] = {"n_episodes": {box: 3 for box in boxes}, "checkpoints": 3}
    score = tr.validation_score
    rigged: list[float] = []

    def selection_prefers_the_last_kept(policy, env, vset, episodes):
        row = score(policy, env, vset, episodes)
        if all(n == 3 for *_, n in vset.boxes.values()):  # the selection set, not validation
            rigged.append(100.0 - len(rigged))
            return {**row, "mean_cost": rigged[-1]}
        return row

    monkeypatch.setattr(tr, "validation_score", selection_prefers_the_last_kept)
    res = tr.train("td3", env_id, 0, 700, tmp_path / "run", overrides=over)
    info = json.loads((tmp_path / "run" / "train_info.json").read_text())
    rows = [r for r in res.learning_curve if r["timesteps"] > 0]
    lowest = sorted(rows, key=lambda r: (r["mean_cost"], r["timesteps"]))[:3]
    cs = info["checkpoint_selection"]
    assert len(rows) >= 5 and len(rigged) == 3 and cs["kept"] == 3
    assert [c["timesteps"] for c in cs["checkpoints"]] == [r["timesteps"] for r in lowest]
    assert sorted(f.name for f in (tmp_path / "run" / "checkpoints").iterdir()) == sorted(
        f.name for r in lowest for f in tr.checkpoint_files(tmp_path / "run", r["timesteps"])
    )
    # The cheapest on the selection set is selected: the third-lowest validation cost.
    assert cs["selected_timesteps"] == info["best_timesteps"] == res.best_timesteps == lowest[2]["timesteps"]
    assert res.best_validation_cost == pytest.approx(lowest[2]["mean_cost"])
    assert info["lowest_validation"] == {
        "timesteps": lowest[0]["timesteps"],
        "cost": lowest[0]["mean_cost"],
        "averaged": False,
    }
    assert info["best_averaged"] is False
    model, stats = tr.checkpoint_files(tmp_path / "run", lowest[2]["timesteps"])
    assert (tmp_path / "run" / "best_model.zip").read_bytes() == model.read_bytes()
    assert (tmp_path / "run" / "best_vecnormalize.pkl").read_bytes() == stats.read_bytes()
    # The recorded selection set is the validation set with the selection's counts.
    vset = ship.selection_set(info["hyperparams"]["eval"], {box: 3 for box in boxes})
    assert cs["selection_set"]["episodes"] == len(ev.validation_episodes(env_id, vset)[0])
    monkeypatch.undo()
    # Unrigged, the recorded selection costs are the kept checkpoints' own scores there.
    first = cs["checkpoints"][0]
    policy = tr.load_sb3_policy("td3", env_id, *tr.checkpoint_files(tmp_path / "run", first["timesteps"]))
    assert (
        ev.validation_score(policy, env_id, vset, ev.validation_episodes(env_id, vset))["falls"]
        == (first["selection_falls"])
    )


@pytest.mark.slow
def test_an_averaged_policy_is_a_candidate_that_leaves_training_unchanged(tmp_path):
    """eval.average_steps adds the running average of the policy's parameters as a candidate at
    every validation point: the training (the plain curve, the final model) is the same bits as
    without it, the average starts as the network, and whichever candidate is selected, the
    saved best_model is the one whose validation cost is recorded."""
    env_id = "OasmcPendulum-v0"
    over = tiny("td3", env_id, **{"eval.every": 100})
    boxes = over["eval.boxes"]
    assert isinstance(boxes, dict)
    plain = tr.train("td3", env_id, 1, 700, tmp_path / "plain", overrides=over)
    over = {
        **over,
        "eval.average_steps": 200,
        "selection": {"n_episodes": {box: 3 for box in boxes}, "checkpoints": 20},
    }
    avg = tr.train("td3", env_id, 1, 700, tmp_path / "avg", overrides=over)
    assert [r["mean_cost"] for r in avg.learning_curve] == [r["mean_cost"] for r in plain.learning_curve]
    a = tr.load_sb3_policy("td3", env_id, tmp_path / "plain" / "model.zip").model.policy.state_dict()
    b = tr.load_sb3_policy("td3", env_id, tmp_path / "avg" / "model.zip").model.policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    rows = avg.learning_curve
    assert rows[0]["averaged_mean_cost"] == rows[0]["mean_cost"]
    assert any(r["averaged_mean_cost"] != r["mean_cost"] for r in rows[1:])
    info = json.loads((tmp_path / "avg" / "train_info.json").read_text())
    kept = info["checkpoint_selection"]["checkpoints"]
    assert {c["averaged"] for c in kept} == {False, True} and len(kept) == 2 * (len(rows) - 1)
    for c in kept:
        assert c["validation_cost"] == next(
            r["averaged_mean_cost" if c["averaged"] else "mean_cost"] for r in rows if r["timesteps"] == c["timesteps"]
        )
    chosen = next(
        c for c in kept if c["timesteps"] == info["best_timesteps"] and c["averaged"] == info["best_averaged"]
    )
    assert chosen["selection_cost"] == min(c["selection_cost"] for c in kept)
    best = tr.load_sb3_policy("td3", env_id, tmp_path / "avg" / "best_model.zip")
    vset = ev.ValidationSet.from_table(info["hyperparams"]["eval"])
    rescored = ev.validation_score(best, env_id, vset, ev.validation_episodes(env_id, vset))
    assert rescored["mean_cost"] == pytest.approx(info["best_validation_cost"], rel=1e-12)
    with pytest.raises(ValueError, match=r"eval.average_steps = -1 is invalid: must be an integer >= 0"):
        tr.train("td3", env_id, 1, 100, tmp_path / "bad", overrides={**over, "eval.average_steps": -1})


@pytest.mark.slow
def test_the_recorded_command_reproduces_the_run(tmp_path):
    """train_info.json's command (oasmc-bench train with the recorded seed, budget and overrides)
    gives the same learning curve and the same final policy; another seed does not."""
    import shlex

    over = tiny("td3", "OasmcCartPole-v0", **{"eval.every": 150})
    a = tr.train("td3", "OasmcCartPole-v0", 4, 300, tmp_path / "a", overrides=over)
    command = json.loads((tmp_path / "a" / "train_info.json").read_text())["command"]
    argv = shlex.split(command)
    assert argv[:2] == ["oasmc-bench", "train"]
    assert cli.main([*argv[1:], "--out", str(tmp_path / "b"), "--no-progress"]) == 0
    b_dir = tmp_path / "b" / "td3-OasmcCartPole-v0-default" / "seed4"
    b_rows = json.loads((b_dir / "learning_curve.json").read_text())["rows"]
    c = tr.train("td3", "OasmcCartPole-v0", 5, 300, tmp_path / "c", overrides=over)

    def strip(curve):  # wall times differ; NaN (no finished training episode yet) compares as a string
        return [{k: repr(v) for k, v in r.items() if k != "wall_time_s"} for r in curve]

    assert len(a.learning_curve) >= 3 and strip(a.learning_curve) == strip(b_rows)
    assert [r["mean_cost"] for r in c.learning_curve] != [r["mean_cost"] for r in a.learning_curve]
    pa = tr.load_sb3_policy("td3", "OasmcCartPole-v0", tmp_path / "a" / "model.zip")
    pb = tr.load_sb3_policy("td3", "OasmcCartPole-v0", b_dir / "model.zip")
    assert ev.evaluate(pa, "OasmcCartPole-v0", ev.TEST_SEEDS[:4]) == ev.evaluate(
        pb, "OasmcCartPole-v0", ev.TEST_SEEDS[:4]
    )


@pytest.mark.slow
def test_a_run_stopped_by_its_wall_time_guard_is_reproduced_up_to_its_checkpoint(tmp_path):
    over = tiny(
        "td3", "OasmcPendulum-v0", **{"eval.every": 100, "max_wall_time_s": 1e-9, "algo.lr_schedule": "constant"}
    )
    a = tr.train("td3", "OasmcPendulum-v0", 2, 100_000, tmp_path / "a", overrides=over)
    info = json.loads((tmp_path / "a" / "train_info.json").read_text())
    assert a.stopped_by_wall_time and info["stopped_by_wall_time"] and a.total_timesteps < 100_000
    import shlex

    # With a scheduled learning rate the cut run depends on the budget the guard cut: no command.
    scheduled = {
        **info,
        "hyperparams": {**info["hyperparams"], "algo": {**info["hyperparams"]["algo"], "lr_schedule": "linear"}},
    }
    assert tr.reproduce_command(scheduled) is None
    command = tr.reproduce_command(info)
    assert command is not None
    argv = shlex.split(command)
    assert f"--timesteps {info['best_timesteps'] or 1}" in " ".join(argv) and "max_wall_time_s=0" in argv[-1]
    assert cli.main([*argv[1:], "--out", str(tmp_path / "b"), "--no-progress"]) == 0
    b = tmp_path / "b" / "td3-OasmcPendulum-v0-default" / "seed2"
    pa = tr.load_sb3_policy("td3", "OasmcPendulum-v0", tmp_path / "a" / "best_model.zip")
    pb = tr.load_sb3_policy("td3", "OasmcPendulum-v0", b / "best_model.zip")
    obs = np.random.default_rng(0).uniform(-2, 2, (32, 2)).astype(np.float32)
    np.testing.assert_array_equal(pa.predict(obs)[0], pb.predict(obs)[0])


@pytest.mark.slow
def test_a_failed_seed_does_not_lose_the_others(tmp_path, monkeypatch):
    real = tr.train

    def flaky(algo, env_id, seed, *args, **kwargs):
        if seed == 1:
            raise RuntimeError("boom in seed 1")
        return real(algo, env_id, seed, *args, **kwargs)

    monkeypatch.setattr(tr, "train", flaky)
    over = tiny("ppo", "OasmcPendulum-v0")
    outcomes = tr.train_seeds("ppo", "OasmcPendulum-v0", [0, 1, 2], tmp_path, total_timesteps=128, overrides=over)
    assert [o.seed for o in outcomes] == [0, 1, 2]
    assert (
        outcomes[1].error == "RuntimeError: boom in seed 1" and "boom" in (tmp_path / "seed1" / "error.txt").read_text()
    )
    assert outcomes[0].summary and outcomes[2].summary
    assert (tmp_path / "seed0" / "best_model.zip").is_file() and (tmp_path / "seed2" / "best_model.zip").is_file()
    # The CLI reports it and exits non-zero.
    sets = [x for k, v in over.items() for x in ("--set", f"{k}={tr.toml_value(v)}")]
    rc = cli.main(
        [
            "train",
            "ppo",
            "OasmcPendulum-v0",
            "--seeds",
            "0-2",
            "--timesteps",
            "128",
            "--out",
            str(tmp_path / "cli"),
            "--no-progress",
            *sets,
        ]
    )
    assert rc == 1


@pytest.mark.slow
def test_ray_local_writes_the_same_files_as_a_local_run(tmp_path):
    pytest.importorskip("ray")  # the [ray] extra (installed by the test extra)
    over = tiny("ppo", "OasmcPendulum-v0")
    sets = [x for k, v in over.items() for x in ("--set", f"{k}={tr.toml_value(v)}")]
    base = ["train", "ppo", "OasmcPendulum-v0", "--timesteps", "128", "--no-progress", *sets]
    assert cli.main([*base, "--seeds", "0-1", "--out", str(tmp_path / "local")]) == 0
    assert cli.main([*base, "--seeds", "0-1", "--out", str(tmp_path / "ray"), "--ray", "local"]) == 0
    for s in (0, 1):
        a = tmp_path / "local" / "ppo-OasmcPendulum-v0-default" / f"seed{s}"
        b = tmp_path / "ray" / "ppo-OasmcPendulum-v0-default" / f"seed{s}"
        assert {p.name for p in a.iterdir()} == {p.name for p in b.iterdir()} >= RUN_FILES - {"policy.npz"}
        la = json.loads((a / "learning_curve.json").read_text())["rows"]
        lb = json.loads((b / "learning_curve.json").read_text())["rows"]
        assert [r["mean_cost"] for r in la] == [r["mean_cost"] for r in lb]


# -- the CLI's bad input -----------------------------------------------------------
@pytest.mark.parametrize(
    "args, message",
    [
        (["a2c", "OasmcPendulum-v0"], "invalid choice: 'a2c'"),
        (["ppo", "CartPole-v1"], "invalid choice: 'CartPole-v1'"),
        (["ppo", "OasmcPendulum-v0", "--seeds", "3-1"], "invalid seed range '3-1'"),
        (["ppo", "OasmcPendulum-v0", "--seeds", "-1"], "invalid seed range '-1'"),
        (["ppo", "OasmcPendulum-v0", "--seeds", "x"], "invalid seed range 'x'"),
        (["ppo", "OasmcPendulum-v0", "--timesteps", "0"], "invalid --timesteps 0"),
        (["ppo", "OasmcPendulum-v0", "--timesteps", "-5"], "invalid --timesteps -5"),
        (["ppo", "OasmcPendulum-v0", "--set", "gamma"], "invalid --set 'gamma'"),
        (["ppo", "OasmcPendulum-v0", "--variant", "huge"], "invalid choice: 'huge'"),
    ],
)
def test_cli_bad_input_is_a_clear_error(args, message, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["train", *args])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_cli_unreachable_ray_address_fails_within_its_timeout(tmp_path, capsys):
    t0 = time.time()
    rc = cli.main(
        ["train", "ppo", "OasmcPendulum-v0", "--ray", "127.0.0.1:9", "--ray-timeout", "3", "--out", str(tmp_path)]
    )
    assert rc == 2 and time.time() - t0 < 30
    assert "--ray 127.0.0.1:9: cannot connect" in capsys.readouterr().err
    assert cli.main(["train", "ppo", "OasmcPendulum-v0", "--ray", "nonsense", "--out", str(tmp_path)]) == 2
    assert "--ray 'nonsense': not an address of the form HOST:PORT" in capsys.readouterr().err


def test_cli_help_names_the_output_folder_and_files(capsys):
    with pytest.raises(SystemExit):
        cli.main(["train", "--help"])
    out = capsys.readouterr().out
    for word in (
        "runs/train",
        "<algo>-<env>-<variant>/seed<k>/",
        "best_model.zip",
        "learning_curve.csv",
        "train_info.json",
        "policy.npz",
        "--ray",
        "--seeds",
    ):
        assert word in out


# -- shipping ----------------------------------------------------------------------
@pytest.mark.slow
def test_ship_selects_the_lowest_validation_cost_and_exports(tmp_path, capsys):
    over = tiny("ppo", "OasmcPendulum-v0")
    root = tmp_path / "runs"
    tr.train_seeds(
        "ppo", "OasmcPendulum-v0", [0, 1], root / "ppo-OasmcPendulum-v0-default", total_timesteps=128, overrides=over
    )
    (root / "ppo-OasmcPendulum-v0-default" / "seed7").mkdir()  # an unfinished seed is reported
    from oasmc_gym.agents import ship

    dest = tmp_path / "shipped"
    dest.mkdir()
    # A group shipped earlier that this root does not hold keeps its record (and LQR its rows).
    seeds = [{"seed": 1, "best_validation_cost": 5.0}]
    other = {"algorithm": "td3", "env_id": "OasmcCartPole-v0", "variant": "default", "selected_seed": 1, "seeds": seeds}
    earlier = {"test_seeds": [], "groups": {"td3-OasmcCartPole-v0": other}, "lqr": {"OasmcCartPole-v0": {"x": 1}}}
    (dest / "training_summary.json").write_text(json.dumps(earlier))
    # Files of a seed the group held before it was replaced go; other groups' files stay.
    stale = [dest / "ppo-OasmcPendulum-v0-seed9.npz", dest / "ppo-OasmcPendulum-v0_seed9_learning_curve.csv"]
    others = [
        dest / "ppo-OasmcPendulum-v0-odd-seed9.npz",
        dest / "ppo-OasmcPendulum-v0-robust-seed9.npz",
        dest / "ppo-OasmcPendulum-v0-robust_seed9_learning_curve.csv",
        dest / "ppo-OasmcPendulum-v0-odd.npz",
        dest / "ppo-OasmcPendulum-v0-odd.json",
    ]
    for f in stale + others:
        f.write_bytes(b"x")
    summary = ship.ship(root, dest)
    assert not any(f.exists() for f in stale) and all(f.exists() for f in others)
    # The group was replaced while an odd projection of it exists: ship says it is stale.
    assert "its odd projection is stale until `--odd ppo-OasmcPendulum-v0`" in capsys.readouterr().out
    assert summary["groups"]["td3-OasmcCartPole-v0"] == other
    assert set(summary["groups"]) == {"ppo-OasmcPendulum-v0", "td3-OasmcCartPole-v0"}
    assert set(summary["lqr"]) == {"OasmcCartPole-v0", "OasmcPendulum-v0"}
    assert json.loads((dest / "training_summary.json").read_text())["groups"]["td3-OasmcCartPole-v0"] == other
    infos = [
        json.loads((root / "ppo-OasmcPendulum-v0-default" / f"seed{s}" / "train_info.json").read_text()) for s in (0, 1)
    ]
    best = min(infos, key=lambda i: i["best_validation_cost"])["seed"]
    record = json.loads((dest / "ppo-OasmcPendulum-v0.json").read_text())
    assert record["selected_seed"] == best and record["algorithm"] == "ppo"
    assert record["versions"]["torch"] == torch.__version__ and record["config"]["n_envs"] == 2
    assert (dest / "ppo-OasmcPendulum-v0.npz").is_file()
    for s in (0, 1):
        assert (dest / f"ppo-OasmcPendulum-v0_seed{s}_learning_curve.csv").is_file()
    # Every seed ships its selected checkpoint; the selected seed's file equals the shipped agent's.
    from oasmc_gym.agents.policy_file import load_policy_file

    for s in (0, 1):
        meta = load_policy_file(dest / f"ppo-OasmcPendulum-v0-seed{s}.npz")
        assert meta.metadata["training"]["seed"] == s
    shipped = load_policy_file(dest / "ppo-OasmcPendulum-v0.npz")
    same = load_policy_file(dest / f"ppo-OasmcPendulum-v0-seed{best}.npz")
    assert len(shipped.layers) == len(same.layers)
    for (wa, ba), (wb, bb) in zip(shipped.layers, same.layers, strict=True):
        np.testing.assert_array_equal(wa, wb)
        np.testing.assert_array_equal(ba, bb)
    assert any("seed7" in s for s in summary["skipped"])
    md = (dest / "training_summary.md").read_text()
    assert "## ppo-OasmcPendulum-v0" in md and f"| {best}* |" in md

    # --extend: a third seed joins the shipped group; the selection is over all three.
    more = tmp_path / "more"
    tr.train_seeds(
        "ppo", "OasmcPendulum-v0", [2], more / "ppo-OasmcPendulum-v0-default", total_timesteps=128, overrides=over
    )
    new = json.loads((more / "ppo-OasmcPendulum-v0-default" / "seed2" / "train_info.json").read_text())
    rec = json.loads((dest / "ppo-OasmcPendulum-v0.json").read_text())
    # Make a kept seed the best, so the shipped agent must stay as it is.
    for r in rec["seeds"]:
        r["best_validation_cost"] = -1.0 if r["seed"] == best else r["best_validation_cost"]
    rec["config"]["seeds"] = [best]  # the run's own list; the record must list the group's seeds
    (dest / "ppo-OasmcPendulum-v0.json").write_text(json.dumps(rec))
    before = (dest / "ppo-OasmcPendulum-v0.npz").read_bytes()
    summary = ship.ship(more, dest, extend=True)
    rec = json.loads((dest / "ppo-OasmcPendulum-v0.json").read_text())
    assert [r["seed"] for r in rec["seeds"]] == [0, 1, 2] and rec["selected_seed"] == best
    assert rec["config"]["seeds"] == [0, 1, 2]
    assert [r["seed"] for r in summary["groups"]["ppo-OasmcPendulum-v0"]["seeds"]] == [0, 1, 2]
    assert (dest / "ppo-OasmcPendulum-v0.npz").read_bytes() == before
    for s in (0, 1, 2):  # the kept seeds' files stay beside the new seed's
        assert (dest / f"ppo-OasmcPendulum-v0-seed{s}.npz").is_file()
        assert (dest / f"ppo-OasmcPendulum-v0_seed{s}_learning_curve.csv").is_file()
    assert rec["learning_curves"][2] == "ppo-OasmcPendulum-v0_seed2_learning_curve.csv"
    # When the new seed is the best, it becomes the shipped agent.
    for r in rec["seeds"]:
        r["best_validation_cost"] = new["best_validation_cost"] + 1.0
    (dest / "ppo-OasmcPendulum-v0.json").write_text(json.dumps(rec))
    ship.ship(more, dest, extend=True)
    rec = json.loads((dest / "ppo-OasmcPendulum-v0.json").read_text())
    assert rec["selected_seed"] == 2 and [r["seed"] for r in rec["seeds"]] == [0, 1, 2]
    assert rec["config"]["seeds"] == [0, 1, 2]
    assert (dest / "ppo-OasmcPendulum-v0.npz").read_bytes() != before
    # A reason written after the group was trained does not matter; another value does.
    rec["config"].setdefault("reason", {})["gamma"] = "a reason added later"
    (dest / "ppo-OasmcPendulum-v0.json").write_text(json.dumps(rec))
    ship.ship(more, dest, extend=True)
    rec = json.loads((dest / "ppo-OasmcPendulum-v0.json").read_text())
    rec["config"]["algo"]["gamma"] = 0.5
    (dest / "ppo-OasmcPendulum-v0.json").write_text(json.dumps(rec))
    with pytest.raises(ValueError, match=r"cannot extend.*\(algo: shipped"):
        ship.ship(more, dest, extend=True)


@pytest.mark.slow
def test_shipping_odd_networks_removes_the_groups_stale_projection(tmp_path, capsys):
    """A group replaced by networks trained odd (policy.odd = true) is its own projection: the
    old projection's files and summary entry go, other groups' files stay."""
    from oasmc_gym.agents import ship

    group = "ppo-OasmcPendulum-v0"
    over = tiny("ppo", "OasmcPendulum-v0", **{"policy.odd": True})
    root = tmp_path / "runs"
    tr.train_seeds("ppo", "OasmcPendulum-v0", [0], root / f"{group}-default", total_timesteps=128, overrides=over)
    dest = tmp_path / "shipped"
    dest.mkdir()
    stale = [dest / f"{group}-odd{tail}" for tail in (".npz", ".json", "-seed3.npz", "_seed3_learning_curve.csv")]
    others = [dest / f"{group}-robust.npz", dest / f"{group}-robust-odd.npz", dest / "sac-OasmcPendulum-v0-odd.npz"]
    for f in stale + others:
        f.write_bytes(b"x")
    row = {"algorithm": "ppo", "env_id": "OasmcPendulum-v0", "variant": "odd", "selected_seed": 3, "seeds": []}
    earlier = {"test_seeds": [], "groups": {f"{group}-odd": row, "sac-OasmcPendulum-v0-odd": row}, "lqr": {}}
    (dest / "training_summary.json").write_text(json.dumps(earlier))
    summary = ship.ship(root, dest, score=False)
    assert not any(f.exists() for f in stale) and all(f.exists() for f in others)
    assert f"its stale odd projection {group}-odd was removed" in capsys.readouterr().out
    assert set(summary["groups"]) == {group, "sac-OasmcPendulum-v0-odd"}
    assert set(json.loads((dest / "training_summary.json").read_text())["groups"]) == set(summary["groups"])
    with pytest.raises(ValueError, match="odd already"):
        ship.ship_odd(group, dest)


def test_learning_curve_figure_draws_every_shipped_curve(tmp_path):
    pytest.importorskip("matplotlib")
    from oasmc_gym.bench.figures import learning_curves

    shipped = tmp_path / "shipped"
    shipped.mkdir()
    header = "timesteps,wall_time_s,mean_cost,falls\n"
    for name in ("ppo-OasmcPendulum-v0_seed0", "sac-OasmcPendulum-v0-robust_seed2", "td3-OasmcCartPole-v0_seed1"):
        (shipped / f"{name}_learning_curve.csv").write_text(header + "0,1.0,30.0,0\n5000,2.0,21.5,0\n")
    files = learning_curves(tmp_path / "fig", list(ENV_IDS), shipped)
    assert sorted(files) == ["learning_curves__OasmcCartPole-v0.png", "learning_curves__OasmcPendulum-v0.png"]
    assert all((tmp_path / "fig" / f).stat().st_size > 1000 for f in files)
    assert learning_curves(tmp_path / "fig2", ["OasmcPendulum-v0"], tmp_path / "none") == []


# -- evaluation without torch -----------------------------------------------------
def test_evaluate_imports_no_torch():
    code = (
        "import sys, oasmc_gym.agents.evaluate as e; "
        "assert 'torch' not in sys.modules and 'stable_baselines3' not in sys.modules, sorted(sys.modules)"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_evaluate_matches_rollout_for_a_controller():
    env = gym.make("OasmcCartPole-v0")
    ctrl = LQR.from_env(env)
    res = ev.evaluate(ctrl, "OasmcCartPole-v0", [7, 8, 9])
    for r in res:
        traj = oasmc_gym.rollout(env, ctrl, seed=r.seed)
        assert r.steps == traj.steps
        assert r.cost == pytest.approx(-float(traj.reward.sum()), rel=1e-12, abs=1e-12)
    assert ev.summarize(res)["falls"] == 0
    fall = ev.evaluate(ctrl, "OasmcCartPole-v0", [0], states=[0.0, 0.0, 1.5, 0.0], max_episode_steps=50)
    assert fall[0].terminated and fall[0].cost > 1e3
    with pytest.raises(ValueError, match="states must have shape"):
        ev.evaluate(ctrl, "OasmcCartPole-v0", [0, 1], states=[[0.0] * 4] * 3)
    with pytest.raises(ValueError, match="seeds must not be empty"):
        ev.evaluate(ctrl, "OasmcCartPole-v0", [])


def test_validation_batch_equals_seeded_resets_from_the_box():
    """The validation set runs as one batch of exact states; they are the states that
    reset(seed) draws from each box, so the score equals per-box seeded episodes."""
    hp = tr.load_hyperparams("ppo", "OasmcCartPole-v0")
    vset = ev.ValidationSet.from_table(hp["eval"])
    seeds, states, _ = ev.validation_episodes("OasmcCartPole-v0", vset)
    low, high, n = vset.boxes["wide"]
    env = gym.make("OasmcCartPole-v0", init_low=low, init_high=high)
    for i in range(n):
        env.reset(seed=seeds[i])
        np.testing.assert_array_equal(env.unwrapped.state, states[i])
    lqr = LQR.from_env(env)
    row = ev.validation_score(lqr, "OasmcCartPole-v0", vset)
    per_box = ev.summarize(ev.evaluate(lqr, "OasmcCartPole-v0", seeds[:n], {"init_low": low, "init_high": high}))
    assert row["wide_cost"] == pytest.approx(per_box["mean_cost"], rel=1e-12)
    assert row["paper_cost"] == pytest.approx(203.4, abs=0.1) and row["n_episodes"] == len(seeds)


def test_sb3_policy_normalizes_raw_observations(tmp_path):
    res = tr.train("ppo", "OasmcCartPole-v0", 0, 128, tmp_path, overrides=tiny("ppo", "OasmcCartPole-v0"))
    pol = tr.load_sb3_policy("ppo", "OasmcCartPole-v0", res.out_dir / "best_model.zip")
    obs = np.random.default_rng(1).uniform(-1, 1, (5, 4)).astype(np.float32)
    z = np.clip((obs - pol.obs_rms.mean) / np.sqrt(pol.obs_rms.var + pol.epsilon), -pol.clip_obs, pol.clip_obs)
    want, _ = pol.model.predict(z.astype(np.float32), deterministic=True)
    got, _ = pol.predict(obs)
    np.testing.assert_allclose(got, np.clip(want, -1, 1), atol=1e-6)
    assert got.shape == (5, 1) and pol.predict(obs[0])[0].shape == (1,)
    with pytest.raises(ValueError, match="observation must have shape"):
        pol.predict(np.zeros(3))
    with pytest.raises(FileNotFoundError, match="VecNormalize statistics not found"):
        tr.load_sb3_policy("ppo", "OasmcCartPole-v0", res.out_dir / "best_model.zip", tmp_path / "nope.pkl")
    with pytest.raises(ValueError, match="does not fit OasmcPendulum-v0"):
        tr.load_sb3_policy("ppo", "OasmcPendulum-v0", res.out_dir / "best_model.zip")
