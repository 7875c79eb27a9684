"""Learned agents without torch: the policy file, the Rust MLP controller, the SB3 exporter."""

from __future__ import annotations

import copy
import itertools
import json
import pickle
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from conftest import CARTPOLE, ENV_IDS, PENDULUM

from oasmc_gym.agents import ALGORITHMS, shipped_agent
from oasmc_gym.agents.evaluate import ValidationSet, validation_score
from oasmc_gym.agents.policy_file import FORMAT, VERSION, load_policy_file, save_policy_file
from oasmc_gym.control import SMC, LearnedPolicy
from oasmc_gym.rollout import rollout

N_OBS = 10_000


def _random_obs(env: gym.Env, n: int, seed: int) -> np.ndarray:
    """Observations spread over (a bounded part of) the observation box, float32 like the env's."""
    high = np.minimum(env.observation_space.high, 15.0).astype(np.float64)
    return (np.random.default_rng(seed).uniform(-1.0, 1.0, size=(n, high.size)) * high).astype(np.float32)


def _write_net(path: Path, env_id: str, *, dims=(16, 16), activation="tanh", output="clip", normalize=True, seed=0):
    rng = np.random.default_rng(seed)
    obs_dim = 2 if env_id == PENDULUM else 4
    sizes = [obs_dim, *dims, 1]
    layers = [
        (rng.normal(0, 0.7, (o, i)).astype(np.float32), rng.normal(0, 0.3, o).astype(np.float32))
        for i, o in itertools.pairwise(sizes)
    ]
    meta = {
        "algorithm": "ppo",
        "env_id": env_id,
        "activation": activation,
        "output": output,
        "normalize_obs": normalize,
        "training": {"seed": seed},
    }
    kw = {}
    if normalize:
        meta.update(clip_obs=5.0, epsilon=1e-8)
        kw = {"obs_mean": rng.normal(0, 0.5, obs_dim), "obs_var": rng.uniform(0.2, 4.0, obs_dim)}
    return save_policy_file(path, layers, meta, **kw)


# --------------------------------------------------------------------------
# Torch-free import
# --------------------------------------------------------------------------
@pytest.mark.slow
def test_evaluation_path_imports_no_torch():
    """Loading and running a shipped agent, and the benchmark runner, never import torch."""
    code = (
        "import sys, gymnasium as gym, oasmc_gym\n"
        "from oasmc_gym.agents import shipped_agent\n"
        "from oasmc_gym.control import LearnedPolicy\n"
        "from oasmc_gym.rollout import rollout\n"
        "import dataclasses\n"
        "from oasmc_gym.bench.runner import Cell, run_cell\n"
        "from oasmc_gym.bench.scenarios import load_suite\n"
        "env = gym.make('OasmcCartPole-v0')\n"
        "rollout(env, LearnedPolicy.from_env(env), steps=10, seed=0)\n"
        "sc = next(s for s in load_suite('paper').scenarios if 'ppo' in s.controllers)\n"
        "row = run_cell(Cell(dataclasses.replace(sc, horizon=0.2), 'ppo', 0)).row\n"
        "assert row is not None and row['steps'] > 0, row\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'stable_baselines3'))\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# --------------------------------------------------------------------------
# Equality with stable-baselines3's deterministic predict
# --------------------------------------------------------------------------
def _sb3_model(algo: str, env_id: str, seed: int, odd: bool = False):
    th = pytest.importorskip("torch")
    sb3 = pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([lambda: gym.make(env_id)]), clip_obs=4.0)
    rng = np.random.default_rng(seed)
    # An odd policy trains under statistics of mean zero (SymmetricRunningMeanStd).
    shape = venv.observation_space.shape
    venv.obs_rms.mean = np.zeros(shape) if odd else rng.normal(0.0, 0.5, shape)
    venv.obs_rms.var = rng.uniform(0.1, 5.0, shape)
    venv.training = False
    cls = {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[algo]
    policy: Any = "MlpPolicy"
    if odd:
        from oasmc_gym.agents.symmetric import ODD_POLICIES

        policy = ODD_POLICIES[algo]
    model = cls(policy, venv, seed=seed, device="cpu", policy_kwargs={"net_arch": [64, 64]})
    # Spread the weights (the initial action layers are nearly zero), then
    # scale the output layer until the actions cover [-1, 1] with 10-50 % of
    # them saturated, so that the comparison covers the clip and the squash.
    gen = th.Generator().manual_seed(seed)
    pol = model.policy
    if algo == "ppo":
        last = pol.action_net.linear if odd else pol.action_net
    elif algo == "sac":
        last = pol.actor.mu.linear if odd else pol.actor.mu
    else:
        last = pol.actor.mu.net[-1] if odd else pol.actor.mu[-2]
    obs = venv.normalize_obs(_random_obs(gym.make(env_id), 2000, seed=seed))
    with th.no_grad():
        for p in pol.parameters():
            p.copy_(th.randn(p.shape, generator=gen) * 0.3)
        for _ in range(40):
            saturated = float((np.abs(model.predict(obs, deterministic=True)[0]) > 0.999).mean())
            if 0.1 <= saturated <= 0.5:
                break
            last.weight.mul_(1.3 if saturated < 0.1 else 0.8)
            last.bias.mul_(1.3 if saturated < 0.1 else 0.8)
    return model, venv


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("algo", ALGORITHMS)
def test_actions_equal_sb3_predict(tmp_path, env_id, algo):
    model, venv = _sb3_model(algo, env_id, seed=3)
    from oasmc_gym.agents.export import export_sb3

    path = export_sb3(model, tmp_path / "agent.npz", vecnormalize=venv, env_id=env_id, training={"seed": 3})
    env = gym.make(env_id)
    policy = LearnedPolicy.from_file(env, path)
    obs = _random_obs(env, N_OBS, seed=11)
    expected, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
    got, _ = policy.predict(obs)
    assert got.dtype == np.float32 and got.shape == (N_OBS, 1)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-5)
    # The test exercises the whole range, saturation included.
    assert 0.05 < (np.abs(got) > 0.999).mean() < 0.6 and (np.abs(got) < 0.9).mean() > 0.2
    meta = policy.metadata
    assert meta["algorithm"] == algo and meta["env_id"] == env_id and meta["training"]["seed"] == 3
    assert meta["activation"] == ("tanh" if algo == "ppo" else "relu")
    assert meta["output"] == ("clip" if algo == "ppo" else "tanh")
    assert "torch" in meta["training"]["versions"]
    assert meta["odd"] is False


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("algo", ALGORITHMS)
def test_an_odd_policy_equals_sb3_predict_and_is_odd(tmp_path, env_id, algo):
    model, venv = _sb3_model(algo, env_id, seed=5, odd=True)
    from oasmc_gym.agents.export import export_sb3

    path = export_sb3(model, tmp_path / "odd.npz", vecnormalize=venv, env_id=env_id)
    env = gym.make(env_id)
    policy = LearnedPolicy.from_file(env, path)
    assert policy.metadata["odd"] is True
    obs = _random_obs(env, N_OBS, seed=12)
    expected, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
    got, _ = policy.predict(obs)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-5)
    assert 0.05 < (np.abs(got) > 0.999).mean() < 0.6 and (np.abs(got) < 0.9).mean() > 0.2
    # Exactly odd, and exactly zero at the origin, although every layer has a bias.
    np.testing.assert_array_equal(policy.predict(-obs)[0], -got)
    assert policy.predict(np.zeros(obs.shape[1], np.float32))[0][0] == 0.0
    assert all(np.abs(b).max() > 0 for _, b in load_policy_file(path).layers)
    net = policy._core.network()
    assert net is not None and net["odd"] is True
    clone = pickle.loads(pickle.dumps(policy))
    np.testing.assert_array_equal(clone.predict(obs)[0], got)


