"""Benchmark scenarios: TOML files that say what to run, validated with clear errors.

A suite file holds a ``[suite]`` table and any number of ``[[scenario]]`` tables::

    [suite]
    name = "paper"
    description = "The paper's two scenarios at 1 kHz."

    [[scenario]]
    name = "pendulum"
    env = "OasmcPendulum-v0"
    dt = 0.001                 # control period (s)
    substeps = 1               # physics steps per control period
    horizon = 20.0             # episode length (s)
    seeds = [0]                # one episode per seed (or a range: { start = 1000, count = 200 })
    state = [-1.0, 1.0]        # exact initial state (else drawn from the env's box)
    controllers = ["zero", "lqr", "smc", "osmc", "oasmc"]

    [scenario.env_kwargs]      # any keyword argument of the env
    disturbance = { kind = "sine", amplitude = 2.0 }

    [scenario.params.oasmc]    # per-controller parameters
    psi1 = 0.5

A controller entry is a name from :data:`oasmc_gym.control.CONTROLLERS`
(``zero``, ``lqr``, ``smc``, ``osmc``, ``oasmc``) or a learned agent's
algorithm (``ppo``, ``sac``, ``td3``: :data:`oasmc_gym.agents.ALGORITHMS`),
optionally with a variant label after a colon, whose parameters live under
``[scenario.params."<entry>"]`` (e.g. ``"oasmc:paper"`` with ``mode = "paper"``).
A learned agent takes one parameter, ``path`` (a policy file); without it, the
agent shipped for that algorithm and env is used, and a scenario naming an
algorithm with no shipped agent for its env fails at load.
``sweep`` (optional) repeats the scenario over values of one key:
``sweep = { key = "dt", values = [0.001, 0.005, 0.02] }`` or an env keyword
(``key = "env_kwargs.max_force"``), a keyword of the true plant only (model
mismatch: ``key = "true_kwargs.m"``; the controllers keep the nominal model),
a disturbance field (``key = "disturbance.amplitude"``) or a controller
parameter (``key = "params.<entry>.<name>"``, where ``<entry>`` may be a
shell pattern such as ``oasmc*`` for every OASMC entry). Several keys at once:
``sweep = { grid = { "params.oasmc*.psi1" = [0.1, 0.5], "params.oasmc*.psi2" = [0.1, 1.0] } }``
(every combination) or ``sweep = { settings = [{ "params.smc.lam" = 1.5 }, ...] }``
(each table one setting), or both (the grid's combinations, then the settings).

``extends = "<name>"`` starts a scenario from an earlier one of the same file: it takes
every key of that scenario (after that one's own ``extends``) except ``name`` and
``description``, and each key it sets replaces the inherited one whole (a ``params`` table
replaces all of ``params``; ``training_seeds = []`` drops the inherited list; a key such
as ``state`` or ``sweep`` cannot be removed, only replaced)::

    [[scenario]]
    name = "cartpole-wide-200"
    extends = "cartpole"
    seeds = { start = 1000, count = 200 }

Reaching bands and the success tolerance are per scenario::

    bands = { s_rel = 0.02, s_abs = 0.001, x_rel = 0.02, x_abs = 0.001 }
    success_tol = 0.2          # on the ultimate bound (max ‖x − x_ref‖ over the last quarter)

``claims`` names the entries the paper's claims are checked on:
``claims = { lqr = "lqr", smc = "smc", paper = "oasmc:paper", corrected = "oasmc" }``
(see :mod:`oasmc_gym.bench.claims`).
"""

from __future__ import annotations

import copy
import fnmatch
import itertools
import math
import re
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import gymnasium as gym

from oasmc_gym._compat import tomllib
from oasmc_gym.agents import ALGORITHMS
from oasmc_gym.bench.metrics import DEFAULT_BANDS, SUCCESS_TOL
from oasmc_gym.control import CONTROLLERS

__all__ = ["ScenarioError", "Scenario", "Suite", "load_suite", "builtin_suites", "SUITE_KEYS", "SCENARIO_KEYS"]

