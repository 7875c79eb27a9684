"""Learned agents against their targets: shipped, best-of-n and the mean over training seeds.

A scenario with ``agent_targets = { reference = "lqr", cost_ratio = 1.2, max_falls = 0 }``
states what a learned agent must do there: a mean cost at most ``cost_ratio`` times the
reference entry's, with at most ``max_falls`` falls over the scenario's seeds. The
targets apply to the entries of ``training_seeds`` (each run once per shipped training
seed, entries ``ppo:seed0``, ``ppo:seed1``, ...), or to every learned entry when the
scenario lists none.

For each agent the table gives three numbers, because each answers another question:

* **shipped**: the agent a user gets (``ppo``): the training seed with the lowest cost on
  held-out *validation* episodes (on the cart-pole a larger selection set, see
  :func:`oasmc_gym.agents.ship.select`), chosen before any benchmark episode was run;
* **best-of-n**: the training seed with the lowest mean cost *in this scenario*. It is
  an optimistic number (the best of n draws, selected on the episodes it is scored on),
  labelled as such; the targets are stated for it;
* **mean over seeds**: the mean of the per-seed mean costs, ± the half-width of its 95 %
  Student-t interval over the n training seeds (what a new training run can be expected to
  give; with n = 3 the interval is wide, t = 4.30).

The shipped and best-of-n ratios also carry a **95 % interval over the scenario's
episodes** (:func:`paired_ratio_interval`): each episode (a start and a disturbance
phase) is run by the agent and by the reference, so the ratio of their mean costs is a
paired estimate, and its interval says how far the ratio could move with another draw
of the same number of episodes. Over 20 wide cart-pole starts it is several percent
wide, so a ratio within a few percent of its target is a close call either way. It does
not correct the best-of-n selection's optimism (the seed was picked on these episodes).

Where the reference falls in an episode, that episode's cost is its fall penalty, thousands of
times a balanced episode's, and a ratio to a mean that contains it says nothing. Such episodes
are left out of every cost mean, the reference's and the agents' alike (the table says how
many); the agents' falls still count over every episode.

Everything here is a pure function of the benchmark's rows. A run folder keeps the results
as ``targets.json`` (:func:`targets_document`), and ``python -m oasmc_gym.bench.targets
--readme README.md RUN.json ...`` writes the README's table of verdicts from such files
(:func:`readme_table`), so that the README cannot say what no run measured.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from oasmc_gym._sections import replace_section
from oasmc_gym.bench.scenarios import LEARNED_KINDS, Scenario, Suite

__all__ = [
    "README_BEGIN",
    "README_END",
    "T975",
    "AgentTarget",
    "agent_targets",
    "agents_digest",
    "paired_ratio_interval",
    "readme_table",
    "t_interval",
    "target_lines",
    "targets_document",
    "write_readme_table",
]

#: Two-sided 95 % quantiles of Student's t distribution, t_{0.975}(df), df = 1 ... 30.
T975 = (
    12.706205,
    4.302653,
    3.182446,
    2.776445,
    2.570582,
    2.446912,
    2.364624,
    2.306004,
    2.262157,
    2.228139,
    2.200985,
    2.178813,
    2.160369,
    2.144787,
    2.131450,
    2.119905,
    2.109816,
    2.100922,
    2.093024,
    2.085963,
    2.079614,
    2.073873,
    2.068658,
    2.063899,
    2.059539,
    2.055529,
    2.051831,
    2.048407,
    2.045230,
    2.042272,
)


def t_interval(values: Sequence[float]) -> tuple[float, float, float]:
    """``(mean, lo, hi)``: the mean and its 95 % Student-t interval (lo = hi = nan for n < 2;
    the normal quantile 1.96 beyond 30 degrees of freedom)."""
    n = len(values)
    if n == 0:
        return math.nan, math.nan, math.nan
    mean = math.fsum(values) / n
    if n < 2:
        return mean, math.nan, math.nan
    sd = math.sqrt(math.fsum((v - mean) ** 2 for v in values) / (n - 1))
    half = _t975(n - 1) * sd / math.sqrt(n)
    return mean, mean - half, mean + half


def _t975(df: int) -> float:
    return T975[df - 1] if df <= len(T975) else 1.959964


def paired_ratio_interval(costs: Sequence[float], ref_costs: Sequence[float]) -> tuple[float, float, float]:
    """``(ratio, lo, hi)``: the ratio of mean costs ``mean(costs) / mean(ref_costs)`` of
    paired episodes (``costs[i]`` and ``ref_costs[i]`` are the same start and disturbance)
    and its 95 % interval, by the delta method: the residuals ``d_i = a_i - R b_i`` have
    mean zero, and ``R``'s standard error is their standard error over ``mean(b)``, with
    Student's t for n - 1 degrees of freedom (lo = hi = nan for fewer than two episodes; all
    three nan for a reference whose mean cost is not positive).

    Raises:
        ValueError: the two sequences differ in length or are empty.
    """
    n = len(costs)
    if n != len(ref_costs) or n == 0:
        raise ValueError(
            f"paired_ratio_interval: expected two non-empty sequences of one length, got {n} and {len(ref_costs)}"
        )
    a_mean, b_mean = math.fsum(costs) / n, math.fsum(ref_costs) / n
    if not b_mean > 0:
        return math.nan, math.nan, math.nan
    ratio = a_mean / b_mean
    if n < 2:
        return ratio, math.nan, math.nan
    resid = [a - ratio * b for a, b in zip(costs, ref_costs, strict=True)]
    se = math.sqrt(math.fsum(d * d for d in resid) / (n * (n - 1))) / b_mean
    half = _t975(n - 1) * se
    return ratio, ratio - half, ratio + half


@dataclass(frozen=True)
class AgentTarget:
    """One learned agent of one scenario against the scenario's target."""

    scenario: str
    entry: str
    reference: str
    reference_cost: float
    reference_falls: int
    cost_ratio: float
    max_falls: int
    episodes: int
    shipped_cost: float
    shipped_falls: int
    #: ``(seed entry, mean cost, falls)`` per training seed (empty: the shipped agent only).
    seeds: tuple[tuple[str, float, int], ...]
    best_entry: str
    best_cost: float
    best_falls: int
    mean_cost: float
    mean_lo: float
    mean_hi: float
    #: 95 % intervals of the shipped and best-of-n cost ratios over the episodes, paired with
    #: the reference's (:func:`paired_ratio_interval`; nan where there is one episode).
    shipped_ratio_ci: tuple[float, float] = (math.nan, math.nan)
    best_ratio_ci: tuple[float, float] = (math.nan, math.nan)
    #: Episodes left out of every cost mean because the reference falls there (falls still
    #: count over all ``episodes``).
    excluded: int = 0

    @property
    def best_ratio(self) -> float:
        """Best-of-n mean cost over the reference's."""
        return self.best_cost / self.reference_cost

    @property
    def met(self) -> bool:
        """The best-of-n seed meets both parts of the target."""
        return self.best_falls <= self.max_falls and self.best_ratio <= self.cost_ratio

    @property
    def percent_over(self) -> float:
        """By how many percent the best-of-n ratio exceeds the target ratio (≤ 0 within it; nan without a ratio)."""
        return 100 * (self.best_ratio / self.cost_ratio - 1)

    def shortfall(self) -> str:
        """``""`` when met, else by how much the best-of-n seed misses each part of the target."""
        parts = []
        if math.isnan(self.best_ratio):
            parts.append(f"no cost ratio: its episodes are not {self.reference}'s (they do not pair up by seed)")
        elif self.best_ratio > self.cost_ratio:
            parts.append(
                f"cost {_ratio(self.best_ratio)} against <= {self.cost_ratio:g}× ({self.percent_over:.1f} % over)"
            )
        if self.best_falls > self.max_falls:
            parts.append(f"{self.best_falls} falls against <= {self.max_falls}")
        return "; ".join(parts)