def test_without_vecnormalize_the_raw_observation_is_the_input(tmp_path):
    model, _ = _sb3_model("ppo", CARTPOLE, seed=5)
    from oasmc_gym.agents.export import export_sb3

    path = export_sb3(model, tmp_path / "raw.npz", env_id=CARTPOLE)
    assert load_policy_file(path).obs_mean is None
    env = gym.make(CARTPOLE)
    obs = _random_obs(env, N_OBS, seed=2)
    expected, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(LearnedPolicy.from_file(env, path).predict(obs)[0], expected, rtol=0, atol=1e-5)


def test_every_env_has_a_shipped_ppo_agent():
    for env_id in ENV_IDS:
        assert load_policy_file(shipped_agent("ppo", env_id)).metadata["env_id"] == env_id


def test_exporter_refuses_what_it_cannot_express(tmp_path):
    pytest.importorskip("torch")
    from stable_baselines3 import PPO

    from oasmc_gym.agents.export import export_sb3

    with pytest.raises(TypeError, match="PPO, SAC or TD3"):
        export_sb3(object(), tmp_path / "x.npz", env_id=CARTPOLE)
    sde = PPO("MlpPolicy", gym.make(PENDULUM), use_sde=True, device="cpu")
    with pytest.raises(ValueError, match="gSDE"):
        export_sb3(sde, tmp_path / "x.npz", env_id=PENDULUM)
    model, _ = _sb3_model("ppo", PENDULUM, seed=0)
    with pytest.raises(ValueError, match="not plain JSON"):
        export_sb3(model, tmp_path / "x.npz", env_id=PENDULUM, training={"f": object()})


