"""The ``oasmc-gym`` command: a closed-loop demo of the paper's scenarios.

``oasmc-gym`` (or ``oasmc-gym demo``) runs every reference controller, and
the zero-input baseline, on the paper's two scenarios at 1 kHz and prints one
table per plant. The full benchmark (PPO included) builds on this.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence

import numpy as np

import gymnasium as gym

import oasmc_gym
from oasmc_gym.control import CONTROLLERS
from oasmc_gym.rollout import Trajectory, rollout

__all__ = ["main", "SCENARIOS"]

#: The paper's scenarios: (env id, initial state, horizon in s, description).
SCENARIOS = {
    "OasmcPendulum-v0": (oasmc_gym.PAPER_PENDULUM_STATE, 20.0, "pendulum, x(0) = [-1, 1], d = 2 sin t"),
    "OasmcCartPole-v0": (oasmc_gym.PAPER_CARTPOLE_STATE, 30.0, "cart-pole, θ0 = -π/3, x0 = 5 m, d = 0.2 sin t"),
}


def _reaching_time(t: np.ndarray, s: np.ndarray, eps: float) -> float:
    """First time after which |s| <= eps holds to the end (nan if never)."""
    outside = np.flatnonzero(np.abs(s) > eps)
    if outside.size == 0:
        return float(t[0])
    last = outside[-1]
    return float(t[last + 1]) if last + 1 < s.size else math.nan


def _row(name: str, tr: Trajectory, dt: float, wall: float) -> list[str]:
    effort = float(np.sum(tr.u**2) * dt)
    chatter = float(np.sum(np.diff(tr.u) ** 2) / dt) if tr.u.size > 1 else 0.0
    return [
        name,
        "fell" if tr.terminated else "ok",
        f"{np.linalg.norm(tr.x[-1]):.2e}",
        f"{-tr.reward.sum():.2f}",
        f"{effort:.1f}",
        f"{chatter:.3g}",
        f"{np.abs(tr.u).max():.2f}",
        f"{_reaching_time(tr.t[:-1], tr.s, 0.01):.2f}",
        f"{wall * 1e3:.1f}",
    ]


def demo(env_ids: Sequence[str], controllers: Sequence[str], dt: float, out: object = sys.stdout) -> None:
    """Print a table per scenario: each controller's closed loop, run in Rust."""
    header = ["controller", "end", "|x(T)|", "cost J", "∫u²dt", "∫u̇²dt", "max|u|", "t_reach(s)", "ms"]
    for env_id in env_ids:
        state, horizon, text = SCENARIOS[env_id]
        steps = int(round(horizon / dt))
        env = gym.make(env_id, dt=dt, substeps=1, max_episode_steps=steps)
        print(f"\n{env_id}: {text}; {horizon:g} s at {1 / dt:g} Hz, RK4", file=out)
        rows = [header]
        for name in controllers:
            ctrl = CONTROLLERS[name].from_env(env)
            t0 = time.perf_counter()
            tr = rollout(env, ctrl, state=state)
            rows.append(_row(name, tr, dt, time.perf_counter() - t0))
        widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
        for k, r in enumerate(rows):
            print("  ".join(c.rjust(w) for c, w in zip(r, widths)), file=out)
            if k == 0:
                print("  ".join("-" * w for w in widths), file=out)
    print(
        "\ncost J = Σ(xᵀQx + Ru²)dt (plus the fall penalty if it fell); t_reach: first time after which"
        " |s| <= 0.01 holds (nan: never).",
        file=out,
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="oasmc-gym", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command")
    d = sub.add_parser("demo", help="closed-loop demo of the paper's scenarios (the default)")
    for p in (parser, d):
        p.add_argument("--env", choices=[*SCENARIOS, "all"], default="all")
        p.add_argument("--controller", choices=[*CONTROLLERS, "all"], default="all")
        p.add_argument("--dt", type=float, default=1e-3, help="control period in s (default 1e-3)")
    args = parser.parse_args(argv)
    if not (args.dt > 0 and math.isfinite(args.dt)):
        parser.error(f"--dt must be > 0, got {args.dt}")
    envs = list(SCENARIOS) if args.env == "all" else [args.env]
    ctrls = list(CONTROLLERS) if args.controller == "all" else [args.controller]
    demo(envs, ctrls, args.dt)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