def _fell(row: Mapping[str, Any]) -> bool:
    return float(row.get("falls", 0.0)) >= 1.0


def _reference_episodes(ref_rows: Sequence[Mapping[str, Any]]) -> tuple[list[Any] | None, list[float]]:
    """The episodes every cost mean runs over, and the reference's costs on them: the
    reference's seeds where it does not fall (all of them if it falls everywhere), in its
    order; ``None`` for the seeds where the rows carry none (episodes pair by position)."""
    if not all("seed" in r for r in ref_rows):
        return None, [float(r["cost"]) for r in ref_rows]
    kept = [r for r in ref_rows if not _fell(r)] or list(ref_rows)
    return [r["seed"] for r in kept], [float(r["cost"]) for r in kept]


def _paired_costs(rows: Sequence[Mapping[str, Any]], keys: list[Any] | None, n_ref: int) -> list[float] | None:
    """``rows``' costs on the episodes ``keys`` in their order (by position when ``keys`` is
    ``None``), or ``None`` when the rows do not hold exactly one episode of each: a mean over
    other episodes than the reference's would not be a paired comparison."""
    if keys is None:
        if len(rows) != n_ref or any("seed" in r for r in rows):
            return None
        return [float(r["cost"]) for r in rows]
    by_seed = {r["seed"]: float(r["cost"]) for r in rows if "seed" in r}
    if len(by_seed) != len(rows) or not by_seed.keys() >= set(keys):
        return None
    return [by_seed[k] for k in keys]


