"""Run folders, raw results, summaries and the Markdown report.

A run writes into a fresh folder (never an earlier one). Each finished cell is
appended to ``results.jsonl`` at once (flushed and synced), so an interrupted
run keeps every cell that finished; ``results.csv``, ``results.json``,
``report.md`` and the figures are written through a temporary file and an
atomic rename, so no reader ever sees half a file.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import platform
import time
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from oasmc_gym.bench.claims import evaluate_claims, verdict_lines
from oasmc_gym.bench.metrics import (
    BORDERLINE,
    METRIC_INFO,
    REACH_CURVE_FRACTIONS,
    curve_keys,
    km_median_ci,
    mean_ci,
    min_dwell,
)
from oasmc_gym.bench.scenarios import Scenario, Suite
from oasmc_gym.bench.targets import agent_targets, target_lines

__all__ = [
    "new_run_dir",
    "atomic_write",
    "ResultLog",
    "RunLock",
    "RunFolderBusy",
    "suite_hash",
    "row_problem",
    "versions",
    "summarize",
    "write_tables",
    "markdown_report",
    "reach_stat",
    "summary_table",
    "borderline",
    "fmt",
]

#: Metrics shown in the wide report tables, in order.
TABLE_METRICS = (
    "stable",
    "success",
    "falls",
    "ultimate_bound",
    "cost",
    "reaching_time_s",
    "reaching_time_x",
    "settling_time_x",
    "chattering_energy",
    "total_variation",
    "high_frequency_share",
    "control_effort",
    "ise",
    "peak_input",
    "saturation_time",
    "compute_time_per_step",
)

#: Censored times and their "reached" flags: summarized by the Kaplan–Meier median, never by a mean.
CENSORED = {
    "reaching_time_s": "reached_s",
    "reaching_time_x": "reached_x",
    "settling_time_x": "settled_x",
    **dict(curve_keys(f) for f in REACH_CURVE_FRACTIONS),
}

#: The summary table's columns: (metric, header, lower is better).
SUMMARY_COLUMNS = (
    ("reaching_time_s", "reaching time of s (s)"),
    ("chattering_energy", "chattering ∫u̇²dt"),
    ("control_effort", "effort ∫u²dt"),
    ("cost", "cost"),
    ("ultimate_bound", "ultimate bound"),
    ("falls", "falls"),
)

#: Controllers designed to reach s = 0 (for the others s is only measured, on the default SMC surface).
SLIDING_KINDS = ("smc", "osmc", "oasmc")

#: Per-episode numbers the runner adds beside the metrics module's.
EXTRA_METRICS = ("stable", "initial_error", "tail_error", "final_k1", "final_phi")


EXTRA_INFO = {
    "stable": ("1", "1 if not terminated and max ‖x‖ over the last quarter of the episode < ‖x(0)‖, else 0"),
}


def new_run_dir(root: str | Path, suite: str) -> Path:
    """A fresh folder ``root/<UTC time>-<suite>[-k]`` (created; never an existing one)."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    for k in range(1000):
        path = root / (f"{stamp}-{suite}" + (f"-{k}" if k else ""))
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
    raise RuntimeError(f"could not create a fresh run folder under {root}")


def atomic_write(path: Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and an atomic rename
    (on failure, e.g. a full disk, the temporary file is removed and ``path`` is untouched)."""
    tmp = path.with_name(f".{path.name}.tmp")
    raw = data if isinstance(data, bytes) else data.encode("utf-8")
    try:
        with open(tmp, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError) and exc.errno is not None:  # name the file meant, not the temporary one
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise


class RunFolderBusy(RuntimeError):
    """Another process holds the run folder's lock."""


class RunLock:
    """An exclusive lock on a run folder: ``fcntl.flock`` on ``<run>/.lock``, which records
    the holder's pid, host and start time.

    A second writer is refused with :class:`RunFolderBusy` naming the holder. The
    kernel drops the lock when the holder's process ends, however it ends (a
    SIGKILL too), so a lock file left by a dead process is never in the way.
    On platforms without ``fcntl`` the folder is not locked.
    """

    def __init__(self, run_dir: Path) -> None:
        self.path = Path(run_dir) / ".lock"
        self._fd: int | None = None

    def acquire(self) -> RunLock:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX
            return self
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 4096, 0).decode("utf-8", "replace").strip() or "an unknown process"
            os.close(fd)
            raise RunFolderBusy(
                f"{self.path.parent} is in use by {holder}; wait for it to finish (or stop it) before resuming"
            ) from None
        except BaseException:
            os.close(fd)
            raise
        info = (
            f"pid {os.getpid()} on host {platform.node() or '?'} since "
            f"{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}\n"
        ).encode()
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, info, 0)
        except OSError:  # a full disk: the lock holds all the same
            pass
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = None

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def _canonical(v: Any) -> Any:
    """Plain data without the file paths and the load-time warnings (the same suite loaded from another
    path, or by a version that words its warnings differently, has the same hash)."""
    if isinstance(v, Mapping):
        return {str(k): _canonical(x) for k, x in v.items() if k not in ("source", "warnings")}
    if isinstance(v, (list, tuple)):
        return [_canonical(x) for x in v]
    return v