#: Keys of the ``[suite]`` table.
SUITE_KEYS = {"name": "string", "description": "string"}
#: Keys of a ``[[scenario]]`` table and their types.
SCENARIO_KEYS = {
    "name": "string",
    "env": "string (OasmcPendulum-v0 or OasmcCartPole-v0)",
    "dt": "number > 0 (control period, s)",
    "substeps": "integer >= 1",
    "horizon": "number > 0 (s); horizon / dt <= 10 000 000 control steps",
    "seeds": "list of distinct integers in [0, 2**63 - 1], or a range { start = integer >= 0, count = 1 ... 100 000 }",
    "state": "list of numbers (exact initial state)",
    "low": "list of numbers (initial-state box)",
    "high": "list of numbers (initial-state box)",
    "controllers": "list of strings",
    "env_kwargs": "table of env keyword arguments",
    "params": "table of per-controller parameter tables",
    "sweep": "table {key = ..., values = [...]}",
    "description": "string",
    "disturbance_phase": "'random' (a uniform random phase per seed for every sine term)",
    "true_kwargs": "table of env keyword arguments for the true plant (model mismatch: controllers keep env_kwargs)",
    "bands": "table {s_rel, s_abs, x_rel, x_abs} of numbers >= 0 (reaching bands: max(rel·|v(0)|, abs))",
    "success_tol": "number >= 0 (success: no fall and ultimate bound <= success_tol)",
    "claims": "table {lqr, smc, paper, corrected} naming controller entries of this scenario",
    "training_seeds": "list of learned entries (e.g. ['ppo', 'ppo:robust']) to run once per shipped training seed too",
    "agent_targets": "table {reference, cost_ratio, max_falls}: the learned agents' targets against a reference entry",
    "extends": "string: an earlier scenario's name; this one takes each of its keys that it does not set itself",
}
#: Roles of the ``claims`` table.
CLAIM_ROLES = ("lqr", "smc", "paper", "corrected")
ENV_IDS = ("OasmcPendulum-v0", "OasmcCartPole-v0")
#: Controller kinds that are learned agents (optional parameter ``path``).
LEARNED_KINDS: tuple[str, ...] = tuple(ALGORITHMS)


class ScenarioError(ValueError):
    """A scenario file that cannot be used: the message names the file, the key and what is allowed."""


@dataclass(frozen=True)
class Scenario:
    """One validated scenario (after sweep expansion: one value of the sweep)."""

    name: str
    env: str
    dt: float
    substeps: int
    horizon: float
    seeds: tuple[int, ...]
    controllers: tuple[str, ...]
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    params: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    state: tuple[float, ...] | None = None
    low: tuple[float, ...] | None = None
    high: tuple[float, ...] | None = None
    description: str = ""
    disturbance_phase: str | None = None
    #: Env keyword arguments of the *true* plant (controllers are designed on ``env_kwargs``).
    true_kwargs: Mapping[str, Any] = field(default_factory=dict)
    #: ``(key, value)`` when the scenario is one point of a sweep.
    sweep_point: tuple[str, Any] | None = None
    source: str = ""
    #: Reaching bands (keys of :data:`oasmc_gym.bench.metrics.DEFAULT_BANDS`).
    bands: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_BANDS))
    success_tol: float = SUCCESS_TOL
    #: Role (``lqr``, ``smc``, ``paper``, ``corrected``) -> controller entry, for the claims.
    claims: Mapping[str, str] = field(default_factory=dict)
    #: Warnings found at load time (e.g. a gain that cannot dominate the disturbance).
    warnings: tuple[str, ...] = ()
    #: Learned entry -> the entries of its training seeds (``ppo`` -> ``ppo:seed0``, ...), from
    #: ``training_seeds``; those entries are appended to ``controllers``.
    seed_groups: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    #: ``{reference, cost_ratio, max_falls}`` (``agent_targets``), or empty.
    agent_targets: Mapping[str, Any] = field(default_factory=dict)

    @property
    def seed_entries(self) -> frozenset[str]:
        """The entries added for training seeds (not listed in the suite file)."""
        return frozenset(e for entries in self.seed_groups.values() for e in entries)

    @property
    def base_name(self) -> str:
        """The scenario's name without its sweep point."""
        return self.name.split("[", 1)[0]

    @property
    def steps(self) -> int:
        """Control steps per episode."""
        return max(1, round(self.horizon / self.dt))

    def controller_kind(self, entry: str) -> str:
        """``"oasmc:paper"`` -> ``"oasmc"``."""
        return entry.split(":", 1)[0]

    def make_env(self, seed: int | None = None, *, true_plant: bool = False) -> gym.Env:
        """The scenario's env (time limit = horizon); ``true_plant`` applies ``true_kwargs``."""
        kwargs = dict(copy.deepcopy(dict(self.env_kwargs)))
        if true_plant:
            kwargs.update(copy.deepcopy(dict(self.true_kwargs)))
        if self.disturbance_phase == "random" and seed is not None:
            kwargs["disturbance"] = _random_phases(kwargs.get("disturbance", _default_disturbance(self.env)), seed)
        return gym.make(
            self.env,
            dt=self.dt,
            substeps=self.substeps,
            max_episode_steps=self.steps,
            horizon_steps=self.steps,
            **kwargs,
        )


@dataclass(frozen=True)
class Suite:
    """A named list of scenarios."""

    name: str
    description: str
    scenarios: tuple[Scenario, ...]
    source: str


def _default_disturbance(env_id: str) -> dict[str, Any]:
    from oasmc_gym.envs.cartpole import _DEFAULT_DISTURBANCE as cart
    from oasmc_gym.envs.pendulum import _DEFAULT_DISTURBANCE as pend

    return dict(pend if env_id == "OasmcPendulum-v0" else cart)


