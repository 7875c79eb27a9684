"""Learned agents against their targets: per-training-seed entries, best-of-n, the t-interval, the verdict."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from oasmc_gym.agents import seed_label, shipped_agent, shipped_seeds
from oasmc_gym.bench.report import summary_table
from oasmc_gym.bench.scenarios import Scenario, ScenarioError, load_suite
from oasmc_gym.bench.targets import T975, agent_targets, paired_ratio_interval, t_interval, target_lines


def _rows(sc: str, controller: str, costs, falls=()):
    return [
        {
            "scenario": sc,
            "controller": controller,
            "seed": 100 + i,
            "cost": float(c),
            "falls": float(i in falls),
            "duration": 10.0,
            "stable": 1.0,
        }
        for i, c in enumerate(costs)
    ]


def _scenario(**kw) -> Scenario:
    base = dict(
        name="p",
        env="OasmcPendulum-v0",
        dt=0.01,
        substeps=1,
        horizon=10.0,
        seeds=(0, 1),
        controllers=("lqr", "ppo", "ppo:seed0", "ppo:seed1", "ppo:seed2"),
        seed_groups={"ppo": ("ppo:seed0", "ppo:seed1", "ppo:seed2")},
        agent_targets={"reference": "lqr", "cost_ratio": 1.2, "max_falls": 0},
    )
    base.update(kw)
    return Scenario(**base)


def test_t_quantiles_match_scipy():
    stats = pytest.importorskip("scipy.stats")
    for df, q in enumerate(T975, start=1):
        assert q == pytest.approx(stats.t.ppf(0.975, df), abs=1e-6)
    vals = [3.0, 5.0, 10.0, 4.0]
    mean, lo, hi = t_interval(vals)
    want = stats.t.interval(0.95, len(vals) - 1, loc=np.mean(vals), scale=stats.sem(vals))
    assert mean == pytest.approx(np.mean(vals)) and (lo, hi) == pytest.approx(want, rel=1e-6)
    assert math.isnan(t_interval([2.0])[1]) and math.isnan(t_interval([])[0])


def test_best_of_n_mean_over_seeds_and_the_verdict():
    sc = _scenario()
    groups = {
        ("p", "lqr"): _rows("p", "lqr", [10.0, 10.0]),
        ("p", "ppo"): _rows("p", "ppo", [12.0, 12.0]),  # shipped (= seed1's file)
        ("p", "ppo:seed0"): _rows("p", "ppo:seed0", [14.0, 16.0]),
        ("p", "ppo:seed1"): _rows("p", "ppo:seed1", [12.0, 12.0]),
        ("p", "ppo:seed2"): _rows("p", "ppo:seed2", [11.0, 12.0]),
    }
    (r,) = agent_targets(sc, groups)
    assert r.reference_cost == 10.0 and r.shipped_cost == 12.0
    assert r.best_entry == "ppo:seed2" and r.best_cost == 11.5 and r.best_ratio == pytest.approx(1.15)
    assert r.met and r.shortfall() == ""
    assert r.mean_cost == pytest.approx((15.0 + 12.0 + 11.5) / 3)
    assert r.mean_lo < r.mean_cost < r.mean_hi
    text = "\n".join(target_lines([r]))
    assert "seed2 of 3: 1.150× [" in text and "**met**" in text and "(n = 3)" in text and " ± " in text
    # The shipped ratio is the same on both episodes: a zero-width interval over them.
    assert r.shipped_ratio_ci == pytest.approx((1.2, 1.2)) and "| ppo | 1.200× [1.200–1.200×], 0 " in text
    lo, hi = r.best_ratio_ci
    assert lo < 1.15 < hi
    # A tighter target is missed, and the report says by how much.
    (miss,) = agent_targets(_scenario(agent_targets={"reference": "lqr", "cost_ratio": 1.1, "max_falls": 0}), groups)
    assert not miss.met and "1.150× against <= 1.1× (4.5 % over)" in miss.shortfall()
    assert "missed: cost 1.150×" in "\n".join(target_lines([miss]))


def test_the_paired_ratio_interval_is_the_delta_method_and_covers():
    """The interval of a ratio of paired means: its half-width from the sample covariance
    (the delta method written out), exact when the agent's cost is a fixed multiple of the
    reference's, and about 95 % coverage of the true ratio over simulated 20-episode draws."""
    rng = np.random.default_rng(3)
    b = rng.lognormal(4.0, 0.5, 20)
    a = 1.1 * b * rng.lognormal(0.0, 0.1, 20)
    r, lo, hi = paired_ratio_interval(list(a), list(b))
    cov = np.cov(a, b)  # ddof = 1
    var = (cov[0, 0] - 2 * r * cov[0, 1] + r * r * cov[1, 1]) / (len(a) * b.mean() ** 2)
    half = T975[len(a) - 2] * math.sqrt(var)
    assert r == pytest.approx(a.mean() / b.mean()) and (lo, hi) == pytest.approx((r - half, r + half), rel=1e-12)
    assert paired_ratio_interval([3.0, 6.0, 9.0], [2.0, 4.0, 6.0]) == pytest.approx((1.5, 1.5, 1.5))
    assert all(math.isnan(v) for v in paired_ratio_interval([3.0], [2.0])[1:])
    assert all(math.isnan(v) for v in paired_ratio_interval([3.0, 1.0], [0.0, 0.0]))
    with pytest.raises(ValueError, match="one length"):
        paired_ratio_interval([1.0, 2.0], [1.0])
    # Coverage: episodes whose true cost ratio is E[a] / E[b] = 1.1 (a = 1.1 b u, E[u] = 1, u independent of b).
    hits, reps = 0, 2000
    sigma = 0.2
    for _ in range(reps):
        bb = rng.lognormal(4.0, 0.6, 20)
        aa = 1.1 * bb * rng.lognormal(-(sigma**2) / 2, sigma, 20)
        _, lo, hi = paired_ratio_interval(list(aa), list(bb))
        hits += lo <= 1.1 <= hi
    assert 0.91 <= hits / reps <= 0.98, hits / reps


