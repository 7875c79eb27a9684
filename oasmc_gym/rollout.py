"""Closed-loop episodes of a Rust controller, run entirely in Rust."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from oasmc_gym._core import LIMITS
from oasmc_gym.control import Controller, _oasmc_env

__all__ = ["Trajectory", "rollout", "time_limit", "MAX_ROLLOUT_STEPS"]

#: The most steps of one rollout (its arrays are allocated up front).
MAX_ROLLOUT_STEPS: int = LIMITS["MAX_ROLLOUT_STEPS"]


@dataclass(frozen=True)
class Trajectory:
    """One closed-loop episode. Arrays over steps have length ``steps``; ``t``
    and ``x`` have ``steps + 1`` entries (the initial state first).

    ``x`` is the true state. ``s`` is the sliding variable the controller
    computed from its observation (so it includes measurement noise, and the
    float32 rounding of observations); ``s_true`` is the same surface at the
    true state, before each step: the one to measure reaching on.
    """

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    action: NDArray[np.float32]
    u: NDArray[np.float64]
    d: NDArray[np.float64]
    reward: NDArray[np.float64]
    s: NDArray[np.float64]
    s_true: NDArray[np.float64]
    u_eq: NDArray[np.float64]
    u_sw: NDArray[np.float64]
    u_lqr: NDArray[np.float64]
    u_cmd: NDArray[np.float64]
    k1: NDArray[np.float64]
    phi: NDArray[np.float64]
    steps: int
    terminated: bool
    truncated: bool
    diverged: bool

    def as_dict(self) -> dict[str, Any]:
        """The fields as a plain dict."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def time_limit(env: gym.Env) -> int:
    """The episode's step limit: the TimeLimit wrapper's, else the spec's, else the env class default."""
    e: Any = env
    while isinstance(e, gym.Wrapper):
        if isinstance(e, gym.wrappers.TimeLimit):
            return int(e._max_episode_steps)
        e = e.env
    spec = getattr(env, "spec", None)
    if spec is not None and spec.max_episode_steps is not None:
        return int(spec.max_episode_steps)
    return int(_oasmc_env(env).default_max_episode_steps)


def rollout(
    env: gym.Env,
    controller: Controller,
    steps: int | None = None,
    state: ArrayLike | None = None,
    *,
    seed: int | None = None,
) -> Trajectory:
    """Run ``controller`` on ``env`` for one episode, in Rust.

    Resets ``env`` (``env.reset(seed=seed, options={"state": state})``; a random
    initial state from the env's distribution when ``state`` is None) and the
    controller, then steps the env's core until it terminates or ``steps``
    steps have passed (``None``: the env's time limit, see :func:`time_limit`;
    at most ``MAX_ROLLOUT_STEPS`` = 10⁷). A controller law or surface that is
    not finite at a (finite, accepted) state raises a ValueError naming the
    state, at the start state before anything runs; a law that is not finite
    at a later step raises a ValueError naming the step (``the observation at
    rollout step k``), the observation and u, where a ``predict`` loop raises
    (the env is left after step k − 1: it is never stepped with action 0).
    The trajectory equals stepping ``env`` from Python with
    ``controller.predict``, to the last bit. Wrappers are reset but not
    stepped (the core is driven directly).
    """
    core_env = _oasmc_env(env)
    if not isinstance(controller, Controller):
        raise TypeError(f"controller must be an oasmc_gym.control controller, got {type(controller).__name__}")
    limit = time_limit(env)
    if steps is None:
        n = limit
    else:
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)):
            raise TypeError(f"steps must be an integer in [1, {MAX_ROLLOUT_STEPS}] or None, got {steps!r}")
        if not 1 <= steps <= MAX_ROLLOUT_STEPS:
            raise ValueError(f"steps = {steps} is invalid: must be an integer in [1, {MAX_ROLLOUT_STEPS}] or None")
        n = int(steps)
    if n > MAX_ROLLOUT_STEPS:  # a time limit beyond what one trajectory holds
        raise ValueError(
            f"steps = None means the env's time limit, {n} steps, more than a rollout holds "
            f"({MAX_ROLLOUT_STEPS}): pass steps"
        )
    options = None if state is None else {"state": state}
    env.reset(seed=seed, options=options)
    controller.reset(1)
    # The surface at the start state: a state so large that it overflows is
    # refused here (ValueError naming the state), not returned as inf.
    controller.surface(core_env.t, core_env.state)
    out = controller._core.rollout(core_env._core, n)
    bad = [k for k in ("s_true", "s", "u_cmd") if not np.isfinite(out[k]).all()]
    if bad:
        k = bad[0]
        i = int(np.flatnonzero(~np.isfinite(out[k]))[0])
        raise ValueError(
            f"the rollout's {k}[{i}] = {out[k][i]} is not finite: the state x[{i}] = {out['x'][i].tolist()} "
            "is too large for this controller"
        )
    truncated = (not out["terminated"]) and out["steps"] >= limit
    return Trajectory(truncated=truncated, **out)
