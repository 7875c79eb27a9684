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
    seeds = [0]                # one episode per seed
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
mismatch: ``key = "true_kwargs.m"``; the controllers keep the nominal model) or
a disturbance field (``key = "disturbance.amplitude"``).
"""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import gymnasium as gym

from oasmc_gym.agents import ALGORITHMS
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
    "horizon": "number > 0 (s)",
    "seeds": "list of integers >= 0",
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
}
ENV_IDS = ("OasmcPendulum-v0", "OasmcCartPole-v0")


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
        return gym.make(self.env, dt=self.dt, substeps=self.substeps, max_episode_steps=self.steps,
                        horizon_steps=self.steps, **kwargs)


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


def _number(source: str, where: str, v: Any, *, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _fail(source, where, f"must be a number, got {type(v).__name__} {v!r}")
    if positive and not v > 0:
        raise _fail(source, where, f"must be > 0, got {v!r}")
    return float(v)


def _numbers(source: str, where: str, v: Any) -> tuple[float, ...]:
    if not isinstance(v, list) or not v:
        raise _fail(source, where, f"must be a non-empty list of numbers, got {v!r}")
    return tuple(_number(source, f"{where}[{i}]", x) for i, x in enumerate(v))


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
    where = f"scenario {name!r}"
    env = raw["env"]
    if env not in ENV_IDS:
        raise _fail(source, f"{where}.env", f"unknown env {env!r}; allowed: {', '.join(ENV_IDS)}")
    dim = 2 if env == "OasmcPendulum-v0" else 4
    dt = _number(source, f"{where}.dt", raw.get("dt", 0.01), positive=True)
    # Default: physics at (at least) 1 kHz, whatever the control period.
    substeps = raw.get("substeps", max(1, round(dt / 0.001)))
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise _fail(source, f"{where}.substeps", f"must be an integer >= 1, got {substeps!r}")
    horizon = _number(source, f"{where}.horizon", raw.get("horizon", 10.0), positive=True)
    seeds = raw.get("seeds", [0])
    if (not isinstance(seeds, list) or not seeds
            or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds)):
        raise _fail(source, f"{where}.seeds", f"must be a non-empty list of integers >= 0, got {seeds!r}")
    ctrls = raw["controllers"]
    allowed = [*CONTROLLERS, *ALGORITHMS]
    if not isinstance(ctrls, list) or not ctrls or not all(isinstance(c, str) for c in ctrls):
        raise _fail(source, f"{where}.controllers", f"must be a non-empty list of strings from {allowed}")
    for c in ctrls:
        if c.split(":", 1)[0] not in allowed:
            raise _fail(source, f"{where}.controllers", f"unknown controller {c!r}; allowed: {', '.join(allowed)}"
                        " (optionally with a ':variant' label)")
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
    base = Scenario(
        name=name, env=env, dt=dt, substeps=substeps, horizon=horizon, seeds=tuple(seeds),
        controllers=tuple(ctrls), env_kwargs=dict(env_kwargs), params={k: dict(v) for k, v in params.items()},
        state=state, low=low, high=high, description=str(raw.get("description", "")),
        disturbance_phase=phase, true_kwargs=dict(true_kwargs), source=source,
    )
    if low is not None or high is not None:
        base_kwargs = dict(base.env_kwargs)
        if low is not None:
            base_kwargs["init_low"] = list(low)
        if high is not None:
            base_kwargs["init_high"] = list(high)
        base = _replace(base, env_kwargs=base_kwargs)
    sweep = raw.get("sweep")
    if sweep is None:
        out = [base]
    else:
        out = _expand_sweep(source, where, base, sweep)
    for sc in out:
        _check_env(source, where, sc)
    return out


def _replace(sc: Scenario, **changes: Any) -> Scenario:
    from dataclasses import replace

    return replace(sc, **changes)


def _expand_sweep(source: str, where: str, base: Scenario, sweep: Any) -> list[Scenario]:
    if not isinstance(sweep, Mapping) or set(sweep) != {"key", "values"}:
        raise _fail(source, f"{where}.sweep", "must be a table {key = \"...\", values = [...]}")
    key, values = sweep["key"], sweep["values"]
    if not isinstance(values, list) or not values:
        raise _fail(source, f"{where}.sweep.values", "must be a non-empty list")
    out = []
    for v in values:
        point = f"{key}={v}"
        if key in ("dt", "horizon"):
            sc = _replace(base, **{key: _number(source, f"{where}.sweep.values", v, positive=True)})
        elif key == "substeps":
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise _fail(source, f"{where}.sweep.values", f"substeps must be integers >= 1, got {v!r}")
            sc = _replace(base, substeps=v)
        elif isinstance(key, str) and key.startswith("env_kwargs."):
            kw = dict(base.env_kwargs)
            kw[key.split(".", 1)[1]] = v
            sc = _replace(base, env_kwargs=kw)
        elif isinstance(key, str) and key.startswith("true_kwargs."):
            kw = dict(base.true_kwargs)
            kw[key.split(".", 1)[1]] = v
            sc = _replace(base, true_kwargs=kw)
        elif isinstance(key, str) and key.startswith("disturbance."):
            field_name = key.split(".", 1)[1]
            dist = base.env_kwargs.get("disturbance", _default_disturbance(base.env))
            terms = [dict(dist)] if isinstance(dist, Mapping) else [dict(t) for t in dist]
            for t in terms:
                t[field_name] = v
            kw = dict(base.env_kwargs)
            kw["disturbance"] = terms
            sc = _replace(base, env_kwargs=kw)
        else:
            raise _fail(source, f"{where}.sweep.key",
                        f"unknown sweep key {key!r}; allowed: dt, horizon, substeps, env_kwargs.<name>, "
                        "true_kwargs.<name>, disturbance.<field>")
        out.append(_replace(sc, name=f"{base.name}[{point}]", sweep_point=(key, v)))
    return out


def _check_env(source: str, where: str, sc: Scenario) -> None:
    """Build the env and every controller once, so bad values fail at load time, naming the key."""
    from oasmc_gym.control import CONTROLLERS as ctrl_classes
    from oasmc_gym.control import LearnedPolicy

    try:
        env = sc.make_env(sc.seeds[0])
    except (TypeError, ValueError) as exc:
        raise _fail(source, f"{where}.env_kwargs", str(exc)) from None
    if sc.true_kwargs:
        try:
            sc.make_env(sc.seeds[0], true_plant=True).close()
        except (TypeError, ValueError) as exc:
            raise _fail(source, f"{where}.true_kwargs", str(exc)) from None
    for entry in sc.controllers:
        kind = sc.controller_kind(entry)
        if kind in ALGORITHMS:
            params = dict(sc.params.get(entry, {}))
            extra = sorted(set(params) - {"path"})
            if extra:
                raise _fail(source, f"{where}.params.{entry}.{extra[0]}", f"unknown key; {kind} takes only 'path'")
            key = f"{where}.params.{entry}.path" if "path" in params else f"{where}.controllers"
            try:
                LearnedPolicy.from_env(env, params.get("path"), algorithm=kind)
            except (TypeError, ValueError) as exc:
                raise _fail(source, key, f"{entry}: {exc}") from None
            continue
        try:
            ctrl_classes[kind].from_env(env, **dict(sc.params.get(entry, {})))
        except (TypeError, ValueError) as exc:
            raise _fail(source, f"{where}.params.{entry}", str(exc)) from None
    env.close()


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
        data = tomllib.loads(p.read_text(encoding="utf-8"))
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
    for i, raw in enumerate(raw_scenarios):
        scenarios.extend(_parse_scenario(source, i, raw))
    names = [s.name for s in scenarios]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise _fail(source, "scenario.name", f"names must be unique, repeated: {sorted(dup)}")
    return Suite(name=str(suite.get("name", p.stem)), description=str(suite.get("description", "")),
                 scenarios=tuple(scenarios), source=source)


def builtin_suites() -> dict[str, Path]:
    """The suites shipped inside the package, by name."""
    root = resources.files("oasmc_gym.bench") / "suites"
    return {Path(str(f)).stem: Path(str(f)) for f in root.iterdir() if str(f).endswith(".toml")}