def _random_phases(dist: Any, seed: int) -> Any:
    """Each sine term gets a phase drawn uniformly from [0, 2π) by a generator seeded with ``seed``."""
    import numpy as np

    rng = np.random.default_rng([seed, 20260])
    terms = [dist] if isinstance(dist, Mapping) else list(dist or [])
    out = []
    for term in terms:
        term = dict(term)
        if term.get("kind") == "sine":
            term["phase"] = float(rng.uniform(0.0, 2.0 * np.pi))
        out.append(term)
    return out


def _fail(source: str, where: str, message: str) -> ScenarioError:
    return ScenarioError(f"{source}: {where}: {message}")


#: Largest magnitude of a number in a suite file (larger values overflow the episode arithmetic).
MAX_NUMBER = 1e12
#: Largest number of control steps per episode, and of physics steps (control steps × substeps).
MAX_STEPS = 10_000_000
MAX_PHYSICS_STEPS = 100_000_000
#: Largest seed (seeds are passed on as unsigned 64-bit integers; 2**63 - 1 keeps them signed-safe too).
MAX_SEED = 2**63 - 1
#: Scenario names and controller labels: letters, digits and ``_ - . + ~ @``, plus spaces and
#: ``= , * ( )`` inside; never a path separator, the cell-key separator ``|``, a bracket (``[`` starts
#: the sweep label) or a control character. At most 100 characters.
_NAME_RE = re.compile(r"[A-Za-z0-9_.+~@-][A-Za-z0-9_.+~@ =,*()-]{0,99}")


def _number(source: str, where: str, v: Any, *, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _fail(source, where, f"must be a number, got {type(v).__name__} {v!r}")
    if not (math.isfinite(v) and abs(v) <= MAX_NUMBER):
        raise _fail(source, where, f"must be a finite number with |value| <= {MAX_NUMBER:g}, got {v!r}")
    if positive and not v > 0:
        raise _fail(source, where, f"must be > 0, got {v!r}")
    return float(v)


def _check_name(source: str, where: str, name: Any, what: str) -> None:
    """Names end up in cell keys, file names and Markdown tables: refuse anything that could break them."""
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name) or name != name.strip():
        raise _fail(
            source,
            where,
            f"{what} {name!r} is not allowed: use 1 to 100 letters, digits and _ - . + ~ @ "
            "(spaces and = , * ( ) inside), no '|', '/', '\\', ':', brackets or control characters",
        )


#: Most seeds a range ``{ start, count }`` may give (one episode each).
MAX_SEED_COUNT = 100_000


def _check_seeds(source: str, where: str, seeds: Any) -> tuple[int, ...]:
    """A non-empty list of distinct integers in [0, MAX_SEED] (a repeated seed would repeat a cell),
    or the range ``{ start = s, count = n }``: the seeds s, s + 1, ..., s + n - 1."""
    if isinstance(seeds, dict):
        if set(seeds) != {"start", "count"}:
            raise _fail(source, where, f"a seed range needs exactly the keys 'start' and 'count', got {sorted(seeds)}")
        start, count = seeds["start"], seeds["count"]
        if isinstance(start, bool) or not isinstance(start, int) or not 0 <= start <= MAX_SEED:
            raise _fail(source, f"{where}.start", f"must be an integer in [0, 2**63 - 1], got {start!r}")
        if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= MAX_SEED_COUNT:
            raise _fail(source, f"{where}.count", f"must be an integer in [1, {MAX_SEED_COUNT}], got {count!r}")
        if start + count - 1 > MAX_SEED:
            raise _fail(source, where, f"ends at {start + count - 1}, past the largest seed 2**63 - 1")
        return tuple(range(start, start + count))
    if (
        not isinstance(seeds, list)
        or not seeds
        or any(isinstance(s, bool) or not isinstance(s, int) or not 0 <= s <= MAX_SEED for s in seeds)
    ):
        raise _fail(
            source,
            where,
            f"must be a non-empty list of integers in [0, 2**63 - 1] or {{ start, count }}, got {seeds!r}",
        )
    dup = sorted(s for s, c in Counter(seeds).items() if c > 1)
    if dup:
        raise _fail(source, where, f"repeats the seed(s) {dup}: every seed must be distinct")
    return tuple(seeds)


def _check_budget(source: str, where: str, sc: Scenario) -> None:
    """Episode length within bounds (after any sweep): ``horizon / dt`` control steps, ``× substeps`` physics steps."""
    ratio = sc.horizon / sc.dt
    if not ratio <= MAX_STEPS:
        raise _fail(
            source,
            f"{where}.horizon",
            f"horizon / dt = {sc.horizon:g} / {sc.dt:g} = {ratio:.3g} control "
            f"steps; allowed: at most {MAX_STEPS:,} (shorten the horizon or raise dt)",
        )
    if sc.steps * sc.substeps > MAX_PHYSICS_STEPS:
        raise _fail(
            source,
            f"{where}.substeps",
            f"{sc.steps:,} control steps × {sc.substeps} substeps exceeds "
            f"{MAX_PHYSICS_STEPS:,} physics steps per episode",
        )


