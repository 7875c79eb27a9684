"""The learned agents in a suite's sweeps: cost and falls per swept value, beside the controllers.

A run of a suite whose swept scenarios include learned agents (the ``robustness`` suite's
model-mismatch, disturbance and measurement-noise sweeps at 100 Hz) keeps them as
``sweeps.json`` (:func:`sweeps_document`): per base scenario, the swept key and values, and per
controller and value the mean cost over the scenario's episodes, the falls and the mean ultimate
bound, with the suite's hash, the versions and :func:`~oasmc_gym.bench.targets.agents_digest`.
The README's table of the learned agents under the sweeps is generated from such a run kept in
``docs/targets/robustness.json``::

    python -m oasmc_gym.bench.sweeps --readme README.md docs/targets/robustness.json

and a test fails when the table, the suite or the shipped agents no longer match the run.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from oasmc_gym._sections import replace_section
from oasmc_gym.bench.report import fmt
from oasmc_gym.bench.scenarios import LEARNED_KINDS, Suite, _fmt_value
from oasmc_gym.bench.targets import agents_digest, read_document, require_complete, run_line

__all__ = ["README_BEGIN", "README_END", "main", "readme_table", "sweeps_document", "write_readme_table"]

#: The controller whose cost the table's ratios divide by.
REFERENCE = "lqr"


def _mean(values: Sequence[Any]) -> float | None:
    """The mean, or None (JSON null) for no values or a value that is not finite. The sum is
    ``math.fsum``'s, exact before its one rounding, so the mean does not depend on the order
    in which the episodes' rows arrived (parallel cells finish in any order)."""
    xs = [float(v) for v in values]
    if not xs or not all(math.isfinite(x) for x in xs):
        return None
    return math.fsum(xs) / len(xs)


def sweeps_document(
    suite: Suite, rows: Sequence[Mapping[str, Any]], config: Mapping[str, Any], *, missing_cells: int = 0
) -> dict[str, Any]:
    """The swept scenarios of ``suite`` that run a learned agent, from a run's result ``rows``.

    Per base scenario (in the suite's order): its description, the swept key, the values in
    the suite's order, the controllers, and per controller and value the number of episodes,
    the mean cost, the falls and the mean ultimate bound. ``missing_cells`` is how many of the
    run's cells had not finished (:func:`readme_table` takes complete runs only).
    """
    by: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in rows:
        by.setdefault((str(r["scenario"]), str(r["controller"])), []).append(r)
    scenarios: dict[str, dict[str, Any]] = {}
    for sc in suite.scenarios:
        if sc.sweep_point is None or not any(sc.controller_kind(c) in LEARNED_KINDS for c in sc.controllers):
            continue
        key, value = sc.sweep_point
        s = scenarios.setdefault(
            sc.base_name,
            {
                "scenario": sc.base_name,
                "env": sc.env,
                "description": sc.description,
                "key": key,
                "values": [],
                "controllers": [],
                "cells": [],
            },
        )
        s["values"].append(value)
        s["controllers"] += [c for c in sc.controllers if c not in s["controllers"]]
        for c in sc.controllers:
            rs = by.get((sc.name, c), [])
            n = len(rs)
            s["cells"].append(
                {
                    "controller": c,
                    "value": value,
                    "episodes": n,
                    "cost": _mean([r["cost"] for r in rs]),
                    "falls": int(sum(float(r.get("falls", 0.0)) for r in rs)),
                    "ultimate_bound": _mean([r.get("ultimate_bound", math.nan) for r in rs]),
                }
            )
    return {
        "suite": suite.name,
        "suite_hash": config.get("suite_hash"),
        "started": config.get("started"),
        "versions": dict(config.get("versions", {})),
        "agents_digest": agents_digest() if scenarios else None,  # (a run without sweeps writes none)
        "missing_cells": int(missing_cells),
        "scenarios": list(scenarios.values()),
    }


#: The markers around the README's table (:func:`write_readme_table`).
README_BEGIN = "<!-- sweeps-table: begin (python -m oasmc_gym.bench.sweeps --readme README.md RUN/sweeps.json) -->"
README_END = "<!-- sweeps-table: end -->"


def _cell(cell: Mapping[str, Any], ref: Mapping[str, Any] | None) -> str:
    if not cell["episodes"]:
        return "–"
    if cell["cost"] is None:
        return f"mean cost not finite, {cell['falls']}/{cell['episodes']} fell"
    text = fmt(cell["cost"])
    if (
        ref is not None
        and ref.get("cost")
        and not ref.get("falls")
        and cell["controller"] != REFERENCE
        and not cell["falls"]
    ):
        text += f" ({cell['cost'] / ref['cost']:.3g}×)"
    if cell["falls"]:
        text += f", {cell['falls']}/{cell['episodes']} fell"
    return text


def readme_table(doc: Mapping[str, Any]) -> str:
    """The README's section on the sweeps from a ``sweeps.json`` document: one table per
    scenario, a row per controller and a column per swept value; a cell is the mean cost over
    the scenario's episodes, its ratio to LQR's (where the controller did not fall) and the
    falls (no ratio where either fell: a fall's penalty swamps a mean). Below, the run: suite,
    date, versions, agents digest.

    Raises:
        ValueError: the run is incomplete or holds no swept scenario with a learned agent.
    """
    require_complete(doc)
    if not doc.get("scenarios"):
        raise ValueError(f"the run of suite {doc.get('suite')!r} holds no swept scenario with a learned agent")
    out: list[str] = []
    for s in doc["scenarios"]:
        cells = {(c["controller"], json.dumps(c["value"])): c for c in s["cells"]}
        n = max((c["episodes"] for c in s["cells"]), default=0)
        head = f"`{s['scenario']}` (`{s['env']}`, {n} episode{'s' if n != 1 else ''} per cell, `{s['key']}` swept)"
        if s.get("description"):
            head += f": {s['description']}"
        out += [head, ""]
        out.append("| controller | " + " | ".join(_fmt_value(v) for v in s["values"]) + " |")
        out.append("|---|" + "---|" * len(s["values"]))
        for c in s["controllers"]:
            row = []
            for v in s["values"]:
                ref = cells.get((REFERENCE, json.dumps(v)))
                cell = cells.get((c, json.dumps(v)))
                row.append(_cell(cell, ref) if cell is not None else "–")
            out.append(f"| `{c}` | " + " | ".join(row) + " |")
        out.append("")
    out.append(run_line(doc))
    return "\n".join(out)


def write_readme_table(readme: str | Path, document: str | Path) -> bool:
    """Replaces the section between :data:`README_BEGIN` and :data:`README_END` in ``readme``
    with :func:`readme_table` of the ``sweeps.json`` ``document`` (or a run folder holding one);
    whether the file changed.

    Raises:
        ValueError: the README does not hold each marker once, or the document cannot be read
            or holds no sweeps (the message names the file).
    """
    doc = read_document(document, "sweeps.json")
    return replace_section(readme, README_BEGIN, README_END, readme_table(doc))


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m oasmc_gym.bench.sweeps --readme README.md RUN``: RUN is a run folder or its
    ``sweeps.json``."""
    ap = argparse.ArgumentParser(prog="python -m oasmc_gym.bench.sweeps", description=main.__doc__)
    ap.add_argument("run", help="a run folder (or its sweeps.json)")
    ap.add_argument("--readme", required=True, help="the README whose table of sweeps to rewrite")
    args = ap.parse_args(argv)
    try:
        changed = write_readme_table(args.readme, args.run)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.readme}: table of sweeps {'rewritten' if changed else 'unchanged'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