# --------------------------------------------------------------------------
# The controller: same machinery as the classical ones
# --------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("activation,output", [("tanh", "clip"), ("relu", "tanh")])
def test_rollout_equals_a_python_predict_step_loop(tmp_path, env_id, activation, output):
    path = _write_net(tmp_path / "p.npz", env_id, activation=activation, output=output)
    env = gym.make(env_id, obs_noise_std=0.01)
    policy = LearnedPolicy.from_file(env, path)
    tr = rollout(env, policy, steps=300, seed=4)
    surface = SMC.from_env(env)
    obs, _ = env.reset(seed=4)
    policy.reset(1)
    core = env.unwrapped
    xs, actions, s = [core.state.copy()], [], []
    for _ in range(tr.steps):
        s.append(surface.surface(core.t, core.state))
        a, _ = policy.predict(obs)
        actions.append(a[0])
        obs, _, terminated, truncated, _ = env.step(a)
        xs.append(core.state.copy())
        if terminated or truncated:
            break
    assert len(actions) == tr.steps
    np.testing.assert_array_equal(np.asarray(actions, dtype=np.float32), tr.action)
    np.testing.assert_array_equal(np.asarray(xs), tr.x)
    np.testing.assert_array_equal(np.asarray(s), tr.s_true)
    assert np.isnan(tr.k1).all() and np.isnan(tr.phi).all() and (tr.u_lqr == 0).all()
    np.testing.assert_array_equal(tr.u_cmd, tr.action.astype(np.float64) * core.max_input)


def test_batch_predict_equals_one_env_at_a_time_and_diagnostics_carry_the_smc_surface(tmp_path):
    env = gym.make(CARTPOLE)
    policy = LearnedPolicy.from_file(env, _write_net(tmp_path / "p.npz", CARTPOLE))
    obs = _random_obs(env, 513, seed=1)
    batch, _ = policy.predict(obs)
    single = np.array([policy.predict(o)[0] for o in obs])
    np.testing.assert_array_equal(batch, single)
    d = policy.diagnostics
    assert d["s"] == SMC.from_env(env).surface(0.0, obs[-1].astype(np.float64))
    assert d["u"] == float(single[-1][0]) * env.unwrapped.max_input


def test_pickle_and_deepcopy_keep_the_network(tmp_path):
    env = gym.make(PENDULUM)
    policy = LearnedPolicy.from_file(env, _write_net(tmp_path / "p.npz", PENDULUM))
    obs = _random_obs(env, 64, seed=9)
    for clone in (pickle.loads(pickle.dumps(policy)), copy.deepcopy(policy)):
        np.testing.assert_array_equal(clone.predict(obs)[0], policy.predict(obs)[0])
        assert clone.metadata == policy.metadata
        net = clone._core.network()
        assert net is not None and net["activation"] == "tanh" and len(net["layers"]) == 3


# --------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------
def _rewrite(src: Path, dst: Path, *, drop=(), add=None, meta_update=None, replace=None) -> Path:
    with np.load(src, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    for k in drop:
        del data[k]
    if meta_update is not None:
        meta = json.loads(str(data["metadata"]))
        meta.update(meta_update)
        data["metadata"] = np.array(json.dumps(meta))
    data.update(add or {})
    data.update(replace or {})
    with open(dst, "wb") as fh:
        np.savez(fh, **data)
    return dst


def test_bad_policy_files_are_value_errors_naming_the_file(tmp_path):
    env = gym.make(CARTPOLE)
    good = _write_net(tmp_path / "good.npz", CARTPOLE)
    LearnedPolicy.from_file(env, good)  # the base file is fine

    missing = tmp_path / "missing.npz"
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"PK\x03\x04 this is not a zip archive")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:200])
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, metadata=np.array([{"a": 1}], dtype=object))
    cases = {
        missing: "does not exist",
        garbage: "not a readable .npz",
        truncated: "not a readable .npz",
        pickled: "not a readable .npz",
        _rewrite(good, tmp_path / "nometa.npz", drop=["metadata"]): "no 'metadata'",
        _rewrite(good, tmp_path / "nobias.npz", drop=["layer1.bias"]): "missing layer1.bias",
        _rewrite(
            good, tmp_path / "extra.npz", add={"layer9.weight": np.zeros((1, 1), np.float32)}
        ): "unexpected layer9.weight",
        _rewrite(good, tmp_path / "foreign.npz", meta_update={"format": "other"}): "format 'other'",
        _rewrite(good, tmp_path / "v2.npz", meta_update={"version": 2}): "version 2",
        _rewrite(good, tmp_path / "badjson.npz", replace={"metadata": np.array("{not json")}): "not valid JSON",
        _rewrite(good, tmp_path / "act.npz", meta_update={"activation": "gelu"}): "activation 'gelu'",
        _rewrite(good, tmp_path / "odd.npz", meta_update={"odd": "yes"}): "odd must be true or false",
        _rewrite(
            good, tmp_path / "nan.npz", replace={"layer0.weight": np.full((16, 4), np.nan, np.float32)}
        ): "non-finite",
        _rewrite(
            good, tmp_path / "chain.npz", replace={"layer1.weight": np.zeros((16, 15), np.float32)}
        ): "layer1.weight takes 15 inputs",
        _rewrite(good, tmp_path / "var.npz", replace={"obs_var": -np.ones(4)}): "obs_var",
        _rewrite(good, tmp_path / "dims.npz", meta_update={"obs_dim": 3}): "obs_dim",
    }
    for path, what in cases.items():
        with pytest.raises(ValueError, match=what) as info:
            LearnedPolicy.from_file(env, path)
        assert str(path) in str(info.value), info.value