def _numbers(source: str, where: str, v: Any) -> tuple[float, ...]:
    if not isinstance(v, list) or not v:
        raise _fail(source, where, f"must be a non-empty list of numbers, got {v!r}")
    return tuple(_number(source, f"{where}[{i}]", x) for i, x in enumerate(v))


def _extended(source: str, idx: int, raw: Any, earlier: Mapping[str, Mapping[str, Any]]) -> Any:
    """``raw`` with ``extends = "<name>"`` resolved: the earlier scenario's keys (its own
    ``extends`` resolved already), each replaced whole by this table's where it sets it.
    ``name`` and ``description`` are never taken over."""
    if not isinstance(raw, Mapping) or "extends" not in raw:
        return raw
    where = f"scenario[{idx}].extends"
    base = raw["extends"]
    if not isinstance(base, str) or base not in earlier:
        known = ", ".join(repr(n) for n in earlier) or "none"
        raise _fail(source, where, f"must name an earlier scenario (defined above it: {known}), got {base!r}")
    inherited = {k: copy.deepcopy(v) for k, v in earlier[base].items() if k not in ("name", "description")}
    return {**inherited, **{k: v for k, v in raw.items() if k != "extends"}}


def _parse_scenario(source: str, idx: int, raw: Mapping[str, Any]) -> list[Scenario]:
    where = f"scenario[{idx}]"
    if not isinstance(raw, Mapping):
        raise _fail(source, where, "must be a table")
    unknown = sorted(set(raw) - set(SCENARIO_KEYS))
    if unknown:
        raise _fail(source, f"{where}.{unknown[0]}", f"unknown key; allowed keys: {', '.join(SCENARIO_KEYS)}")
    for key in ("name", "env", "controllers"):
        if key not in raw:
            raise _fail(source, f"{where}.{key}", "is required")
    name = raw["name"]
    if not isinstance(name, str) or not name:
        raise _fail(source, f"{where}.name", "must be a non-empty string")
    _check_name(source, f"{where}.name", name, "the name")
    where = f"scenario {name!r}"
    env = raw["env"]
    if env not in ENV_IDS:
        raise _fail(source, f"{where}.env", f"unknown env {env!r}; allowed: {', '.join(ENV_IDS)}")
    dim = 2 if env == "OasmcPendulum-v0" else 4
    dt = _number(source, f"{where}.dt", raw.get("dt", 0.01), positive=True)
    # Default: physics at (at least) 1 kHz, whatever the control period.
    substeps = raw.get("substeps", max(1, round(dt / 0.001)))
    if isinstance(substeps, bool) or not isinstance(substeps, int) or not 1 <= substeps <= MAX_PHYSICS_STEPS:
        raise _fail(source, f"{where}.substeps", f"must be an integer in [1, {MAX_PHYSICS_STEPS:,}], got {substeps!r}")
    horizon = _number(source, f"{where}.horizon", raw.get("horizon", 10.0), positive=True)
    seeds = _check_seeds(source, f"{where}.seeds", raw.get("seeds", [0]))
    ctrls = raw["controllers"]
    allowed = [*CONTROLLERS, *LEARNED_KINDS]
    if not isinstance(ctrls, list) or not ctrls or not all(isinstance(c, str) for c in ctrls):
        raise _fail(source, f"{where}.controllers", f"must be a non-empty list of strings from {allowed}")
    for c in ctrls:
        if c.split(":", 1)[0] not in allowed:
            raise _fail(
                source,
                f"{where}.controllers",
                f"unknown controller {c!r}; allowed: {', '.join(allowed)} (optionally with a ':variant' label)",
            )
    for c in ctrls:
        if ":" in c:
            _check_name(source, f"{where}.controllers", c.split(":", 1)[1], f"the variant label of {c!r}")
    if len(set(ctrls)) != len(ctrls):
        raise _fail(source, f"{where}.controllers", "lists a controller twice; label variants, e.g. 'oasmc:paper'")
    env_kwargs = raw.get("env_kwargs", {})
    if not isinstance(env_kwargs, Mapping):
        raise _fail(source, f"{where}.env_kwargs", "must be a table")
    for bad in ("dt", "substeps", "max_episode_steps", "horizon_steps"):
        if bad in env_kwargs:
            raise _fail(source, f"{where}.env_kwargs.{bad}", "is set by the scenario itself (dt, substeps, horizon)")
    params = raw.get("params", {})
    if not isinstance(params, Mapping) or not all(isinstance(v, Mapping) for v in params.values()):
        raise _fail(source, f"{where}.params", "must be a table of tables, e.g. [scenario.params.oasmc]")
    for k in params:
        if k not in ctrls:
            raise _fail(source, f"{where}.params.{k}", f"names no controller of this scenario ({', '.join(ctrls)})")
    state = low = high = None
    if "state" in raw:
        state = _numbers(source, f"{where}.state", raw["state"])
        if len(state) != dim:
            raise _fail(source, f"{where}.state", f"must have {dim} numbers for {env}, got {len(state)}")
        if "low" in raw or "high" in raw:
            raise _fail(source, f"{where}.state", "give either state or low/high, not both")
    for key in ("low", "high"):
        if key in raw:
            v = _numbers(source, f"{where}.{key}", raw[key])
            if len(v) != dim:
                raise _fail(source, f"{where}.{key}", f"must have {dim} numbers for {env}, got {len(v)}")
            if key == "low":
                low = v
            else:
                high = v
    true_kwargs = raw.get("true_kwargs", {})
    if not isinstance(true_kwargs, Mapping):
        raise _fail(source, f"{where}.true_kwargs", "must be a table")
    phase = raw.get("disturbance_phase")
    if phase not in (None, "random"):
        raise _fail(source, f"{where}.disturbance_phase", f"must be 'random', got {phase!r}")
    bands = dict(DEFAULT_BANDS)
    raw_bands = raw.get("bands", {})
    if not isinstance(raw_bands, Mapping):
        raise _fail(source, f"{where}.bands", f"must be a table with keys {', '.join(DEFAULT_BANDS)}")
    for k, v in raw_bands.items():
        if k not in DEFAULT_BANDS:
            raise _fail(source, f"{where}.bands.{k}", f"unknown key; allowed: {', '.join(DEFAULT_BANDS)}")
        bands[k] = _number(source, f"{where}.bands.{k}", v)
        if not 0.0 <= bands[k] < float("inf"):
            raise _fail(source, f"{where}.bands.{k}", f"must be a finite number >= 0, got {v!r}")
    if bands["s_rel"] >= 1.0 or bands["x_rel"] >= 1.0:
        raise _fail(source, f"{where}.bands", "s_rel and x_rel must be < 1 (a fraction of the initial value)")
    tol = _number(source, f"{where}.success_tol", raw.get("success_tol", SUCCESS_TOL))
    if not 0.0 <= tol < float("inf"):
        raise _fail(source, f"{where}.success_tol", f"must be a finite number >= 0, got {tol!r}")
    claims = raw.get("claims", {})
    if not isinstance(claims, Mapping):
        raise _fail(source, f"{where}.claims", f"must be a table with keys {', '.join(CLAIM_ROLES)}")
    for k, v in claims.items():
        if k not in CLAIM_ROLES:
            raise _fail(source, f"{where}.claims.{k}", f"unknown role; allowed: {', '.join(CLAIM_ROLES)}")
        if v not in ctrls:
            raise _fail(source, f"{where}.claims.{k}", f"names no controller of this scenario ({', '.join(ctrls)})")
    seed_groups = _seed_groups(source, where, env, ctrls, params, raw.get("training_seeds", []))
    targets = _agent_targets(source, where, ctrls, raw.get("agent_targets", {}))
    ctrls = [*ctrls, *(e for entries in seed_groups.values() for e in entries if e not in ctrls)]
    base = Scenario(
        name=name,
        env=env,
        dt=dt,
        substeps=substeps,
        horizon=horizon,
        seeds=tuple(seeds),
        seed_groups=seed_groups,
        agent_targets=targets,
        controllers=tuple(ctrls),
        env_kwargs=dict(env_kwargs),
        params={k: dict(v) for k, v in params.items()},
        state=state,
        low=low,
        high=high,
        description=str(raw.get("description", "")),
        disturbance_phase=phase,
        true_kwargs=dict(true_kwargs),
        source=source,
        bands=bands,
        success_tol=tol,
        claims=dict(claims),
    )
    if low is not None or high is not None:
        base_kwargs = dict(base.env_kwargs)
        if low is not None:
            base_kwargs["init_low"] = list(low)
        if high is not None:
            base_kwargs["init_high"] = list(high)
        base = _replace(base, env_kwargs=base_kwargs)
    sweep = raw.get("sweep")
    out = [base] if sweep is None else _expand_sweep(source, where, base, sweep)
    for sc in out:
        _check_budget(source, where, sc)
    return [_replace(sc, warnings=_check_env(source, where, sc)) for sc in out]