def test_the_episode_interval_pairs_rows_by_seed():
    sc = _scenario(controllers=("lqr", "ppo"), seed_groups={})
    ref = _rows("p", "lqr", [10.0, 20.0, 30.0])
    agent = _rows("p", "ppo", [11.0, 24.0, 30.0])
    (r,) = agent_targets(sc, {("p", "lqr"): ref, ("p", "ppo"): agent[::-1]})
    want = paired_ratio_interval([11.0, 24.0, 30.0], [10.0, 20.0, 30.0])
    assert r.shipped_ratio_ci == pytest.approx(want[1:]) and r.best_ratio_ci == pytest.approx(want[1:])
    # Rows that do not pair up (other seeds, or no seeds) get no ratio rather than a wrong one.
    other = [{**row, "seed": row["seed"] + 50} for row in agent]
    unseeded = [{k: v for k, v in row.items() if k != "seed"} for row in agent]
    for rows in (other, unseeded):
        (r,) = agent_targets(sc, {("p", "lqr"): ref, ("p", "ppo"): rows})
        assert math.isnan(r.shipped_cost) and all(math.isnan(v) for v in r.shipped_ratio_ci) and not r.met
        assert "no cost ratio: its episodes are not lqr's" in "\n".join(target_lines([r]))


def test_episodes_where_the_reference_falls_leave_every_cost_mean():
    """LQR falls in one of three episodes (its fall penalty, 5e4): that episode leaves the cost
    means of LQR and the agents alike, so the ratio compares the episodes LQR completes; the
    agents' falls still count over all three."""
    sc = _scenario(controllers=("lqr", "ppo"), seed_groups={}, seeds=(0, 1, 2))
    ref = _rows("p", "lqr", [10.0, 20.0, 5.0e4], falls=(2,))
    agent = _rows("p", "ppo", [11.0, 5.0e4, 30.0], falls=(1,))
    (r,) = agent_targets(sc, {("p", "lqr"): ref, ("p", "ppo"): agent})
    assert r.excluded == 1 and r.reference_cost == 15.0 and r.reference_falls == 1
    assert r.shipped_cost == pytest.approx((11.0 + 5.0e4) / 2) and r.shipped_falls == 1
    assert r.shipped_ratio_ci == pytest.approx(paired_ratio_interval([11.0, 5.0e4], [10.0, 20.0])[1:])
    text = "\n".join(target_lines([r]))
    assert (
        "(15, 1/3 falls; every cost mean leaves out the 1 episode where lqr falls, and falls count over all 3)" in text
    )
    # Without a fall of the reference nothing is left out.
    (r,) = agent_targets(sc, {("p", "lqr"): _rows("p", "lqr", [10.0, 20.0, 30.0]), ("p", "ppo"): agent})
    assert r.excluded == 0 and r.reference_cost == 20.0 and "leaves out" not in "\n".join(target_lines([r]))


