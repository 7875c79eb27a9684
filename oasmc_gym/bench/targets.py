"""Learned agents against their targets: shipped, best-of-n and the mean over training seeds.

A scenario with ``agent_targets = { reference = "lqr", cost_ratio = 1.2, max_falls = 0 }``
states what a learned agent must do there: a mean cost at most ``cost_ratio`` times the
reference entry's, with at most ``max_falls`` falls over the scenario's seeds. The
targets apply to the entries of ``training_seeds`` (each run once per shipped training
seed, entries ``ppo:seed0``, ``ppo:seed1``, ...), or to every learned entry when the
scenario lists none.

For each agent the table gives three numbers, because each answers another question:

* **shipped**: the agent a user gets (``ppo``): the training seed with the lowest
  *validation* cost, chosen before any benchmark episode was run;
* **best-of-n**: the training seed with the lowest mean cost *in this scenario*. It is
  an optimistic number (the best of n draws, selected on the episodes it is scored on),
  labelled as such; the targets are stated for it;
* **mean over seeds**: the mean of the per-seed mean costs, ± the half-width of its 95 %
  Student-t interval over the n training seeds (what a new training run can be expected to
  give; with n = 3 the interval is wide, t = 4.30).

Everything here is a pure function of the benchmark's rows.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from oasmc_gym.bench.scenarios import LEARNED_KINDS, Scenario

__all__ = ["T975", "AgentTarget", "agent_targets", "t_interval", "target_lines"]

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
    q = T975[n - 2] if n - 1 <= len(T975) else 1.959964
    half = q * sd / math.sqrt(n)
    return mean, mean - half, mean + half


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

    @property
    def best_ratio(self) -> float:
        """Best-of-n mean cost over the reference's."""
        return self.best_cost / self.reference_cost

    @property
    def met(self) -> bool:
        """The best-of-n seed meets both parts of the target."""
        return self.best_falls <= self.max_falls and self.best_ratio <= self.cost_ratio

    def shortfall(self) -> str:
        """``""`` when met, else by how much the best-of-n seed misses each part of the target."""
        parts = []
        if self.best_ratio > self.cost_ratio:
            parts.append(
                f"cost {_ratio(self.best_ratio)} against <= {self.cost_ratio:g}× "
                f"({100 * (self.best_ratio / self.cost_ratio - 1):.1f} % over)"
            )
        if self.best_falls > self.max_falls:
            parts.append(f"{self.best_falls} falls against <= {self.max_falls}")
        return "; ".join(parts)


def _mean_cost(rows: Sequence[Mapping[str, Any]]) -> tuple[float, int]:
    costs = [float(r["cost"]) for r in rows]
    return math.fsum(costs) / len(costs), int(sum(float(r.get("falls", 0.0)) >= 1.0 for r in rows))


def agent_targets(sc: Scenario, groups: Mapping[tuple[str, str], Sequence[Mapping[str, Any]]]) -> list[AgentTarget]:
    """Every learned agent of ``sc`` against ``sc.agent_targets`` (empty without targets, or
    when the reference or the agent has no rows yet). ``groups``: ``(scenario, entry) -> rows``."""
    tgt = sc.agent_targets
    if not tgt or not groups.get((sc.name, tgt["reference"])):
        return []
    ref_cost, ref_falls = _mean_cost(groups[(sc.name, tgt["reference"])])
    entries = list(sc.seed_groups) or [
        c for c in sc.controllers if sc.controller_kind(c) in LEARNED_KINDS and c not in sc.seed_entries
    ]
    out = []
    for entry in entries:
        rows = groups.get((sc.name, entry))
        if not rows:
            continue
        shipped_cost, shipped_falls = _mean_cost(rows)
        seeds = tuple(
            (e, *_mean_cost(groups[(sc.name, e)])) for e in sc.seed_groups.get(entry, ()) if groups.get((sc.name, e))
        )
        pool = seeds or ((entry, shipped_cost, shipped_falls),)
        best = min(pool, key=lambda s: (s[1], s[2]))
        mean, lo, hi = t_interval([s[1] for s in pool])
        out.append(
            AgentTarget(
                scenario=sc.name,
                entry=entry,
                reference=tgt["reference"],
                reference_cost=ref_cost,
                reference_falls=ref_falls,
                cost_ratio=float(tgt["cost_ratio"]),
                max_falls=int(tgt["max_falls"]),
                episodes=len(rows),
                shipped_cost=shipped_cost,
                shipped_falls=shipped_falls,
                seeds=seeds,
                best_entry=best[0],
                best_cost=best[1],
                best_falls=best[2],
                mean_cost=mean,
                mean_lo=lo,
                mean_hi=hi,
            )
        )
    return out


def _ratio(r: float) -> str:
    """A cost ratio with enough digits to compare it with a target such as 1.02."""
    return f"{r:.3f}×" if abs(r) < 10 else f"{r:.1f}×"


def _x(cost: float, ref: float) -> str:
    return _ratio(cost / ref)


def target_lines(results: Sequence[AgentTarget]) -> list[str]:
    """The Markdown table of one scenario's agents against its target, and one line per miss."""
    if not results:
        return []
    r0 = results[0]
    falls = "no fall" if r0.max_falls == 0 else f"at most {r0.max_falls} fall(s)"
    lines = [
        f"Target: mean cost <= {r0.cost_ratio:g}× {r0.reference}'s ({r0.reference_cost:.4g}, "
        f"{r0.reference_falls}/{r0.episodes} falls) and {falls} in {r0.episodes} "
        f"episode{'s' if r0.episodes != 1 else ''}, for the best training seed.",
        "",
        "| agent | shipped (by validation): cost, falls | best-of-n: seed, cost, falls "
        "| mean over n seeds ± 95 % t half-width | target |",
        "|---|---|---|---|---|",
    ]
    for r in results:
        n = len(r.seeds) or 1
        mean = _x(r.mean_cost, r.reference_cost)
        if not math.isnan(r.mean_lo):
            # ± the half-width: costs are positive, a symmetric interval's lower end may not be.
            mean += f" ± {_x(r.mean_hi - r.mean_cost, r.reference_cost)}"
        best_seed = r.best_entry.split(":", 1)[1] if ":" in r.best_entry else r.best_entry
        verdict = "**met**" if r.met else "missed: " + r.shortfall()
        lines.append(
            f"| {r.entry} | {_x(r.shipped_cost, r.reference_cost)}, {r.shipped_falls} "
            f"| {best_seed} of {n}: {_x(r.best_cost, r.reference_cost)}, {r.best_falls} "
            f"| {mean} (n = {n}) | {verdict} |"
        )
    return lines
