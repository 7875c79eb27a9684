"""The paper's claims, checked on a run's own rows.

Every verdict is a pure function of the rows (one dict per episode, as written
to ``results.jsonl``) and of the scenario's declared ``claims`` roles (which
entry is LQR, SMC, the paper's OASMC laws and the corrected ones). Nothing is
written by hand: a claim holds or fails in each *setting* (one point of the
scenario's sweep over the parameters the paper does not print), and the
verdict counts the settings it holds in, with the numbers and a one-line cause
of the first failure.

Definitions (per setting; "the rows" of an entry are its seeds):

* *stable*: every seed is ``stable`` (no termination, and the largest ‖x‖
  over the last quarter below ‖x(0)‖).
* *reaches faster*: the Kaplan–Meier median of the censored reaching time of s
  (:func:`oasmc_gym.bench.metrics.km_median`) is smaller ("> T" is larger than
  any time; two "> T" are not faster).
* *chatters less*: smaller mean chattering energy ∫u̇²dt.
* *outperforms LQR and SMC* (the paper's conclusion, "superior robust
  performance"): stable, and both the mean ultimate bound (the size of the set
  the state stays in under the disturbance) and the mean cost Σ(xᵀQx + Ru²)dt
  no larger than LQR's and SMC's.
* *φ converges*: φ's spread over the last quarter is at most 0.1 % of φ(0);
  *φ reaches 0 in finite time*: φ hit 0 on some seed (the time is given).
* *k1 adapts to the disturbance bound*: the final k1 of every seed is at least
  γ_d·max|d|, and k1 never went negative.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from oasmc_gym.bench.metrics import km_median

__all__ = ["Verdict", "evaluate_claims", "CLAIMS"]


@dataclass(frozen=True)
class Verdict:
    """One claim on one plant under one family of laws, over every setting."""

    plant: str
    law: str  # "paper", "corrected" or "" (a claim about LQR or SMC)
    claim: str
    holds: int
    total: int
    #: (setting label, holds, the numbers behind it) per setting.
    settings: tuple[tuple[str, bool, str], ...] = field(default_factory=tuple)

    @property
    def status(self) -> str:
        if self.holds == self.total:
            return "supported"
        if self.holds == 0:
            return "not supported"
        return "mixed"

    def sentence(self) -> str:
        """``supported in 7 of 9 settings; fails when ψ2=10 (...) because ...``."""
        law = f" ({self.law} laws)" if self.law else ""
        head = f'**{self.plant}{law}: "{self.claim}"**: '
        if self.total == 1:
            _label, ok, why = self.settings[0]
            return head + f"{'supported' if ok else 'not supported'}: {why}."
        fails = [s for s in self.settings if not s[1]]
        holds = [s for s in self.settings if s[1]]
        if not fails:
            return head + f"supported in all {self.total} settings; e.g. {holds[0][0]}: {holds[0][2]}."
        if not holds:
            return head + f"not supported in any of {self.total} settings; e.g. {fails[0][0]}: {fails[0][2]}."
        where = "; ".join(s[0] for s in fails[:4]) + (f"; and {len(fails) - 4} more" if len(fails) > 4 else "")
        return (
            head + f"supported in {self.holds} of {self.total} settings; fails in [{where}] because, "
            f"e.g. at {fails[0][0]}, {fails[0][2]} (where it holds, e.g. {holds[0][0]}: {holds[0][2]})."
        )


def _f(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if math.isinf(v):
        return "∞" if v > 0 else "−∞"
    a = abs(v)
    if a != 0 and (a >= 1e4 or a < 1e-3):
        return f"{v:.2e}"
    return f"{v:.3g}"


@dataclass
class _Entry:
    """An entry's rows in one setting, aggregated over seeds."""

    rows: list[Mapping[str, Any]]

    def mean(self, key: str) -> float:
        vals = [float(r.get(key, math.nan)) for r in self.rows]
        return float(np.mean(vals)) if vals else math.nan

    def all(self, key: str) -> bool:
        return all(float(r.get(key, 0.0)) >= 1.0 for r in self.rows)

    @property
    def n(self) -> int:
        return len(self.rows)

    @property
    def horizon(self) -> float:
        return float(self.rows[0].get("horizon", self.rows[0].get("duration", math.nan)))

    def reach(self) -> tuple[float, int]:
        times = [float(r["reaching_time_s"]) for r in self.rows]
        reached = [float(r["reached_s"]) >= 1.0 for r in self.rows]
        return km_median(times, reached), sum(reached)

    def reach_text(self) -> str:
        med, k = self.reach()
        text = (f"{_f(med)} s" if math.isfinite(med) else f"> {_f(self.horizon)} s") + f" ({k}/{self.n} reached)"
        band, floor = self.mean("eps_s"), self.mean("phi_lowest")
        if k < self.n and math.isfinite(band) and math.isfinite(floor) and floor > band:
            text += f", its band |s| <= {_f(band)} is narrower than its smallest φ {_f(floor)}"
        return text