def test_best_of_n_is_chosen_within_the_fall_budget_first():
    """A seed that falls only where the reference falls has that episode left out of its cost
    but keeps the fall: the best-of-n is the cheapest seed within the fall budget."""
    sc = _scenario(seeds=(0, 1, 2))
    ref = _rows("p", "lqr", [10.0, 10.0, 5.0e4], falls=(2,))
    groups = {
        ("p", "lqr"): ref,
        ("p", "ppo"): _rows("p", "ppo", [11.0, 11.0, 30.0]),
        ("p", "ppo:seed0"): _rows("p", "ppo:seed0", [10.0, 10.0, 5.0e4], falls=(2,)),  # 1.0x, 1 fall
        ("p", "ppo:seed1"): _rows("p", "ppo:seed1", [11.0, 11.0, 30.0]),  # 1.1x, no fall
        ("p", "ppo:seed2"): _rows("p", "ppo:seed2", [13.0, 13.0, 30.0]),  # 1.3x, no fall
    }
    (r,) = agent_targets(sc, groups)
    assert r.excluded == 1 and r.best_entry == "ppo:seed1" and r.best_ratio == pytest.approx(1.1) and r.met
    # With every seed over the budget the cheapest one is still the best-of-n (and misses).
    groups[("p", "ppo:seed1")] = _rows("p", "ppo:seed1", [11.0, 5.0e4, 30.0], falls=(1,))
    groups[("p", "ppo:seed2")] = _rows("p", "ppo:seed2", [13.0, 5.0e4, 30.0], falls=(1,))
    (r,) = agent_targets(sc, groups)
    assert r.best_entry == "ppo:seed0" and not r.met and "1 falls against <= 0" in r.shortfall()


def test_falls_count_against_the_target_and_break_cost_ties():
    sc = _scenario(agent_targets={"reference": "lqr", "cost_ratio": 2.0, "max_falls": 1})
    groups = {
        ("p", "lqr"): _rows("p", "lqr", [10.0, 10.0]),
        ("p", "ppo"): _rows("p", "ppo", [12.0, 12.0]),
        ("p", "ppo:seed0"): _rows("p", "ppo:seed0", [12.0, 12.0], falls=(0, 1)),
        ("p", "ppo:seed1"): _rows("p", "ppo:seed1", [13.0, 13.0], falls=(0, 1)),
        ("p", "ppo:seed2"): _rows("p", "ppo:seed2", [12.0, 12.0], falls=(0,)),
    }
    (r,) = agent_targets(sc, groups)
    assert r.best_entry == "ppo:seed2" and r.best_falls == 1 and r.met
    groups[("p", "ppo:seed2")] = _rows("p", "ppo:seed2", [12.5, 12.5], falls=(0, 1))
    (r,) = agent_targets(sc, groups)
    assert r.best_entry == "ppo:seed0" and not r.met and "2 falls against <= 1" in r.shortfall()


def test_without_training_seeds_the_targets_apply_to_each_learned_entry():
    sc = _scenario(controllers=("lqr", "ppo", "sac"), seed_groups={})
    groups = {
        ("p", "lqr"): _rows("p", "lqr", [10.0]),
        ("p", "ppo"): _rows("p", "ppo", [11.0]),
        ("p", "sac"): _rows("p", "sac", [13.0]),
    }
    res = agent_targets(sc, groups)
    assert [(r.entry, r.met) for r in res] == [("ppo", True), ("sac", False)]
    assert all(math.isnan(r.mean_lo) for r in res)  # one seed: no interval
    text = "\n".join(target_lines(res))
    assert "for the shipped agent." in text and "| ppo | 1.100×, 0 | **met** |" in text and "best-of-n" not in text
    assert agent_targets(_scenario(agent_targets={}), groups) == []
    assert agent_targets(sc, {}) == []  # no reference rows yet