def suite_hash(suite_cfg: Mapping[str, Any]) -> str:
    """SHA-256 of a resolved suite (as :func:`suite_config` gives it, or as config.json stores it):
    every scenario after sweep expansion, every parameter and seed; not the file's path."""
    import hashlib

    text = json.dumps(
        _canonical(json.loads(json.dumps(_jsonable(suite_cfg)))), sort_keys=True, ensure_ascii=True, allow_nan=True
    )
    return hashlib.sha256(text.encode("ascii")).hexdigest()


#: Numbers every finished row must carry (any missing, or not a number, and the line is quarantined).
ROW_NUMBERS = ("seed", "steps", *METRIC_INFO, *EXTRA_METRICS)


def row_problem(row: Any, known: Mapping[str, Any]) -> str | None:
    """Why one parsed ``results.jsonl`` line cannot be used, or None when it is a
    finished row or a failure record of a cell in ``known`` (cell key -> cell)."""
    if not isinstance(row, dict):
        return f"not a JSON object but {type(row).__name__}"
    key = row.get("cell")
    if not isinstance(key, str):
        return "no cell key"
    if key not in known:
        return "a cell that is not in this suite"
    if "error" in row:
        return None if isinstance(row["error"], str) else "an error that is not a string"
    cell = known[key]
    for field_name, want in (("scenario", cell.scenario.name), ("controller", cell.controller), ("seed", cell.seed)):
        if row.get(field_name) != want or type(row.get(field_name)) is not type(want):
            return f"{field_name} {row.get(field_name)!r} does not match the cell key (expected {want!r})"
    for m in ROW_NUMBERS:
        v = row.get(m)
        if v is None:
            return f"no metric {m!r}"
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return f"metric {m!r} is {type(v).__name__} {v!r}, not a number"
    return None


def _legacy_key(row: Any, known: Mapping[str, Any]) -> str | None:
    """The JSON cell key of a row written with the older ``scenario|controller|seed`` key, or None."""
    if not (isinstance(row, dict) and isinstance(row.get("cell"), str) and row["cell"] not in known):
        return None
    parts = row["cell"].split("|")
    if len(parts) != 3 or not parts[2].isdigit():
        return None
    key = json.dumps([parts[0], parts[1], int(parts[2])], ensure_ascii=False)
    return key if key in known else None


_RERUN = " (its cell, if any, runs again)"
_AFTER = {"a cell that is not in this suite": " (dropped)", "a second row of a finished cell": " (kept the first)"}