def _seed_groups(
    source: str, where: str, env: str, ctrls: list[str], params: Mapping[str, Any], raw: Any
) -> dict[str, tuple[str, ...]]:
    """``training_seeds``: every listed learned entry -> the entries of its shipped training seeds."""
    from oasmc_gym.agents import agent_variant, seed_label, shipped_seeds

    key = f"{where}.training_seeds"
    if not isinstance(raw, list) or not all(isinstance(e, str) for e in raw):
        raise _fail(source, key, f"must be a list of learned entries of this scenario, got {raw!r}")
    out: dict[str, tuple[str, ...]] = {}
    for entry in raw:
        kind, _, label = entry.partition(":")
        if entry not in ctrls or kind not in LEARNED_KINDS:
            raise _fail(
                source,
                key,
                f"{entry!r} is not a learned entry of this scenario "
                f"({', '.join(c for c in ctrls if c.split(':', 1)[0] in LEARNED_KINDS) or 'none'})",
            )
        if "path" in params.get(entry, {}):
            raise _fail(
                source,
                key,
                f"{entry!r} runs its own policy file (params.{entry}.path): it has no shipped training seeds",
            )
        variant = agent_variant(kind, env, label or None)
        if label and variant is None:
            raise _fail(source, key, f"{entry!r}: no shipped variant {label!r} of {kind} for {env}")
        seeds = shipped_seeds(kind, env, variant)
        if not seeds:
            raise _fail(
                source,
                key,
                f"{entry!r}: no training seeds ship for {kind} on {env}"
                + (f" (variant {variant!r})" if variant else "")
                + f"; expected files {kind}-{env}{'-' + variant if variant else ''}-seed<k>.npz",
            )
        out[entry] = tuple(f"{kind}:{seed_label(variant, k)}" for k in seeds)
    return out


