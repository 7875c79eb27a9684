"""sweeps.json and the README's table of the learned agents under the robustness sweeps."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from oasmc_gym.bench import sweeps
from oasmc_gym.bench.scenarios import load_suite
from oasmc_gym.bench.targets import agents_digest

ROOT = Path(__file__).resolve().parents[1]

SUITE = """
[suite]
name = "tiny-sweeps"

[[scenario]]
name = "mass"
description = "A heavier pendulum."
env = "OasmcPendulum-v0"
dt = 0.01
substeps = 10
horizon = 1.0
seeds = [0, 1]
controllers = ["lqr", "ppo"]
sweep = { key = "true_kwargs.m", values = [1.0, 2.0] }

[[scenario]]
name = "period"
env = "OasmcPendulum-v0"
horizon = 1.0
controllers = ["lqr", "smc"]
sweep = { key = "dt", values = [0.001, 0.01] }

[[scenario]]
name = "plain"
env = "OasmcPendulum-v0"
dt = 0.01
substeps = 10
horizon = 1.0
controllers = ["lqr", "ppo"]
"""

CONFIG = {"suite_hash": "h", "started": "2026-01-01T00:00:00Z", "versions": {"oasmc-gym": "0.1.0", "numpy": "2"}}


def _suite(tmp_path):
    p = tmp_path / "tiny.toml"
    p.write_text(SUITE, encoding="utf-8")
    return load_suite(p)


def _rows(suite, cost):
    """One row per cell: cost(scenario, controller, seed); PPO falls in the heavy pendulum's seed 1."""
    rows = []
    for sc in suite.scenarios:
        for c in sc.controllers:
            for s in sc.seeds:
                fell = sc.name.endswith("=2.0]") and c == "ppo" and s == 1
                rows.append(
                    {
                        "scenario": sc.name,
                        "controller": c,
                        "seed": s,
                        "cost": cost(sc.name, c, s),
                        "falls": float(fell),
                        "ultimate_bound": 0.1 * (s + 1),
                    }
                )
    return rows


def test_the_document_holds_the_swept_scenarios_with_learned_agents_and_their_means(tmp_path):
    suite = _suite(tmp_path)
    costs = {"lqr": 10.0, "ppo": 12.0, "smc": 30.0}
    rows = _rows(suite, lambda name, c, s: costs[c] * (2.0 if "=2.0]" in name else 1.0) + s)
    doc = json.loads(json.dumps(sweeps.sweeps_document(suite, rows, CONFIG), allow_nan=False))
    assert doc["suite"] == "tiny-sweeps" and doc["suite_hash"] == "h" and doc["agents_digest"] == agents_digest()
    (s,) = doc["scenarios"]  # not the sweep without a learned agent, not the scenario without a sweep
    assert (s["scenario"], s["key"], s["values"], s["controllers"]) == (
        "mass",
        "true_kwargs.m",
        [1.0, 2.0],
        ["lqr", "ppo"],
    )
    cells = {(c["controller"], c["value"]): c for c in s["cells"]}
    assert cells[("lqr", 1.0)] == {
        "controller": "lqr",
        "value": 1.0,
        "episodes": 2,
        "cost": 10.5,  # (10 + 11) / 2
        "falls": 0,
        "ultimate_bound": pytest.approx(0.15),
    }
    assert cells[("ppo", 2.0)]["cost"] == 24.5 and cells[("ppo", 2.0)]["falls"] == 1

    table = sweeps.readme_table(doc)
    assert "`mass` (`OasmcPendulum-v0`, 2 episodes per cell, `true_kwargs.m` swept): A heavier pendulum." in table
    assert "| controller | 1 | 2 |" in table
    assert "| `lqr` | 10.5 | 20.5 |" in table
    assert "| `ppo` | 12.5 (1.19×) | 24.5, 1/2 fell |" in table  # no ratio where it fell
    assert "agents digest `" + agents_digest()[:12] + "`" in table


def test_a_mean_does_not_depend_on_the_order_of_the_rows():
    # Parallel cells finish in any order; a plain left-to-right sum of these rows differs in
    # the last bit between orders (0.1 + 0.2 + 0.3 != 0.3 + 0.2 + 0.1).
    rows = [0.1, 0.2, 0.3]
    assert sum(rows) != sum(reversed(rows))
    means = {sweeps._mean(order) for order in (rows, rows[::-1], sorted(rows), rows[2:] + rows[:2])}
    assert len(means) == 1


