"""Run folders, raw results, summaries and the Markdown report.

A run writes into a fresh folder (never an earlier one). Each finished cell is
appended to ``results.jsonl`` at once (flushed and synced), so an interrupted
run keeps every cell that finished; ``results.csv``, ``results.json``,
``report.md`` and the figures are written through a temporary file and an
atomic rename, so no reader ever sees half a file.
"""

from __future__ import annotations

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

from oasmc_gym.bench.metrics import METRIC_INFO, mean_ci
from oasmc_gym.bench.scenarios import Suite

__all__ = [
    "new_run_dir",
    "atomic_write",
    "ResultLog",
    "versions",
    "summarize",
    "write_tables",
    "markdown_report",
    "paper_claims",
]

#: Metrics shown in the report tables, in order.
TABLE_METRICS = (
    "stable",
    "success",
    "cost",
    "reaching_time_s",
    "reaching_time_x",
    "chattering_energy",
    "total_variation",
    "high_frequency_share",
    "control_effort",
    "ise",
    "peak_input",
    "saturation_time",
    "compute_time_per_step",
)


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
    """Write ``data`` to ``path`` through a temporary file and an atomic rename."""
    tmp = path.with_name(f".{path.name}.tmp")
    mode = "wb" if isinstance(data, bytes) else "w"
    with open(tmp, mode, **({} if isinstance(data, bytes) else {"encoding": "utf-8"})) as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class ResultLog:
    """``results.jsonl``: one JSON object per finished cell, appended and synced at once."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def append(self, cell_key: str, row: Mapping[str, Any]) -> None:
        line = json.dumps({"cell": cell_key, **_jsonable(row)}, allow_nan=True)
        # A line cut by a crash must not swallow the next one: start afresh.
        cut = False
        if self.path.exists() and self.path.stat().st_size > 0:
            with open(self.path, "rb") as f:
                f.seek(-1, os.SEEK_END)
                cut = f.read(1) != b"\n"
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(("\n" if cut else "") + line + "\n")
            f.flush()
            os.fsync(f.fileno())

    def read(self) -> list[dict[str, Any]]:
        """Every complete line (a line cut by a crash is ignored)."""
        if not self.path.exists():
            return []
        rows = []
        for line in self.path.read_text(encoding="utf-8").splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
        return rows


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
    """The suite as plain data (for config.json)."""
    return {
        "name": suite.name,
        "description": suite.description,
        "source": suite.source,
        "scenarios": [_jsonable(asdict(sc)) for sc in suite.scenarios],
    }


def summarize(rows: Iterable[Mapping[str, Any]]) -> dict[tuple[str, str], dict[str, tuple[float, float, float]]]:
    """``(scenario, controller) -> metric -> (mean, ci_low, ci_high)`` over seeds."""
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r["scenario"], r["controller"])].append(r)
    out = {}
    for key, rs in groups.items():
        names = [m for m in (*METRIC_INFO, *EXTRA_METRICS) if m in rs[0]]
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


def _fmt(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    a = abs(v)
    if a != 0 and (a >= 1e4 or a < 1e-3):
        return f"{v:.2e}"
    return f"{v:.3g}" if a < 100 else f"{v:.0f}"


def _cell(stat: tuple[float, float, float], n: int) -> str:
    mean, lo, hi = stat
    if n <= 1 or math.isnan(lo) or lo == hi:
        return _fmt(mean)
    return f"{_fmt(mean)} [{_fmt(lo)}, {_fmt(hi)}]"


def paper_claims(summary: Mapping[tuple[str, str], Mapping[str, tuple[float, float, float]]]) -> list[str]:
    """The paper's claims (section 3) against our measurements, one plain sentence each."""
    lines: list[str] = []

    def get(sc: str, ctrl: str, m: str) -> float | None:
        s = summary.get((sc, ctrl))
        return None if s is None or m not in s else s[m][0]

    for sc, plant in (("pendulum-1kHz", "pendulum"), ("cartpole-1kHz", "cart-pole")):
        if (sc, "lqr") not in summary:
            continue
        ok = get(sc, "lqr", "stable")
        verdict = "not supported" if ok and ok >= 1.0 else "supported"
        lines.append(
            f"**{plant}: \"LQR is unstable in the presence of the disturbance\"**: {verdict}. "
            f"Under LQR ‖x‖ goes from {_fmt(get(sc, 'lqr', 'initial_error') or float('nan'))} to at most "
            f"{_fmt(get(sc, 'lqr', 'tail_error') or float('nan'))} over the last quarter of the episode "
            f"(final {_fmt(get(sc, 'lqr', 'final_error') or float('nan'))})."
        )
        for ctrl in ("smc", "oasmc"):
            ok_c = get(sc, ctrl, "stable")
            if ok_c is not None:
                lines.append(
                    f"**{plant}: \"{ctrl.upper()} remains stable\"**: "
                    f"{'supported' if ok_c >= 1.0 else 'not supported'} "
                    f"(max ‖x‖ over the last quarter {_fmt(get(sc, ctrl, 'tail_error') or float('nan'))}, "
                    f"final {_fmt(get(sc, ctrl, 'final_error') or float('nan'))})."
                )
        rs, ro = get(sc, "smc", "reaching_time_s"), get(sc, "oasmc", "reaching_time_s")
        if rs is not None and ro is not None:
            if math.isnan(ro) and math.isnan(rs):
                text = "neither reaches |s| ≤ 0.01 for good within the horizon"
                verdict = "not supported"
            elif math.isnan(ro):
                text = f"SMC reaches at {_fmt(rs)} s, OASMC never stays within |s| ≤ 0.01"
                verdict = "not supported"
            elif math.isnan(rs):
                text = f"OASMC reaches at {_fmt(ro)} s, SMC never stays within |s| ≤ 0.01"
                verdict = "supported"
            else:
                verdict = "supported" if ro < rs else "not supported"
                text = f"OASMC {_fmt(ro)} s against SMC {_fmt(rs)} s"
            lines.append(f"**{plant}: \"OASMC reaches faster than SMC\"**: {verdict}: {text}.")
        cs, co = get(sc, "smc", "chattering_energy"), get(sc, "oasmc", "chattering_energy")
        if cs is not None and co is not None:
            verdict = "supported" if co < cs else "not supported"
            lines.append(
                f"**{plant}: \"OASMC chatters less than SMC\"**: {verdict}: ∫u̇²dt = {_fmt(co)} (OASMC, sat) "
                f"against {_fmt(cs)} (SMC, sign)."
            )
        z, lq = get(sc, "zero", "cost"), get(sc, "lqr", "cost")
        if z is not None and lq is not None:
            lines.append(
                f"*{plant}: the zero-input baseline costs {_fmt(z)} against LQR's {_fmt(lq)}* "
                "(the cost Σ(xᵀQx + Ru²)dt that LQR minimizes)."
            )
    return lines


