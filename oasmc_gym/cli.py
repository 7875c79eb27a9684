"""The ``oasmc-gym`` command: the paper's scenarios at a glance, and animations for lectures.

* ``oasmc-gym`` (or ``oasmc-gym table``) runs every reference controller and the
  zero-input baseline on the paper's two scenarios at 1 kHz and prints one table
  per plant: the ``paper`` suite's 1 kHz scenarios, run and measured by the
  benchmark's own code, so its numbers are those of ``oasmc-bench``'s report.
* ``oasmc-gym demo --env OasmcCartPole-v0 --controller oasmc`` shows the closed
  loop in a window (pygame), or writes it with ``--out demo.gif`` / ``demo.mp4``.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from typing import TextIO

import gymnasium as gym
import numpy as np

import oasmc_gym
from oasmc_gym.control import CONTROLLERS

__all__ = ["main", "SCENARIOS", "table_rows"]

#: The paper's scenarios: (env id, initial state, horizon in s, description).
SCENARIOS = {
    "OasmcPendulum-v0": (oasmc_gym.PAPER_PENDULUM_STATE, 20.0, "pendulum, x(0) = [-1, 1], d = 2 sin t"),
    "OasmcCartPole-v0": (oasmc_gym.PAPER_CARTPOLE_STATE, 20.0, "cart-pole, θ0 = -π/3, x0 = 5 m, d = 0.2 sin t"),
}
#: The ``paper`` suite's scenario the table runs for each env (the same settings as ``oasmc-bench``).
TABLE_SCENARIOS = {"OasmcPendulum-v0": "pendulum-1kHz", "OasmcCartPole-v0": "cartpole-1kHz"}
#: The table's columns: (header, row key or None for a computed one).
TABLE_HEADER = ["controller", "end", "ultimate bound", "cost J", "∫u²dt", "∫u̇²dt", "max|u|", "t_reach(s)", "ms"]


def table_rows(env_id: str, controllers: Sequence[str] | None = None, dt: float | None = None) -> list[list[str]]:
    """The table of one env: every controller of the ``paper`` suite's 1 kHz scenario
    (or those of ``controllers``), run by the benchmark's own :func:`run_cell`, with the
    benchmark's metrics and its number formatting; ``dt`` overrides the control period."""
    from dataclasses import replace

    from oasmc_gym.bench.report import fmt, reach_stat
    from oasmc_gym.bench.runner import Cell, run_cell
    from oasmc_gym.bench.scenarios import load_suite

    sc = next(s for s in load_suite("paper").scenarios if s.name == TABLE_SCENARIOS[env_id])
    if dt is not None and dt != sc.dt:
        sc = replace(sc, dt=dt, substeps=max(1, round(dt / 0.001)))
    entries = list(sc.controllers) if controllers is None else [
        c for c in sc.controllers if sc.controller_kind(c) in controllers]
    out = []
    for name in entries:
        row = run_cell(Cell(sc, name, sc.seeds[0])).row
        assert row is not None
        med = reach_stat([row])[0]
        out.append([
            name,
            "fell" if row["falls"] else "ok",
            fmt(row["ultimate_bound"]),
            fmt(row["cost"]),
            fmt(row["control_effort"]),
            fmt(row["chattering_energy"]),
            fmt(row["peak_input"]),
            fmt(med) if math.isfinite(med) else f"> {sc.horizon:g}",
            f"{row['compute_time_per_step'] * row['steps'] * 1e3:.1f}",
        ])
    return out


def demo(env_ids: Sequence[str], controllers: Sequence[str] | None, dt: float | None = None,
         out: TextIO = sys.stdout) -> None:
    """Print a table per scenario: each controller's closed loop, run in Rust, measured as by ``oasmc-bench``."""
    for env_id in env_ids:
        _, horizon, text = SCENARIOS[env_id]
        step = 1e-3 if dt is None else dt
        where = TABLE_SCENARIOS[env_id] + ("" if dt is None else f" with dt = {dt:g} s")
        print(f"\n{env_id}: {text}; {horizon:g} s at {1 / step:g} Hz, RK4, no actuator limit "
              f"(the `paper` suite's {where})", file=out)
        rows = [TABLE_HEADER, *table_rows(env_id, controllers, dt)]
        widths = [max(len(r[i]) for r in rows) for i in range(len(TABLE_HEADER))]
        for k, r in enumerate(rows):
            print("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)), file=out)
            if k == 0:
                print("  ".join("-" * w for w in widths), file=out)
    print(
        "\nultimate bound = max ‖x‖ over the last quarter; cost J = Σ(xᵀQx + Ru²)dt; t_reach: first time after "
        "which |s| <= 2 % of |s(0)| holds to the end, for at least 2 s (> 20: not reached). Same definitions and "
        "numbers as `oasmc-bench` (report.md); ms: wall time of the episode.",
        file=out,
    )


def animate(env_id: str, controller: str, out: str | None, seconds: float, fps: int = 30) -> str | None:
    """Run one controller on the paper's scenario and show it (pygame window) or write ``out`` (.gif or .mp4)."""
    state, horizon, _ = SCENARIOS[env_id]
    seconds = horizon if seconds <= 0 else seconds
    dt = 0.01
    mode = "rgb_array" if out else "human"
    env = gym.make(env_id, dt=dt, render_mode=mode, max_episode_steps=round(seconds / dt))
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
            frame = env.render()
            if not isinstance(frame, np.ndarray):
                raise RuntimeError(f"{env_id} rendered {type(frame).__name__}, not an rgb_array frame")
            frames.append(frame)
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
    parser.add_argument("--version", action="version", version=f"%(prog)s {oasmc_gym.__version__}")
    sub = parser.add_subparsers(dest="command")
    t = sub.add_parser("table", help="every controller on the paper's scenarios, one table per plant (the default)")
    t.add_argument("--env", choices=[*SCENARIOS, "all"], default="all")
    t.add_argument("--controller", choices=[*CONTROLLERS, "all"], default="all")
    t.add_argument("--dt", type=float, default=None, help="control period in s (default: the suite's, 1e-3)")
    d = sub.add_parser("demo", help="animate one controller on the paper's scenario (window, or --out .gif/.mp4)")
    d.add_argument("--env", choices=list(SCENARIOS), default="OasmcCartPole-v0")
    d.add_argument("--controller", choices=list(CONTROLLERS), default="oasmc")
    d.add_argument("--out", default=None, help="write an animation (.gif or .mp4) instead of opening a window")
    d.add_argument("--seconds", type=float, default=0.0, help="length (default: the scenario's horizon)")
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("table", "demo", "-h", "--help", "--version"):
        argv = ["table", *argv]
    args = parser.parse_args(argv)
    if args.command == "demo":
        written = animate(args.env, args.controller, args.out, args.seconds)
        if written:
            print(written)
        return 0
    if args.dt is not None and not (args.dt > 0 and math.isfinite(args.dt)):
        t.error(f"--dt must be > 0, got {args.dt}")
    envs = list(SCENARIOS) if args.env == "all" else [args.env]
    ctrls = None if args.controller == "all" else [args.controller]
    demo(envs, ctrls, args.dt)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
