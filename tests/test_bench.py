"""The benchmark harness: scenario validation, an end-to-end run, fresh folders, resume, failures."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

import oasmc_gym

from oasmc_gym.bench import cli
from oasmc_gym.bench.report import ResultLog
from oasmc_gym.bench.scenarios import ScenarioError, builtin_suites, load_suite

TINY = """
[suite]
name = "tiny"
description = "a small suite for tests"

[[scenario]]
name = "pend"
env = "OasmcPendulum-v0"
dt = 0.01
horizon = 2.0
seeds = [0, 1]
disturbance_phase = "random"
controllers = ["zero", "lqr", "smc", "oasmc", "oasmc:paper"]
[scenario.params."oasmc:paper"]
mode = "paper"

[[scenario]]
name = "cart"
env = "OasmcCartPole-v0"
dt = 0.01
horizon = 2.0
state = [0.5, 0.0, 0.1, 0.0]
controllers = ["lqr", "osmc"]
sweep = { key = "env_kwargs.max_force", values = [50.0, 20.0] }
"""


def write(tmp_path: Path, text: str, name: str = "suite.toml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def run_dirs(out: Path) -> list[Path]:
    return sorted(p for p in out.iterdir() if p.is_dir())


def test_builtin_suites_load():
    """Every shipped suite validates (env kwargs and controller parameters are built once at load time)."""
    suites = builtin_suites()
    assert {"paper", "rl-vs-control", "robustness"} <= set(suites)
    for path in suites.values():
        suite = load_suite(path)
        assert suite.scenarios and all(s.controllers for s in suite.scenarios)
    paper = load_suite("paper")
    names = [s.name for s in paper.scenarios]
    assert "pendulum-1kHz" in names and "cartpole-1kHz" in names
    cart = next(s for s in paper.scenarios if s.name == "cartpole-1kHz")
    assert cart.state == pytest.approx((5.0, 0.0, -math.pi / 3, 0.0))
    robust = load_suite("robustness")
    period = [s for s in robust.scenarios if s.name.startswith("pendulum-period")]
    assert [s.dt for s in period] == [0.001, 0.002, 0.005, 0.01, 0.02]
    for env in ("pendulum", "cartpole"):
        mismatch = [s for s in robust.scenarios if s.name.startswith(f"{env}-mismatch")]
        assert len(mismatch) == 4 and all(s.sweep_point[0] == "true_kwargs.m" for s in mismatch)
        for s in mismatch:
            # The design env keeps the nominal mass, the true plant gets the swept one.
            assert s.make_env(0).unwrapped.nominal_params["m"] == (1.0 if env == "pendulum" else 0.1)
            assert s.make_env(0, true_plant=True).unwrapped.nominal_params["m"] == s.true_kwargs["m"]
        noise = [s for s in robust.scenarios if s.name.startswith(f"{env}-noise")]
        assert [s.env_kwargs["obs_noise_std"] for s in noise] == [0.0, 0.003, 0.01, 0.03, 0.1]
        assert all("ppo" in s.controllers and "zero" in s.controllers for s in noise)
        for s in noise:
            std = s.make_env(s.seeds[0]).unwrapped.obs_noise_std
            assert (std == s.env_kwargs["obs_noise_std"]).all() and len(std) == (2 if env == "pendulum" else 4)


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\ncolour=1\n", ["colour", "allowed keys"]),
        ("[[scenario]]\nname='a'\nenv='Pendulum-v1'\ncontrollers=['lqr']\n", ["env", "OasmcPendulum-v0"]),
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['pid']\n", ["controllers", "pid", "oasmc"]),
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\ndt=-1\n", ["dt", "> 0"]),
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\ndt='fast'\n", ["dt", "number"]),
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\nseeds=[-1]\n", ["seeds"]),
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\nstate=[1,2,3]\n", ["state", "2 numbers"]),
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['smc']\n[scenario.params.smc]\nlam=-1.0\n",
         ["params.smc", "lam"]),
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\n[scenario.env_kwargs]\nm=0.0\n",
         ["env_kwargs", "m = 0"]),
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\n[scenario.env_kwargs]\ndt=0.1\n",
         ["env_kwargs.dt"]),
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\nsweep={key='mass', values=[1]}\n",
         ["sweep.key", "mass"]),
        ("[suite]\nnme='x'\n[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\n", ["suite.nme"]),
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr', 'lqr']\n", ["twice"]),
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\n[[scenario]]\nname='a'\n"
         "env='OasmcPendulum-v0'\ncontrollers=['lqr']\n", ["unique"]),
        ("[[scenario]\nname='a'\n", ["not valid TOML"]),
        ("[suite]\nname='x'\n", ["[[scenario]]"]),
        # Learned agents: a missing policy file, an algorithm with no shipped agent, a foreign parameter.
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['ppo']\n[scenario.params.ppo]\n"
         "path='/nonexistent/agent.npz'\n", ["params.ppo.path", "/nonexistent/agent.npz", "does not exist"]),
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['sac']\n[scenario.params.sac]\nk1=1\n",
         ["params.sac.k1", "sac takes only 'path'"]),
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['dqn']\n", ["unknown controller 'dqn'", "td3"]),
    ],
)
def test_bad_scenario_files_name_file_key_and_allowed_values(tmp_path, text, needles):
    """A malformed or invalid suite raises ScenarioError (a ValueError) naming the file, the key and what is allowed."""
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as err:
        load_suite(path)
    msg = str(err.value)
    assert str(path) in msg
    for n in needles:
        assert n in msg, (n, msg)
    assert isinstance(err.value, ValueError)


def test_a_missing_shipped_agent_fails_at_load_naming_algorithm_and_env(tmp_path, monkeypatch):
    """An agent entry without ``path`` needs a shipped agent for its env: without one, the suite does not load."""
    import oasmc_gym.agents

    empty = tmp_path / "no-agents"
    empty.mkdir()
    monkeypatch.setattr(oasmc_gym.agents, "_shipped_dir", lambda: empty)
    path = write(tmp_path, "[[scenario]]\nname='a'\nenv='OasmcCartPole-v0'\ncontrollers=['lqr', 'td3:wide']\n")
    with pytest.raises(ScenarioError, match=r"scenario 'a'\.controllers: td3:wide.*no shipped td3 agent for OasmcCartPole-v0"):
        load_suite(path)


def test_unknown_suite_name_lists_the_builtin_ones():
    """A name that is neither a file nor a built-in suite says which suites exist."""
    with pytest.raises(ScenarioError, match="paper"):
        load_suite("no-such-suite")


def test_end_to_end_run_writes_consistent_outputs(tmp_path):
    """A tiny suite runs through the CLI and writes report, CSV, JSON, JSONL and figures that agree with each other."""
    suite = write(tmp_path, TINY)
    out = tmp_path / "runs"
    assert cli.main(["run", str(suite), "--out", str(out), "--workers", "1"]) == 0
    (run,) = run_dirs(out)
    for name in ("config.json", "results.csv", "results.json", "results.jsonl", "report.md"):
        assert (run / name).is_file(), name
    n_cells = 5 * 2 + 2 * 2
    with open(run / "results.csv", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == n_cells
    data = json.loads((run / "results.json").read_text(encoding="utf-8"))
    assert len(data["results"]) == n_cells
    assert data["config"]["versions"]["numpy"] and data["config"]["suite"]["name"] == "tiny"
    by_key = {(r["scenario"], r["controller"], int(r["seed"])): r for r in data["results"]}
    for r in rows:
        j = by_key[(r["scenario"], r["controller"], int(r["seed"]))]
        assert math.isclose(float(r["cost"]), j["cost"], rel_tol=1e-12)
    # Random disturbance phases differ per seed, so the two pendulum seeds differ.
    lqr = [r for r in data["results"] if r["scenario"] == "pend" and r["controller"] == "lqr"]
    assert lqr[0]["cost"] != lqr[1]["cost"]
    report = (run / "report.md").read_text(encoding="utf-8")
    for name in ("pend", "cart[env_kwargs.max_force=20.0]", "oasmc:paper", "| zero |"):
        assert name in report
    figs = list((run / "figures").glob("*.png"))
    assert any("surface" in f.name for f in figs) and any("metrics" in f.name for f in figs)
    assert any(f.name == "cart__sweep__env_kwargs_max_force.png" for f in figs)
    for f in figs:
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # Report figures point at files that exist.
    for line in report.splitlines():
        if line.startswith("![") and "](" in line:
            assert (run / line.split("](", 1)[1].rstrip(")")).is_file()


NOISE_SWEEP = """
[suite]
name = "noise"