def _score(
    rows: Sequence[Mapping[str, Any]], keys: list[Any] | None, ref_costs: list[float]
) -> tuple[float, int, tuple[float, float]]:
    """``(mean cost over the episodes, falls over all rows, 95 % interval of the ratio)``;
    the cost and the interval are nan where the rows do not pair with the reference's."""
    falls = int(sum(_fell(r) for r in rows))
    costs = _paired_costs(rows, keys, len(ref_costs))
    if costs is None:
        return math.nan, falls, (math.nan, math.nan)
    _, lo, hi = paired_ratio_interval(costs, ref_costs)
    return math.fsum(costs) / len(costs), falls, (lo, hi)


def agent_targets(sc: Scenario, groups: Mapping[tuple[str, str], Sequence[Mapping[str, Any]]]) -> list[AgentTarget]:
    """Every learned agent of ``sc`` against ``sc.agent_targets`` (empty without targets, or
    when the reference or the agent has no rows yet). ``groups``: ``(scenario, entry) -> rows``."""
    tgt = sc.agent_targets
    if not tgt or not groups.get((sc.name, tgt["reference"])):
        return []
    ref_rows = groups[(sc.name, tgt["reference"])]
    # Episodes where the reference falls carry its fall penalty (thousands of times a
    # balanced episode's cost) and would make any ratio to its mean meaningless: the cost
    # means leave them out on both sides (the falls still count, over every episode).
    keys, ref_costs = _reference_episodes(ref_rows)
    ref_cost, ref_falls = math.fsum(ref_costs) / len(ref_costs), int(sum(_fell(r) for r in ref_rows))
    max_falls = int(tgt["max_falls"])
    entries = list(sc.seed_groups) or [
        c for c in sc.controllers if sc.controller_kind(c) in LEARNED_KINDS and c not in sc.seed_entries
    ]
    out = []
    for entry in entries:
        rows = groups.get((sc.name, entry))
        if not rows:
            continue
        shipped = _score(rows, keys, ref_costs)
        scored = {
            e: _score(groups[(sc.name, e)], keys, ref_costs)
            for e in sc.seed_groups.get(entry, ())
            if groups.get((sc.name, e))
        }
        pool = scored or {entry: shipped}
        # Within the fall budget first: with episodes left out of the cost means, a seed's
        # cost no longer carries the penalty of a fall where the reference falls too.
        best = min(pool, key=lambda e: (pool[e][1] > max_falls, math.isnan(pool[e][0]), pool[e][0], pool[e][1]))
        mean, lo, hi = t_interval([c for c, _, _ in pool.values() if not math.isnan(c)])
        out.append(
            AgentTarget(
                scenario=sc.name,
                entry=entry,
                reference=tgt["reference"],
                reference_cost=ref_cost,
                reference_falls=ref_falls,
                cost_ratio=float(tgt["cost_ratio"]),
                max_falls=max_falls,
                episodes=len(rows),
                shipped_cost=shipped[0],
                shipped_falls=shipped[1],
                seeds=tuple((e, c, f) for e, (c, f, _) in scored.items()),
                best_entry=best,
                best_cost=pool[best][0],
                best_falls=pool[best][1],
                mean_cost=mean,
                mean_lo=lo,
                mean_hi=hi,
                shipped_ratio_ci=shipped[2],
                best_ratio_ci=pool[best][2],
                excluded=len(ref_rows) - len(ref_costs),
            )
        )
    return out