def test_missing_and_non_finite_cells(tmp_path):
    suite = _suite(tmp_path)
    rows = [
        r for r in _rows(suite, lambda *a: 1.0) if not (r["controller"] == "ppo" and r["scenario"].endswith("=1.0]"))
    ]
    for r in rows:
        if r["controller"] == "ppo":
            r["cost"] = math.nan
    doc = json.loads(json.dumps(sweeps.sweeps_document(suite, rows, CONFIG), allow_nan=False))
    table = sweeps.readme_table(doc)
    assert "| `ppo` | – | mean cost not finite, 1/2 fell |" in table


def test_no_ratio_where_the_reference_fell_and_labels_as_column_heads(tmp_path):
    suite = _suite(tmp_path)
    rows = _rows(suite, lambda *a: 5.0)
    for r in rows:
        if r["controller"] == "lqr" and r["scenario"].endswith("=1.0]"):
            r["falls"] = 1.0
    doc = sweeps.sweeps_document(suite, rows, CONFIG)
    table = sweeps.readme_table(doc)
    assert "| `ppo` | 5 | 5, 1/2 fell |" in table and "| `lqr` | 5, 2/2 fell | 5 |" in table
    # A settings sweep's points are labels, not numbers.
    doc["scenarios"][0]["values"] = ["psi1=1, psi2=2", 2.0]
    for c in doc["scenarios"][0]["cells"]:
        if c["value"] == 1.0:
            c["value"] = "psi1=1, psi2=2"
    assert "| controller | psi1=1, psi2=2 | 2 |" in sweeps.readme_table(doc)


def test_incomplete_or_empty_runs_are_refused(tmp_path):
    suite = _suite(tmp_path)
    doc = sweeps.sweeps_document(suite, _rows(suite, lambda *a: 1.0), CONFIG, missing_cells=3)
    with pytest.raises(ValueError, match="incomplete"):
        sweeps.readme_table(doc)
    with pytest.raises(ValueError, match="no swept scenario with a learned agent"):
        sweeps.readme_table(sweeps.sweeps_document(load_suite("paper"), [], CONFIG))


def test_main_rewrites_between_the_markers_and_names_bad_files(tmp_path, capsys):
    suite = _suite(tmp_path)
    doc_path = tmp_path / "sweeps.json"
    doc_path.write_text(json.dumps(sweeps.sweeps_document(suite, _rows(suite, lambda *a: 2.0), CONFIG)), "utf-8")
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{sweeps.README_BEGIN}\nold\n{sweeps.README_END}\nend\n", encoding="utf-8")
    assert sweeps.main([str(tmp_path), "--readme", str(readme)]) == 0
    text = readme.read_text(encoding="utf-8")
    assert text.startswith("intro\n") and text.endswith("end\n") and "| `lqr` | 2 | 2 |" in text and "old" not in text
    assert sweeps.main([str(doc_path), "--readme", str(readme)]) == 0
    assert "unchanged" in capsys.readouterr().out
    assert sweeps.main([str(tmp_path / "nope.json"), "--readme", str(readme)]) == 2
    assert "nope.json: cannot read the sweeps" in capsys.readouterr().err


def test_the_readme_table_of_sweeps_is_the_committed_run_of_the_current_suite_and_agents():
    """The README's table of the learned agents under the sweeps comes from docs/targets/robustness.json
    (sweeps.json of a `robustness` run), measured on the suite and the shipped agents as they are."""
    from oasmc_gym.bench.report import suite_config, suite_hash

    path = ROOT / "docs" / "targets" / "robustness.json"
    doc = json.loads(path.read_text(encoding="utf-8"))
    redo = (
        "rerun: oasmc-bench run robustness --no-figures; copy its sweeps.json to docs/targets/robustness.json; "
        "python -m oasmc_gym.bench.sweeps --readme README.md docs/targets/robustness.json"
    )
    assert doc["suite"] == "robustness"
    assert doc["suite_hash"] == suite_hash(suite_config(load_suite("robustness"))), f"the suite changed; {redo}"
    assert doc["agents_digest"] == agents_digest(), f"the shipped agents changed; {redo}"
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    table = text.split(sweeps.README_BEGIN)[1].split(sweeps.README_END)[0].strip()
    assert table == sweeps.readme_table(doc), f"README out of date; {redo}"
