"""Durability of a benchmark run folder: bad suite files refused at load, corrupted
``results.jsonl`` lines quarantined on resume, a config.json of another suite refused,
one writer at a time, no worker outliving a killed run, full and read-only disks."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import bench_run_cmd

from oasmc_gym.bench import cli
from oasmc_gym.bench.report import ResultLog, RunFolderBusy, RunLock, suite_hash
from oasmc_gym.bench.runner import cell_key, cells_of
from oasmc_gym.bench.scenarios import ScenarioError, load_suite

TINY = """
[suite]
name = "tiny"
[[scenario]]
name = "pend"
env = "OasmcPendulum-v0"
dt = 0.01
horizon = 1.0
seeds = [0, 1]
controllers = ["lqr", "smc"]
[scenario.params.smc]
k1 = 3.0
"""

#: 12 cells of 300 000 steps each: long enough to be interrupted mid-run.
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


def write(tmp_path: Path, text: str | bytes, name: str = "suite.toml") -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return p


def only_run(out: Path) -> Path:
    (run,) = [p for p in out.iterdir() if p.is_dir()]
    return run


def lines_of(run: Path) -> list[dict]:
    return [json.loads(x) for x in (run / "results.jsonl").read_bytes().decode("utf-8").splitlines() if x.strip()]


def without_timing(row: dict) -> dict:
    return {k: v for k, v in row.items() if k != "compute_time_per_step"}


# -- loading: names, seeds, numbers, bytes ------------------------------------------------


def scenario(**fields: str) -> str:
    base = {
        "name": '"p"',
        "env": '"OasmcPendulum-v0"',
        "dt": "0.01",
        "horizon": "1.0",
        "seeds": "[0]",
        "controllers": '["lqr"]',
    }
    base.update(fields)
    return "[[scenario]]\n" + "".join(f"{k} = {v}\n" for k, v in base.items())


@pytest.mark.parametrize(
    ("fields", "needles"),
    [
        ({"name": '"a|b"'}, ["scenario[0].name", "'a|b'", "'|'"]),
        ({"name": '"../x"'}, ["scenario[0].name", "'../x'"]),
        ({"name": '"a/b"'}, ["scenario[0].name"]),
        ({"name": '"tab\\there"'}, ["scenario[0].name"]),
        ({"name": '"a[1]"'}, ["scenario[0].name"]),
        ({"name": '" lead"'}, ["scenario[0].name"]),
        ({"controllers": '["lqr:x|y"]'}, ["controllers", "variant label", "'x|y'"]),
        ({"seeds": "[0, 0]"}, ["seeds", "repeats the seed(s) [0]"]),
        ({"seeds": "[3, 1, 3]"}, ["seeds", "[3]"]),
        ({"seeds": "[-1]"}, ["seeds", "2**63 - 1"]),
        ({"seeds": "{ start = 0 }"}, ["seeds", "exactly the keys 'start' and 'count'", "['start']"]),
        ({"seeds": "{ start = 0, count = 5, step = 2 }"}, ["seeds", "exactly the keys"]),
        ({"seeds": "{ start = -1, count = 5 }"}, ["seeds.start", "[0, 2**63 - 1]", "-1"]),
        ({"seeds": "{ start = 0, count = 0 }"}, ["seeds.count", "[1, 100000]", "0"]),
        ({"seeds": "{ start = 0, count = 1.5 }"}, ["seeds.count", "1.5"]),
        ({"seeds": "{ start = 9223372036854775807, count = 2 }"}, ["seeds", "past the largest seed"]),
        ({"horizon": "inf"}, ["horizon", "finite", "1e+12", "inf"]),
        ({"horizon": "1e300"}, ["horizon", "finite", "1e+300"]),
        ({"horizon": "nan"}, ["horizon", "finite"]),
        ({"dt": "-inf"}, ["dt", "finite"]),
        ({"horizon": "1e9"}, ["horizon", "control steps", "10,000,000"]),
        ({"substeps": "9223372036854775807"}, ["substeps", "[1, 100,000,000]"]),
        ({"dt": "0.1", "substeps": "100000000"}, ["substeps", "physics steps"]),
        ({"state": "[nan, 0.0]"}, ["state[0]", "finite"]),
        ({"state": "[0.0, inf]"}, ["state[1]", "finite"]),
        ({"low": "[-inf, 0.0]", "high": "[1.0, 1.0]"}, ["low[0]", "finite"]),
        ({"sweep": '{ key = "horizon", values = [1.0, 1e8] }'}, ["horizon", "control steps"]),
        ({"sweep": '{ key = "dt", values = [0.01, inf] }'}, ["sweep.values", "finite"]),
    ],
)
def test_bad_suite_values_are_refused_at_load_naming_the_key(tmp_path, fields, needles):
    """Names that would break cell keys or file names, repeated seeds, non-finite or huge numbers and
    non-finite start states are ScenarioErrors naming the file, the key and what is allowed."""
    path = write(tmp_path, scenario(**fields))
    with pytest.raises(ScenarioError) as err:
        load_suite(path)
    msg = str(err.value)
    assert str(path) in msg
    for n in needles:
        assert n in msg, (n, msg)


def test_a_seed_range_is_its_seeds(tmp_path):
    """``seeds = { start, count }`` is the list start, start + 1, ..., start + count - 1."""
    listed = load_suite(write(tmp_path, scenario(seeds="[7, 8, 9]"))).scenarios[0]
    ranged = load_suite(write(tmp_path, scenario(seeds="{ start = 7, count = 3 }"))).scenarios[0]
    assert ranged.seeds == listed.seeds == (7, 8, 9)


def test_allowed_names_load(tmp_path):
    """The name rules leave ordinary names alone (the shipped suites are tested in test_bench)."""
    path = write(tmp_path, scenario(name='"pend-1kHz_v2.a+b"', controllers='["lqr", "lqr:tight-1"]'))
    suite = load_suite(path)
    assert suite.scenarios[0].name == "pend-1kHz_v2.a+b"


def test_bad_suite_name_is_refused(tmp_path):
    """The suite's name becomes part of the run folder's name: no path characters."""
    path = write(tmp_path, '[suite]\nname = "../../etc"\n' + scenario())
    with pytest.raises(ScenarioError, match=r"suite\.name"):
        load_suite(path)


def test_non_utf8_suite_file_is_a_named_error(tmp_path):
    """Bad bytes give a ScenarioError with the file and the byte offset, not a raw UnicodeDecodeError."""
    path = write(tmp_path, scenario().encode() + b'description = "caf\xe9"\n')
    with pytest.raises(ScenarioError) as err:
        load_suite(path)
    assert str(path) in str(err.value) and "not UTF-8" in str(err.value) and "\\xe9" in str(err.value)
    assert not isinstance(err.value.__cause__, UnicodeDecodeError) or err.value.__suppress_context__


def test_bad_suite_file_exits_2_from_the_cli(tmp_path, capsys):
    """The CLI prints one error line and runs nothing."""
    path = write(tmp_path, scenario(horizon="inf"))
    out = tmp_path / "runs"
    assert cli.main(["run", str(path), "--out", str(out)]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err and not out.exists()


def test_cell_keys_are_unambiguous():
    """A cell key is a JSON array, so no name can make two cells share a key or split wrongly."""
    assert json.loads(cell_key("a|b", "c", 1)) == ["a|b", "c", 1]
    assert cell_key("a|b", "c", 1) != cell_key("a", "b|c", 1)


# -- resume over a corrupted results.jsonl ------------------------------------------------


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A complete run of TINY (4 cells), copied fresh by each test that corrupts it."""
    root = tmp_path_factory.mktemp("finished")
    suite = write(root, TINY)
    assert cli.main(["run", str(suite), "--out", str(root / "runs"), "--workers", "1", "--no-figures"]) == 0
    return suite, only_run(root / "runs")