#: Keys of ``agent_targets``.
TARGET_KEYS = {
    "reference": "a controller entry of the scenario",
    "cost_ratio": "number > 0",
    "max_falls": "integer >= 0 (falls over the scenario's seeds)",
}


def _agent_targets(source: str, where: str, ctrls: list[str], raw: Any) -> dict[str, Any]:
    key = f"{where}.agent_targets"
    if not isinstance(raw, Mapping):
        raise _fail(source, key, 'must be a table {reference = "lqr", cost_ratio = 1.2, max_falls = 0}')
    if not raw:
        return {}
    bad = sorted(set(raw) - set(TARGET_KEYS)) or sorted(set(TARGET_KEYS) - set(raw))
    if bad:
        raise _fail(
            source,
            f"{key}.{bad[0]}",
            "unknown or missing key; required: " + ", ".join(f"{k} ({v})" for k, v in TARGET_KEYS.items()),
        )
    if raw["reference"] not in ctrls:
        raise _fail(source, f"{key}.reference", f"names no controller of this scenario ({', '.join(ctrls)})")
    ratio = _number(source, f"{key}.cost_ratio", raw["cost_ratio"], positive=True)
    falls = raw["max_falls"]
    if isinstance(falls, bool) or not isinstance(falls, int) or falls < 0:
        raise _fail(source, f"{key}.max_falls", f"must be an integer >= 0, got {falls!r}")
    return {"reference": raw["reference"], "cost_ratio": ratio, "max_falls": falls}


def _replace(sc: Scenario, **changes: Any) -> Scenario:
    from dataclasses import replace

    return replace(sc, **changes)


_SWEEP_KEYS = "dt, horizon, substeps, env_kwargs.<name>, true_kwargs.<name>, disturbance.<field>, params.<entry>.<name>"


def _apply(source: str, where: str, sc: Scenario, key: Any, v: Any) -> Scenario:
    """The scenario with one sweep key set to one value."""
    if key in ("dt", "horizon"):
        return _replace(sc, **{key: _number(source, f"{where}.sweep.values", v, positive=True)})
    if key == "substeps":
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_PHYSICS_STEPS:
            raise _fail(
                source, f"{where}.sweep.values", f"substeps must be integers in [1, {MAX_PHYSICS_STEPS:,}], got {v!r}"
            )
        return _replace(sc, substeps=v)
    if isinstance(key, str) and key.startswith("env_kwargs."):
        kw = dict(sc.env_kwargs)
        kw[key.split(".", 1)[1]] = v
        return _replace(sc, env_kwargs=kw)
    if isinstance(key, str) and key.startswith("true_kwargs."):
        kw = dict(sc.true_kwargs)
        kw[key.split(".", 1)[1]] = v
        return _replace(sc, true_kwargs=kw)
    if isinstance(key, str) and key.startswith("disturbance."):
        field_name = key.split(".", 1)[1]
        dist = sc.env_kwargs.get("disturbance", _default_disturbance(sc.env))
        terms = [dict(dist)] if isinstance(dist, Mapping) else [dict(t) for t in dist]
        for t in terms:
            t[field_name] = v
        kw = dict(sc.env_kwargs)
        kw["disturbance"] = terms
        return _replace(sc, env_kwargs=kw)
    if isinstance(key, str) and key.startswith("params.") and key.count(".") >= 2:
        pattern, name = key[len("params.") :].rsplit(".", 1)
        entries = [c for c in sc.controllers if fnmatch.fnmatchcase(c, pattern)]
        if not entries or not name:
            raise _fail(
                source,
                f"{where}.sweep.key",
                f"{key!r} names no controller entry of this scenario ({', '.join(sc.controllers)})",
            )
        params = {k: dict(p) for k, p in sc.params.items()}
        for c in entries:
            params.setdefault(c, {})[name] = v
        return _replace(sc, params=params)
    raise _fail(source, f"{where}.sweep.key", f"unknown sweep key {key!r}; allowed: {_SWEEP_KEYS}")