def test_a_policy_for_another_plant_or_shape_is_refused(tmp_path):
    pend = _write_net(tmp_path / "pend.npz", PENDULUM)
    with pytest.raises(ValueError, match=r"trained for 'OasmcPendulum-v0'.*'OasmcCartPole-v0'"):
        LearnedPolicy.from_file(gym.make(CARTPOLE), pend)
    # A file that claims the right env but has the other plant's input width.
    lying = _rewrite(pend, tmp_path / "lying.npz", meta_update={"env_id": CARTPOLE})
    with pytest.raises(ValueError, match=r"lying.npz does not fit OasmcCartPole-v0.*4 inputs"):
        LearnedPolicy.from_file(gym.make(CARTPOLE), lying)
    with pytest.raises(TypeError, match="path"):
        LearnedPolicy(gym.make(CARTPOLE), 3)  # type: ignore[arg-type]


def test_shipped_agent_lookup_errors():
    with pytest.raises(ValueError, match="unknown algorithm 'dqn'"):
        shipped_agent("dqn", CARTPOLE)
    with pytest.raises(ValueError, match=r"no shipped ppo agent \(variant 'nope'\) for OasmcCartPole-v0"):
        shipped_agent("ppo", CARTPOLE, "nope")
    with pytest.raises(TypeError, match="env_id"):
        shipped_agent("ppo", "../x")


def test_save_refuses_inconsistent_networks(tmp_path):
    meta = {"algorithm": "ppo", "env_id": PENDULUM, "activation": "tanh", "output": "clip", "normalize_obs": False}
    w = np.zeros((1, 2), np.float32)
    with pytest.raises(ValueError, match="bias"):
        save_policy_file(tmp_path / "a.npz", [(w, np.zeros(2, np.float32))], meta)
    with pytest.raises(ValueError, match="normalize_obs is false"):
        save_policy_file(tmp_path / "a.npz", [(w, np.zeros(1, np.float32))], meta, obs_mean=[0, 0], obs_var=[1, 1])
    p = save_policy_file(tmp_path / "a.npz", [(w, np.zeros(1, np.float32))], meta)
    pf = load_policy_file(p)
    assert pf.metadata["format"] == FORMAT and pf.metadata["version"] == VERSION and pf.obs_dim == 2


# --------------------------------------------------------------------------
# The odd projection of a shipped group (torch-free)
# --------------------------------------------------------------------------
def test_ship_odd_projects_every_seed_and_selects_by_validation(tmp_path, capsys):
    from oasmc_gym.agents import ship

    group = "ppo-OasmcPendulum-v0"
    src = Path(shipped_agent("ppo", PENDULUM)).parent
    for f in src.glob(f"{group}*"):
        if "-odd" not in f.name:
            (tmp_path / f.name).write_bytes(f.read_bytes())
    assert ship.main(["--odd", group, "--dest", str(tmp_path), "--no-score"]) == 0
    record = json.loads((tmp_path / f"{group}-odd.json").read_text())
    seeds = record["seeds"]
    rows = {r["seed"]: r for r in json.loads((tmp_path / f"{group}.json").read_text())["seeds"]}
    vset = ValidationSet.from_table(record["config"]["eval"])
    assert record["variant"] == "odd" and record["projection_of"] == group and len(seeds) >= 3
    assert record["selected_seed"] == min(seeds, key=lambda r: r["best_validation_cost"])["seed"]
    env = gym.make(PENDULUM)
    obs = _random_obs(env, 2000, seed=4)
    for r in seeds:
        plain = LearnedPolicy.from_file(env, tmp_path / f"{group}-seed{r['seed']}.npz")
        odd = LearnedPolicy.from_file(env, tmp_path / f"{group}-odd-seed{r['seed']}.npz")
        assert odd.metadata["odd"] is True and odd.metadata["training"]["odd_projection_of"].endswith(".npz")
        a, b = odd.predict(obs)[0], plain.predict(obs)[0]
        np.testing.assert_array_equal(odd.predict(-obs)[0], -a)
        # Where the network's output is not clipped, the projection is its odd part.
        bm = plain.predict(-obs)[0]
        inside = (np.abs(b) < 0.99) & (np.abs(bm) < 0.99)
        assert inside.mean() > 0.2
        np.testing.assert_allclose(a[inside], ((b - bm) / 2)[inside], atol=1e-6)
        # The network's cost is the one its checkpoint was selected by; the projection's is its own.
        assert r["network_validation_cost"] == rows[r["seed"]]["best_validation_cost"]
        assert r["best_validation_cost"] == pytest.approx(validation_score(odd, PENDULUM, vset)["mean_cost"], rel=1e-12)
    selected = LearnedPolicy.from_file(env, tmp_path / f"{group}-odd.npz")
    np.testing.assert_array_equal(
        selected.predict(obs)[0],
        LearnedPolicy.from_file(env, tmp_path / f"{group}-odd-seed{record['selected_seed']}.npz").predict(obs)[0],
    )
    assert f"## {group}-odd" in (tmp_path / "training_summary.md").read_text()
    # Run again on a group that has lost a seed: the projection of that seed goes too.
    plain_record = json.loads((tmp_path / f"{group}.json").read_text())
    gone = plain_record["seeds"].pop()["seed"]
    (tmp_path / f"{group}.json").write_text(json.dumps(plain_record), encoding="utf-8")
    assert ship.main(["--odd", group, "--dest", str(tmp_path), "--no-score"]) == 0
    assert not (tmp_path / f"{group}-odd-seed{gone}.npz").exists()
    assert (tmp_path / f"{group}-odd-seed{plain_record['seeds'][0]['seed']}.npz").is_file()
    record = json.loads((tmp_path / f"{group}-odd.json").read_text())
    capsys.readouterr()
    # Bad input: an unknown group, a group that is odd already, --odd with a runs folder.
    assert ship.main(["--odd", "ppo-Nope-v0", "--dest", str(tmp_path)]) == 2
    assert "no shipped group 'ppo-Nope-v0'" in capsys.readouterr().err
    (tmp_path / f"{group}-odd.json").write_text(
        json.dumps({**record, "seeds": [{"seed": seeds[0]["seed"]}]}), encoding="utf-8"
    )
    assert ship.main(["--odd", f"{group}-odd", "--dest", str(tmp_path)]) == 2
    assert "odd already" in capsys.readouterr().err
    assert ship.main([str(tmp_path), "--odd", group]) == 2