def copy_run(finished_run, tmp_path):
    suite, run = finished_run
    dst = tmp_path / "run"
    shutil.copytree(run, dst)
    return suite, dst


def _corrupt(kind: str, lines: list[bytes]) -> list[bytes]:
    """The log's lines with the second one damaged in the way ``kind`` says."""
    row1 = json.loads(lines[1])
    if kind == "number":
        return [*lines[:1], b"123", *lines[2:]]
    if kind == "foreign object":
        return [*lines[:1], b'{"foo": 1}', *lines[2:]]
    if kind == "list":
        return [*lines[:1], b"[1, 2, 3]", *lines[2:]]
    if kind == "key without metrics":
        return [*lines[:1], json.dumps({"cell": row1["cell"]}).encode(), *lines[2:]]
    if kind == "string metric":
        row1["cost"] = "12.5"
        return [*lines[:1], json.dumps(row1).encode(), *lines[2:]]
    if kind == "bool metric":
        row1["stable"] = True
        return [*lines[:1], json.dumps(row1).encode(), *lines[2:]]
    if kind == "null metric":
        row1["ise"] = None
        return [*lines[:1], json.dumps(row1).encode(), *lines[2:]]
    if kind == "wrong seed":
        row1["seed"] = 7
        return [*lines[:1], json.dumps(row1).encode(), *lines[2:]]
    if kind == "non-string error":
        return [*lines[:1], json.dumps({"cell": row1["cell"], "error": 5}).encode(), *lines[2:]]
    if kind == "invalid utf-8":
        return [*lines[:1], lines[1][:20] + b"\xff\xfe" + lines[1][20:], *lines[2:]]
    if kind == "truncated middle":
        return [*lines[:1], lines[1][: len(lines[1]) // 2], *lines[2:]]
    if kind == "old-style key of another cell":
        row1["cell"] = f"{row1['scenario']}|{row1['controller']}|{row1['seed'] + 1}"
        return [*lines[:1], json.dumps(row1).encode(), *lines[2:]]
    raise AssertionError(kind)


CORRUPTIONS = [
    "number",
    "foreign object",
    "list",
    "key without metrics",
    "string metric",
    "bool metric",
    "null metric",
    "wrong seed",
    "non-string error",
    "invalid utf-8",
    "truncated middle",
    "old-style key of another cell",
]


@pytest.mark.parametrize("kind", CORRUPTIONS)
def test_resume_quarantines_a_corrupted_line_and_reruns_its_cell(finished_run, tmp_path, capsys, kind):
    """Each kind of unusable line is moved to results.quarantine.jsonl with a warning, its cell runs
    again (to the same row: cells are deterministic), and every cell ends with exactly one row."""
    suite, run = copy_run(finished_run, tmp_path)
    log = run / "results.jsonl"
    original = log.read_bytes().splitlines()
    bad_lines = _corrupt(kind, original)
    log.write_bytes(b"\n".join(bad_lines) + b"\n")
    capsys.readouterr()
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1", "--no-figures"]) == 0
    err = capsys.readouterr().err
    assert "line 2" in err and "results.quarantine.jsonl" in err, err
    assert "1 to run" in err
    rows = lines_of(run)
    keys = [c.key for c in cells_of(load_suite(suite).scenarios)]
    assert sorted(r["cell"] for r in rows) == sorted(keys)
    before = {json.loads(x)["cell"]: without_timing(json.loads(x)) for x in original}
    assert {r["cell"]: without_timing(r) for r in rows} == before
    quarantined = [json.loads(x) for x in (run / "results.quarantine.jsonl").read_text(encoding="utf-8").splitlines()]
    assert len(quarantined) == 1 and quarantined[0]["line"] == 2 and quarantined[0]["reason"]
    # The quarantine is done once: a second resume has nothing to warn about and nothing to run.
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1", "--no-figures"]) == 0
    err = capsys.readouterr().err
    assert "warning: " + str(log) not in err and "0 to run" in err


def test_the_tables_do_not_depend_on_the_order_cells_finished_in(finished_run, tmp_path):
    """Parallel cells finish in any order; the log in reverse gives the same results, report and
    target documents, byte for byte (rows in the suite's cell order, order-free summaries)."""
    suite, run = copy_run(finished_run, tmp_path)
    log = run / "results.jsonl"
    lines = log.read_bytes().splitlines()
    names = ("results.csv", "results.json", "report.md", "targets.json")
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1", "--no-figures"]) == 0
    before = {n: (run / n).read_bytes() for n in names if (run / n).is_file()}
    log.write_bytes(b"\n".join(lines[::-1]) + b"\n")
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1", "--no-figures"]) == 0
    assert {"results.csv", "report.md"} <= set(before)
    assert {n: (run / n).read_bytes() for n in before} == before


def test_resume_keeps_one_row_of_a_duplicated_cell_and_drops_unknown_cells(finished_run, tmp_path, capsys):
    """A duplicated line is kept once (the first), a row of a cell that is not in the suite is dropped;
    both with a warning, both kept aside in the quarantine file, so the tables count every cell once."""
    suite, run = copy_run(finished_run, tmp_path)
    log = run / "results.jsonl"
    lines = log.read_bytes().splitlines()
    stranger = json.loads(lines[0])
    stranger["cell"] = cell_key("other-scenario", "lqr", 0)
    stranger["scenario"] = "other-scenario"
    log.write_bytes(b"\n".join([*lines, lines[2], json.dumps(stranger).encode()]) + b"\n")
    capsys.readouterr()
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1", "--no-figures"]) == 0
    err = capsys.readouterr().err
    assert "a second row of a finished cell" in err and "kept the first" in err
    assert "a cell that is not in this suite" in err and "dropped" in err and "0 to run" in err
    assert log.read_bytes().splitlines() == lines
    results = json.loads((run / "results.json").read_text(encoding="utf-8"))["results"]
    assert len(results) == len(lines) == 4
    assert len((run / "results.quarantine.jsonl").read_text(encoding="utf-8").splitlines()) == 2


def test_rows_with_the_older_key_format_are_converted_not_rerun(finished_run, tmp_path, capsys):
    """A run folder whose rows are keyed ``scenario|controller|seed`` resumes without running anything:
    its rows are rewritten with JSON keys."""
    suite, run = copy_run(finished_run, tmp_path)
    log = run / "results.jsonl"
    rows = [json.loads(x) for x in log.read_bytes().splitlines()]
    old = [{**r, "cell": f"{r['scenario']}|{r['controller']}|{r['seed']}"} for r in rows]
    log.write_text("".join(json.dumps(r) + "\n" for r in old), encoding="utf-8")
    capsys.readouterr()
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1", "--no-figures"]) == 0
    err = capsys.readouterr().err
    assert "0 to run" in err and "4 row(s) keyed" in err
    assert lines_of(run) == rows and not (run / "results.quarantine.jsonl").exists()


def test_resume_reruns_a_line_cut_at_the_end(finished_run, tmp_path, capsys):
    """A last line cut short by a kill is quarantined as such and its cell runs again."""
    suite, run = copy_run(finished_run, tmp_path)
    log = run / "results.jsonl"
    lines = log.read_bytes().splitlines()
    log.write_bytes(b"\n".join(lines[:3]) + b"\n" + lines[3][:40])
    capsys.readouterr()
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1", "--no-figures"]) == 0
    assert "cut short" in capsys.readouterr().err
    assert [r["cell"] for r in lines_of(run)] == [json.loads(x)["cell"] for x in lines]


def test_failed_cells_are_run_again_on_resume_and_reported_once(finished_run, tmp_path, capsys):
    """A failure record does not count as done; once the cell succeeds, the report no longer lists it."""
    suite, run = copy_run(finished_run, tmp_path)
    log = run / "results.jsonl"
    lines = log.read_bytes().splitlines()
    cell = json.loads(lines[0])["cell"]
    log.write_bytes(
        b"\n".join([json.dumps({"cell": cell, "error": "RuntimeError: boom"}).encode(), *lines[1:]]) + b"\n"
    )
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1", "--no-figures"]) == 0
    assert "Cells that failed" not in (run / "report.md").read_text(encoding="utf-8")
    assert sum("error" not in r for r in lines_of(run)) == 4


# -- config.json: damaged, or of another suite ---------------------------------------------


def test_resume_with_another_suite_is_refused_naming_both(finished_run, tmp_path, capsys):
    """config.json stores the hash of the resolved suite; another suite (even one seed more) is refused,
    the message names both suites and hashes, and nothing in the folder changes."""
    _, run = copy_run(finished_run, tmp_path)
    other = write(tmp_path, TINY.replace('name = "tiny"', 'name = "tiny2"').replace("[0, 1]", "[0, 1, 2]"), "o.toml")
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file() and p.name != ".lock"}
    capsys.readouterr()
    assert cli.main(["run", str(other), "--resume", str(run), "--workers", "1"]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    stored = json.loads((run / "config.json").read_text(encoding="utf-8"))["suite_hash"]
    assert "'tiny'" in err and "'tiny2'" in err and stored[:12] in err and str(other) in err
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file() and p.name != ".lock"} == before


def test_the_same_suite_from_another_path_resumes(finished_run, tmp_path):
    """The hash is of the resolved suite, not of the file's path."""
    suite, run = copy_run(finished_run, tmp_path)
    moved = write(tmp_path, suite.read_text(encoding="utf-8"), "elsewhere.toml")
    assert cli.main(["run", str(moved), "--resume", str(run), "--workers", "1", "--no-figures"]) == 0


def test_a_config_json_without_a_hash_is_checked_by_its_suite(finished_run, tmp_path, capsys):
    """A config.json written without ``suite_hash`` is compared by the suite it stores."""
    suite, run = copy_run(finished_run, tmp_path)
    cfg = json.loads((run / "config.json").read_text(encoding="utf-8"))
    assert cfg["suite_hash"] == suite_hash(cfg["suite"])
    del cfg["suite_hash"]
    (run / "config.json").write_text(json.dumps(cfg), encoding="utf-8")
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1", "--no-figures"]) == 0
    cfg["suite"]["scenarios"][0]["seeds"] = [0, 5]
    (run / "config.json").write_text(json.dumps(cfg), encoding="utf-8")
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1"]) == cli.EXIT_USAGE
    assert "belongs to suite" in capsys.readouterr().err


@pytest.mark.parametrize("damage", [lambda b: b[: len(b) // 2], lambda b: b"\xff" + b, lambda b: b"[]"])
def test_a_damaged_config_json_is_refused(finished_run, tmp_path, capsys, damage):
    """A truncated, non-UTF-8 or suite-less config.json gives one clear error line (exit 2), no traceback."""
    suite, run = copy_run(finished_run, tmp_path)
    (run / "config.json").write_bytes(damage((run / "config.json").read_bytes()))
    capsys.readouterr()
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1"]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert str(run / "config.json") in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


# -- one writer at a time -------------------------------------------------------------------


def test_a_second_writer_is_refused_naming_the_holder(finished_run, tmp_path, capsys):
    """While one process holds the run folder, another resume is refused with its pid and host;
    once the holder lets go, the resume goes ahead."""
    suite, run = copy_run(finished_run, tmp_path)
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            (
                "import time; from pathlib import Path; from oasmc_gym.bench.report import RunLock;"
                f"RunLock(Path({str(run)!r})).acquire(); print('held', flush=True); time.sleep(60)"
            ),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        capsys.readouterr()
        assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1"]) == cli.EXIT_USAGE
        err = capsys.readouterr().err
        assert f"pid {holder.pid} on host {socket.gethostname()}" in err and "in use" in err
        with pytest.raises(RunFolderBusy):
            RunLock(run).acquire()
    finally:
        holder.kill()  # a SIGKILL: the kernel drops the lock with the process
        holder.wait()
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1", "--no-figures"]) == 0


@pytest.mark.slow
def test_two_runs_on_one_folder_never_compute_a_cell_twice(tmp_path):
    """A resume started while the first run is going is refused; the folder ends with one row per cell."""
    suite = write(tmp_path, SLOW)
    out = tmp_path / "runs"
    first = subprocess.Popen(
        bench_run_cmd(suite, "--out", out),
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 60
    while time.time() < deadline and not list(out.glob("*/config.json")):
        time.sleep(0.05)
    run = only_run(out)
    second = subprocess.run(
        bench_run_cmd(suite, "--resume", run),
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    _, first_err = first.communicate(timeout=600)
    assert first.returncode == 0, first_err
    assert second.returncode == cli.EXIT_USAGE and f"pid {first.pid}" in second.stderr, second.stderr
    rows = lines_of(run)
    assert len(rows) == 12 and len({r["cell"] for r in rows}) == 12


# -- killing the run: no orphan workers --------------------------------------------------------


def _children() -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            kids.setdefault(ppid, []).append(int(d))
    return kids


def _descendants(pid: int) -> set[int]:
    kids, out, todo = _children(), set(), [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            if c not in out:
                out.add(c)
                todo.append(c)
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def _start_with_workers(tmp_path: Path) -> tuple[subprocess.Popen, set[int], Path]:
    suite = write(tmp_path, SLOW)
    out = tmp_path / "runs"
    proc = subprocess.Popen(
        bench_run_cmd(suite, "--out", out, workers=2),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.time() + 90
    while time.time() < deadline and not list(out.glob("*/results.jsonl")):
        time.sleep(0.05)
    workers = _descendants(proc.pid)
    assert len(workers) >= 2, workers  # the pool's processes (and the forkserver)
    return proc, workers, suite


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc to find the worker processes")
def test_sigkill_of_the_run_takes_its_workers_with_it(tmp_path):
    """After `kill -9` of oasmc-bench every process it started is gone within a few seconds."""
    proc, workers, _ = _start_with_workers(tmp_path)
    proc.kill()
    proc.wait(timeout=10)
    deadline = time.time() + 10
    while time.time() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.1)
    left = [p for p in workers if _alive(p)]
    for p in left:  # do not leave them to the next test
        os.kill(p, signal.SIGKILL)
    assert not left, f"orphaned workers: {left}"


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc to find the worker processes")
def test_sigterm_stops_workers_writes_the_report_and_resume_completes(tmp_path):
    """SIGTERM is handled like Ctrl-C: workers stopped, exit 143, the report of what finished written;
    a resume then completes the suite with one row per cell."""
    proc, workers, suite = _start_with_workers(tmp_path)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == cli.EXIT_TERMINATED, err
    deadline = time.time() + 10
    while time.time() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.1)
    assert not [p for p in workers if _alive(p)]
    run = only_run(tmp_path / "runs")
    assert "Incomplete run" in (run / "report.md").read_text(encoding="utf-8")
    assert b"--resume" in err
    done = len(lines_of(run))
    assert 1 <= done < 12
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "2", "--no-figures"]) == 0
    rows = lines_of(run)
    assert len(rows) == 12 and len({r["cell"] for r in rows}) == 12


# -- exit codes, Ray, disks ---------------------------------------------------------------------


def test_failed_cells_give_a_non_zero_exit_with_the_report_written(tmp_path, capsys, monkeypatch):
    """A cell that raises makes the run exit 1 once every other cell is done; the report is written and
    lists it, and a resume runs only that cell."""
    from oasmc_gym.bench import runner

    suite = write(tmp_path, TINY)
    out = tmp_path / "runs"
    real = runner.run_cell

    def flaky(cell, keep_trace=False):
        if cell.controller == "smc" and cell.seed == 1:
            raise RuntimeError("the controller blew up")
        return real(cell, keep_trace)

    monkeypatch.setattr(runner, "run_cell", flaky)
    assert cli.main(["run", str(suite), "--out", str(out), "--workers", "1", "--no-figures"]) == cli.EXIT_CELLS_FAILED
    err = capsys.readouterr().err
    run = only_run(out)
    report = (run / "report.md").read_text(encoding="utf-8")
    assert "Cells that failed" in report and "the controller blew up" in report and "1 cell(s) failed" in err
    assert sum("error" not in r for r in lines_of(run)) == 3
    monkeypatch.setattr(runner, "run_cell", real)
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1", "--no-figures"]) == 0
    assert "1 to run" in capsys.readouterr().err
    assert "Cells that failed" not in (run / "report.md").read_text(encoding="utf-8")


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_ray_address_fails_fast(tmp_path, capsys):
    """`--ray HOST:PORT` with nothing listening fails at once with a clear message (exit 2);
    an address that does not answer fails within --ray-timeout."""
    suite = write(tmp_path, TINY)
    out = tmp_path / "runs"
    t0 = time.monotonic()
    assert cli.main(["run", str(suite), "--out", str(out), "--ray", f"127.0.0.1:{_closed_port()}"]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert "cannot connect" in err and not out.exists()
    # 192.0.2.0/24 is reserved for documentation: nothing answers there (dropped, or unreachable at once).
    assert cli.main(["run", str(suite), "--out", str(out), "--ray", "192.0.2.1:6379", "--ray-timeout", "1"]) == 2
    err = capsys.readouterr().err
    assert "192.0.2.1:6379" in err and ("within 1 s" in err or "cannot connect" in err)
    assert time.monotonic() - t0 < 8
    assert cli.main(["run", str(suite), "--out", str(out), "--ray", "nonsense"]) == cli.EXIT_USAGE
    assert "HOST:PORT" in capsys.readouterr().err


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="finds the file of a descriptor in /proc")
def test_enospc_while_appending_gives_one_line_and_keeps_every_finished_cell(tmp_path, capsys, monkeypatch):
    """Simulated full disk: syncing the third row of results.jsonl fails with ENOSPC after half a line
    more was written. One error line naming results.jsonl, exit 3, no traceback, the rows before kept,
    and a resume (quarantining the half line) completes the suite with one row per cell."""
    import errno

    suite = write(tmp_path, TINY)
    out = tmp_path / "runs"
    real_fsync = os.fsync
    calls = {"n": 0}

    def fsync(fd):
        if os.readlink(f"/proc/self/fd/{fd}").endswith("results.jsonl"):
            calls["n"] += 1
            if calls["n"] == 3:
                os.write(fd, b'{"cell": "half a li')  # what a full disk leaves behind
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    assert cli.main(["run", str(suite), "--out", str(out), "--workers", "1", "--no-figures"]) == cli.EXIT_IO
    monkeypatch.setattr(os, "fsync", real_fsync)
    err = capsys.readouterr().err
    run = only_run(out)
    errors = [x for x in err.splitlines() if x.startswith("error:")]
    assert errors == [f"error: cannot write {run / 'results.jsonl'}: No space left on device"], err
    assert "Traceback" not in err and "--resume" in err
    kept = ResultLog(run / "results.jsonl").read()
    assert len(kept) == 3 and all("cost" in r for r in kept)
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1", "--no-figures"]) == 0
    assert "cut short" in capsys.readouterr().err
    rows = lines_of(run)
    assert len({r["cell"] for r in rows}) == len(rows) == 4
    assert [r["cell"] for r in rows[:3]] == [r["cell"] for r in kept]


@pytest.fixture
def tiny_disk(tmp_path):
    """A 32 KiB tmpfs (root only; where mounting is not allowed the test is skipped, see the ENOSPC test above)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    res = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=32k", "tmpfs", str(mnt)], capture_output=True, check=False
    )
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {res.stderr.decode(errors='replace').strip()}")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_a_real_full_then_read_only_disk(tmp_path, tiny_disk, capsys):
    """On a 32 KiB tmpfs the run stops with one error line naming the file (exit 3), every complete
    line of results.jsonl a finished cell; made bigger, the folder resumes to one row per cell;
    remounted read-only, a resume or a new run gives one error line naming the path."""
    suite = write(tmp_path, TINY.replace("seeds = [0, 1]", "seeds = [0, 1, 2, 3, 4, 5, 6, 7]"))
    out = tiny_disk / "runs"
    assert cli.main(["run", str(suite), "--out", str(out), "--workers", "1", "--no-figures"]) == cli.EXIT_IO
    err = capsys.readouterr().err
    errors = [x for x in err.splitlines() if x.startswith("error:")]
    assert len(errors) == 1 and "No space left on device" in errors[0] and str(out) in errors[0], err
    assert "Traceback" not in err
    run = only_run(out)
    kept = ResultLog(run / "results.jsonl").read()
    assert all("cost" in r for r in kept)
    subprocess.run(["mount", "-o", "remount,size=4m", str(tiny_disk)], check=True)
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1", "--no-figures"]) == 0
    rows = lines_of(run)
    assert len(rows) == len({r["cell"] for r in rows}) == 16
    assert [r["cell"] for r in rows[: len(kept)]] == [r["cell"] for r in kept]
    subprocess.run(["mount", "-o", "remount,ro", str(tiny_disk)], check=True)
    capsys.readouterr()
    assert cli.main(["run", str(suite), "--resume", str(run), "--workers", "1"]) == cli.EXIT_IO
    err = capsys.readouterr().err
    assert [x for x in err.splitlines() if x.startswith("error:")] == [
        f"error: cannot write {run / '.lock'}: Read-only file system"
    ], err
    assert cli.main(["run", str(suite), "--out", str(out), "--workers", "1"]) == cli.EXIT_IO
    err = capsys.readouterr().err
    assert "Read-only file system" in err and str(out) in err and "Traceback" not in err