[[scenario]]
name = "cart-noise"
env = "OasmcCartPole-v0"
dt = 0.01
horizon = 3.0
seeds = [0, 1]
disturbance_phase = "random"
controllers = ["zero", "lqr", "oasmc"]
sweep = { key = "env_kwargs.obs_noise_std", values = [0.0, 0.01] }
"""


def test_measurement_noise_sweep_end_to_end(tmp_path):
    """The noise sweep: each seed keeps its initial state and disturbance at every noise level (common random
    numbers: the zero input, blind to the noise, is identical), noise makes the feedback controllers chatter, and
    the sweep figure is drawn."""
    out = tmp_path / "runs"
    assert cli.main(["run", str(write(tmp_path, NOISE_SWEEP)), "--out", str(out), "--workers", "1"]) == 0
    (run,) = run_dirs(out)
    rows = json.loads((run / "results.json").read_text(encoding="utf-8"))["results"]
    assert len(rows) == 2 * 3 * 2
    by = {(r["controller"], r["seed"], float(r["sweep_value"])): r for r in rows}
    for seed in (0, 1):
        clean, noisy = by[("zero", seed, 0.0)], by[("zero", seed, 0.01)]
        assert {k: clean[k] for k in ("cost", "initial_error", "steps")} == {k: noisy[k] for k in ("cost", "initial_error", "steps")}
        assert by[("lqr", seed, 0.0)]["initial_error"] == by[("lqr", seed, 0.01)]["initial_error"]
        for ctrl in ("lqr", "oasmc"):
            assert by[(ctrl, seed, 0.01)]["chattering_energy"] > 10 * by[(ctrl, seed, 0.0)]["chattering_energy"]
            assert by[(ctrl, seed, 0.01)]["cost"] > by[(ctrl, seed, 0.0)]["cost"]
    assert (run / "figures" / "cart-noise__sweep__env_kwargs_obs_noise_std.png").is_file()
    report = (run / "report.md").read_text(encoding="utf-8")
    assert "cart-noise[env_kwargs.obs_noise_std=0.01]" in report


def test_sweep_series_means_over_seeds_and_sorts():
    from oasmc_gym.bench.figures import sweep_series

    rows = [
        {"scenario": "a[k=2]", "sweep_key": "env_kwargs.k", "sweep_value": 2.0, "controller": "lqr", "cost": 4.0},
        {"scenario": "a[k=2]", "sweep_key": "env_kwargs.k", "sweep_value": 2.0, "controller": "lqr", "cost": 6.0},
        {"scenario": "a[k=1]", "sweep_key": "env_kwargs.k", "sweep_value": 1.0, "controller": "lqr", "cost": 1.0},
        {"scenario": "a[k=1]", "sweep_key": "env_kwargs.k", "sweep_value": 1.0, "controller": "smc", "cost": float("nan")},
        {"scenario": "p[dt=0.01]", "sweep_key": "dt", "sweep_value": "0.01", "controller": "smc", "cost": 3.0},
        {"scenario": "plain", "sweep_key": "", "sweep_value": "", "controller": "lqr", "cost": 9.0},
    ]
    series = sweep_series(rows, "cost")
    assert series == {
        ("a", "env_kwargs.k"): {"lqr": [(1.0, 1.0), (2.0, 5.0)]},
        ("p", "dt"): {"smc": [(100.0, 3.0)]},
    }


def test_every_invocation_gets_a_fresh_folder(tmp_path):
    """Two runs never share (or overwrite) a run folder."""
    suite = write(tmp_path, TINY.replace("seeds = [0, 1]", "seeds = [0]"))
    out = tmp_path / "runs"
    for _ in range(2):
        assert cli.main(["run", str(suite), "--out", str(out), "--workers", "1", "--no-figures"]) == 0
    assert len(run_dirs(out)) == 2


def test_resume_completes_only_missing_cells(tmp_path):
    """--resume runs exactly the cells missing from results.jsonl and leaves the finished ones alone."""
    suite = write(tmp_path, TINY)
    out = tmp_path / "runs"
    assert cli.main(["run", str(suite), "--out", str(out), "--workers", "1", "--no-figures"]) == 0
    (run,) = run_dirs(out)
    log = run / "results.jsonl"
    lines = log.read_text(encoding="utf-8").splitlines()
    kept, dropped = lines[:5], lines[5:]
    log.write_text("\n".join(kept) + "\n" + '{"cell": "cut', encoding="utf-8")  # a line cut by a crash
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1", "--no-figures"]) == 0
    rows = ResultLog(log).read()
    assert len(rows) == len(lines)
    assert [json.loads(x)["cell"] for x in kept] == [r["cell"] for r in rows[:5]]
    assert sorted(r["cell"] for r in rows[5:]) == sorted(json.loads(x)["cell"] for x in dropped)


def test_a_failing_cell_does_not_lose_the_others(tmp_path, monkeypatch):
    """A controller that fails while its cells run (here PPO's, made to raise) is reported; every other cell finishes."""
    from oasmc_gym.bench import runner

    build = runner._controller

    def failing(sc, entry, env):
        if entry == "ppo":
            raise RuntimeError("this agent fails on purpose")
        return build(sc, entry, env)

    monkeypatch.setattr(runner, "_controller", failing)
    text = TINY.replace('controllers = ["lqr", "osmc"]', 'controllers = ["lqr", "ppo"]')
    suite = write(tmp_path, text)
    out = tmp_path / "runs"
    assert cli.main(["run", str(suite), "--out", str(out), "--workers", "1", "--no-figures"]) == 0
    (run,) = run_dirs(out)
    rows = ResultLog(run / "results.jsonl").read()
    failed = [r for r in rows if "error" in r]
    assert len(failed) == 2 and all("ppo" in r["cell"] for r in failed)
    assert len(rows) - len(failed) == 5 * 2 + 2
    report = (run / "report.md").read_text(encoding="utf-8")
    assert "Cells that failed" in report and "Incomplete run" in report


def test_parallel_workers_give_the_same_results(tmp_path):
    """Running the cells in 2 processes gives the same rows as running them in one."""
    suite = write(tmp_path, TINY)
    results = []
    for workers, sub in ((1, "a"), (2, "b")):
        out = tmp_path / sub
        assert cli.main(["run", str(suite), "--out", str(out), "--workers", str(workers), "--no-figures"]) == 0
        (run,) = run_dirs(out)
        rows = json.loads((run / "results.json").read_text(encoding="utf-8"))["results"]
        results.append({(r["scenario"], r["controller"], r["seed"]): r["cost"] for r in rows})
    assert results[0] == results[1]


def test_list_command(capsys):
    """`oasmc-bench list` shows the built-in suites."""
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    assert "paper" in out and "robustness" in out and "rl-vs-control" in out


def test_ray_local_gives_the_same_results_as_local_processes(tmp_path):
    """`--ray local` runs one Ray task per cell on a Ray instance here, with rows identical to a serial run."""
    import ray  # noqa: F401 - the test extra installs it; a missing ray is a failure, not a skip
    suite = write(tmp_path, TINY.replace("seeds = [0, 1]", "seeds = [3]"))
    results = []
    for extra, sub in ((["--workers", "1"], "a"), (["--ray", "local"], "b")):
        out = tmp_path / sub
        assert cli.main(["run", str(suite), "--out", str(out), "--no-figures", *extra]) == 0
        (run,) = run_dirs(out)
        rows = json.loads((run / "results.json").read_text(encoding="utf-8"))["results"]
        results.append({(r["scenario"], r["controller"], r["seed"]): (r["cost"], r["chattering_energy"]) for r in rows})
    assert results[0] == results[1] and len(results[0]) == 5 + 4


SLOW = """
[suite]
name = "slow"
[[scenario]]
name = "pend"
env = "OasmcPendulum-v0"
dt = 0.001
horizon = 300.0
seeds = [0, 1, 2, 3]
controllers = ["lqr", "smc", "oasmc"]
"""


@pytest.mark.parametrize("workers", ["1", "2"])
def test_ctrl_c_keeps_finished_cells_and_resume_completes_the_rest(tmp_path, workers):
    """SIGINT (Ctrl-C) mid-run exits with 130 and leaves complete files for what finished;
    --resume then runs only the missing cells, so the union is the full suite."""
    import signal
    import subprocess
    import sys
    import time

    suite = write(tmp_path, SLOW)
    out = tmp_path / "runs"
    cmd = [sys.executable, "-m", "oasmc_gym.bench.cli", "run", str(suite), "--out", str(out), "--workers", workers,
           "--no-figures"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline and not list(out.glob("*/results.jsonl")):
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    (run,) = run_dirs(out)
    first = ResultLog(run / "results.jsonl").read()
    assert 1 <= len(first) < 12 and all("cost" in r for r in first)
    assert "Incomplete run" in (run / "report.md").read_text(encoding="utf-8")
    assert "--resume" in err
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1", "--no-figures"]) == 0
    rows = ResultLog(run / "results.jsonl").read()
    assert len(rows) == 12 and len({r["cell"] for r in rows}) == 12
    assert [r["cell"] for r in rows[: len(first)]] == [r["cell"] for r in first]


def test_end_to_end_with_a_freshly_trained_ppo(tmp_path):
    """PPO trained for a few thousand steps runs through the benchmark beside the classical controllers:
    its rows are in the CSV/JSON, the report has a PPO row, and the learning-curve figure is drawn."""
    from oasmc_gym.agents.train import train

    # A run exports its selected checkpoint as policy.npz (oasmc_gym.agents.export).
    res = train("ppo", "OasmcPendulum-v0", seed=0, total_timesteps=2048, out_dir=tmp_path / "ppo",
                overrides={"n_envs": 2, "eval.every": 2048})
    agent = res.exported
    text = f"""
[suite]
name = "with-ppo"
[[scenario]]
name = "pend"
env = "OasmcPendulum-v0"
dt = 0.01
horizon = 2.0
seeds = [0, 1]
controllers = ["zero", "lqr", "ppo", "ppo:shipped"]
[scenario.params.ppo]
path = "{agent}"
"""
    suite = write(tmp_path, text)
    out = tmp_path / "runs"
    assert cli.main(["run", str(suite), "--out", str(out), "--workers", "1"]) == 0
    (run,) = run_dirs(out)
    rows = json.loads((run / "results.json").read_text(encoding="utf-8"))["results"]
    ppo = [r for r in rows if r["controller"] in ("ppo", "ppo:shipped")]
    assert len(ppo) == 4 and all(math.isfinite(r["cost"]) for r in ppo)
    report = (run / "report.md").read_text(encoding="utf-8")
    assert "| ppo |" in report and "| ppo:shipped |" in report and "Cells that failed" not in report
    # The learning-curve figure shows the shipped agents' curves: drawn exactly when some ship.
    shipped = Path(oasmc_gym.__file__).parent / "agents" / "shipped"
    has_curves = any(shipped.glob("*-OasmcPendulum-v0*_seed*_learning_curve.csv"))
    assert (run / "figures" / "learning_curves__OasmcPendulum-v0.png").is_file() == has_curves
