"""Select, export and summarize finished training runs: the shipped agents.

``python -m oasmc_gym.agents.ship RUNS_ROOT`` reads every run group
``RUNS_ROOT/<algo>-<env_id>-<variant>/seed<k>/`` written by ``oasmc-bench train``,
and for each group:

* selects the seed whose best checkpoint has the lowest **validation** cost
  (never the test episodes);
* exports that checkpoint (``best_model.zip`` + ``best_vecnormalize.pkl``) with
  :func:`oasmc_gym.agents.export.export_sb3` to
  ``DEST/<algo>-<env_id>[-<variant>].npz`` (no suffix for the default variant);
* writes ``DEST/<algo>-<env_id>[-<variant>].json``: algorithm, selected seed,
  configuration, budget, wall time, library versions and every seed's summary;
* exports every seed's selected checkpoint to ``DEST/<name>-seed<k>.npz`` (the benchmark's
  ``ALGO:seed<k>`` / ``ALGO:<variant>-seed<k>`` entries, for best-of-n and the spread over seeds);
* copies every seed's learning curve to ``DEST/<name>_seed<k>_learning_curve.csv``.

Then it scores every seed's selected checkpoint (and LQR) on the test
episodes (:data:`~oasmc_gym.agents.evaluate.TEST_SEEDS` from each validation
box, and each validation start state) and writes ``DEST/training_summary.json``
and ``DEST/training_summary.md``: per seed the best and final validation
cost, wall time, steps, and the test costs. ``DEST`` defaults to the package's
``oasmc_gym/agents/shipped/``.

A group with no finished seed is reported and skipped; the exit status is
1 if any group was skipped, so nothing is silently missing. Groups already in
``DEST/training_summary.json`` that ``RUNS_ROOT`` does not hold keep their rows,
so one retrained group can be shipped on its own.

With ``--extend``, a group shipped earlier gains the new runs' seeds (same configuration
required) and the selection is over all of them: more seeds of a group cost only their own
training. Without it a group shipped again is replaced: the per-seed files of seeds it no
longer holds are deleted (and its odd projection is stale until ``--odd`` runs again; a
group whose new networks are odd by construction, ``policy.odd = true``, is its own
projection, so the old one is deleted).

``python -m oasmc_gym.agents.ship --odd GROUP [GROUP ...]`` ships the **odd
projection** of shipped groups (:func:`ship_odd`): every seed's network evaluated
as its odd part ``(a(o) − a(−o)) / 2`` (:mod:`oasmc_gym.agents.policy_file`'s
``odd``), as ``<group>-odd-seed<k>.npz``, the seed re-selected by the validation
cost of the projections, as ``<group>-odd.npz``. Torch is not needed.

``python -m oasmc_gym.agents.ship --select GROUP [GROUP ...]`` re-selects the shipped
seed of shipped groups on their hyperparameter file's **selection set** (:func:`select`):
the validation set with many more starts per box (1000 wide starts on the cart-pole), so
that a fall from one start in a hundred shows. Each seed's file is scored as shipped (no
torch); the cheapest seed becomes ``<group>.npz``. ``ship`` and ``--odd`` run it
themselves for a group whose table has one. The checkpoint of each seed stays the one its
training selected: on the small validation set, or, where the table sets
``selection.checkpoints``, among that many kept checkpoints on this same selection set.

``--readme README.md`` (alone, or after any of the above) rewrites the README's
table of shipped agents from ``training_summary.json`` (:func:`readme_table`).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import re
import shutil
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from oasmc_gym._compat import tomllib
from oasmc_gym._sections import replace_section
from oasmc_gym.agents.evaluate import (
    TEST_SEEDS,
    ValidationSet,
    env_key,
    evaluate,
    summarize,
    validation_episodes,
    validation_score,
)

__all__ = [
    "README_TABLE_BEGIN",
    "README_TABLE_END",
    "main",
    "parse_selection",
    "readme_table",
    "reproduce_command",
    "select",
    "selection_set",
    "selection_table",
    "ship",
    "ship_odd",
    "shipped_name",
    "variant_table",
    "write_readme_table",
]

SHIPPED_DIR = Path(__file__).with_name("shipped")


def shipped_name(algo: str, env_id: str, variant: str) -> str:
    """``<algo>-<env_id>`` for the default variant, ``<algo>-<env_id>-<variant>`` otherwise."""
    return f"{algo}-{env_key(env_id)}" + ("" if variant == "default" else f"-{variant}")


def _runs(group: Path) -> tuple[list[tuple[Path, dict[str, Any]]], list[str]]:
    runs, problems = [], []
    for d in sorted(group.glob("seed*")):
        info = d / "train_info.json"
        if not info.is_file():
            why = "error.txt" if (d / "error.txt").is_file() else "no train_info.json (unfinished?)"
            problems.append(f"{d}: {why}")
            continue
        if not (d / "best_model.zip").is_file() or not (d / "best_vecnormalize.pkl").is_file():
            problems.append(f"{d}: best_model.zip or best_vecnormalize.pkl missing")
            continue
        runs.append((d, json.loads(info.read_text(encoding="utf-8"))))
    return runs, problems


def _test_scores(policy: Any, env_id: str, vset: ValidationSet) -> dict[str, Any]:
    """Mean cost and falls on the test seeds from each validation box, and the cost from each start state."""
    out: dict[str, Any] = {}
    for name, (low, high, _) in vset.boxes.items():
        kw = {**vset.env_kwargs, "init_low": list(low), "init_high": list(high)}
        s = summarize(evaluate(policy, env_id, TEST_SEEDS, kw))
        out[f"test_{name}_mean_cost"] = s["mean_cost"]
        out[f"test_{name}_falls"] = s["falls"]
        out[f"test_{name}_n"] = s["n_episodes"]
    for name, state in vset.states.items():
        r = evaluate(policy, env_id, [TEST_SEEDS[0]], dict(vset.env_kwargs), states=list(state))[0]
        out[f"{name}_cost"] = r.cost
        out[f"{name}_fell"] = r.terminated
    return out


def _check_export(path: Path, sb3_policy: Any, env_id: str, n: int = 10_000) -> dict[str, Any]:
    """The exported file's actions against SB3's deterministic predict on ``n`` random observations
    within the observation bounds; a ValueError if they differ by more than 1e-5."""
    from oasmc_gym.control import LearnedPolicy

    env = gym.make(env_id)
    space = env.observation_space
    assert isinstance(space, gym.spaces.Box)
    high = np.minimum(np.asarray(space.high, dtype=np.float64), 20.0)
    obs = np.random.default_rng(0).uniform(-high, high, (n, high.shape[0])).astype(np.float32)
    got = np.asarray(LearnedPolicy.from_file(env, path).predict(obs)[0], dtype=np.float64)
    want = np.asarray(sb3_policy.predict(obs)[0], dtype=np.float64)
    diff = float(np.max(np.abs(got - want)))
    if not diff <= 1e-5:
        raise ValueError(f"{path}: exported actions differ from SB3's by {diff:.3g} (> 1e-5)")
    return {"n_observations": n, "max_abs_action_difference": diff}


def ship(
    root: str | Path, dest: str | Path | None = None, *, score: bool = True, extend: bool = False
) -> dict[str, Any]:
    """Select, export and summarize every run group under ``root`` (see the module docs).

    ``extend``: a group already shipped in ``dest`` gains the seeds of ``root`` instead of being
    replaced by them. The runs must have been trained with the shipped record's configuration
    (every hyperparameter but the seed list; a ValueError names the first difference). Shipped
    seeds that ``root`` does not hold keep their rows, files and learning curves, and the
    selection is over all seeds: when a kept seed has the lowest validation cost, the shipped
    agent and its record stay as they are and only the seed list grows. Without ``extend`` the
    group is replaced: the per-seed files of seeds it no longer holds are deleted (ship the
    group's odd projection again, ``--odd``, to replace that as well; where the new networks
    are odd by construction, ``policy.odd = true``, they are their own projection, and the
    old projection's files and summary entry are deleted).

    A group whose hyperparameter table has a ``selection`` set then takes its shipped seed
    from :func:`select` (the cheapest seed on the larger set) instead.
    """
    from stable_baselines3.common.vec_env import VecNormalize

    from oasmc_gym.agents.export import export_sb3  # type: ignore[import-not-found,unused-ignore]
    from oasmc_gym.agents.train import load_sb3_policy
    from oasmc_gym.control import LQR
    from oasmc_gym.sb3 import make_vec_env

    root = Path(root)
    dest = Path(dest) if dest is not None else SHIPPED_DIR
    dest.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"test_seeds": list(TEST_SEEDS), "groups": {}, "skipped": []}
    lqr_cache: dict[str, dict[str, Any]] = {}
    shipped_now: set[str] = set()
    dropped: set[str] = set()
    for group in sorted(p for p in root.iterdir() if p.is_dir() and (p.name.count("-") >= 2)):
        runs, problems = _runs(group)
        summary["skipped"] += problems
        if not runs:
            if any(group.glob("seed*")):
                summary["skipped"].append(f"{group}: no finished seed")
            continue
        first = runs[0][1]
        algo, env_id, variant = first["algo"], first["env_id"], first["variant"]
        name = shipped_name(algo, env_id, variant)
        best_dir, best_info = min(runs, key=lambda r: r[1]["best_validation_cost"])
        previous = _previous_record(dest / f"{name}.json", best_info["hyperparams"]) if extend else None
        kept = [r for r in (previous or {}).get("seeds", []) if r["seed"] not in {i["seed"] for _, i in runs}]
        keep_selected = bool(kept) and min(r["best_validation_cost"] for r in kept) < best_info["best_validation_cost"]
        if not keep_selected:
            model = load_sb3_policy(algo, env_id, best_dir / "best_model.zip").model
            venv = make_vec_env(env_id, 1, monitor=False)
            stats = VecNormalize.load(str(best_dir / "best_vecnormalize.pkl"), venv)
            training = {k: v for k, v in best_info.items() if k not in ("exported",)}
            training["selected_from"] = str(best_dir.relative_to(root))
            training["selection"] = "lowest best_validation_cost over the seeds"
            path = export_sb3(model, dest / f"{name}.npz", vecnormalize=stats, env_id=env_id, training=training)
            venv.close()
            check = _check_export(path, load_sb3_policy(algo, env_id, best_dir / "best_model.zip"), env_id)
        seeds = []
        vset = ValidationSet.from_table(best_info["hyperparams"]["eval"])
        for d, info in runs:
            shutil.copyfile(d / "learning_curve.csv", dest / f"{name}_seed{info['seed']}_learning_curve.csv")
            # Every seed's selected checkpoint ships too (``ppo:seed<k>`` in a benchmark), so the
            # benchmark can report best-of-n and the spread over training seeds.
            seed_training = {k: v for k, v in info.items() if k not in ("exported",)}
            seed_training["selected_from"] = str(d.relative_to(root))
            seed_model = load_sb3_policy(algo, env_id, d / "best_model.zip")
            seed_venv = make_vec_env(env_id, 1, monitor=False)
            seed_stats = VecNormalize.load(str(d / "best_vecnormalize.pkl"), seed_venv)
            seed_path = export_sb3(
                seed_model.model,
                dest / f"{name}-seed{info['seed']}.npz",
                vecnormalize=seed_stats,
                env_id=env_id,
                training=seed_training,
            )
            seed_venv.close()
            _check_export(seed_path, seed_model, env_id)
            row = {
                k: info[k]
                for k in (
                    "seed",
                    "total_timesteps",
                    "requested_timesteps",
                    "wall_time_s",
                    "stopped_by_wall_time",
                    "best_timesteps",
                    "best_validation_cost",
                    "final_validation_cost",
                )
            }
            if score:
                row.update(_test_scores(load_sb3_policy(algo, env_id, d / "best_model.zip"), env_id, vset))
            seeds.append(row)
        if score and env_id not in lqr_cache:
            lqr_cache[env_id] = _test_scores(LQR.from_env(gym.make(env_id)), env_id, vset)
        if previous is not None:
            seeds = sorted(kept + seeds, key=lambda r: r["seed"])
        if keep_selected:
            assert previous is not None
            record = {**previous, "seeds": seeds}
            record["learning_curves"] = [f"{name}_seed{r['seed']}_learning_curve.csv" for r in seeds]
        else:
            record = _record(algo, env_id, variant, path.name, best_info, check, seeds, name)
        if previous is not None:
            # The group's seed list is every seed it holds, not the list of the run it was selected from.
            record["config"] = {**record["config"], "seeds": [r["seed"] for r in seeds]}
        (dest / f"{name}.json").write_text(json.dumps(record, indent=1, default=str), encoding="utf-8")
        _remove_other_seeds(dest, name, {int(r["seed"]) for r in seeds})
        if not extend and (dest / f"{name}-odd.json").is_file():
            if record["config"].get("policy", {}).get("odd", False):
                # An odd network is its own projection: the old projection can never be
                # shipped again, and the benchmark must not find it.
                _remove_group(dest, f"{name}-odd")
                dropped.add(f"{name}-odd")
                print(f"note: {name}'s networks are odd; its stale odd projection {name}-odd was removed")
            else:
                print(f"note: {name} was replaced; its odd projection is stale until `--odd {name}` runs again")
        shipped_now.add(name)
        summary["groups"][name] = {
            k: record[k]
            for k in (
                "algorithm",
                "env_id",
                "variant",
                "selected_seed",
                "file",
                "budget",
                "seeds",
                "command",
                "reproduce",
            )
        }
    summary["lqr"] = lqr_cache
    summary = _merge_previous(dest / "training_summary.json", summary)
    summary["groups"] = {k: v for k, v in summary["groups"].items() if k not in dropped}
    (dest / "training_summary.json").write_text(json.dumps(summary, indent=1, default=str), encoding="utf-8")
    (dest / "training_summary.md").write_text(_markdown(summary), encoding="utf-8")
    # A group whose hyperparameter table has a selection set takes its seed from there.
    reselect = [n for n in sorted(shipped_now) if selection_table(*_group_key(summary["groups"][n])) is not None]
    for name in reselect:
        select(name, dest)
    if reselect:
        summary = json.loads((dest / "training_summary.json").read_text(encoding="utf-8"))
    return summary


def _group_key(g: Mapping[str, Any]) -> tuple[str, str, str]:
    return str(g["algorithm"]), str(g["env_id"]), str(g.get("variant", "default"))


def _remove_group(dest: Path, name: str) -> None:
    """Deletes every file of shipped group ``name``: ``<name>.npz`` / ``.json`` and its
    per-seed files and learning curves."""
    _remove_other_seeds(dest, name, set())
    for f in (dest / f"{name}.npz", dest / f"{name}.json"):
        f.unlink(missing_ok=True)


def _remove_other_seeds(dest: Path, name: str, seeds: set[int]) -> None:
    """Deletes the per-seed files of group ``name`` (``<name>-seed<k>.npz``, its learning
    curves) whose seed the group's record no longer lists: a group shipped again without
    ``--extend`` is replaced, and the benchmark's best-of-n must not find a stale seed."""
    pattern = re.compile(rf"^{re.escape(name)}(?:-seed(\d+)\.npz|_seed(\d+)_learning_curve\.csv)$")
    for f in dest.iterdir():
        m = pattern.match(f.name)
        if m and int(m.group(1) or m.group(2)) not in seeds:
            f.unlink()


def _record(
    algo: str,
    env_id: str,
    variant: str,
    file: str,
    best_info: dict[str, Any],
    check: dict[str, Any],
    seeds: list[dict[str, Any]],
    name: str,
) -> dict[str, Any]:
    """The shipped agent's record: what it is, how it was trained and every seed's summary."""
    return {
        "algorithm": algo,
        "env_id": env_id,
        "variant": variant,
        "selected_seed": best_info["seed"],
        "file": file,
        "config": best_info["hyperparams"],
        "budget": {
            "total_timesteps": best_info["total_timesteps"],
            "best_timesteps": best_info["best_timesteps"],
            "wall_time_s": best_info["wall_time_s"],
        },
        "versions": best_info["versions"],
        "machine": best_info.get("machine"),
        "command": best_info.get("command"),
        "reproduce": reproduce_command(best_info),
        "export_check": check,
        "seeds": seeds,
        "learning_curves": [f"{name}_seed{r['seed']}_learning_curve.csv" for r in seeds],
    }


def reproduce_command(info: Mapping[str, Any]) -> str | None:
    """The ``oasmc-bench train`` command that reproduces a run's selected checkpoint, from its
    ``train_info.json``: the run's own command, or, for a run stopped by ``max_wall_time_s``
    with a constant learning rate, a run without the guard up to the selected checkpoint's step
    (the steps before it do not depend on the budget; with kept checkpoints, up to the last
    kept one: the same checkpoints are then the lowest so far, so the same one is selected).
    ``None`` for a guarded run whose learning rate follows a schedule: the schedule depends on
    the budget the guard cut, so no command reproduces it."""
    command = str(info["command"])
    if not info.get("stopped_by_wall_time"):
        return command
    if info.get("hyperparams", {}).get("algo", {}).get("lr_schedule", "constant") != "constant":
        return None
    kept = (info.get("checkpoint_selection") or {}).get("checkpoints") or []
    steps = max([int(info["best_timesteps"])] + [int(c["timesteps"]) for c in kept]) or 1
    command = command.replace(f"--timesteps {info['requested_timesteps']}", f"--timesteps {steps}")
    return command + " --set 'max_wall_time_s=0'"


def _run_of(training: Mapping[str, Any]) -> dict[str, Any] | None:
    """What a record says about the run of its shipped seed, from that seed's training record
    (a policy file's ``training`` metadata or a ``train_info.json``): None without a command."""
    if "command" not in training:
        return None
    return {
        "budget": {k: training.get(k) for k in ("total_timesteps", "best_timesteps", "wall_time_s")},
        "versions": training.get("versions"),
        "machine": training.get("machine"),
        "command": training["command"],
        "reproduce": reproduce_command(training),
    }


def _then(reproduce: str | None, step: str) -> str | None:
    """``reproduce`` followed by a shipping step (None stays None: nothing reproduces the run)."""
    return None if reproduce is None else f"{reproduce}, then {step}"


def _training_config(config: dict[str, Any]) -> dict[str, Any]:
    """What a run's training depends on: its hyperparameters without the seed list, the
    ``reason`` tables (documentation, which may grow after a group was trained) and the
    ``selection`` table (used when shipping, after training)."""

    def strip(v: Any) -> Any:
        return {k: strip(x) for k, x in v.items() if k != "reason"} if isinstance(v, dict) else v

    return {k: strip(v) for k, v in config.items() if k not in ("seeds", "reason", "selection")}


def _previous_record(path: Path, config: dict[str, Any]) -> dict[str, Any] | None:
    """The shipped record at ``path`` (None if there is none), after checking that ``config``
    (a new run's hyperparameters) is the one its seeds were trained with, seed list aside."""
    if not path.exists():
        return None
    try:
        previous: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: cannot read the shipped record ({exc})") from exc
    old = _training_config(previous.get("config", {}))
    new = _training_config(json.loads(json.dumps(config, default=str)))
    if old != new:
        key = next(k for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k))
        raise ValueError(
            f"{path}: cannot extend, the new runs were trained with another configuration "
            f"({key}: shipped {old.get(key)!r}, new {new.get(key)!r}); ship them as their own group"
        )
    return previous


