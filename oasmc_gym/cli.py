"""The ``oasmc-gym`` command: the paper's scenarios at a glance, and animations for lectures.

* ``oasmc-gym`` (or ``oasmc-gym table``) runs every reference controller and the
  zero-input baseline on the paper's two scenarios at 1 kHz and prints one table
  per plant (the full benchmark is ``oasmc-bench``).
* ``oasmc-gym demo --env OasmcCartPole-v0 --controller oasmc`` shows the closed
  loop in a window (pygame), or writes it with ``--out demo.gif`` / ``demo.mp4``.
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


def animate(env_id: str, controller: str, out: str | None, seconds: float, fps: int = 30) -> str | None:
    """Run one controller on the paper's scenario and show it (pygame window) or write ``out`` (.gif or .mp4)."""
    state, horizon, _ = SCENARIOS[env_id]
    seconds = horizon if seconds <= 0 else seconds
    dt = 0.01
    mode = "rgb_array" if out else "human"
    env = gym.make(env_id, dt=dt, render_mode=mode, max_episode_steps=int(round(seconds / dt)))
    if mode == "human":
        env.unwrapped.metadata["render_fps"] = fps
    ctrl = CONTROLLERS[controller].from_env(env)
    obs, _ = env.reset(seed=0, options={"state": list(state)})
    every = max(1, round(1.0 / (dt * fps)))
    frames = []
    k = 0
    done = False
    while not done:
        action, _ = ctrl.predict(obs)
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
        if out and k % every == 0:
            frames.append(env.render())
        k += 1
    env.close()
    if not out:
        return None
    if out.endswith(".gif"):
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(out, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    elif out.endswith(".mp4"):
        try:
            from moviepy import ImageSequenceClip
        except ImportError as exc:
            raise SystemExit("writing .mp4 needs moviepy: pip install 'oasmc-gym[render]'") from exc
        ImageSequenceClip(frames, fps=fps).write_videofile(out, logger=None)
    else:
        raise SystemExit(f"--out must end in .gif or .mp4, got {out!r}")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="oasmc-gym", description=__doc__.split("\n\n")[0],
        epilog="Without a command: the table of every controller on the paper's scenarios (see `table`).")
    sub = parser.add_subparsers(dest="command")
    t = sub.add_parser("table", help="every controller on the paper's scenarios, one table per plant (the default)")
    t.add_argument("--env", choices=[*SCENARIOS, "all"], default="all")
    t.add_argument("--controller", choices=[*CONTROLLERS, "all"], default="all")
    t.add_argument("--dt", type=float, default=1e-3, help="control period in s (default 1e-3)")
    d = sub.add_parser("demo", help="animate one controller on the paper's scenario (window, or --out .gif/.mp4)")
    d.add_argument("--env", choices=list(SCENARIOS), default="OasmcCartPole-v0")
    d.add_argument("--controller", choices=list(CONTROLLERS), default="oasmc")
    d.add_argument("--out", default=None, help="write an animation (.gif or .mp4) instead of opening a window")
    d.add_argument("--seconds", type=float, default=0.0, help="length (default: the scenario's horizon)")
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("table", "demo", "-h", "--help"):
        argv = ["table", *argv]
    args = parser.parse_args(argv)
    if args.command == "demo":
        written = animate(args.env, args.controller, args.out, args.seconds)
        if written:
            print(written)
        return 0
    if not (args.dt > 0 and math.isfinite(args.dt)):
        t.error(f"--dt must be > 0, got {args.dt}")
    envs = list(SCENARIOS) if args.env == "all" else [args.env]
    ctrls = list(CONTROLLERS) if args.controller == "all" else [args.controller]
    demo(envs, ctrls, args.dt)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