def _ratio(r: float) -> str:
    """A cost ratio with enough digits to compare it with a target such as 1.02."""
    return f"{r:.3f}×" if abs(r) < 10 else f"{r:.1f}×"


def _x(cost: float, ref: float) -> str:
    return _ratio(cost / ref)


def _ci(ci: tuple[float, float]) -> str:
    """`` [lo–hi]`` (``""`` where there is no interval)."""
    lo, hi = ci
    if math.isnan(lo):
        return ""
    digits = 3 if abs(hi) < 10 else 1
    return f" [{lo:.{digits}f}–{hi:.{digits}f}×]"


def target_lines(results: Sequence[AgentTarget]) -> list[str]:
    """The Markdown table of one scenario's agents against its target, and one line per miss.
    A scenario that runs the shipped agents only (no training seeds) gets a table without the
    best-of-n and mean-over-seeds columns, and its target applies to the shipped agents."""
    if not results:
        return []
    r0 = results[0]
    per_seed = any(r.seeds for r in results)
    falls = "no fall" if r0.max_falls == 0 else f"at most {r0.max_falls} fall(s)"
    over = ""
    if r0.excluded:
        over = (
            f"; every cost mean leaves out the {r0.excluded} episode{'s' if r0.excluded != 1 else ''} "
            f"where {r0.reference} falls, and falls count over all {r0.episodes}"
        )
    lines = [
        f"Target: mean cost <= {r0.cost_ratio:g}× {r0.reference}'s ({r0.reference_cost:.4g}, "
        f"{r0.reference_falls}/{r0.episodes} falls{over}) and {falls} in {r0.episodes} "
        f"episode{'s' if r0.episodes != 1 else ''}, for the {'best training seed' if per_seed else 'shipped agent'}.",
        "",
    ]
    if per_seed:
        lines += [
            "| agent | shipped (by validation): cost [95 % over episodes], falls "
            "| best-of-n: seed, cost [95 % over episodes], falls "
            "| mean over n seeds ± 95 % t half-width | target |",
            "|---|---|---|---|---|",
        ]
    else:
        lines += ["| agent | shipped: cost [95 % over episodes], falls | target |", "|---|---|---|"]
    for r in results:
        verdict = "**met**" if r.met else "missed: " + r.shortfall()
        shipped = f"{_x(r.shipped_cost, r.reference_cost)}{_ci(r.shipped_ratio_ci)}, {r.shipped_falls}"
        if not per_seed:
            lines.append(f"| {r.entry} | {shipped} | {verdict} |")
            continue
        n = len(r.seeds) or 1
        mean = _x(r.mean_cost, r.reference_cost)
        if not math.isnan(r.mean_lo):
            # ± the half-width: costs are positive, a symmetric interval's lower end may not be.
            mean += f" ± {_x(r.mean_hi - r.mean_cost, r.reference_cost)}"
        best_seed = r.best_entry.split(":", 1)[1] if ":" in r.best_entry else r.best_entry
        lines.append(
            f"| {r.entry} | {shipped} "
            f"| {best_seed} of {n}: {_x(r.best_cost, r.reference_cost)}{_ci(r.best_ratio_ci)}, {r.best_falls} "
            f"| {mean} (n = {n}) | {verdict} |"
        )
    return lines