class ResultLog:
    """``results.jsonl``: one JSON object per finished cell, appended and synced at once.

    :meth:`load` reads it back for a resume: every line that cannot be used (not
    JSON, not UTF-8, cut short, a row without its metrics, of an unknown cell,
    or a second row of a cell already finished) is moved to
    ``results.quarantine.jsonl`` with the reason, a warning says so, and the
    cell (if it belongs to the suite) counts as not done.
    """

    def __init__(self, path: Path) -> None:
        self.path = path

    @property
    def quarantine_path(self) -> Path:
        return self.path.with_name(self.path.stem + ".quarantine.jsonl")

    def append(self, cell_key: str, row: Mapping[str, Any]) -> None:
        line = json.dumps({"cell": cell_key, **_jsonable(row)}, allow_nan=True)
        # A line cut by a crash must not swallow the next one: start afresh.
        cut = False
        if self.path.exists() and self.path.stat().st_size > 0:
            with open(self.path, "rb") as f:
                f.seek(-1, os.SEEK_END)
                cut = f.read(1) != b"\n"
        try:
            with open(self.path, "a", encoding="utf-8") as f:
                f.write(("\n" if cut else "") + line + "\n")
                f.flush()
                os.fsync(f.fileno())
        except OSError as exc:  # e.g. a full disk: name the file (a write error has no file name of its own)
            if exc.errno is None:
                raise
            raise OSError(exc.errno, exc.strerror, str(self.path)) from exc

    def read(self) -> list[dict[str, Any]]:
        """Every complete line that is a JSON object (anything else is ignored; see :meth:`load`)."""
        if not self.path.exists():
            return []
        rows = []
        for line in self.path.read_bytes().split(b"\n"):
            try:
                row = json.loads(line.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError):
                continue
            if isinstance(row, dict):
                rows.append(row)
        return rows

    def load(self, known: Mapping[str, Any]) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, Any]], list[str]]:
        """``(finished, failed, warnings)`` for the cells ``known`` (cell key -> cell).

        ``finished``: cell key -> its first valid row. ``failed``: cell key -> its
        last failure record, for cells without a finished row. Unusable lines
        are moved to the quarantine file and ``results.jsonl`` is rewritten
        without them (through an atomic rename), so each warning is given once.
        """
        finished: dict[str, dict[str, Any]] = {}
        failed: dict[str, dict[str, Any]] = {}
        if not self.path.exists():
            return finished, failed, []
        data = self.path.read_bytes()
        lines = data.split(b"\n")
        last_cut = not data.endswith(b"\n")
        keep: list[bytes] = []
        bad: list[tuple[int, bytes, str]] = []
        converted = 0
        for i, raw in enumerate(lines, 1):
            if not raw.strip():
                continue
            try:
                row: Any = json.loads(raw.decode("utf-8"))
                legacy = _legacy_key(row, known)
                if legacy is not None:  # a row keyed "scenario|controller|seed": rewrite it with its JSON key
                    row["cell"] = legacy
                    raw = json.dumps(row, allow_nan=True).encode("utf-8")
                    converted += 1
                why = row_problem(row, known)
            except UnicodeDecodeError as exc:
                why = f"not UTF-8 (byte {exc.start})"
            except json.JSONDecodeError as exc:
                why = (
                    "cut short (the run was killed while writing it)"
                    if i == len(lines) and last_cut
                    else f"not JSON ({exc.msg})"
                )
            if why is None and "error" not in row and row["cell"] in finished:
                why = "a second row of a finished cell"
            if why is not None:
                bad.append((i, raw, why))
                continue
            keep.append(raw)
            if "error" in row:
                if row["cell"] not in finished:
                    failed[row["cell"]] = row
            else:
                finished[row["cell"]] = row
                failed.pop(row["cell"], None)
        warnings = []
        if converted and not bad:
            atomic_write(self.path, b"".join(k + b"\n" for k in keep))
        if converted:
            warnings.append(
                f"{self.path}: {converted} row(s) keyed 'scenario|controller|seed' rewritten with JSON cell keys"
            )
        if bad:
            with open(self.quarantine_path, "a", encoding="utf-8") as f:
                for i, raw, why in bad:
                    f.write(
                        json.dumps(
                            {
                                "line": i,
                                "reason": why,
                                "text": raw.decode("utf-8", "backslashreplace"),
                                "moved": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                            }
                        )
                        + "\n"
                    )
                f.flush()
                os.fsync(f.fileno())
            atomic_write(self.path, b"".join(k + b"\n" for k in keep))
            warnings += [
                f"{self.path}: line {i}: {why}; moved to {self.quarantine_path.name}" + _AFTER.get(why, _RERUN)
                for i, _, why in bad
            ]
        return finished, failed, warnings