def test_seed_entries_stay_out_of_the_summary_table():
    sc = _scenario()
    groups = {(sc.name, c): _rows(sc.name, c, [10.0, 11.0]) for c in sc.controllers}
    for rs in groups.values():
        for r in rs:
            r.update(ultimate_bound=0.01, success=1.0, control_effort=1.0)
    lines, _ = summary_table(sc, groups)
    assert any(x.startswith("| ppo |") for x in lines) and not any(":seed" in x for x in lines)


# -- suite files ---------------------------------------------------------------------
SUITE = """
[[scenario]]
name = "a"
env = "OasmcPendulum-v0"
controllers = ["lqr", "ppo", "ppo:robust"]
{extra}
"""


def test_training_seeds_expand_to_the_shipped_seed_files(tmp_path: Path):
    seeds = shipped_seeds("ppo", "OasmcPendulum-v0")
    robust = shipped_seeds("ppo", "OasmcPendulum-v0", "robust")
    assert len(seeds) >= 3 and len(robust) >= 3
    for k in seeds:
        assert shipped_agent("ppo", "OasmcPendulum-v0", seed_label(None, k)).is_file()
    p = tmp_path / "s.toml"
    p.write_text(
        SUITE.format(
            extra='training_seeds = ["ppo", "ppo:robust"]\n'
            'agent_targets = { reference = "lqr", cost_ratio = 1.02, max_falls = 0 }'
        )
    )
    (sc,) = load_suite(p).scenarios
    assert sc.seed_groups["ppo"] == tuple(f"ppo:seed{k}" for k in seeds)
    assert sc.seed_groups["ppo:robust"] == tuple(f"ppo:robust-seed{k}" for k in robust)
    assert sc.controllers[:3] == ("lqr", "ppo", "ppo:robust") and set(sc.seed_entries) <= set(sc.controllers)
    assert sc.agent_targets == {"reference": "lqr", "cost_ratio": 1.02, "max_falls": 0}


@pytest.mark.parametrize(
    ("extra", "needles"),
    [
        ('training_seeds = ["lqr"]', ["training_seeds", "'lqr' is not a learned entry"]),
        ('training_seeds = ["sac"]', ["training_seeds", "'sac' is not a learned entry"]),
        ('training_seeds = "ppo"', ["training_seeds", "must be a list"]),
        (
            'agent_targets = { reference = "smc", cost_ratio = 1.1, max_falls = 0 }',
            ["agent_targets.reference", "names no controller"],
        ),
        ('agent_targets = { reference = "lqr", cost_ratio = 0, max_falls = 0 }', ["agent_targets.cost_ratio", "> 0"]),
        (
            'agent_targets = { reference = "lqr", cost_ratio = 1.1, max_falls = -1 }',
            ["agent_targets.max_falls", ">= 0"],
        ),
        ('agent_targets = { reference = "lqr", cost_ratio = 1.1 }', ["agent_targets.max_falls", "required"]),
        (
            'agent_targets = { reference = "lqr", cost_ratio = 1.1, max_falls = 0, margin = 2 }',
            ["agent_targets.margin", "unknown"],
        ),
    ],
)
def test_bad_training_seeds_and_targets_name_the_key(tmp_path: Path, extra: str, needles: list[str]):
    p = tmp_path / "s.toml"
    p.write_text(SUITE.format(extra=extra))
    with pytest.raises(ScenarioError) as err:
        load_suite(p)
    for n in needles:
        assert n in str(err.value), (n, str(err.value))