# --------------------------------------------------------------------------
# The shipped seed re-selected on a larger validation set (torch-free)
# --------------------------------------------------------------------------
def _copy_group(group: str, dest: Path, *, odd: bool = False) -> None:
    src = Path(shipped_agent("ppo", PENDULUM)).parent
    for f in src.glob(f"{group}*"):
        if odd or "-odd" not in f.name:
            (dest / f.name).write_bytes(f.read_bytes())
    (dest / "training_summary.json").write_bytes((src / "training_summary.json").read_bytes())


def test_select_ships_the_cheapest_seed_on_the_selection_set(tmp_path, monkeypatch, capsys):
    from oasmc_gym.agents import ship

    group = "ppo-OasmcPendulum-v0"
    _copy_group(group, tmp_path)
    monkeypatch.setattr(ship, "selection_table", lambda algo, env_id, variant="default": {"default": 24})
    record = json.loads((tmp_path / f"{group}.json").read_text())
    table = copy.deepcopy(record["config"]["eval"])
    table["boxes"]["default"]["n_episodes"] = 24
    vset = ValidationSet.from_table(table)
    env = gym.make(PENDULUM)
    costs = {
        r["seed"]: validation_score(
            LearnedPolicy.from_file(env, tmp_path / f"{group}-seed{r['seed']}.npz"), PENDULUM, vset
        )
        for r in record["seeds"]
    }
    best = min(costs, key=lambda k: costs[k]["mean_cost"])
    # Pretend the small validation set chose another seed: select must move the record to `best`,
    # with that seed's run (budget, command, reproduce command).
    record["selected_seed"] = next(k for k in costs if k != best)
    record.update(command="stale", reproduce="stale", budget={"total_timesteps": -1})
    (tmp_path / f"{group}.json").write_text(json.dumps(record), encoding="utf-8")
    assert ship.main(["--select", group, "--dest", str(tmp_path)]) == 0
    assert f"{group}: seed {best} (" in capsys.readouterr().out
    rec = json.loads((tmp_path / f"{group}.json").read_text())
    assert rec["selected_seed"] == best
    assert rec["selection_set"] == {"n_episodes": {"default": 24}, "seed_start": vset.seed_start, "episodes": 25}
    assert "24 default starts" in rec["selection"] and rec["select_command"].endswith(f"--select {group}")
    for r in rec["seeds"]:
        assert r["selection_cost"] == pytest.approx(costs[r["seed"]]["mean_cost"], rel=1e-12)
        assert r["selection_falls"] == costs[r["seed"]]["falls"]
    # The shipped file is the selected seed's network; the record describes that seed's run.
    seed_file = load_policy_file(tmp_path / f"{group}-seed{best}.npz")
    shipped = load_policy_file(tmp_path / f"{group}.npz")
    for (wa, ba), (wb, bb) in zip(shipped.layers, seed_file.layers, strict=True):
        np.testing.assert_array_equal(wa, wb)
        np.testing.assert_array_equal(ba, bb)
    np.testing.assert_array_equal(shipped.obs_mean, seed_file.obs_mean)
    assert shipped.metadata["training"]["selection"] == rec["selection"]
    training = seed_file.metadata["training"]
    assert rec["command"] == training["command"] and rec["reproduce"] == ship.reproduce_command(training)
    assert rec["budget"] == {k: training[k] for k in ("total_timesteps", "best_timesteps", "wall_time_s")}
    assert rec["export_check"]["max_abs_action_difference"] is None  # checked when the seed shipped
    summary = json.loads((tmp_path / "training_summary.json").read_text())
    assert summary["groups"][group]["selected_seed"] == best
    assert all("selection_cost" in r for r in summary["groups"][group]["seeds"])
    md = (tmp_path / "training_summary.md").read_text()
    assert "selection_cost" in md and f"| {best}* |" in md
    # Running it again changes nothing.
    before = (tmp_path / f"{group}.json").read_text()
    assert ship.main(["--select", group, "--dest", str(tmp_path)]) == 0
    assert (tmp_path / f"{group}.json").read_text() == before