# --------------------------------------------------------------------------
# The results as a file, and the README's table of verdicts from such files
# --------------------------------------------------------------------------
def agents_digest() -> str:
    """SHA-256 over the names and bytes of every shipped policy file: which agents a run scored."""
    from oasmc_gym.agents import shipped_agents

    h = hashlib.sha256()
    for path in shipped_agents():
        h.update(path.name.encode("utf-8") + b"\0" + hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()


def require_complete(doc: Mapping[str, Any]) -> None:
    """Refuses a run document (``targets.json``, ``sweeps.json``) of a run with unfinished cells.

    Raises:
        ValueError: naming the suite and how many cells did not finish.
    """
    if doc.get("missing_cells"):
        raise ValueError(
            f"the run of suite {doc.get('suite')!r} is incomplete ({doc['missing_cells']} cells did not "
            "finish): finish it with oasmc-bench run --resume first"
        )


def run_line(doc: Mapping[str, Any]) -> str:
    """The line under a generated README table that says which run it is: suite, start, versions,
    agents digest."""
    v = doc.get("versions", {})
    lib = ", ".join(f"{k} {v[k]}" for k in ("oasmc-gym", "numpy", "gymnasium") if k in v)
    digest = str(doc.get("agents_digest"))[:12]
    return f"`{doc['suite']}`: run started {doc.get('started')}, {lib}; agents digest `{digest}`."


def read_document(path: str | Path, filename: str) -> dict[str, Any]:
    """A run document: ``path`` itself, or ``path/filename`` when ``path`` is a run folder.

    Raises:
        ValueError: it cannot be read or parsed (the message names the file).
    """
    p = Path(path)
    if p.is_dir():
        p = p / filename
    try:
        doc: dict[str, Any] = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{p}: cannot read the {Path(filename).stem} ({exc})") from exc
    return doc


def _plain(v: Any) -> Any:
    """JSON without NaN: NaN as null, tuples as lists."""
    if isinstance(v, float) and math.isnan(v):
        return None
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def _nan(v: Any) -> Any:
    return math.nan if v is None else v


def _target_from(d: Mapping[str, Any]) -> AgentTarget:
    kw = {f.name: d[f.name] for f in dataclasses.fields(AgentTarget) if f.name in d}
    for k in ("shipped_cost", "best_cost", "mean_cost", "mean_lo", "mean_hi", "reference_cost"):
        kw[k] = _nan(kw[k])
    for k in ("shipped_ratio_ci", "best_ratio_ci"):
        kw[k] = tuple(_nan(x) for x in kw.get(k, (None, None)))
    kw["seeds"] = tuple((str(e), _nan(c), int(f)) for e, c, f in kw["seeds"])
    return AgentTarget(**kw)


def targets_document(
    suite: Suite, rows: Sequence[Mapping[str, Any]], config: Mapping[str, Any], *, missing_cells: int = 0
) -> dict[str, Any]:
    """A run's agents against their targets, as ``targets.json`` stores them: per scenario with
    ``agent_targets``, every :class:`AgentTarget` (NaN as null), and what the run was: the suite
    and its hash, the versions, when it started, :func:`agents_digest`, and how many of its
    cells had not finished (``missing_cells``; :func:`readme_table` takes complete runs only)."""
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["controller"]), []).append(r)
    scenarios = []
    for sc in suite.scenarios:
        res = agent_targets(sc, groups) if sc.agent_targets else []
        if res:
            scenarios.append(
                {
                    "scenario": sc.name,
                    "targets": [{k: _plain(v) for k, v in dataclasses.asdict(t).items()} for t in res],
                }
            )
    versions = dict(config.get("versions", {}))
    return {
        "suite": suite.name,
        "suite_hash": config.get("suite_hash"),
        "started": config.get("started"),
        "versions": versions,
        "agents_digest": agents_digest() if scenarios else None,  # (a run without targets writes none)
        "missing_cells": int(missing_cells),
        "scenarios": scenarios,
    }


#: The markers around the README's table of verdicts (:func:`write_readme_table`).
README_BEGIN = (
    "<!-- targets-table: begin (python -m oasmc_gym.bench.targets --readme README.md RUN/targets.json ...) -->"
)
README_END = "<!-- targets-table: end -->"