def test_the_rl_suite_states_the_three_targets():
    suite = load_suite("rl-vs-control")
    targets = {
        sc.name: (sc.agent_targets["cost_ratio"], sc.agent_targets["max_falls"], sc.state)
        for sc in suite.scenarios
        if sc.agent_targets
    }
    assert targets["pendulum-paper-start"][:2] == (1.02, 0) and targets["pendulum-paper-start"][2] == (-1.0, 1.0)
    assert targets["cartpole-paper-start"][:2] == (1.2, 0)
    assert targets["cartpole-paper-start"][2] == pytest.approx((5.0, 0.0, -math.pi / 3, 0.0))
    assert targets["cartpole"][:2] == (1.1, 1) and len(suite.scenarios[2].seeds) >= 20
    for sc in suite.scenarios:
        if sc.agent_targets and sc.name != "cartpole-wide-200":
            # On the cart-pole PPO's and TD3's networks are odd by construction: no projection of them.
            cart = sc.env == "OasmcCartPole-v0"
            extra = {"ppo:robust", "sac:robust"} if cart else {"ppo:robust", "ppo:odd", "td3:odd"}
            assert set(sc.seed_groups) == {"ppo", "sac", "td3", "sac:odd", *extra}
            assert all(len(v) >= 3 for v in sc.seed_groups.values())
    # The shipped agents from 200 starts of the wide box, at the same fall rate (1 in 20).
    wide, wide200 = (next(sc for sc in suite.scenarios if sc.name == n) for n in ("cartpole", "cartpole-wide-200"))
    assert wide200.seeds == tuple(range(1000, 1200)) and not wide200.seed_groups
    assert (wide200.low, wide200.high) == (wide.low, wide.high)
    assert wide200.agent_targets == {"reference": "lqr", "cost_ratio": 1.1, "max_falls": 10}


# --------------------------------------------------------------------------
# targets.json and the README's table of verdicts
# --------------------------------------------------------------------------
def _document(sc: Scenario, groups) -> dict:
    import json as _json
    from types import SimpleNamespace

    from oasmc_gym.bench.targets import targets_document

    rows = [r for g in groups.values() for r in g]
    config = {"suite_hash": "h", "started": "2026-01-01T00:00:00Z", "versions": {"oasmc-gym": "0.1.0", "numpy": "2"}}
    doc = targets_document(SimpleNamespace(name="tiny", scenarios=[sc]), rows, config)
    # Plain JSON (NaN written as null), as targets.json stores it.
    return _json.loads(_json.dumps(doc, allow_nan=False))


def test_targets_document_round_trips_and_the_readme_table_says_met_or_by_how_much():
    from oasmc_gym.bench.targets import _target_from, agents_digest, readme_table

    sc = _scenario(seeds=(0, 1))
    groups = {
        ("p", "lqr"): _rows("p", "lqr", [10.0, 10.0]),
        ("p", "ppo"): _rows("p", "ppo", [12.0, 12.0]),
        ("p", "ppo:seed0"): _rows("p", "ppo:seed0", [14.0, 16.0]),
        ("p", "ppo:seed1"): _rows("p", "ppo:seed1", [12.0, 12.0]),
        ("p", "ppo:seed2"): _rows("p", "ppo:seed2", [11.0, 12.0]),
    }
    doc = _document(sc, groups)
    assert doc["suite"] == "tiny" and doc["suite_hash"] == "h" and doc["agents_digest"] == agents_digest()
    (s,) = doc["scenarios"]
    (want,) = agent_targets(sc, groups)
    got = _target_from(s["targets"][0])
    for f in ("entry", "best_entry", "best_falls", "episodes", "max_falls", "seeds"):
        assert getattr(got, f) == getattr(want, f)
    assert got.best_ratio == pytest.approx(want.best_ratio, rel=1e-15) and got.met == want.met
    table = readme_table([doc])
    assert "| `ppo` |" in table.splitlines()[0]
    assert "`tiny`: `p` (2): ≤ 0 falls, ≤ 1.2× lqr (best-of-n) | **1.150×, 0 falls, met** |" in table
    assert "`tiny`: run started 2026-01-01T00:00:00Z, oasmc-gym 0.1.0, numpy 2; agents digest" in table
    # A missed cost target says by how much; falls over the budget say how many; an agent a
    # scenario does not run gets a dash.
    q = {("q", k[1]): [{**r, "scenario": "q"} for r in v] for k, v in groups.items()}
    q[("q", "ppo:seed2")] = _rows("q", "ppo:seed2", [11.0, 12.0], falls=(1,))
    q[("q", "sac")] = _rows("q", "sac", [30.0, 30.0], falls=(0, 1))
    q[("q", "sac:seed0")] = _rows("q", "sac:seed0", [30.0, 30.0], falls=(0, 1))
    tight = _scenario(
        name="q",
        seeds=(0, 1),
        controllers=("lqr", "ppo", "ppo:seed0", "ppo:seed1", "ppo:seed2", "sac", "sac:seed0"),
        seed_groups={"ppo": ("ppo:seed0", "ppo:seed1", "ppo:seed2"), "sac": ("sac:seed0",)},
        agent_targets={"reference": "lqr", "cost_ratio": 1.1, "max_falls": 0},
    )
    table = readme_table([doc, _document(tight, q)])
    lines = table.splitlines()
    assert lines[0] == "| suite: scenario (episodes): target | `ppo` | `sac` |"
    assert "| **1.150×, 0 falls, met** | – |" in lines[2]
    # ppo: seed1 (1.2x, no fall) is the cheapest within the fall budget; sac falls twice.
    assert "| 1.200×, 0 falls (9.1 % over) | 3.000×, 2 falls (172.7 % over; 2 falls against ≤ 0) |" in lines[3]
    with pytest.raises(ValueError, match="hold no scenario with agent targets"):
        readme_table([{**doc, "scenarios": []}])
    with pytest.raises(ValueError, match=r"incomplete \(3 cells did not finish\)"):
        readme_table([{**doc, "missing_cells": 3}])