def _fmt_value(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _expand_sweep(source: str, where: str, base: Scenario, sweep: Any) -> list[Scenario]:
    forms = '{key = "...", values = [...]}, {grid = {"<key>" = [...], ...}} or {settings = [{"<key>" = ...}, ...]}'
    if not isinstance(sweep, Mapping) or set(sweep) not in (
        {"key", "values"},
        {"grid"},
        {"settings"},
        {"grid", "settings"},
    ):
        raise _fail(source, f"{where}.sweep", f"must be a table {forms} (grid and settings may be combined)")
    points: list[list[tuple[str, Any]]] = []
    if "key" in sweep:
        key, values = sweep["key"], sweep["values"]
        if not isinstance(values, list) or not values:
            raise _fail(source, f"{where}.sweep.values", "must be a non-empty list")
        points = [[(key, v)] for v in values]
    if "grid" in sweep:
        grid = sweep["grid"]
        if not isinstance(grid, Mapping) or not grid:
            raise _fail(source, f"{where}.sweep.grid", "must be a non-empty table of key = [values]")
        for k, vs in grid.items():
            if not isinstance(vs, list) or not vs:
                raise _fail(source, f"{where}.sweep.grid.{k}", "must be a non-empty list of values")
        points += [list(zip(grid, combo, strict=True)) for combo in itertools.product(*grid.values())]
    if "settings" in sweep:
        settings = sweep["settings"]
        if not isinstance(settings, list) or not settings or not all(isinstance(s, Mapping) and s for s in settings):
            raise _fail(source, f"{where}.sweep.settings", "must be a non-empty list of non-empty tables")
        points += [list(s.items()) for s in settings]
    out = []
    labels = set()
    for pt in points:
        sc = base
        for key, v in pt:
            sc = _apply(source, where, sc, key, v)
        if "key" in sweep:
            key, label = pt[0][0], f"{pt[0][0]}={pt[0][1]}"
            point: tuple[str, Any] = (key, pt[0][1])
        else:
            label = ", ".join(f"{_short(k)}={_fmt_value(v)}" for k, v in pt)
            point = ("setting", label)
        if label in labels:
            raise _fail(source, f"{where}.sweep", f"repeats the setting {label!r}")
        labels.add(label)
        out.append(_replace(sc, name=f"{base.name}[{label}]", sweep_point=point))
    return out


def _short(key: str) -> str:
    """``params.oasmc*.psi1`` -> ``psi1`` (labels of grid and settings points)."""
    return key.rsplit(".", 1)[1] if key.startswith("params.") else key


def disturbance_bound(spec: Any) -> float | None:
    """An upper bound of |d(t)| from a disturbance spec (the sum over its terms; a random
    sine's largest amplitude), or None when a term is noise (white noise, Ornstein–Uhlenbeck)
    and has no bound."""
    terms = [spec] if isinstance(spec, Mapping) else list(spec or [])
    total = 0.0
    for term in terms:
        kind = term.get("kind")
        if kind == "sine":
            total += abs(float(term.get("amplitude", 1.0))) + abs(float(term.get("offset", 0.0)))
        elif kind == "constant":
            total += abs(float(term.get("value", 0.0)))
        elif kind in ("step", "impulse"):
            total += abs(float(term.get("amplitude", 0.0)))
        elif kind == "random_sine":
            total += max(abs(float(term.get("amplitude_low", 0.0))), abs(float(term.get("amplitude_high", 0.0))))
        else:
            return None
    return total


def gain_check(ctrl: Any, dist_bound: float | None) -> tuple[float, float, str | None]:
    """``(γ_d·max|d|, largest gain the law can use, warning or None)`` for one built controller.

    The sliding dynamics are ṡ = −k1·sw(s) + γ_d·d (docs/theory.md), so reaching
    needs k1 > γ_d·max|d|. The largest usable gain is k1 for SMC and OSMC,
    k1_max for corrected OASMC (k1 is projected onto [k1_min, k1_max]) and
    unbounded for paper-mode OASMC (eq. 41 has no bound).
    """
    core = ctrl._core
    p = core.params
    kind = p.get("kind")
    if kind not in ("smc", "osmc", "oasmc") or dist_bound is None:
        return math.nan, math.nan, None
    bound = float(core.disturbance_gain) * dist_bound
    if kind == "oasmc":
        gain = math.inf if p.get("mode") == "paper" else float(p["k1_max"])
        what = "k1_max"
    else:
        gain = float(p["k1"])
        what = "k1"
    warning = None
    if gain <= bound:
        gd = float(core.disturbance_gain)
        warning = (
            f"{what} = {gain:g} is not above the disturbance bound γ_d·max|d| = {gd:.4g}"
            f" × {dist_bound:g} = {bound:.3g}: the sliding gain cannot dominate the disturbance, "
            "so reaching s = 0 is not guaranteed"
        )
    return bound, gain, warning


def _check_env(source: str, where: str, sc: Scenario) -> tuple[str, ...]:
    """Build the env and every controller once, so bad values fail at load time, naming the key.

    Returns the scenario's warnings (a controller gain that cannot dominate the
    scenario's disturbance bound)."""
    from oasmc_gym.control import CONTROLLERS as ctrl_classes
    from oasmc_gym.control import LearnedPolicy

    try:
        env = sc.make_env(sc.seeds[0])
    except (TypeError, ValueError, OverflowError) as exc:
        raise _fail(source, f"{where}.env_kwargs", str(exc)) from None
    if sc.true_kwargs:
        try:
            sc.make_env(sc.seeds[0], true_plant=True).close()
        except (TypeError, ValueError, OverflowError) as exc:
            raise _fail(source, f"{where}.true_kwargs", str(exc)) from None
    base: Any = env.unwrapped
    dist = disturbance_bound(base.disturbance)
    warnings = []
    for entry in sc.controllers:
        kind = sc.controller_kind(entry)
        if kind in LEARNED_KINDS:
            params = dict(sc.params.get(entry, {}))
            extra = sorted(set(params) - {"path"})
            if extra:
                raise _fail(source, f"{where}.params.{entry}.{extra[0]}", f"unknown key; {kind} takes only 'path'")
            key = f"{where}.params.{entry}.path" if "path" in params else f"{where}.controllers"
            try:
                from oasmc_gym.agents import agent_variant

                label = entry.split(":", 1)[1] if ":" in entry else None
                variant = None if "path" in params else agent_variant(kind, sc.env, label)
                LearnedPolicy.from_env(env, params.get("path"), algorithm=kind, variant=variant)
            except (TypeError, ValueError) as exc:
                raise _fail(source, key, f"{entry}: {exc}") from None
            continue
        try:
            ctrl = ctrl_classes[kind].from_env(env, **dict(sc.params.get(entry, {})))
        except (TypeError, ValueError, OverflowError) as exc:
            raise _fail(source, f"{where}.params.{entry}", str(exc)) from None
        _, _, warning = gain_check(ctrl, dist)
        if warning:
            warnings.append(f"{sc.name}: {entry}: {warning}")
    env.close()
    return tuple(warnings)


def load_suite(path: str | Path) -> Suite:
    """Load and validate a suite file (a path, or the name of a built-in suite)."""
    p = Path(path)
    if not p.exists() and not p.suffix:
        builtin = builtin_suites()
        if str(path) in builtin:
            p = builtin[str(path)]
        else:
            raise ScenarioError(f"{path}: no such file, and not a built-in suite ({', '.join(sorted(builtin))})")
    source = str(p)
    try:
        data = tomllib.loads(p.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            f"{source}: not UTF-8 text: byte {exc.start} is {exc.object[exc.start : exc.start + 1]!r} "
            f"({exc.reason}); save the file as UTF-8"
        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ScenarioError(f"{source}: cannot be read: {exc}") from None
    unknown = sorted(set(data) - {"suite", "scenario"})
    if unknown:
        raise _fail(source, unknown[0], "unknown top-level key; allowed: [suite], [[scenario]]")
    suite = data.get("suite", {})
    if not isinstance(suite, Mapping):
        raise _fail(source, "suite", "must be a table")
    bad = sorted(set(suite) - set(SUITE_KEYS))
    if bad:
        raise _fail(source, f"suite.{bad[0]}", f"unknown key; allowed: {', '.join(SUITE_KEYS)}")
    raw_scenarios = data.get("scenario", [])
    if not isinstance(raw_scenarios, list) or not raw_scenarios:
        raise _fail(source, "scenario", "at least one [[scenario]] table is required")
    scenarios: list[Scenario] = []
    resolved: dict[str, Mapping[str, Any]] = {}  # each scenario's table, its `extends` resolved
    for i, raw in enumerate(raw_scenarios):
        raw = _extended(source, i, raw, resolved)
        scenarios.extend(_parse_scenario(source, i, raw))
        resolved.setdefault(str(raw["name"]), raw)
    suite_name = suite.get("name", p.stem)
    _check_name(source, "suite.name", suite_name, "the suite name")
    names = [s.name for s in scenarios]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise _fail(source, "scenario.name", f"names must be unique, repeated: {sorted(dup)}")
    return Suite(
        name=suite_name, description=str(suite.get("description", "")), scenarios=tuple(scenarios), source=source
    )


def builtin_suites() -> dict[str, Path]:
    """The suites shipped inside the package, by name."""
    root = resources.files("oasmc_gym.bench") / "suites"
    return {Path(str(f)).stem: Path(str(f)) for f in root.iterdir() if str(f).endswith(".toml")}