def _cell(t: AgentTarget) -> str:
    """One agent's verdict: the best-of-n ratio (the shipped one where there are no seeds),
    its falls, and met or by how much it is missed."""
    ratio = "no ratio" if math.isnan(t.best_ratio) else _ratio(t.best_ratio)
    if f"{t.best_ratio:.3f}" == f"{t.cost_ratio:.3f}":  # a hair either side of the target: one digit more
        ratio = f"{t.best_ratio:.4f}×"
    text = f"{ratio}, {t.best_falls} fall{'s' if t.best_falls != 1 else ''}"
    if t.met:
        return f"**{text}, met**"
    why = []
    if math.isnan(t.best_ratio):
        why.append("episodes not paired with the reference's")
    elif t.best_ratio > t.cost_ratio:
        why.append(f"{t.percent_over:.1f} % over")
    if t.best_falls > t.max_falls:
        why.append(f"{t.best_falls} falls against ≤ {t.max_falls}")
    return f"{text} ({'; '.join(why)})"


def readme_table(documents: Sequence[Mapping[str, Any]]) -> str:
    """The README's table of verdicts from ``targets.json`` documents (:func:`targets_document`).

    One row per scenario with targets, in the documents' order; one column per agent, in the
    order the agents first appear. A cell is the best-of-n seed's cost ratio and falls (the
    shipped agent's in a scenario that runs no training seeds), and **met** or by how much
    the target is missed. Below it, one line per run: suite, date, versions, agents digest.

    Raises:
        ValueError: a document holds no scenario with targets, or is of an incomplete run.
    """
    rows: list[tuple[str, str, list[AgentTarget]]] = []
    for doc in documents:
        require_complete(doc)
        if not doc.get("scenarios"):
            raise ValueError(f"the targets of suite {doc.get('suite')!r} hold no scenario with agent targets")
        for s in doc["scenarios"]:
            rows.append((str(doc["suite"]), str(s["scenario"]), [_target_from(t) for t in s["targets"]]))
    entries: list[str] = []
    for _, _, ts in rows:
        entries += [t.entry for t in ts if t.entry not in entries]
    lines = [
        "| suite: scenario (episodes): target | " + " | ".join(f"`{e}`" for e in entries) + " |",
        "|---|" + "---|" * len(entries),
    ]
    for suite, scenario, ts in rows:
        t0 = ts[0]
        who = "best-of-n" if any(t.seeds for t in ts) else "shipped"
        label = (
            f"`{suite}`: `{scenario}` ({t0.episodes}): ≤ {t0.max_falls} fall{'s' if t0.max_falls != 1 else ''}, "
            f"≤ {t0.cost_ratio:g}× {t0.reference} ({who})"
        )
        by = {t.entry: t for t in ts}
        lines.append(f"| {label} | " + " | ".join(_cell(by[e]) if e in by else "–" for e in entries) + " |")
    lines.append("")
    for doc in documents:
        lines.append(run_line(doc))
        lines.append("")
    return "\n".join(lines[:-1])


def write_readme_table(readme: str | Path, documents: Sequence[str | Path]) -> bool:
    """Replaces the table between :data:`README_BEGIN` and :data:`README_END` in ``readme`` with
    :func:`readme_table` of the ``targets.json`` files ``documents``; whether the file changed.

    Raises:
        ValueError: the README does not hold each marker once (begin before end), or a
            document cannot be read or holds no targets (the message names the file).
    """
    docs = [read_document(d, "targets.json") for d in documents]
    return replace_section(readme, README_BEGIN, README_END, readme_table(docs))


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m oasmc_gym.bench.targets --readme README.md RUN [RUN ...]``: RUN is a run
    folder or its ``targets.json``."""
    ap = argparse.ArgumentParser(prog="python -m oasmc_gym.bench.targets", description=main.__doc__)
    ap.add_argument("runs", nargs="+", help="run folders (or their targets.json), in the table's order")
    ap.add_argument("--readme", required=True, help="the README whose table of verdicts to rewrite")
    args = ap.parse_args(argv)
    try:
        changed = write_readme_table(args.readme, args.runs)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.readme}: table of verdicts {'rewritten' if changed else 'unchanged'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