def test_write_readme_table_and_its_command_line(tmp_path, capsys):
    import json as _json

    from oasmc_gym.bench import targets

    groups = {("p", "lqr"): _rows("p", "lqr", [10.0, 10.0]), ("p", "ppo"): _rows("p", "ppo", [12.0, 12.0])}
    sc = _scenario(controllers=("lqr", "ppo"), seed_groups={})
    run = tmp_path / "run"
    run.mkdir()
    (run / "targets.json").write_text(_json.dumps(_document(sc, groups)), encoding="utf-8")
    readme = tmp_path / "README.md"
    readme.write_text(f"head\n{targets.README_BEGIN}\nold\n{targets.README_END}\ntail\n", encoding="utf-8")
    assert targets.main(["--readme", str(readme), str(run)]) == 0  # a run folder: its targets.json
    text = readme.read_text(encoding="utf-8")
    assert text.startswith("head\n") and text.endswith("tail\n") and "old" not in text
    assert "(shipped) | **1.2000×, 0 falls, met** |" in text  # at the target: one digit more
    assert "rewritten" in capsys.readouterr().out
    assert targets.main(["--readme", str(readme), str(run / "targets.json")]) == 0
    assert "unchanged" in capsys.readouterr().out
    # Bad input: a missing file, a README without the markers.
    assert targets.main(["--readme", str(readme), str(tmp_path / "nope.json")]) == 2
    assert "nope.json: cannot read the targets" in capsys.readouterr().err
    readme.write_text("no markers\n", encoding="utf-8")
    assert targets.main(["--readme", str(readme), str(run)]) == 2
    assert "expected one" in capsys.readouterr().err


def test_the_readme_table_of_verdicts_is_the_committed_runs_of_the_current_suites_and_agents():
    """The README's verdicts come from the run results in docs/targets/ (targets.json of a
    `paper` and an `rl-vs-control` run), which were measured on the suites and the shipped
    agents as they are: a change to either makes this fail until the runs are redone."""
    import json as _json

    from oasmc_gym.bench import targets
    from oasmc_gym.bench.report import suite_config, suite_hash

    root = Path(__file__).resolve().parents[1]
    paths = [root / "docs" / "targets" / f"{name}.json" for name in ("paper", "rl-vs-control")]
    docs = [_json.loads(p.read_text(encoding="utf-8")) for p in paths]
    redo = (
        "rerun: oasmc-bench run paper --no-figures; oasmc-bench run rl-vs-control --no-figures; copy their "
        "targets.json to docs/targets/<suite>.json; python -m oasmc_gym.bench.targets --readme README.md "
        "docs/targets/paper.json docs/targets/rl-vs-control.json"
    )
    for p, doc in zip(paths, docs, strict=True):
        assert doc["suite"] == p.stem
        assert doc["suite_hash"] == suite_hash(suite_config(load_suite(p.stem))), f"{p.name}: the suite changed; {redo}"
        assert doc["agents_digest"] == targets.agents_digest(), f"{p.name}: the shipped agents changed; {redo}"
    text = (root / "README.md").read_text(encoding="utf-8")
    table = text.split(targets.README_BEGIN)[1].split(targets.README_END)[0].strip()
    assert table == targets.readme_table(docs), f"README out of date; {redo}"