def test_select_bad_input(tmp_path, monkeypatch, capsys):
    from oasmc_gym.agents import ship

    group = "ppo-OasmcPendulum-v0"
    _copy_group(group, tmp_path)
    # The pendulum tables have no selection set: the validation set's choice stays.
    with pytest.raises(ValueError, match="has no selection table for OasmcPendulum-v0"):
        ship.select(group, tmp_path)
    assert ship.main(["--select", "ppo-Nope-v0", "--dest", str(tmp_path)]) == 2
    assert "no shipped group 'ppo-Nope-v0'" in capsys.readouterr().err
    assert ship.main(["--select", group, "--odd", group, "--dest", str(tmp_path)]) == 2
    assert "--select takes shipped group names alone" in capsys.readouterr().err
    monkeypatch.setattr(ship, "selection_table", lambda algo, env_id, variant="default": {"wide": 8})
    with pytest.raises(ValueError, match=r"names boxes \['wide'\] that the validation set does not have"):
        ship.select(group, tmp_path)
    monkeypatch.setattr(ship, "selection_table", lambda algo, env_id, variant="default": {"default": 4})
    record = json.loads((tmp_path / f"{group}.json").read_text())
    (tmp_path / f"{group}-seed{record['seeds'][-1]['seed']}.npz").unlink()
    with pytest.raises(ValueError, match=r"the file of seed \d+, .* is missing"):
        ship.select(group, tmp_path)
    monkeypatch.undo()
    monkeypatch.setattr(ship, "selection_table", lambda algo, env_id, variant="default": {"default": 4})
    empty = {**json.loads((tmp_path / f"{group}.json").read_text()), "seeds": []}
    (tmp_path / "empty.json").write_text(json.dumps(empty), encoding="utf-8")
    with pytest.raises(ValueError, match="empty: the record lists no seeds"):
        ship.select("empty", tmp_path)
    monkeypatch.undo()
    # The selection table's counts: integers in 1..1000 (a box's block of validation seeds).
    hp = tmp_path / "hp"
    hp.mkdir()
    monkeypatch.setattr(ship, "_HYPERPARAMS_DIR", hp)
    for bad in ("0", "1001", "true", '"many"', "2.5"):
        (hp / "ppo.toml").write_text(f'["OasmcCartPole-v0".selection]\nn_episodes = {{ wide = {bad} }}\n')
        with pytest.raises(ValueError, match=r"n_episodes.wide = .*: expected an integer in 1\.\.1000"):
            ship.selection_table("ppo", CARTPOLE)
    (hp / "ppo.toml").write_text(
        '["OasmcCartPole-v0".selection]\nn_episodes = { wide = 5 }\n'
        '["OasmcCartPole-v0".variants.robust.selection]\nn_episodes = { wide = 7 }\n'
    )
    assert ship.selection_table("ppo", CARTPOLE) == {"wide": 5} == ship.selection_table("ppo", CARTPOLE, "odd")
    assert (
        ship.selection_table("ppo", CARTPOLE, "robust")
        == {"wide": 7}
        == ship.selection_table("ppo", CARTPOLE, "robust-odd")
    )
    # A variant's selection table merges over the top table's, as load_hyperparams merges it.
    (hp / "ppo.toml").write_text(
        '["OasmcCartPole-v0".selection]\nn_episodes = { wide = 5 }\ncheckpoints = 8\n'
        '["OasmcCartPole-v0".variants.robust.selection]\ncheckpoints = 1\n'
    )
    assert ship.selection_table("ppo", CARTPOLE, "robust") == {"wide": 5}
    assert ship.selection_table("ppo", PENDULUM) is None
    for bad in ("n_episode = { wide = 5 }", "n_episodes = 5", "n_episodes = { wide = 5 }\nextra = 1"):
        (hp / "ppo.toml").write_text(f'["OasmcCartPole-v0".selection]\n{bad}\n')
        with pytest.raises(ValueError, match=r"\.selection\]: expected n_episodes = .* optionally checkpoints"):
            ship.selection_table("ppo", CARTPOLE)
    # How many checkpoints training keeps for the selection set: an integer in 1..100.
    for bad in ("0", "101", "true", "2.5", '"all"'):
        (hp / "ppo.toml").write_text(
            f'["OasmcCartPole-v0".selection]\nn_episodes = {{ wide = 5 }}\ncheckpoints = {bad}\n'
        )
        with pytest.raises(ValueError, match=r"checkpoints = .*: expected an integer in 1\.\.100"):
            ship.selection_table("ppo", CARTPOLE)
    (hp / "ppo.toml").write_text('["OasmcCartPole-v0".selection]\nn_episodes = { wide = 5 }\ncheckpoints = 8\n')
    assert ship.selection_table("ppo", CARTPOLE) == {"wide": 5}
    assert ship.parse_selection({"n_episodes": {"wide": 5}, "checkpoints": 8}) == ({"wide": 5}, 8)
    assert ship.parse_selection({"n_episodes": {"wide": 5}}) == ({"wide": 5}, 1)
    with pytest.raises(ValueError, match="unknown algorithm 'a2c'"):
        ship.selection_table("a2c", CARTPOLE)