def _merge_previous(path: Path, summary: dict[str, Any]) -> dict[str, Any]:
    """``summary`` with the groups (and LQR rows) of an earlier summary at ``path`` that this
    run did not ship: shipping one retrained group keeps the record of the others."""
    if not path.exists():
        return summary
    try:
        old = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: cannot read the existing training summary ({exc}); move it away") from exc
    groups = {k: v for k, v in old.get("groups", {}).items() if k not in summary["groups"]}
    merged = dict(summary)
    merged["groups"] = dict(sorted({**groups, **summary["groups"]}.items()))
    merged["lqr"] = {**old.get("lqr", {}), **summary["lqr"]}
    return merged


def _fmt(v: Any, key: str = "") -> str:
    if isinstance(v, bool):
        if key.endswith("_fell"):
            return "fell" if v else "up"
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}" if np.isfinite(v) else str(v)
    return str(v)


def _markdown(summary: dict[str, Any]) -> str:
    lines = [
        "# Training summary",
        "",
        "Per seed: steps, wall time, the best and final validation cost (checkpoint selection), and the",
        (
            f"selected checkpoint's test costs (seeds {TEST_SEEDS[0]}..{TEST_SEEDS[-1]} from each validation box; "
            "the exact start states). `*` marks the shipped seed."
        ),
        "",
    ]
    for name, g in summary["groups"].items():
        lines += [f"## {name}", ""]
        # The union of the rows' keys: seeds shipped at different times may carry different scores.
        keys = list(dict.fromkeys(k for r in g["seeds"] for k in r))
        lines.append("| " + " | ".join(keys) + " |")
        lines.append("|" + "---|" * len(keys))
        for r in g["seeds"]:
            cells = [
                (_fmt(r[k], k) if k in r else "") + ("*" if k == "seed" and r["seed"] == g["selected_seed"] else "")
                for k in keys
            ]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    for env_id, row in summary.get("lqr", {}).items():
        lines.append(f"LQR on {env_id}: " + ", ".join(f"{k} {_fmt(v, k)}" for k, v in row.items()))
    if summary["skipped"]:
        lines += ["", "## Skipped", ""] + [f"- {s}" for s in summary["skipped"]]
    return "\n".join(lines) + "\n"