Roles = Mapping[str, _Entry]


def _lqr_unstable(e: Roles) -> tuple[bool, str]:
    r = e["lqr"]
    ok = not r.all("stable")
    return ok, (
        f"under LQR ‖x‖ goes from {_f(r.mean('initial_error'))} to at most {_f(r.mean('tail_error'))} "
        f"over the last quarter ({'grows or falls' if ok else 'bounded: the disturbance leaves a residual'}"
        f", ultimate bound {_f(r.mean('ultimate_bound'))})"
    )


def _stable(role: str, name: str) -> Callable[[Roles], tuple[bool, str]]:
    def check(e: Roles) -> tuple[bool, str]:
        r = e[role]
        ok = r.all("stable")
        falls = int(sum(float(x.get("falls", 0.0)) for x in r.rows))
        why = (
            f"{name}: ‖x‖ from {_f(r.mean('initial_error'))} to at most {_f(r.mean('tail_error'))} over the "
            f"last quarter, {falls} fall(s)" + ("" if ok else " (not below ‖x(0)‖)" if not falls else "")
        )
        lowest = min(float(x.get("k1_lowest", math.nan)) for x in r.rows)
        if not ok and role == "oasmc" and lowest < 0:
            why += f"; k1 went negative (lowest {_f(lowest)}), so the switching term pushes s away from 0"
        return ok, why

    return check


def _faster(e: Roles) -> tuple[bool, str]:
    mo, ms = e["oasmc"].reach()[0], e["smc"].reach()[0]
    ok = mo < ms
    why = f"median reaching time OASMC {e['oasmc'].reach_text()} against SMC {e['smc'].reach_text()}"
    if not ok and math.isinf(mo) and math.isinf(ms):
        why += ": neither stays in its band"
    return ok, why


def _chatters_less(e: Roles) -> tuple[bool, str]:
    co, cs = e["oasmc"].mean("chattering_energy"), e["smc"].mean("chattering_energy")
    return co < cs, f"∫u̇²dt = {_f(co)} (OASMC) against {_f(cs)} (SMC)"


def _outperforms(e: Roles) -> tuple[bool, str]:
    o, lq, sm = e["oasmc"], e["lqr"], e["smc"]
    ub = {k: r.mean("ultimate_bound") for k, r in (("OASMC", o), ("LQR", lq), ("SMC", sm))}
    cost = {k: r.mean("cost") for k, r in (("OASMC", o), ("LQR", lq), ("SMC", sm))}
    worse = [
        f"{m} {_f(v['OASMC'])} > {k}'s {_f(v[k])}"
        for m, v in (("ultimate bound", ub), ("cost", cost))
        for k in ("LQR", "SMC")
        if not v["OASMC"] <= v[k]
    ]
    stable = o.all("stable")
    ok = stable and not worse
    nums = (
        f"ultimate bound {_f(ub['OASMC'])} / {_f(ub['LQR'])} / {_f(ub['SMC'])}, cost {_f(cost['OASMC'])} / "
        f"{_f(cost['LQR'])} / {_f(cost['SMC'])} (OASMC / LQR / SMC)"
    )
    if ok:
        return True, nums
    return False, ("OASMC is not stable; " if not stable else "") + ("; ".join(worse) or nums) + f" [{nums}]"


def _phi_converges(e: Roles) -> tuple[bool, str]:
    o = e["oasmc"]
    spread, phi0, phi_end = o.mean("phi_tail_spread"), o.mean("phi_initial"), o.mean("final_phi")
    zero = [float(r.get("phi_zero_time", math.nan)) for r in o.rows]
    zero = [z for z in zero if math.isfinite(z)]
    ok = math.isfinite(spread) and spread <= 1e-3 * abs(phi0)
    lowest = _f(o.mean("phi_lowest"))
    where = f"reaches 0 at t = {_f(min(zero))} s" if zero else f"ends at {_f(phi_end)} (lowest {lowest})"
    return ok, f"φ from {_f(phi0)}: {where}, spread over the last quarter {_f(spread)}"