def test_a_guarded_run_with_kept_checkpoints_is_reproduced_up_to_the_last_kept_one():
    """Up to the last kept checkpoint the same checkpoints are the lowest so far, so the rerun
    keeps and selects the same ones; up to the selected step alone it might not."""
    from oasmc_gym.agents import ship

    info = {
        "command": "oasmc-bench train td3 OasmcCartPole-v0 --seeds 0 --timesteps 100000 --variant default",
        "requested_timesteps": 100000,
        "stopped_by_wall_time": True,
        "best_timesteps": 40000,
        "hyperparams": {"algo": {}},
        "checkpoint_selection": {"checkpoints": [{"timesteps": t} for t in (55000, 40000, 70000)]},
    }
    assert ship.reproduce_command(info) == (
        "oasmc-bench train td3 OasmcCartPole-v0 --seeds 0 --timesteps 70000 --variant default --set 'max_wall_time_s=0'"
    )
    assert "--timesteps 40000 " in str(ship.reproduce_command({**info, "checkpoint_selection": None}))
    assert ship.reproduce_command({**info, "stopped_by_wall_time": False}) == info["command"]


def test_ship_odd_selects_on_the_selection_set_when_the_table_has_one(tmp_path, monkeypatch):
    from oasmc_gym.agents import ship

    group = "ppo-OasmcPendulum-v0"
    _copy_group(group, tmp_path)
    monkeypatch.setattr(ship, "selection_table", lambda algo, env_id, variant="default": {"default": 12})
    record = ship.ship_odd(group, tmp_path, score=False)
    assert record["selection_set"]["n_episodes"] == {"default": 12}
    assert record["selected_seed"] == min(record["seeds"], key=lambda r: r["selection_cost"])["seed"]
    assert json.loads((tmp_path / f"{group}-odd.json").read_text())["selected_seed"] == record["selected_seed"]
    # The projection's record describes the selected seed's run, then the projection.
    seed = load_policy_file(tmp_path / f"{group}-seed{record['selected_seed']}.npz").metadata["training"]
    assert record["reproduce"] == f"{ship.reproduce_command(seed)}, then python -m oasmc_gym.agents.ship --odd {group}"
    assert record["budget"]["total_timesteps"] == seed["total_timesteps"]


def test_shipped_cartpole_agents_are_the_cheapest_seed_of_their_selection_set():
    """Every shipped group whose hyperparameter table has a selection set was re-selected on
    it (``ship --select``) after its last change: its record names the set and ships the seed
    with the lowest selection cost, whose file it is."""
    from oasmc_gym.agents import ship

    checked = 0
    for path in sorted(ship.SHIPPED_DIR.glob("*.json")):
        if path.name.startswith("training_summary"):
            continue
        rec = json.loads(path.read_text())
        table = ship.selection_table(rec["algorithm"], rec["env_id"], rec.get("variant", "default"))
        if table is None:
            assert "selection_set" not in rec, path.name
            continue
        assert rec["selection_set"]["n_episodes"] == table, path.name
        assert all("selection_cost" in r for r in rec["seeds"]), path.name
        assert rec["selected_seed"] == min(rec["seeds"], key=lambda r: r["selection_cost"])["seed"], path.name
        shipped = load_policy_file(path.with_suffix(".npz"))
        seed = load_policy_file(path.with_name(f"{path.stem}-seed{rec['selected_seed']}.npz"))
        for (wa, ba), (wb, bb) in zip(shipped.layers, seed.layers, strict=True):
            np.testing.assert_array_equal(wa, wb)
            np.testing.assert_array_equal(ba, bb)
        np.testing.assert_array_equal(shipped.obs_mean, seed.obs_mean)
        np.testing.assert_array_equal(shipped.obs_var, seed.obs_var)
        assert shipped.metadata.get("odd", False) == seed.metadata.get("odd", False), path.name
        checked += 1
    assert checked >= 6  # PPO, SAC, its odd projection and TD3 on the cart-pole; the robust PPO and SAC


def test_every_shipped_record_reproduces_its_selected_seed():
    """A record's budget and reproduce command are those of the seed it ships (for a projection:
    of the network it projects), whatever chose the seed."""
    from oasmc_gym.agents import ship

    for path in sorted(ship.SHIPPED_DIR.glob("*.json")):
        if path.name.startswith("training_summary"):
            continue
        rec = json.loads(path.read_text())
        if rec.get("reproduce") is None:
            continue
        assert f"--seeds {rec['selected_seed']} " in rec["reproduce"], path.name
        training = load_policy_file(path.with_name(f"{path.stem}-seed{rec['selected_seed']}.npz")).metadata["training"]
        assert rec["budget"]["total_timesteps"] == training["total_timesteps"], path.name


