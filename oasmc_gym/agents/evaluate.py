"""Seeded evaluation episodes of any policy, in one native batch, without torch.

:func:`evaluate` runs one deterministic episode per seed for anything with a
stable-baselines3-style ``predict(obs, state, episode_start, deterministic)``
on batches: a controller of :mod:`oasmc_gym.control`, an exported MLP policy,
or an SB3 model wrapped with its frozen observation statistics
(:class:`oasmc_gym.agents.train.SB3Policy`). Importing this module imports
neither torch nor stable-baselines3.

>>> import gymnasium as gym, oasmc_gym
>>> from oasmc_gym.control import LQR
>>> from oasmc_gym.agents.evaluate import evaluate, summarize
>>> lqr = LQR.from_env(gym.make("OasmcCartPole-v0"))
>>> summarize(evaluate(lqr, "OasmcCartPole-v0", seeds=range(20_000, 20_020)))["falls"]
0

:func:`validation_score` is the checkpoint-selection score used during
training: the mean cost over a :class:`ValidationSet` (seeded episodes from
start boxes plus exact start states), with the benchmark env's own
remaining-horizon fall penalty, so a fall dominates any balanced episode.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from numpy.typing import ArrayLike

import oasmc_gym  # noqa: F401  (registers the ids)
from oasmc_gym.vector import (
    OasmcCartPoleVectorEnv,
    OasmcPendulumVectorEnv,
    OasmcVectorEnv,
)

__all__ = [
    "ENV_IDS",
    "TEST_SEEDS",
    "EpisodeResult",
    "ValidationSet",
    "env_key",
    "evaluate",
    "summarize",
    "validation_episodes",
    "validation_score",
]

#: The env ids with learned agents.
ENV_IDS: tuple[str, ...] = ("OasmcPendulum-v0", "OasmcCartPole-v0")

#: Reported test episodes: disjoint from training (seeds 0..9999, each run's
#: sub-env ``i`` starting at ``seed·1000 + i``) and validation (10 000..19 999) seeds.
TEST_SEEDS: tuple[int, ...] = tuple(range(20_000, 20_020))

_VECTOR: dict[str, type[OasmcVectorEnv]] = {
    "OasmcPendulum-v0": OasmcPendulumVectorEnv,
    "OasmcCartPole-v0": OasmcCartPoleVectorEnv,
}


def env_key(env_id: str) -> str:
    """``env_id`` without an ``"oasmc_gym:"`` prefix; a ValueError for an unknown id."""
    if not isinstance(env_id, str):
        raise TypeError(f"env id must be a string, got {type(env_id).__name__}")
    key = env_id.split(":", 1)[1] if env_id.startswith("oasmc_gym:") else env_id
    if key not in _VECTOR:
        raise ValueError(f"unknown env id {env_id!r}: expected one of {list(ENV_IDS)}")
    return key


@dataclass(frozen=True)
class EpisodeResult:
    """One deterministic evaluation episode."""

    seed: int | None
    #: Sum of env rewards (fall penalty included).
    episode_return: float
    #: ``-episode_return``: Σ(eᵀQe + Ru²)·dt, plus the fall penalty if the episode terminated.
    cost: float
    steps: int
    terminated: bool
    truncated: bool
    #: Largest |u| applied (physical units).
    max_abs_u: float
    #: The final true state.
    final_state: tuple[float, ...]


def evaluate(
    policy: Any,
    env_id: str,
    seeds: Iterable[int | None],
    env_kwargs: Mapping[str, Any] | None = None,
    *,
    states: ArrayLike | None = None,
    max_episode_steps: int | None = None,
    deterministic: bool = True,
) -> list[EpisodeResult]:
    """Run one episode per seed, all in one native batch, and return per-episode results.

    Sub-env ``i`` is ``gymnasium.make(env_id, **env_kwargs)`` reset with
    ``seed=seeds[i]`` (and ``options={"state": states[i]}`` if given), so the
    episodes equal ``oasmc_gym.rollout(env, ctrl, seed=s)`` for a controller.

    Args:
        policy: anything with SB3's ``predict(obs, state, episode_start,
            deterministic)`` on batches of raw observations: a controller of
            :mod:`oasmc_gym.control` (reset here for the batch), an exported
            MLP policy, an :class:`oasmc_gym.agents.train.SB3Policy`.
        env_id: ``"OasmcPendulum-v0"`` or ``"OasmcCartPole-v0"``.
        seeds: one reset seed per episode.
        env_kwargs: the env's keyword arguments (default: the registered env).
        states: exact initial states, shape (len(seeds), obs_dim), or (obs_dim,) for all.
        max_episode_steps: the time limit (default: the id's).
        deterministic: passed to ``predict``.
    """
    key = env_key(env_id)
    seeds = list(seeds)
    n = len(seeds)
    if n == 0:
        raise ValueError("seeds must not be empty")
    vec = _VECTOR[key](
        n, autoreset_mode=AutoresetMode.SAME_STEP, max_episode_steps=max_episode_steps, **dict(env_kwargs or {})
    )
    try:
        options = None
        if states is not None:
            st = np.asarray(states, dtype=np.float64)
            if st.ndim == 1:
                st = np.broadcast_to(st, (n, st.shape[0]))
            if st.shape != (n, vec.single_observation_space.shape[0]):  # type: ignore[index]
                raise ValueError(
                    f"states must have shape ({vec.single_observation_space.shape[0]},) or "  # type: ignore[index]
                    f"({n}, {vec.single_observation_space.shape[0]}), got {np.shape(states)}"  # type: ignore[index]
                )
            options = {"state": np.ascontiguousarray(st)}
        obs, _ = vec.reset(seed=[None if s is None else int(s) for s in seeds], options=options)
        if hasattr(policy, "reset"):
            try:
                policy.reset(n)
            except TypeError:
                policy.reset()
        returns = np.zeros(n)
        steps = np.zeros(n, dtype=np.int64)
        max_u = np.zeros(n)
        term = np.zeros(n, dtype=bool)
        trunc = np.zeros(n, dtype=bool)
        final = np.zeros((n, vec.single_observation_space.shape[0]))  # type: ignore[index]
        active = np.ones(n, dtype=bool)
        starts = np.ones(n, dtype=bool)
        pstate = None
        while active.any():
            actions, pstate = policy.predict(obs, state=pstate, episode_start=starts, deterministic=deterministic)
            starts[:] = False
            obs, rew, te, tr, info = vec.step(np.asarray(actions, dtype=np.float32).reshape(n, -1))
            returns[active] += rew[active]
            steps[active] += 1
            max_u[active] = np.maximum(max_u[active], np.abs(info["u"][active]))
            done = (te | tr) & active
            if done.any():
                term[done] = te[done]
                trunc[done] = tr[done] & ~te[done]
                src = info.get("final_obs", obs)
                for i in np.flatnonzero(done):
                    final[i] = np.asarray(src[i], dtype=np.float64)
                active &= ~done
        return [
            EpisodeResult(
                seed=None if seeds[i] is None else int(seeds[i]),  # type: ignore[arg-type]
                episode_return=float(returns[i]),
                cost=float(-returns[i]),
                steps=int(steps[i]),
                terminated=bool(term[i]),
                truncated=bool(trunc[i]),
                max_abs_u=float(max_u[i]),
                final_state=tuple(float(v) for v in final[i]),
            )
            for i in range(n)
        ]
    finally:
        vec.close()


def summarize(results: Sequence[EpisodeResult]) -> dict[str, float]:
    """Mean/std/max/median cost, number of falls (terminations) and episodes."""
    if not results:
        raise ValueError("results must not be empty")
    costs = np.array([r.cost for r in results])
    return {
        "mean_cost": float(costs.mean()),
        "std_cost": float(costs.std()),
        "max_cost": float(costs.max()),
        "median_cost": float(np.median(costs)),
        "falls": int(sum(r.terminated for r in results)),
        "n_episodes": len(results),
    }


@dataclass(frozen=True)
class ValidationSet:
    """Held-out episodes for checkpoint selection (a hyperparameter file's ``eval`` table).

    Attributes:
        env_kwargs: keyword arguments of the validation env (the registered env's
            defaults otherwise, its remaining-horizon fall penalty included).
        boxes: ``{name: (low, high, n_episodes)}``: seeded episodes whose start
            is drawn uniformly from the box; box ``k`` uses the seeds
            ``seed_start + 1000·k ..``.
        states: ``{name: state}``: one episode from each exact start state.
        seed_start: the first validation seed (disjoint from training and test seeds).
    """

    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    boxes: Mapping[str, tuple[Sequence[float], Sequence[float], int]] = field(default_factory=dict)
    states: Mapping[str, Sequence[float]] = field(default_factory=dict)
    seed_start: int = 10_000

    @classmethod
    def from_table(cls, table: Mapping[str, Any]) -> ValidationSet:
        """From a hyperparameter file's ``eval`` table (``env_kwargs``, ``boxes``, ``states``, ``seed_start``)."""
        boxes = {}
        for name, b in dict(table.get("boxes", {})).items():
            boxes[name] = (list(map(float, b["low"])), list(map(float, b["high"])), int(b["n_episodes"]))
        states = {name: list(map(float, s)) for name, s in dict(table.get("states", {})).items()}
        if not boxes and not states:
            raise ValueError("the eval table needs at least one box or state")
        return cls(dict(table.get("env_kwargs", {})), boxes, states, int(table.get("seed_start", 10_000)))


def _box_starts(
    env_id: str, env_kwargs: Mapping[str, Any], low: Sequence[float], high: Sequence[float], seeds: Sequence[int]
) -> np.ndarray:
    """The initial states that ``reset(seed=s)`` draws from the box ``[low, high]``."""
    vec = _VECTOR[env_key(env_id)](
        len(seeds),
        autoreset_mode=AutoresetMode.SAME_STEP,
        **{**dict(env_kwargs), "init_low": list(low), "init_high": list(high)},
    )
    try:
        vec.reset(seed=[int(s) for s in seeds])
        return np.asarray(vec.states, dtype=np.float64).copy()
    finally:
        vec.close()


def validation_episodes(env_id: str, vset: ValidationSet) -> tuple[list[int], np.ndarray, list[str]]:
    """``(seeds, initial states, group names)`` of every validation episode, so that
    the whole set runs as one native batch."""
    seeds: list[int] = []
    states: list[np.ndarray] = []
    names: list[str] = []
    for k, (name, (low, high, n)) in enumerate(vset.boxes.items()):
        sd = list(range(vset.seed_start + 1000 * k, vset.seed_start + 1000 * k + n))
        states += list(_box_starts(env_id, vset.env_kwargs, low, high, sd))
        seeds += sd
        names += [name] * n
    for j, (name, state) in enumerate(vset.states.items()):
        seeds.append(vset.seed_start + 999 - j)
        states.append(np.asarray(state, dtype=np.float64))
        names.append(name)
    return seeds, np.array(states), names


def validation_score(
    policy: Any, env_id: str, vset: ValidationSet, episodes: tuple[list[int], np.ndarray, list[str]] | None = None
) -> dict[str, Any]:
    """The validation row of a policy: ``mean_cost`` over every episode of ``vset``
    (the selection score), ``falls``, ``n_episodes``, and per box / state
    ``<name>_cost`` (mean) and ``<name>_falls``. ``episodes`` is
    :func:`validation_episodes` (computed here if not given)."""
    seeds, states, names = episodes if episodes is not None else validation_episodes(env_id, vset)
    res = evaluate(policy, env_id, seeds, dict(vset.env_kwargs), states=states)
    costs = np.array([r.cost for r in res])
    fell = np.array([r.terminated for r in res])
    row: dict[str, Any] = {"mean_cost": float(costs.mean()), "falls": int(fell.sum()), "n_episodes": len(res)}
    labels = np.array(names)
    for name in dict.fromkeys(names):
        sel = labels == name
        row[f"{name}_cost"] = float(costs[sel].mean())
        row[f"{name}_falls"] = int(fell[sel].sum())
    return row