def _jsonable(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def versions() -> dict[str, str]:
    """Versions of the packages a result depends on."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("oasmc-gym", "numpy", "gymnasium", "stable-baselines3", "torch", "matplotlib"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def suite_config(suite: Suite) -> dict[str, Any]:
    """The suite as plain data (for config.json; :func:`suite_hash` fingerprints it)."""
    return {
        "name": suite.name,
        "description": suite.description,
        "source": suite.source,
        "scenarios": [_jsonable(asdict(sc)) for sc in suite.scenarios],
    }


def summarize(rows: Iterable[Mapping[str, Any]]) -> dict[tuple[str, str], dict[str, tuple[float, float, float]]]:
    """``(scenario, controller) -> metric -> (mean, ci_low, ci_high)`` over seeds.

    Censored times (reaching and settling) are left out: see :func:`reach_stat`."""
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r["scenario"], r["controller"])].append(r)
    out = {}
    for key, rs in groups.items():
        names = [m for m in (*METRIC_INFO, *EXTRA_METRICS) if m in rs[0] and m not in CENSORED]
        out[key] = {m: mean_ci([float(r[m]) for r in rs]) for m in names}
        out[key]["n"] = (float(len(rs)),) * 3
    return out


def write_tables(run_dir: Path, rows: Sequence[Mapping[str, Any]], config: Mapping[str, Any]) -> None:
    """``results.csv`` and ``results.json`` (rows plus the config, seeds and versions)."""
    rows = [dict(r) for r in rows]
    fields: list[str] = []
    for r in rows:
        for k in r:
            if k not in fields:
                fields.append(k)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields)
    writer.writeheader()
    for r in rows:
        writer.writerow(r)
    atomic_write(run_dir / "results.csv", buf.getvalue())
    atomic_write(run_dir / "results.json", json.dumps({"config": config, "results": _jsonable(rows)}, indent=1))


def fmt(v: float) -> str:
    """A number as the report prints it (3 significant digits; exponent form below 1e-3 and from 1e4)."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    a = abs(v)
    if a != 0 and (a >= 1e4 or a < 1e-3):
        return f"{v:.2e}"
    return f"{v:.3g}" if a < 100 else f"{v:.0f}"


_fmt = fmt


def _cell(stat: tuple[float, float, float], n: int) -> str:
    mean, lo, hi = stat
    if n <= 1 or math.isnan(lo) or lo == hi:
        return _fmt(mean)
    return f"{_fmt(mean)} [{_fmt(lo)}, {_fmt(hi)}]"


def reach_stat(rows: Sequence[Mapping[str, Any]], key: str = "reaching_time_s") -> tuple[float, float, float, int, int]:
    """``(KM median, lo, hi, reached k, runs n)`` of a censored time over rows (lo, hi nan when n < 5)."""
    flag = CENSORED[key]
    pairs = [
        (float(r[key]), float(r[flag]) >= 1.0) for r in rows if key in r and flag in r and not math.isnan(float(r[key]))
    ]
    if not pairs:
        return math.nan, math.nan, math.nan, 0, 0
    times, reached = zip(*pairs, strict=True)
    med, lo, hi = km_median_ci(list(times), list(reached))
    return med, lo, hi, int(sum(reached)), len(pairs)


def _reach_text(stat: tuple[float, float, float, int, int], horizon: float) -> str:
    med, lo, hi, k, n = stat
    if n == 0:
        return "–"

    def t(v: float) -> str:
        return f"> {horizon:g}" if math.isinf(v) else _fmt(v)

    show_ci = n >= 5 and not math.isnan(lo) and not (math.isinf(lo) and math.isinf(hi))
    text = t(med) + (f" [{t(lo)}, {t(hi)}]" if show_ci else "")
    return f"{text} ({k}/{n})"


def borderline(rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The rows whose success is borderline: ultimate bound within ±20 % of the tolerance."""
    out = []
    for r in rows:
        tol = float(r.get("success_tol", math.nan))
        ub = float(r.get("ultimate_bound", math.nan))
        if math.isfinite(tol) and tol > 0 and math.isfinite(ub) and abs(ub - tol) <= BORDERLINE * tol:
            out.append(r)
    return out


def _groups(rows: Sequence[Mapping[str, Any]]) -> dict[tuple[str, str], list[Mapping[str, Any]]]:
    g: dict[tuple[str, str], list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        g[(r["scenario"], r["controller"])].append(r)
    return g


def summary_table(sc: Scenario, groups: Mapping[tuple[str, str], Sequence[Mapping[str, Any]]]) -> tuple[list[str], str]:
    """The compact summary table of one scenario (best value per column in bold) and its generated paragraph.

    Rows are grouped by controller label, so ``ppo``, ``sac:robust``... each get
    their own row. The zero-input baseline is shown but never marked best (doing
    nothing always has the least effort and chattering).
    """
    # The per-training-seed entries are summarized by the targets section and listed in "All metrics".
    ctrls = [c for c in sc.controllers if (sc.name, c) in groups and c not in sc.seed_entries]
    vals: dict[str, dict[str, float]] = {}
    texts: dict[str, dict[str, str]] = {}
    for c in ctrls:
        rs = groups[(sc.name, c)]
        n = len(rs)
        vals[c], texts[c] = {}, {}
        for m, _ in SUMMARY_COLUMNS:
            if m in CENSORED:
                stat = reach_stat(rs, m)
                vals[c][m] = stat[0]
                texts[c][m] = _reach_text(stat, sc.horizon)
            elif m == "falls":
                k = int(sum(float(r.get("falls", 0.0)) for r in rs))
                vals[c][m] = float(k)
                texts[c][m] = f"{k}/{n}"
            else:
                v = [float(r[m]) for r in rs if m in r]
                mstat = mean_ci(v) if v else (math.nan, math.nan, math.nan)
                vals[c][m] = mstat[0]
                texts[c][m] = _cell(mstat, n)
    stable = {c: all(float(r.get("stable", 1.0)) >= 1.0 for r in groups[(sc.name, c)]) for c in ctrls}
    best: dict[str, list[str]] = {}
    for m, _ in SUMMARY_COLUMNS:
        # A controller that fell ran a shorter episode (its integrals are not comparable), and one that
        # does not stabilize has not done the job: neither is marked best, except for falls.
        cand = [
            (vals[c][m], c)
            for c in ctrls
            if c != "zero" and math.isfinite(vals[c][m]) and (m == "falls" or (vals[c]["falls"] == 0 and stable[c]))
        ]
        if not cand:
            best[m] = []
            continue
        lo = min(v for v, _ in cand)
        best[m] = [c for v, c in cand if v <= lo * (1 + 1e-9) + 1e-300]
        if m == "falls" and all(v == lo for v, _ in cand):
            best[m] = []  # nobody is best when nobody differs
    lines = [
        "| controller | " + " | ".join(h for _, h in SUMMARY_COLUMNS) + " |",
        "|---|" + "---|" * len(SUMMARY_COLUMNS),
    ]
    for c in ctrls:
        cells = [f"**{texts[c][m]}**" if c in best[m] else texts[c][m] for m, _ in SUMMARY_COLUMNS]
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    # The generated paragraph: the best per metric, then every failure.
    words = []
    for m, h in SUMMARY_COLUMNS:
        if best[m]:
            words.append(f"{h.split(' (')[0]}: {', '.join(best[m])}")
    para = ""
    if words:
        para = "Best (among the stable controllers that did not fall, zero input excluded): " + "; ".join(words) + "."
    fails = []
    for c in ctrls:
        rs = groups[(sc.name, c)]
        fell = [r for r in rs if float(r.get("falls", 0.0)) >= 1.0]
        if fell:
            when = ", ".join(f"{float(r['duration']):.3g} s" for r in fell[:5]) + (" ..." if len(fell) > 5 else "")
            outside = sum(float(r.get("start_in_training_box", 1.0)) == 0.0 for r in fell)
            why = (
                f"; its start lies outside the initial-state box it was trained on in {outside} of them"
                if outside
                else ""
            )
            fails.append(f"{c} falls in {len(fell)}/{len(rs)} episode(s) (at {when}{why})")
        unstable = [r for r in rs if float(r.get("stable", 1.0)) < 1.0 and float(r.get("falls", 0.0)) < 1.0]
        if unstable and c != "zero":
            fails.append(
                f"{c} is not stable in {len(unstable)}/{len(rs)} (max ‖x‖ over the last quarter "
                f"{_fmt(max(float(r['tail_error']) for r in unstable))} against ‖x(0)‖ "
                f"{_fmt(float(unstable[0]['initial_error']))})"
            )
        k = reach_stat(rs)[3]
        if sc.controller_kind(c) in SLIDING_KINDS and k < len(rs) and not fell:
            eps = [float(r["eps_s"]) for r in rs if math.isfinite(float(r.get("eps_s", math.nan)))]
            band = ""
            if eps:
                lo_e, hi_e = min(eps), max(eps)
                band = f" (|s| <= {_fmt(lo_e)})" if lo_e == hi_e else f" (|s| <= {_fmt(lo_e)} to {_fmt(hi_e)} by run)"
            fails.append(f"{c} does not reach its s band{band} in {len(rs) - k}/{len(rs)}")
        border = [r for r in borderline(rs) if float(r.get("falls", 0.0)) < 1.0]
        if border:
            ok = sum(float(r.get("success", 0.0)) >= 1.0 for r in border)
            what = "success" if ok == len(border) else "failure" if ok == 0 else "success or failure"
            fails.append(
                f"{c}'s {what} is borderline in {len(border)}/{len(rs)} (ultimate bound "
                f"{_fmt(float(border[0]['ultimate_bound']))} within ±{BORDERLINE:.0%} of the tolerance "
                f"{_fmt(float(border[0]['success_tol']))})"
            )
    if fails:
        para += " Failures: " + "; ".join(fails) + "."
    return lines, para.strip()


def _band_text(sc: Scenario, rows: Sequence[Mapping[str, Any]]) -> str:
    b = sc.bands
    eps = sorted({round(float(r["eps_s"]), 12) for r in rows if "eps_s" in r and math.isfinite(float(r["eps_s"]))})
    used = f" (here |s| <= {_fmt(eps[0])})" if len(eps) == 1 else ""
    return (
        f"bands: |s| <= max({b['s_rel']:.3g}·|s(0)|, {b['s_abs']:g}){used}, ‖x‖ <= max({b['x_rel']:.3g}·‖x(0)‖, "
        f"{b['x_abs']:g}), held for at least {min_dwell(sc.horizon):g} s; success: no fall and ultimate bound "
        f"<= {sc.success_tol:g}"
    )


def markdown_report(
    suite: Suite,
    rows: Sequence[Mapping[str, Any]],
    config: Mapping[str, Any],
    figures: Sequence[str] = (),
    missing: Sequence[str] = (),
) -> str:
    """The Markdown report: the summary, the paper's claims, the wide tables, figures."""
    summary = summarize(rows)
    groups = _groups(rows)
    out = [f"# oasmc-bench: {suite.name}", "", suite.description, ""]
    out.append(
        f"Source: `{suite.source}`. Versions: "
        + ", ".join(f"{k} {v}" for k, v in config.get("versions", {}).items() if k != "platform")
        + "."
    )
    if missing:
        out += ["", f"**Incomplete run**: {len(missing)} cell(s) did not finish (see `results.jsonl`)."]
    claims = {sc.base_name: dict(sc.claims) for sc in suite.scenarios if sc.claims}
    out += [
        "",
        "## Summary",
        "",
        "Reaching time: Kaplan–Meier median of the censored reaching time of s (a run that does not stay in "
        'its band to the end, for the minimum dwell, or falls, is censored at the horizon T; "> T": fewer '
        "than half reach), with a 95 % bootstrap interval when n >= 5, and (reached/runs). Other columns: "
        "mean over seeds, with a 95 % bootstrap interval when n >= 2. **Bold**: the best value of the column "
        "among the controllers that are stable in every run and never fall (a fall shortens the episode), "
        "the zero-input baseline excluded.",
    ]
    for sc in suite.scenarios:
        if sc.base_name in claims or not any((sc.name, c) in groups for c in sc.controllers):
            continue
        lines, para = summary_table(sc, groups)
        n = len(sc.seeds)
        out += [
            "",
            f"### {sc.name}",
            "",
            f"`{sc.env}`, dt = {sc.dt:g} s, T = {sc.horizon:g} s, {n} seed(s); "
            + _band_text(sc, [r for c in sc.controllers for r in groups.get((sc.name, c), [])])
            + ".",
            "",
        ]
        out += lines
        if para:
            out += ["", para]
    targeted = [(sc, agent_targets(sc, groups)) for sc in suite.scenarios if sc.agent_targets]
    if any(res for _, res in targeted):
        out += [
            "",
            "## Learned agents against their targets",
            "",
            "Per agent: the shipped agent (the training seed with the lowest cost on held-out validation "
            "episodes (on the cart-pole a larger selection set), chosen before any benchmark episode), the best-of-n "
            "training seed in this scenario (optimistic: selected on "
            "the episodes it is scored on; the targets are stated for it) and the mean over the n training "
            "seeds of their mean costs, ± the half-width of its 95 % Student-t interval. Costs as multiples "
            "of the reference's mean cost; the brackets are the 95 % interval of a ratio over the scenario's "
            "episodes, paired with the reference's (how far it could move with another draw of as many "
            "episodes). Definitions: `oasmc_gym/bench/targets.py`.",
        ]
        for sc, res in targeted:
            if res:
                out += ["", f"### {sc.name}", "", *target_lines(res)]
    warnings: dict[str, int] = defaultdict(int)
    for sc in suite.scenarios:
        for w in sc.warnings:
            warnings[sc.base_name + w[len(sc.name) :]] += 1
    if warnings:
        out += ["", "### Warnings", ""] + [
            f"- {w}" + (f" (in {k} settings)" if k > 1 else "") + "." for w, k in warnings.items()
        ]
    verdicts = evaluate_claims(rows, claims)
    if verdicts:
        out += [
            "",
            "## The paper's claims against our measurements",
            "",
            "Each claim is checked in every setting of the parameters the paper does not print (the sweep of "
            "the scenarios below), under the paper's laws as printed and under the corrected laws; "
            "a verdict counts the settings it holds in. Definitions: `oasmc_gym/bench/claims.py`.",
            "",
        ]
        for base in claims:
            labels = list(
                dict.fromkeys(str(r.get("sweep_value") or "nominal") for r in rows if r.get("scenario_base") == base)
            )
            out.append(f"- `{base}`: {len(labels)} settings: " + "; ".join(f"`{x}`" for x in labels) + ".")
        out += ["", *verdict_lines(verdicts)]
    out += [
        "",
        "## All metrics",
        "",
        "Definitions (censored times: Kaplan–Meier median (reached/runs); "
        "others: mean, with [95 % bootstrap CI] when n >= 2):",
        "",
    ]
    for key in TABLE_METRICS:
        unit, formula = METRIC_INFO.get(key, EXTRA_INFO.get(key, ("", "")))
        out.append(f"- `{key}` ({unit}): {formula}")
    for sc in suite.scenarios:
        ctrls = [c for c in sc.controllers if (sc.name, c) in summary]
        if not ctrls:
            continue
        out += ["", f"### {sc.name}", ""]
        if sc.description:
            out += [sc.description, ""]
        out.append(
            f"`{sc.env}`, dt = {sc.dt:g} s, {sc.substeps} substep(s), {sc.horizon:g} s, "
            f"{len(sc.seeds)} seed(s)"
            + (f", {sc.sweep_point[0]} = {sc.sweep_point[1]}" if sc.sweep_point else "")
            + (f", true plant {dict(sc.true_kwargs)}" if sc.true_kwargs else "")
            + "; "
            + _band_text(sc, [r for c in ctrls for r in groups[(sc.name, c)]])
            + "."
        )
        out += ["", "| controller | " + " | ".join(TABLE_METRICS) + " |", "|---|" + "---|" * len(TABLE_METRICS)]
        for c in ctrls:
            s = summary[(sc.name, c)]
            n = int(s["n"][0])
            cells = []
            for m in TABLE_METRICS:
                if m in CENSORED:
                    cells.append(_reach_text(reach_stat(groups[(sc.name, c)], m), sc.horizon))
                else:
                    cells.append(_cell(s[m], n) if m in s else "–")
            out.append(f"| {c} | " + " | ".join(cells) + " |")
    if figures:
        out += ["", "## Figures", ""] + [f"![{Path(f).stem}]({f})" for f in figures]
    return "\n".join(out) + "\n"