# --------------------------------------------------------------------------
# The README's table of shipped agents is generated from the summary
# --------------------------------------------------------------------------
def test_the_readme_table_of_shipped_agents_is_the_summary():
    from oasmc_gym.agents import ship

    readme = Path(__file__).resolve().parents[1] / "README.md"
    summary = json.loads((ship.SHIPPED_DIR / "training_summary.json").read_text(encoding="utf-8"))
    text = readme.read_text(encoding="utf-8")
    table = text.split(ship.README_TABLE_BEGIN)[1].split(ship.README_TABLE_END)[0].strip()
    assert table == ship.readme_table(summary), "README out of date: python -m oasmc_gym.agents.ship --readme README.md"
    # Every shipped group has its row, and the shipped seed's numbers are in it.
    for name, g in summary["groups"].items():
        shipped = next(r for r in g["seeds"] if r["seed"] == g["selected_seed"])
        rows = [line for line in table.splitlines() if f"{len(g['seeds'])} (shipped: {g['selected_seed']})" in line]
        assert any(f"{shipped['paper_cost']:.4g} (" in line for line in rows), name


def test_write_readme_table_rewrites_between_the_markers(tmp_path):
    from oasmc_gym.agents import ship

    summary = json.loads((ship.SHIPPED_DIR / "training_summary.json").read_text(encoding="utf-8"))
    group = summary["groups"]["ppo-OasmcPendulum-v0"]
    group["seeds"][0]["paper_cost"] = 12.5  # a changed seed changes its row
    group["selected_seed"] = group["seeds"][0]["seed"]
    (tmp_path / "s.json").write_text(json.dumps(summary), encoding="utf-8")
    readme = tmp_path / "README.md"
    readme.write_text(f"head\n{ship.README_TABLE_BEGIN}\nold\n{ship.README_TABLE_END}\ntail\n", encoding="utf-8")
    assert ship.write_readme_table(readme, tmp_path / "s.json") is True
    text = readme.read_text(encoding="utf-8")
    assert text.startswith("head\n") and text.endswith("tail\n") and "old" not in text
    assert "| PPO | pendulum | 3 (shipped: 0) | 12.5 (1.33×) |" in text
    assert ship.write_readme_table(readme, tmp_path / "s.json") is False
    readme.write_text("no markers\n", encoding="utf-8")
    with pytest.raises(ValueError, match="marker"):
        ship.write_readme_table(readme, tmp_path / "s.json")
    readme.write_text(f"{ship.README_TABLE_END}\n{ship.README_TABLE_BEGIN}\n", encoding="utf-8")
    with pytest.raises(ValueError, match="after it"):
        ship.write_readme_table(readme, tmp_path / "s.json")
    # The command line: the summary of --dest, and bad combinations.
    readme.write_text(f"{ship.README_TABLE_BEGIN}\n{ship.README_TABLE_END}\n", encoding="utf-8")
    (tmp_path / "training_summary.json").write_text(json.dumps(summary), encoding="utf-8")
    assert ship.main(["--readme", str(readme), "--dest", str(tmp_path)]) == 0
    assert "| PPO | pendulum | 3 (shipped: 0) | 12.5 (1.33×) |" in readme.read_text(encoding="utf-8")
    assert ship.main(["--readme", str(readme), "--extend"]) == 2
    assert ship.main([]) == 2  # nothing to do
    # A projection of a non-default group names both.
    robust_odd = {**summary["groups"]["ppo-OasmcCartPole-v0-robust"], "variant": "robust-odd"}
    table = ship.readme_table({**summary, "groups": {"ppo-OasmcCartPole-v0-robust-odd": robust_odd}})
    assert "| PPO (robust, odd) | cart-pole |" in table and "the robust group's networks |" in table
    # A summary without test scores (shipped with --no-score) cannot make the table.
    for r in group["seeds"]:
        del r["paper_cost"]
    (tmp_path / "training_summary.json").write_text(json.dumps(summary), encoding="utf-8")
    with pytest.raises(ValueError, match="no test scores"):
        ship.readme_table(summary)
    assert ship.main(["--readme", str(readme), "--dest", str(tmp_path)]) == 2
    group["selected_seed"] = 99
    with pytest.raises(ValueError, match="shipped seed 99 has no row"):
        ship.readme_table(summary)


def test_training_summary_markdown_takes_the_union_of_the_seed_rows_keys():
    """Seeds shipped at different times may carry different scores (a kept seed has a
    selection cost, a new one not yet): the table has every column and blanks where a row
    has no value."""
    from oasmc_gym.agents import ship

    group = {
        "selected_seed": 1,
        "seeds": [{"seed": 0, "best_validation_cost": 2.0}, {"seed": 1, "selection_cost": 3.0}],
    }
    md = ship._markdown({"groups": {"g": group}, "skipped": []})
    assert "| seed | best_validation_cost | selection_cost |" in md
    assert "| 0 | 2 |  |" in md and "| 1* |  | 3 |" in md