#: The markers around the README's table of shipped agents (:func:`readme_table`).
README_TABLE_BEGIN = "<!-- training-table: begin (python -m oasmc_gym.agents.ship --readme README.md) -->"
README_TABLE_END = "<!-- training-table: end -->"

_ALGO_NAMES = {"ppo": "PPO", "sac": "SAC", "td3": "TD3"}
_PLANT_NAMES = {"OasmcCartPole-v0": "cart-pole", "OasmcPendulum-v0": "pendulum"}


def _cost(v: float, lqr: float) -> str:
    return f"{v:.4g} ({v / lqr:.3g}×)"


def _span(values: Sequence[float], scale: float, unit: str) -> str:
    lo, hi = round(min(values) / scale), round(max(values) / scale)
    return f"{lo} {unit}" if lo == hi else f"{lo}–{hi} {unit}"


def readme_table(summary: dict[str, Any]) -> str:
    """The README's table of shipped agents, computed from a training summary.

    One row per shipped group (plain groups first, then their odd projections): the
    number of seeds and the shipped one, the shipped seed's cost from the paper's start
    and its ratio to LQR's, the best and the mean ± standard deviation over the seeds
    there, the shipped seed's mean cost and falls over the wide test starts and over the
    default box, and the steps and wall time per seed. Every number comes from
    ``summary`` (``training_summary.json``), so the README cannot drift from it: a test
    compares the two.

    Args:
        summary: a training summary as ``ship`` writes it (with test scores).

    Returns:
        The Markdown table, then one line of LQR's costs per plant.

    Raises:
        ValueError: a group's seed rows or LQR's rows have no test scores (a summary
            shipped with ``--no-score``), or a group's shipped seed has no row.
    """
    lines = [
        "| agent | plant | seeds | paper start: shipped (×LQR) | paper start: best-of-n / mean ± sd over seeds "
        "| wide starts: shipped mean cost (×LQR), falls | default box: shipped mean cost (×LQR) "
        "| steps per seed, wall time per seed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    groups = summary["groups"]
    order = sorted(groups, key=lambda k: (k.endswith("-odd"), k))
    needed = ("paper_cost", "test_default_mean_cost")
    for name in order:
        g = groups[name]
        lqr = summary.get("lqr", {}).get(g["env_id"], {})
        seeds = g["seeds"]
        shipped = next((r for r in seeds if r["seed"] == g["selected_seed"]), None)
        if shipped is None:
            raise ValueError(f"{name}: the shipped seed {g['selected_seed']} has no row in the summary")
        if any(k not in r for r in seeds for k in needed) or any(k not in lqr for k in needed):
            raise ValueError(
                f"{name}: the summary has no test scores for its seeds or for LQR on {g['env_id']} "
                "(shipped with --no-score?): ship again with scores"
            )
        paper = np.array([r["paper_cost"] for r in seeds], dtype=float)
        sd = f" ± {paper.std(ddof=1):.2g}" if len(paper) > 1 else ""
        # "default", "robust", "odd" (a projection of the default group) or "robust-odd".
        variant = g.get("variant", "default")
        label = _ALGO_NAMES[g["algorithm"]] + ("" if variant == "default" else f" ({variant.replace('-', ', ')})")
        wide = "–"
        if "test_wide_mean_cost" in shipped:
            wide = (
                f"{_cost(shipped['test_wide_mean_cost'], lqr['test_wide_mean_cost'])}, "
                f"{shipped['test_wide_falls']}/{shipped['test_wide_n']}"
            )
        if variant.endswith("odd"):
            budget = f"the {variant.removesuffix('odd').rstrip('-') or 'plain'} group's networks"
        else:
            budget = (
                f"{_span([r['total_timesteps'] for r in seeds], 1000, 'k')}, "
                f"{_span([r['wall_time_s'] for r in seeds], 1, 's')}"
            )
        cells = [
            label,
            _PLANT_NAMES.get(g["env_id"], g["env_id"]),
            f"{len(seeds)} (shipped: {g['selected_seed']})",
            _cost(shipped["paper_cost"], lqr["paper_cost"]),
            f"{paper.min():.4g} / {paper.mean():.4g}{sd}",
            wide,
            _cost(shipped["test_default_mean_cost"], lqr["test_default_mean_cost"]),
            budget,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    for env_id, row in summary["lqr"].items():
        parts = [f"paper start {row['paper_cost']:.4g}"]
        if "test_wide_mean_cost" in row:
            falls = f"{row['test_wide_falls']}/{row['test_wide_n']} falls"
            parts.append(f"wide starts {row['test_wide_mean_cost']:.4g} ({falls})")
        parts.append(f"default box {row['test_default_mean_cost']:.4g}")
        lines += [f"LQR on {env_id}: " + ", ".join(parts) + ".", ""]
    return "\n".join(lines[:-1])


def write_readme_table(readme: str | Path, summary_path: str | Path | None = None) -> bool:
    """Replaces the table between the README's markers with :func:`readme_table` of a summary.

    Args:
        readme: the README to rewrite in place.
        summary_path: the ``training_summary.json`` to read (default: the shipped one).

    Returns:
        Whether the file changed.

    Raises:
        ValueError: the README does not hold each marker once, begin before end, or the
            summary cannot make the table (:func:`readme_table`).
    """
    summary_path = Path(summary_path) if summary_path is not None else SHIPPED_DIR / "training_summary.json"
    table = readme_table(json.loads(summary_path.read_text(encoding="utf-8")))
    return replace_section(readme, README_TABLE_BEGIN, README_TABLE_END, table)


def _shipped_record(group: str, dest: str | Path | None) -> tuple[Path, Path, dict[str, Any]]:
    """``(dest, the record's path, the record)`` of the shipped group ``group``; a ValueError
    naming the groups that are shipped if it is not."""
    dest = Path(dest) if dest is not None else SHIPPED_DIR
    record_path = dest / f"{group}.json"
    if not record_path.is_file():
        have = ", ".join(sorted(p.stem for p in dest.glob("*.json") if not p.stem.startswith("training_summary")))
        raise ValueError(f"no shipped group {group!r}: {record_path} does not exist (shipped: {have or 'none'})")
    record: dict[str, Any] = json.loads(record_path.read_text(encoding="utf-8"))
    return dest, record_path, record


def ship_odd(group: str, dest: str | Path | None = None, *, score: bool = True) -> dict[str, Any]:
    """Ships the odd projection of the shipped group ``group`` (e.g. ``"ppo-OasmcCartPole-v0"``).

    Each seed's file ``<group>-seed<k>.npz`` is written again with ``"odd": true`` as
    ``<group>-odd-seed<k>.npz``: the same weights, evaluated as the odd part of the
    network (both plants are mirror-symmetric, see :mod:`oasmc_gym.agents.symmetric`).
    Every projection is scored on the group's validation episodes (its hyperparameters'
    ``eval`` table, the seeds the checkpoint selection used) and the lowest validation
    cost is shipped as ``<group>-odd.npz`` (or, where the group's hyperparameter table has a
    selection set, the cheapest projection there: :func:`select`). The record ``<group>-odd.json`` keeps, per
    seed, the validation cost of the network and of its projection, and the projection's
    test costs (``score``); ``training_summary.json`` / ``.md`` gain the group.

    Raises:
        ValueError: ``group`` is not shipped in ``dest``, has no per-seed files, or its
            networks are odd already.
    """
    from oasmc_gym.agents.policy_file import load_policy_file, save_policy_file
    from oasmc_gym.control import LQR, LearnedPolicy

    dest, _, record = _shipped_record(group, dest)
    env_id, name = record["env_id"], f"{group}-odd"
    variant = "odd" if record.get("variant", "default") == "default" else f"{record['variant']}-odd"
    vset = ValidationSet.from_table(record["config"]["eval"])
    episodes = validation_episodes(env_id, vset)
    env = gym.make(env_id)
    meta_keys = ("format", "version", "obs_dim", "act_dim", "n_layers")
    seeds, files = [], {}
    for row in record["seeds"]:
        k = int(row["seed"])
        src = dest / f"{group}-seed{k}.npz"
        if not src.is_file():
            raise ValueError(f"{group}: the file of seed {k}, {src}, is missing")
        pf = load_policy_file(src)
        if pf.metadata.get("odd", False):
            raise ValueError(f"{src}: the network is odd already; its group needs no projection")
        meta = {key: v for key, v in pf.metadata.items() if key not in meta_keys}
        meta["odd"] = True
        meta["training"] = {**meta.get("training", {}), "odd_projection_of": src.name}
        path = save_policy_file(dest / f"{name}-seed{k}.npz", pf.layers, meta, obs_mean=pf.obs_mean, obs_var=pf.obs_var)
        projection = LearnedPolicy.from_file(env, path)
        odd = validation_score(projection, env_id, vset, episodes)
        out = {
            "seed": k,
            "best_timesteps": row.get("best_timesteps"),
            # The network's own cost on the same episodes, measured when its checkpoint was selected.
            "network_validation_cost": row["best_validation_cost"],
            "best_validation_cost": odd["mean_cost"],
            "validation_falls": odd["falls"],
        }
        if score:
            out.update(_test_scores(projection, env_id, vset))
        seeds.append(out)
        files[k] = path
    if not seeds:
        raise ValueError(f"{group}: the record lists no seeds")
    for stale in dest.glob(f"{name}-seed*.npz"):  # seeds an earlier projection had and the group no longer has
        if stale not in files.values():
            stale.unlink()
    best = min(seeds, key=lambda r: r["best_validation_cost"])
    shutil.copyfile(files[best["seed"]], dest / f"{name}.npz")
    # The budget, versions and reproduce command are those of the selected seed's run.
    run = _run_of(load_policy_file(files[best["seed"]]).metadata.get("training", {})) or {
        k: record.get(k) for k in ("budget", "versions", "machine", "reproduce")
    }
    out_record: dict[str, Any] = {
        **{k: record[k] for k in ("algorithm", "env_id", "config") if k in record},
        "versions": run.get("versions", record.get("versions")),
        "machine": run.get("machine", record.get("machine")),
        "variant": variant,
        "projection_of": group,
        "selected_seed": best["seed"],
        "selection": "lowest validation cost of the odd projections over the seeds",
        "file": f"{name}.npz",
        "budget": run.get("budget"),
        "command": f"python -m oasmc_gym.agents.ship --odd {group}",
        "reproduce": _then(run.get("reproduce"), f"python -m oasmc_gym.agents.ship --odd {group}"),
        "seeds": seeds,
        "learning_curves": record.get("learning_curves", []),
    }
    (dest / f"{name}.json").write_text(json.dumps(out_record, indent=1, default=str), encoding="utf-8")
    summary: dict[str, Any] = {"test_seeds": list(TEST_SEEDS), "skipped": [], "lqr": {}}
    summary["groups"] = {
        name: {k: out_record[k] for k in ("algorithm", "env_id", "variant", "selected_seed", "file", "budget", "seeds")}
        | {"command": out_record["command"], "reproduce": out_record["reproduce"]}
    }
    if score:
        summary["lqr"][env_id] = _test_scores(LQR.from_env(env), env_id, vset)
    summary = _merge_previous(dest / "training_summary.json", summary)
    (dest / "training_summary.json").write_text(json.dumps(summary, indent=1, default=str), encoding="utf-8")
    (dest / "training_summary.md").write_text(_markdown(summary), encoding="utf-8")
    if selection_table(out_record["algorithm"], env_id, variant) is not None:
        return select(name, dest)
    return out_record


#: The hyperparameter files (read here without torch).
_HYPERPARAMS_DIR = Path(__file__).with_name("hyperparams")

#: Validation seeds per box: box ``k`` of a validation set starts at ``seed_start + 1000·k``.
_MAX_SELECTION_EPISODES = 1000
_MAX_KEPT_CHECKPOINTS = 100


def variant_table(table: Mapping[str, Any], variant: str = "default") -> dict[str, Any]:
    """A fresh copy of one env's table of a hyperparameter file with its ``variants.<variant>``
    table merged over it (tables merge, other values replace) and ``variants`` removed: the
    table a ``--variant`` run trains with (a variant the table lacks adds nothing)."""

    def merge(base: dict[str, Any], over: Mapping[str, Any]) -> None:
        for k, v in over.items():
            if isinstance(v, Mapping) and isinstance(base.get(k), dict):
                merge(base[k], v)
            else:
                base[k] = copy.deepcopy(v)

    hp = copy.deepcopy(dict(table))
    variants = hp.pop("variants", {})
    if variant != "default":
        merge(hp, variants.get(variant, {}))
    return hp


def selection_table(algo: str, env_id: str, variant: str = "default") -> dict[str, int] | None:
    """The selection set of ``algo`` on ``env_id``: ``{box: n_episodes}`` from the hyperparameter
    file's ``selection.n_episodes`` table (of :func:`variant_table`: a variant's ``selection``
    merged over the top one), or None.

    ``variant`` may be a projection's (``"odd"``, ``"robust-odd"``): it selects on its group's table.

    Raises:
        ValueError: an unknown algorithm, or a table that :func:`parse_selection` refuses.
    """
    if algo not in _ALGO_NAMES:
        raise ValueError(f"unknown algorithm {algo!r}: expected one of {sorted(_ALGO_NAMES)}")
    table = tomllib.loads((_HYPERPARAMS_DIR / f"{algo}.toml").read_text("utf-8")).get(env_key(env_id), {})
    base = variant.removesuffix("odd").rstrip("-") or "default"
    chosen = variant_table(table, base).get("selection")
    if chosen is None:
        return None
    counts, _ = parse_selection(chosen, f"hyperparams/{algo}.toml [{env_key(env_id)}.selection]")
    return counts or None


def parse_selection(chosen: Any, where: str = "the selection table") -> tuple[dict[str, int], int]:
    """A hyperparameter table's ``selection`` table: ``(n_episodes, checkpoints)``.

    ``n_episodes = { <box> = <count>, ... }`` is the selection set's episode count per
    validation box; ``checkpoints`` (default 1) is how many of a run's checkpoints with
    the lowest validation costs training keeps and scores on the selection set, the
    cheapest there becoming the run's selected checkpoint (1: the lowest validation cost
    alone decides, as without the key).

    Raises:
        ValueError: keys other than those two, an episode count that is not an integer in
            1..1000 (box ``k``'s validation seeds are ``seed_start + 1000·k`` onwards; the
            exact start states take the top seeds of the first box's block,
            ``seed_start + 999 - j``, which set nothing but their episodes' noise and
            disturbance draws: none on the registered envs), or ``checkpoints`` not an
            integer in 1..100.
    """
    if (
        not isinstance(chosen, Mapping)
        or "n_episodes" not in chosen
        or not set(chosen) <= {"n_episodes", "checkpoints"}
        or not isinstance(chosen["n_episodes"], Mapping)
    ):
        got = sorted(chosen) if isinstance(chosen, Mapping) else chosen
        raise ValueError(
            f"{where}: expected n_episodes = {{ <box> = <count>, ... }} and optionally checkpoints = <k>, got {got!r}"
        )
    counts = dict(chosen["n_episodes"])
    for box, n in counts.items():
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= _MAX_SELECTION_EPISODES:
            raise ValueError(f"{where} n_episodes.{box} = {n!r}: expected an integer in 1..{_MAX_SELECTION_EPISODES}")
    k = chosen.get("checkpoints", 1)
    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= _MAX_KEPT_CHECKPOINTS:
        raise ValueError(f"{where} checkpoints = {k!r}: expected an integer in 1..{_MAX_KEPT_CHECKPOINTS}")
    return counts, k


def selection_set(eval_table: Mapping[str, Any], counts: Mapping[str, int], where: str = "") -> ValidationSet:
    """The selection set: the validation set of ``eval_table`` (its boxes, seeds from its
    ``seed_start``, its exact start states) with the episode counts ``counts`` per box.

    Raises:
        ValueError: ``counts`` names a box the validation set does not have.
    """
    table = json.loads(json.dumps(dict(eval_table)))
    unknown = sorted(set(counts) - set(table.get("boxes", {})))
    if unknown:
        raise ValueError(
            f"{where}the selection table names boxes {unknown} that the validation set does not have "
            f"(boxes: {sorted(table.get('boxes', {}))})"
        )
    for box, n in counts.items():
        table["boxes"][box]["n_episodes"] = n
    return ValidationSet.from_table(table)


def select(group: str, dest: str | Path | None = None) -> dict[str, Any]:
    """Re-selects the shipped seed of ``group`` on its selection set (torch-free).

    The selection set is the group's validation set (its record's ``eval`` table: the same
    boxes, seeds from the same ``seed_start``, the same exact start states) with the
    episode counts of :func:`selection_table`. Every seed's file ``<group>-seed<k>.npz``
    is scored there (:func:`~oasmc_gym.agents.evaluate.validation_score`, the env's own
    fall penalty); the cheapest becomes ``<group>.npz``. The record gains, per seed,
    ``selection_cost`` and ``selection_falls``, and ``selection_set``; for a trained
    group (not a projection) its budget, versions, command and reproduce command become
    the selected seed's. ``training_summary.json`` / ``.md`` follow.

    Each seed's checkpoint is still the one its training selected (on the small
    validation set, or with ``selection.checkpoints`` among its kept checkpoints on this
    set); here the choice among seeds moves to the larger set, where a fall from one start
    in a hundred costs its penalty instead of going unseen.

    Raises:
        ValueError: ``group`` is not shipped in ``dest``, a seed's file is missing, or the
            group's hyperparameter table has no selection set.
    """
    from oasmc_gym.agents.policy_file import load_policy_file, save_policy_file
    from oasmc_gym.control import LearnedPolicy

    dest, record_path, record = _shipped_record(group, dest)
    algo, env_id, variant = record["algorithm"], record["env_id"], record.get("variant", "default")
    counts = selection_table(algo, env_id, variant)
    if counts is None:
        raise ValueError(
            f"{group}: hyperparams/{algo}.toml has no selection table for {env_id}; "
            "the group's seed stays the one selected on its validation set"
        )
    if not record.get("seeds"):
        raise ValueError(f"{group}: the record lists no seeds")
    vset = selection_set(record["config"]["eval"], counts, f"{group}: ")
    episodes = validation_episodes(env_id, vset)
    env = gym.make(env_id)
    files: dict[int, Path] = {}
    for row in record["seeds"]:
        k = int(row["seed"])
        files[k] = dest / f"{group}-seed{k}.npz"
        if not files[k].is_file():
            raise ValueError(f"{group}: the file of seed {k}, {files[k]}, is missing")
        score = validation_score(LearnedPolicy.from_file(env, files[k]), env_id, vset, episodes)
        row["selection_cost"] = score["mean_cost"]
        row["selection_falls"] = score["falls"]
    # A non-finite cost (a diverged episode) never wins; ties go to the first seed listed.
    best = min(record["seeds"], key=lambda r: r["selection_cost"] if math.isfinite(r["selection_cost"]) else math.inf)
    k = int(best["seed"])
    description = (
        "lowest mean cost over the seeds on the selection set (the validation set with "
        + ", ".join(f"{n} {box} starts" for box, n in counts.items())
        + f"; {len(episodes[0])} episodes)"
    )
    pf = load_policy_file(files[k])
    meta = {
        key: v for key, v in pf.metadata.items() if key not in ("format", "version", "obs_dim", "act_dim", "n_layers")
    }
    training = dict(meta.get("training", {}))
    meta["training"] = {**training, "selection": description, "selected_from": files[k].name}
    save_policy_file(dest / f"{group}.npz", pf.layers, meta, obs_mean=pf.obs_mean, obs_var=pf.obs_var)
    command = f"python -m oasmc_gym.agents.ship --select {group}"
    run = _run_of(training)
    if run is not None:
        # What is shipped is now this seed's run: its budget, versions and reproduce command.
        record["budget"], record["versions"], record["machine"] = run["budget"], run["versions"], run["machine"]
        if "projection_of" in record:
            record["reproduce"] = _then(
                run["reproduce"], f"python -m oasmc_gym.agents.ship --odd {record['projection_of']}"
            )
        else:
            record["command"], record["reproduce"] = run["command"], run["reproduce"]
    if "projection_of" not in record and run is not None and record["selected_seed"] != k:
        record["export_check"] = {
            "n_observations": 10_000,
            "max_abs_action_difference": None,
            "checked": "when the seed's file was shipped (ship fails on a difference above 1e-5)",
        }
    record["selected_seed"] = k
    record["selection"] = description
    record["selection_set"] = {"n_episodes": counts, "seed_start": vset.seed_start, "episodes": len(episodes[0])}
    record["select_command"] = command
    record_path.write_text(json.dumps(record, indent=1, default=str), encoding="utf-8")
    summary_path = dest / "training_summary.json"
    if summary_path.is_file():
        summary = json.loads(summary_path.read_text(encoding="utf-8"))
        if group in summary.get("groups", {}):
            entry = summary["groups"][group]
            scored = {int(r["seed"]): r for r in record["seeds"]}
            for r in entry["seeds"]:
                if int(r["seed"]) in scored:
                    r["selection_cost"] = scored[int(r["seed"])]["selection_cost"]
                    r["selection_falls"] = scored[int(r["seed"])]["selection_falls"]
            entry.update(
                {key: record[key] for key in ("selected_seed", "budget", "command", "reproduce") if key in record}
            )
            summary_path.write_text(json.dumps(summary, indent=1, default=str), encoding="utf-8")
            (dest / "training_summary.md").write_text(_markdown(summary), encoding="utf-8")
    return record


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``python -m oasmc_gym.agents.ship RUNS_ROOT [--dest DIR] [--no-score] [--extend]``,
    ``python -m oasmc_gym.agents.ship --odd GROUP [GROUP ...] [--dest DIR] [--no-score]``, or
    ``python -m oasmc_gym.agents.ship --select GROUP [GROUP ...] [--dest DIR]``;
    ``--readme README`` (alone or with any of them) rewrites the README's table of shipped agents."""
    ap = argparse.ArgumentParser(prog="python -m oasmc_gym.agents.ship", description=__doc__.split("\n\n")[0])
    ap.add_argument("root", nargs="?", help="the folder holding <algo>-<env>-<variant>/seed<k>/ run folders")
    ap.add_argument(
        "--odd",
        nargs="+",
        metavar="GROUP",
        help="ship the odd projection of these shipped groups (e.g. ppo-OasmcCartPole-v0) instead",
    )
    ap.add_argument(
        "--select",
        nargs="+",
        metavar="GROUP",
        help="re-select the shipped seed of these shipped groups on their selection set (no torch)",
    )
    ap.add_argument("--dest", default=None, help="where to write the agents (default: oasmc_gym/agents/shipped/)")
    ap.add_argument("--no-score", action="store_true", help="skip the test-episode scores")
    ap.add_argument(
        "--extend",
        action="store_true",
        help="add the runs' seeds to a group already shipped with the same configuration (selection over all seeds)",
    )
    ap.add_argument(
        "--readme",
        metavar="README",
        help="rewrite the table of shipped agents in this README from the summary (after shipping, if any)",
    )
    args = ap.parse_args(argv)
    if args.root is None and not args.odd and not args.select:
        if not args.readme:
            print(
                "error: give a runs folder, or --odd GROUP ..., --select GROUP ... or --readme README", file=sys.stderr
            )
            return 2
        if args.extend or args.no_score:
            print("error: --extend and --no-score need a runs folder (or --odd GROUP ...)", file=sys.stderr)
            return 2
        code = 0  # only the README's table
    else:
        code = _ship_main(args)
    if code != 0 and args.readme:
        print(f"{args.readme}: not rewritten (shipping failed, exit {code})", file=sys.stderr)
    if code == 0 and args.readme:
        summary_path = (Path(args.dest) if args.dest else SHIPPED_DIR) / "training_summary.json"
        try:
            changed = write_readme_table(args.readme, summary_path)
        except (OSError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"{args.readme}: table of shipped agents {'rewritten' if changed else 'unchanged'}")
    return code


def _ship_main(args: argparse.Namespace) -> int:
    """Ships a runs folder (``args.root``), odd projections (``args.odd``) or re-selects
    shipped groups' seeds (``args.select``); the exit status."""
    if args.select:
        if args.root is not None or args.odd or args.extend or args.no_score:
            print(
                "error: --select takes shipped group names alone (no runs folder, --odd, --extend or --no-score)",
                file=sys.stderr,
            )
            return 2
        try:
            for group in args.select:
                record = select(group, args.dest)
                falls = {int(r["seed"]): r["selection_falls"] for r in record["seeds"]}
                print(
                    f"{group}: seed {record['selected_seed']} ({record['selection']}; "
                    f"cost {min(r['selection_cost'] for r in record['seeds']):.4g}, "
                    f"falls {falls[record['selected_seed']]})"
                )
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        return 0
    if args.odd:
        if args.root is not None or args.extend:
            print("error: --odd takes shipped group names, not a runs folder or --extend", file=sys.stderr)
            return 2
        try:
            for group in args.odd:
                ship_odd(group, args.dest, score=not args.no_score)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(
            (Path(args.dest) if args.dest else SHIPPED_DIR).joinpath("training_summary.md").read_text(encoding="utf-8")
        )
        return 0
    if not Path(args.root).is_dir():
        print(f"error: {args.root} is not a folder", file=sys.stderr)
        return 2
    summary = ship(args.root, args.dest, score=not args.no_score, extend=args.extend)
    print((Path(args.dest) if args.dest else SHIPPED_DIR).joinpath("training_summary.md").read_text(encoding="utf-8"))
    if summary["skipped"]:
        print(f"error: {len(summary['skipped'])} run folder(s) skipped (see above)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