def _phi_zero(e: Roles) -> tuple[bool, str]:
    o = e["oasmc"]
    zero = [float(r.get("phi_zero_time", math.nan)) for r in o.rows]
    hit = [z for z in zero if math.isfinite(z)]
    if hit:
        return True, f"φ = 0 at t = {_f(min(hit))} s on {len(hit)}/{o.n} seed(s); then sat(s/φ) is sgn(s)"
    return False, f"φ stays >= {_f(o.mean('phi_lowest'))}"


def _k1_adapts(e: Roles) -> tuple[bool, str]:
    o = e["oasmc"]
    bound = o.mean("disturbance_bound")
    finals = [float(r.get("final_k1", math.nan)) for r in o.rows]
    lowest = min(float(r.get("k1_lowest", math.nan)) for r in o.rows)
    ok = all(f >= bound for f in finals) and lowest >= 0.0
    why = (
        f"k1 from {_f(o.mean('k1_initial'))} to {_f(float(np.mean(finals)))} (lowest {_f(lowest)}) against the "
        f"bound γ_d·max|d| = {_f(bound)}"
    )
    if lowest < 0:
        why += ": k1 went negative"
    cap = o.mean("gain_limit")
    if math.isfinite(cap) and cap < bound:
        why += f": its cap k1_max = {_f(cap)} is below the bound"
    return ok, why


#: (claim, law family or None, roles needed, check). A family claim is checked once
#: per family with ``oasmc`` bound to that family's entry.
CLAIMS: tuple[tuple[str, bool, tuple[str, ...], Callable[[Roles], tuple[bool, str]]], ...] = (
    ("LQR is unstable under the disturbance", False, ("lqr",), _lqr_unstable),
    ("SMC remains stable", False, ("smc",), _stable("smc", "SMC")),
    ("OASMC remains stable", True, ("oasmc",), _stable("oasmc", "OASMC")),
    ("OASMC reaches faster than SMC", True, ("oasmc", "smc"), _faster),
    ("OASMC chatters less than SMC", True, ("oasmc", "smc"), _chatters_less),
    ("OASMC outperforms LQR and SMC", True, ("oasmc", "lqr", "smc"), _outperforms),
    ("φ converges", True, ("oasmc",), _phi_converges),
    ("φ reaches 0 in finite time", True, ("oasmc",), _phi_zero),
    ("k1 adapts to the disturbance bound", True, ("oasmc",), _k1_adapts),
)


def evaluate_claims(rows: Iterable[Mapping[str, Any]], claims: Mapping[str, Mapping[str, str]]) -> list[Verdict]:
    """Every claim's verdict, for each scenario (base name) with declared claim roles.

    ``claims`` maps a scenario's base name (without its sweep point) to its
    roles, e.g. ``{"pendulum-settings": {"lqr": "lqr", "smc": "smc",
    "paper": "oasmc:paper", "corrected": "oasmc"}}``. Each point of the
    scenario's sweep is one setting (its label is the sweep value). A claim
    whose entries have no rows in a setting is not counted there; a claim with
    no setting at all is left out.
    """
    by: dict[str, dict[str, dict[str, list[Mapping[str, Any]]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list))
    )
    order: dict[str, list[str]] = defaultdict(list)
    for r in rows:
        base = str(r.get("scenario_base") or str(r["scenario"]).split("[", 1)[0])
        if base not in claims:
            continue
        label = str(r.get("sweep_value") or "nominal")
        if label not in order[base]:
            order[base].append(label)
        by[base][label][str(r["controller"])].append(r)
    out: list[Verdict] = []
    for base, roles in claims.items():
        families = [("", None)] + [(fam, roles[fam]) for fam in ("paper", "corrected") if fam in roles]
        for claim, per_family, needed, check in CLAIMS:
            for fam, entry in families:
                if per_family == (fam == ""):
                    continue
                results = []
                for label in order.get(base, []):
                    got = by[base][label]
                    bound = {role: roles.get(role) for role in ("lqr", "smc")}
                    bound["oasmc"] = entry
                    if any(bound.get(k) is None or not got.get(str(bound[k])) for k in needed):
                        continue
                    entries = {k: _Entry(got[str(bound[k])]) for k in needed}
                    ok, why = check(entries)
                    results.append((label, bool(ok), why))
                if results:
                    out.append(
                        Verdict(
                            plant=base,
                            law=fam,
                            claim=claim,
                            holds=sum(r[1] for r in results),
                            total=len(results),
                            settings=tuple(results),
                        )
                    )
    return out


def verdict_lines(verdicts: Sequence[Verdict]) -> list[str]:
    """One Markdown bullet per verdict."""
    return [f"- {v.sentence()}" for v in verdicts]
