"""The benchmark harness: scenario validation, an end-to-end run, fresh folders, resume, failures."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest
from conftest import bench_run_cmd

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
        mismatch = [s for s in robust.scenarios if s.base_name == f"{env}-mismatch"]
        assert len(mismatch) == 4 and all(s.sweep_point[0] == "true_kwargs.m" for s in mismatch)
        # The learned agents stand beside OASMC at their own 100 Hz, both PPO variants.
        agents = [s for s in robust.scenarios if s.base_name == f"{env}-mismatch-100Hz"]
        assert len(agents) == 4 and all(s.dt == 0.01 for s in agents)
        assert all({"oasmc", "ppo", "ppo:robust"} <= set(s.controllers) for s in agents)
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
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\nstate=[1,2,3]\n",
            ["state", "2 numbers"],
        ),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['smc']\n[scenario.params.smc]\nlam=-1.0\n",
            ["params.smc", "lam"],
        ),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\n[scenario.env_kwargs]\nm=0.0\n",
            ["env_kwargs", "m = 0"],
        ),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\n[scenario.env_kwargs]\ndt=0.1\n",
            ["env_kwargs.dt"],
        ),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\nsweep={key='mass', values=[1]}\n",
            ["sweep.key", "mass"],
        ),
        ("[suite]\nnme='x'\n[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\n", ["suite.nme"]),
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr', 'lqr']\n", ["twice"]),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\n[[scenario]]\nname='a'\n"
            "env='OasmcPendulum-v0'\ncontrollers=['lqr']\n",
            ["unique"],
        ),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\nbands={s_rel=-0.1}\n",
            ["bands.s_rel", ">= 0"],
        ),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\nbands={s_relative=0.1}\n",
            ["bands.s_relative", "s_rel, s_abs, x_rel, x_abs"],
        ),
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\nbands={x_rel=2.0}\n", ["bands", "< 1"]),
        ("[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\nbands=0.02\n", ["bands", "table"]),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\nsuccess_tol='tight'\n",
            ["success_tol", "number"],
        ),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\nsuccess_tol=-1\n",
            ["success_tol", ">= 0"],
        ),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\nclaims={pid='lqr'}\n",
            ["claims.pid", "lqr, smc, paper, corrected"],
        ),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['lqr']\nclaims={smc='smc'}\n",
            ["claims.smc", "names no controller"],
        ),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['smc']\n"
            "sweep={key='params.oasmc.psi1', values=[1.0]}\n",
            ["sweep.key", "names no controller entry"],
        ),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['oasmc']\n"
            "sweep={key='params.oasmc.psi1', values=[-1.0]}\n",
            ["params.oasmc", "psi1"],
        ),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['oasmc']\n"
            "sweep={grid={'params.oasmc.psi1'=[]}}\n",
            ["sweep.grid.params.oasmc.psi1", "non-empty list"],
        ),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['oasmc']\nsweep={settings=[{}]}\n",
            ["sweep.settings", "non-empty tables"],
        ),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['oasmc']\n"
            "sweep={settings=[{'params.oasmc.psi1'=1.0}, {'params.oasmc.psi1'=1.0}]}\n",
            ["sweep", "repeats"],
        ),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['oasmc']\n"
            "sweep={key='dt', values=[0.01], grid={}}\n",
            ["sweep", "grid = "],
        ),
        ("[[scenario]\nname='a'\n", ["not valid TOML"]),
        ("[suite]\nname='x'\n", ["[[scenario]]"]),
        # Learned agents: a missing policy file, an algorithm with no shipped agent, a foreign parameter.
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['ppo']\n[scenario.params.ppo]\n"
            "path='/nonexistent/agent.npz'\n",
            ["params.ppo.path", "/nonexistent/agent.npz", "does not exist"],
        ),
        (
            "[[scenario]]\nname='a'\nenv='OasmcPendulum-v0'\ncontrollers=['sac']\n[scenario.params.sac]\nk1=1\n",
            ["params.sac.k1", "sac takes only 'path'"],
        ),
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
    with pytest.raises(
        ScenarioError, match=r"scenario 'a'\.controllers: td3:wide.*no shipped td3 agent for OasmcCartPole-v0"
    ):
        load_suite(path)


def test_unknown_suite_name_lists_the_builtin_ones():
    """A name that is neither a file nor a built-in suite says which suites exist."""
    with pytest.raises(ScenarioError, match="paper"):
        load_suite("no-such-suite")


@pytest.mark.slow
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


@pytest.mark.slow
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
        assert {k: clean[k] for k in ("cost", "initial_error", "steps")} == {
            k: noisy[k] for k in ("cost", "initial_error", "steps")
        }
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
        {
            "scenario": "a[k=1]",
            "sweep_key": "env_kwargs.k",
            "sweep_value": 1.0,
            "controller": "smc",
            "cost": float("nan"),
        },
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
    # Without a suite, --resume uses the folder's own (not the default paper suite).
    log.write_text("\n".join(kept) + "\n", encoding="utf-8")
    assert cli.main(["run", "--resume", str(run), "--workers", "1", "--no-figures"]) == 0
    assert len(ResultLog(log).read()) == len(lines)


def test_a_failing_cell_does_not_lose_the_others(tmp_path, monkeypatch):
    """A controller that fails while its cells run (here PPO's, made to raise) is reported; every other cell
    finishes."""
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
    assert cli.main(["run", str(suite), "--out", str(out), "--workers", "1", "--no-figures"]) == cli.EXIT_CELLS_FAILED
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


@pytest.mark.slow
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


@pytest.mark.slow
@pytest.mark.parametrize("workers", ["1", "2"])
def test_ctrl_c_keeps_finished_cells_and_resume_completes_the_rest(tmp_path, workers):
    """SIGINT (Ctrl-C) mid-run exits with 130 and leaves complete files for what finished;
    --resume then runs only the missing cells, so the union is the full suite."""
    import signal
    import subprocess
    import time

    suite = write(tmp_path, SLOW)
    out = tmp_path / "runs"
    cmd = bench_run_cmd(suite, "--out", out, workers=workers)
    # The run as a terminal starts it, with SIGINT at its default: a test runner started as a
    # background job of a script inherits SIGINT ignored, and Python then keeps ignoring it.
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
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


@pytest.mark.slow
def test_end_to_end_with_a_freshly_trained_ppo(tmp_path):
    """PPO trained for a few thousand steps runs through the benchmark beside the classical controllers:
    its rows are in the CSV/JSON, the report has a PPO row, and the learning-curve figure is drawn."""
    from oasmc_gym.agents.train import train

    # A run exports its selected checkpoint as policy.npz (oasmc_gym.agents.export).
    res = train(
        "ppo",
        "OasmcPendulum-v0",
        seed=0,
        total_timesteps=2048,
        out_dir=tmp_path / "ppo",
        overrides={"n_envs": 2, "eval.every": 2048},
    )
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
    # The learning-curve figure shows the shipped agents' curves (every shipped agent has them).
    shipped = Path(oasmc_gym.__file__).parent / "agents" / "shipped"
    assert any(shipped.glob("ppo-OasmcPendulum-v0_seed*_learning_curve.csv"))
    assert (run / "figures" / "learning_curves__OasmcPendulum-v0.png").is_file()


# -- parameter sweeps, warnings, the paper suite's settings -----------------------------


def test_grid_and_settings_sweep_controller_parameters(tmp_path):
    """A grid sweeps every combination, settings add one-at-a-time points; patterns reach several entries."""
    text = """
[[scenario]]
name = "p"
env = "OasmcPendulum-v0"
controllers = ["smc", "oasmc", "oasmc:paper"]
[scenario.params."oasmc:paper"]
mode = "paper"
[scenario.sweep.grid]
"params.oasmc*.psi1" = [0.1, 2.0]
"params.oasmc*.psi2" = [1.0, 10.0]
[[scenario.sweep.settings]]
"params.*smc*.lam" = 3.0
"""
    suite = load_suite(write(tmp_path, text))
    assert [s.sweep_point[1] for s in suite.scenarios] == [
        "psi1=0.1, psi2=1",
        "psi1=0.1, psi2=10",
        "psi1=2, psi2=1",
        "psi1=2, psi2=10",
        "lam=3",
    ]
    last = suite.scenarios[1]
    assert last.params["oasmc"] == {"psi1": 0.1, "psi2": 10.0}
    assert last.params["oasmc:paper"] == {"mode": "paper", "psi1": 0.1, "psi2": 10.0}
    assert "smc" not in last.params
    lam = suite.scenarios[-1]
    assert all(lam.params[c]["lam"] == 3.0 for c in ("smc", "oasmc", "oasmc:paper"))
    assert {s.base_name for s in suite.scenarios} == {"p"}


def test_a_gain_that_cannot_dominate_the_disturbance_is_warned(tmp_path):
    """ṡ = −k1·sw(s) + γ_d·d: the cart-pole's γ_d·max|d| = 12.05 × 0.2 = 2.41 exceeds the paper's k1 = 0.2
    and the default corrected cap k1_max = 2; k1_max = 5 and the unbounded paper law are not warned."""
    text = """
[[scenario]]
name = "c"
env = "OasmcCartPole-v0"
controllers = ["lqr", "smc", "oasmc", "oasmc:big", "oasmc:paper"]
[scenario.env_kwargs]
disturbance = { kind = "sine", amplitude = 0.2, frequency = 1.0 }
[scenario.params."oasmc:big"]
k1_max = 5.0
[scenario.params."oasmc:paper"]
mode = "paper"
"""
    (sc,) = load_suite(write(tmp_path, text)).scenarios
    warned = {w.split(": ")[1] for w in sc.warnings}
    assert warned == {"smc", "oasmc"}
    assert any("k1_max = 2 " in w and "2.41" in w for w in sc.warnings)


def test_paper_suite_runs_the_papers_settings():
    """1 kHz, 20 s, no actuator limit, the printed k1, a corrected cap above the disturbance bound,
    and claim settings that cover ψ1 × ψ2, λ, φ(0) and the φ floor."""
    paper = load_suite("paper")
    by = {s.name: s for s in paper.scenarios}
    for name, limit in (("pendulum-1kHz", "max_torque"), ("cartpole-1kHz", "max_force")):
        sc = by[name]
        assert (sc.dt, sc.horizon) == (0.001, 20.0)
        assert sc.env_kwargs[limit] >= 1e9
        env = sc.make_env(0).unwrapped
        assert env.max_input >= 1e9
    assert by["cartpole-1kHz"].env_kwargs["x_threshold"] >= 1e9
    assert by["cartpole-1kHz"].params["oasmc"]["k1_max"] > 12.05 * 0.2
    assert not any(
        "oasmc:" in w.split(": ")[1] or w.split(": ")[1] == "oasmc" for s in paper.scenarios for w in s.warnings
    )  # every OASMC row can dominate
    for base in ("pendulum-settings", "cartpole-settings"):
        points = [s for s in paper.scenarios if s.base_name == base]
        assert len(points) == 15 and all(s.claims for s in points)
        labels = " ".join(str(s.sweep_point[1]) for s in points)
        for name in ("psi1", "psi2", "lam", "phi=", "phi_min"):
            assert name in labels


def _row(controller, setting="nominal", **kw):
    base = {
        "scenario": f"p[{setting}]",
        "scenario_base": "p",
        "controller": controller,
        "sweep_value": setting,
        "seed": 0,
        "horizon": 10.0,
        "stable": 1.0,
        "initial_error": 1.0,
        "tail_error": 0.1,
        "falls": 0.0,
        "reaching_time_s": 10.0,
        "reached_s": 0.0,
        "chattering_energy": 1.0,
        "cost": 1.0,
        "ultimate_bound": 0.1,
        "phi_initial": float("nan"),
        "final_phi": float("nan"),
        "phi_lowest": float("nan"),
        "phi_tail_spread": float("nan"),
        "phi_zero_time": float("nan"),
        "k1_initial": 1.0,
        "final_k1": 1.0,
        "k1_lowest": 1.0,
        "disturbance_bound": 2.0,
        "gain_limit": float("nan"),
        "success_tol": 0.2,
    }
    base.update(kw)
    return base


ROLES = {"p": {"lqr": "lqr", "smc": "smc", "paper": "oasmc:paper", "corrected": "oasmc"}}


def _verdict(verdicts, claim, law=""):
    (v,) = [v for v in verdicts if v.claim == claim and v.law == law]
    return v


def test_verdicts_are_computed_from_the_rows():
    """Synthetic rows with known answers: each claim's count follows the rows, with the numbers in its sentence."""
    from oasmc_gym.bench.claims import evaluate_claims

    rows = []
    for setting, oasmc_reach in (("a", 1.0), ("b", 3.0), ("c", None)):
        rows += [
            _row("lqr", setting, stable=0.0, tail_error=5.0, cost=50.0, ultimate_bound=5.0),
            _row(
                "smc",
                setting,
                reaching_time_s=2.0,
                reached_s=1.0,
                chattering_energy=1e6,
                cost=20.0,
                ultimate_bound=0.01,
            ),
            _row(
                "oasmc",
                setting,
                reaching_time_s=oasmc_reach or 10.0,
                reached_s=float(oasmc_reach is not None),
                chattering_energy=10.0,
                cost=10.0,
                ultimate_bound=0.005,
                phi_initial=0.5,
                final_phi=0.02,
                phi_lowest=0.02,
                phi_tail_spread=0.0,
                final_k1=2.5,
                k1_lowest=1.0,
            ),
            _row(
                "oasmc:paper",
                setting,
                chattering_energy=2e6,
                phi_initial=0.5,
                final_phi=0.0,
                phi_lowest=0.0,
                phi_tail_spread=0.0,
                phi_zero_time=1.5,
                final_k1=-3.0,
                k1_lowest=-3.0,
            ),
        ]
    verdicts = evaluate_claims(rows, ROLES)
    lqr = _verdict(verdicts, "LQR is unstable under the disturbance")
    assert (lqr.holds, lqr.total, lqr.status) == (3, 3, "supported")
    faster = _verdict(verdicts, "OASMC reaches faster than SMC", "corrected")
    assert (faster.holds, faster.total, faster.status) == (1, 3, "mixed")
    text = faster.sentence()
    assert "supported in 1 of 3 settings" in text and "b" in text and "3 s (1/1 reached)" in text
    assert "> 10 s (0/1 reached)" in dict((s[0], s[2]) for s in faster.settings)["c"]  # censored at T, not a time
    assert _verdict(verdicts, "OASMC reaches faster than SMC", "paper").status == "not supported"  # > T vs 2 s
    assert _verdict(verdicts, "OASMC chatters less than SMC", "corrected").holds == 3
    assert _verdict(verdicts, "OASMC chatters less than SMC", "paper").holds == 0
    out = _verdict(verdicts, "OASMC outperforms LQR and SMC", "corrected")
    assert out.status == "supported"
    zero = _verdict(verdicts, "φ reaches 0 in finite time", "paper")
    assert zero.status == "supported" and "t = 1.5 s" in zero.sentence()
    assert _verdict(verdicts, "φ reaches 0 in finite time", "corrected").status == "not supported"
    assert _verdict(verdicts, "φ converges", "corrected").status == "supported"
    k1 = _verdict(verdicts, "k1 adapts to the disturbance bound", "paper")
    assert k1.status == "not supported" and "negative" in k1.sentence()
    assert _verdict(verdicts, "k1 adapts to the disturbance bound", "corrected").status == "supported"
    # a row change flips the verdict: the rows decide, nothing else
    rows[0]["stable"] = 1.0
    assert _verdict(evaluate_claims(rows, ROLES), "LQR is unstable under the disturbance").holds == 2
    # a scenario without declared roles gets no verdict
    assert evaluate_claims(rows, {}) == []


def test_borderline_flag_and_summary_marks_the_best():
    """An ultimate bound within ±20 % of the tolerance is borderline; the summary marks each column's best."""
    from oasmc_gym.bench.report import borderline, summary_table
    from oasmc_gym.bench.scenarios import Scenario

    rows = [
        _row("lqr", ultimate_bound=0.21, success=0.0),
        _row("smc", ultimate_bound=0.17, success=1.0, reaching_time_s=2.0, reached_s=1.0),
        _row("oasmc", ultimate_bound=0.05, success=1.0, cost=0.5),
        _row("zero", ultimate_bound=0.239),
    ]
    for r in rows:
        r.update(scenario="p", duration=10.0, control_effort=1.0)
    flagged = {r["controller"] for r in borderline(rows)}
    assert flagged == {"lqr", "smc", "zero"}  # 0.21, 0.17 and 0.239 lie in [0.16, 0.24]; 0.05 does not
    sc = Scenario(
        name="p",
        env="OasmcPendulum-v0",
        dt=0.01,
        substeps=1,
        horizon=10.0,
        seeds=(0,),
        controllers=("zero", "lqr", "smc", "oasmc"),
    )
    groups = {("p", r["controller"]): [r] for r in rows}
    lines, para = summary_table(sc, groups)
    oasmc = next(line for line in lines if line.startswith("| oasmc |"))
    assert "**0.5**" in oasmc and "**0.05**" in oasmc
    assert "[" not in "".join(lines)  # one seed: no interval
    assert "lqr's failure is borderline" in para and "smc's success is borderline" in para
    assert "; smc does not" not in para and "oasmc does not reach its s band in 1/1" in para
    assert "> 10" in oasmc and "**2 (1/1)**" in next(x for x in lines if x.startswith("| smc |"))
    assert "lqr does not reach" not in para  # s is only measured for LQR, not its goal


def test_oasmc_gym_table_equals_the_report(tmp_path):
    """`oasmc-gym` prints the numbers `oasmc-bench` reports for the same scenario (same code, same horizon)."""
    import re

    from oasmc_gym import cli as gym_cli

    paper = (Path(builtin_suites()["paper"])).read_text(encoding="utf-8")
    # the paper suite's cart-pole scenario alone
    block = paper.split("[[scenario]]")[2]
    assert 'name = "cartpole-1kHz"' in block
    suite = write(tmp_path, "[suite]\nname = 'one'\n[[scenario]]" + block)
    out = tmp_path / "runs"
    assert cli.main(["run", str(suite), "--out", str(out), "--workers", "1", "--no-figures"]) == 0
    report = (run_dirs(out)[0] / "report.md").read_text(encoding="utf-8")
    table = {r[0]: r for r in gym_cli.table_rows("OasmcCartPole-v0")}
    assert set(table) == {"zero", "lqr", "smc", "osmc", "oasmc:paper", "oasmc"}
    summary = report.split("## Summary", 1)[1].split("## All metrics", 1)[0]
    for name, r in table.items():
        line = next(x for x in summary.splitlines() if x.startswith(f"| {name} |"))
        cells = [re.sub(r"\*\*|\s*\(\d+/\d+\)", "", c).strip() for c in line.strip("|").split("|")]
        # summary: controller, reaching, chattering, effort, cost, ultimate bound, falls
        assert cells[1] == r[7] and cells[2] == r[5] and cells[3] == r[4], (name, cells, r)
        assert cells[4] == r[3] and cells[5] == r[2], (name, cells, r)
    assert table["lqr"][3] == "203"  # cost J: measured with the same 20 s horizon as the report


def test_summary_names_a_fall_with_its_time_and_never_marks_it_best():
    """A learned agent that falls early has the least chattering of its short episode: it is not marked
    best, and the paragraph names the fall, its time and that its start lies outside its training box."""
    from oasmc_gym.bench.report import summary_table
    from oasmc_gym.bench.scenarios import Scenario

    rows = [
        _row("lqr", chattering_energy=2000.0),
        _row("oasmc", chattering_energy=1e4),
        _row("ppo", chattering_energy=60.0, falls=1.0, stable=0.0, duration=0.22, start_in_training_box=0.0),
    ]
    for r in rows:
        r.setdefault("duration", 10.0)
        r.update(scenario="c", control_effort=1.0)
    sc = Scenario(
        name="c",
        env="OasmcCartPole-v0",
        dt=0.01,
        substeps=1,
        horizon=10.0,
        seeds=(0,),
        controllers=("lqr", "oasmc", "ppo"),
    )
    lines, para = summary_table(sc, {("c", r["controller"]): [r] for r in rows})
    assert "**2000**" in next(x for x in lines if x.startswith("| lqr |"))
    assert "**" not in next(x for x in lines if x.startswith("| ppo |"))
    assert "ppo falls in 1/1 episode(s) (at 0.22 s; its start lies outside the initial-state box" in para
    # an unstable controller is not marked best either, even with the least chattering
    rows[0]["stable"] = 0.0
    lines, _ = summary_table(sc, {("c", r["controller"]): [r] for r in rows})
    assert "**2000**" not in next(x for x in lines if x.startswith("| lqr |"))
    assert "**1.00e+04**" in next(x for x in lines if x.startswith("| oasmc |"))


TARGETED = """
[suite]
name = "targeted"
description = "a learned agent against a target"

[[scenario]]
name = "pend-t"
env = "OasmcPendulum-v0"
dt = 0.01
substeps = 10
horizon = 1.0
seeds = [0, 1]
disturbance_phase = "random"
controllers = ["lqr", "ppo"]
agent_targets = { reference = "lqr", cost_ratio = 1.5, max_falls = 0 }
"""


def test_a_run_keeps_its_targets_as_targets_json(tmp_path):
    """A suite with agent targets leaves targets.json in its run folder: the targets table's
    numbers, computed from the run's rows, with the suite's hash and the agents' digest; the
    README's table of verdicts is made from it. A suite without targets writes none."""
    from oasmc_gym.bench.report import suite_config, suite_hash
    from oasmc_gym.bench.targets import agents_digest, readme_table, targets_document

    suite = write(tmp_path, TARGETED)
    out = tmp_path / "runs"
    assert cli.main(["run", str(suite), "--out", str(out), "--workers", "1", "--no-figures"]) == 0
    (run,) = run_dirs(out)
    doc = json.loads((run / "targets.json").read_text(encoding="utf-8"))
    data = json.loads((run / "results.json").read_text(encoding="utf-8"))
    loaded = load_suite(suite)
    assert doc == json.loads(json.dumps(targets_document(loaded, data["results"], data["config"])))
    assert doc["suite_hash"] == suite_hash(suite_config(loaded)) and doc["agents_digest"] == agents_digest()
    (sc,) = doc["scenarios"]
    (t,) = sc["targets"]
    assert sc["scenario"] == "pend-t" and t["entry"] == "ppo" and t["episodes"] == 2
    assert "`targeted`: `pend-t` (2): ≤ 0 falls, ≤ 1.5× lqr (shipped)" in readme_table([doc])
    plain = tmp_path / "plain"
    assert cli.main(["run", str(write(tmp_path, TINY, "tiny.toml")), "--out", str(plain), "--no-figures"]) == 0
    (run,) = run_dirs(plain)
    assert (run / "report.md").is_file() and not (run / "targets.json").exists()


EXTENDS = """
[suite]
name = "ext"

[[scenario]]
name = "base"
description = "the base"
env = "OasmcPendulum-v0"
dt = 0.01
horizon = 2.0
seeds = [0, 1]
disturbance_phase = "random"
controllers = ["zero", "lqr", "oasmc"]
[scenario.params.oasmc]
psi1 = 0.5

[[scenario]]
name = "more-seeds"
extends = "base"
seeds = { start = 100, count = 5 }

[[scenario]]
name = "chained"
extends = "more-seeds"
horizon = 1.0
params = {}
sweep = { key = "dt", values = [0.01, 0.02] }
"""


def test_a_scenario_extends_an_earlier_one_key_by_key(tmp_path):
    suite = load_suite(write(tmp_path, EXTENDS))
    by = {sc.name: sc for sc in suite.scenarios}
    base, more = by["base"], by["more-seeds"]
    assert more.seeds == tuple(range(100, 105)) and more.description == "" and base.description == "the base"
    for f in ("env", "dt", "horizon", "controllers", "params", "disturbance_phase", "substeps"):
        assert getattr(more, f) == getattr(base, f), f
    chained = [sc for sc in suite.scenarios if sc.base_name == "chained"]
    assert [sc.dt for sc in chained] == [0.01, 0.02]
    assert all(sc.seeds == more.seeds and sc.horizon == 1.0 and "psi1" not in str(sc.params) for sc in chained)
    # Only an earlier scenario can be extended; the error names the key and what exists.
    later = EXTENDS.replace('extends = "base"', 'extends = "chained"')
    with pytest.raises(
        ScenarioError, match=r"scenario\[1\]\.extends: must name an earlier scenario \(defined above it: 'base'\)"
    ):
        load_suite(write(tmp_path, later, "later.toml"))
    with pytest.raises(ScenarioError, match=r"scenario\[1\]\.extends: .*got 3"):
        load_suite(write(tmp_path, EXTENDS.replace('extends = "base"', "extends = 3"), "bad.toml"))


def test_disturbance_bound_of_each_kind():
    """The gain check's |d| bound: sums of the bounded terms; a random sine counts its largest
    amplitude; noise has none."""
    from oasmc_gym.bench.scenarios import disturbance_bound

    assert disturbance_bound({"kind": "sine", "amplitude": -2.0}) == 2.0
    rs = {"kind": "random_sine", "amplitude_low": -0.5, "amplitude_high": 0.3}
    assert disturbance_bound([rs, {"kind": "constant", "value": 1.0}]) == 1.5
    assert disturbance_bound([rs, {"kind": "ou", "std": 0.1}]) is None