def markdown_report(
    suite: Suite,
    rows: Sequence[Mapping[str, Any]],
    config: Mapping[str, Any],
    figures: Sequence[str] = (),
    missing: Sequence[str] = (),
) -> str:
    """The Markdown report: a table per scenario, the paper's claims, figures."""
    summary = summarize(rows)
    out = [f"# oasmc-bench: {suite.name}", "", suite.description, ""]
    out.append(f"Source: `{suite.source}`. Versions: " +
               ", ".join(f"{k} {v}" for k, v in config.get("versions", {}).items() if k != "platform") + ".")
    if missing:
        out += ["", f"**Incomplete run**: {len(missing)} cell(s) did not finish (see `results.jsonl`)."]
    out += ["", "Metrics (mean [95% bootstrap CI] over seeds):", ""]
    for key in TABLE_METRICS:
        unit, formula = METRIC_INFO.get(key, EXTRA_INFO.get(key, ("", "")))
        out.append(f"- `{key}` ({unit}): {formula}")
    for sc in suite.scenarios:
        ctrls = [c for c in sc.controllers if (sc.name, c) in summary]
        if not ctrls:
            continue
        out += ["", f"## {sc.name}", ""]
        if sc.description:
            out += [sc.description, ""]
        out.append(f"`{sc.env}`, dt = {sc.dt:g} s, {sc.substeps} substep(s), {sc.horizon:g} s, "
                   f"{len(sc.seeds)} seed(s)" + (f", {sc.sweep_point[0]} = {sc.sweep_point[1]}" if sc.sweep_point else "")
                   + (f", true plant {dict(sc.true_kwargs)}" if sc.true_kwargs else "") + ".")
        out += ["", "| controller | " + " | ".join(TABLE_METRICS) + " |",
                "|---|" + "---|" * len(TABLE_METRICS)]
        for c in ctrls:
            s = summary[(sc.name, c)]
            n = int(s["n"][0])
            out.append(f"| {c} | " + " | ".join(_cell(s[m], n) if m in s else "–" for m in TABLE_METRICS) + " |")
    claims = paper_claims(summary)
    if claims:
        out += ["", "## The paper's claims against our measurements", ""]
        out += [f"- {c}" for c in claims]
        out += ["", "Parameters: the controllers' documented defaults (`oasmc_gym.control`), "
                "SMC with sgn switching, OASMC with sat and corrected adaptation unless labelled `:paper`."]
    if figures:
        out += ["", "## Figures", ""] + [f"![{Path(f).stem}]({f})" for f in figures]
    return "\n".join(out) + "\n"
