"""The ``oasmc-gym`` command: the paper's scenarios at a glance, and animations for lectures.

* ``oasmc-gym`` (or ``oasmc-gym table``) runs every reference controller and the
  zero-input baseline on the paper's two scenarios at 1 kHz and prints one table
  per plant: the ``paper`` suite's 1 kHz scenarios, run and measured by the
  benchmark's own code, so its numbers are those of ``oasmc-bench``'s report.
* ``oasmc-gym demo --env OasmcCartPole-v0 --controller oasmc`` shows the closed
  loop in a window (pygame), or writes it with ``--out demo.gif`` / ``demo.mp4``.
  Without a display it says so in one line and writes ``figures/demo-<env>-<controller>.gif``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TextIO

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

import oasmc_gym
from oasmc_gym.control import CONTROLLERS, _oasmc_env

__all__ = ["SCENARIOS", "animate", "demo_frames", "display_available", "main", "table_rows", "write_animation"]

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
    entries = (
        list(sc.controllers)
        if controllers is None
        else [c for c in sc.controllers if sc.controller_kind(c) in controllers]
    )
    out = []
    for name in entries:
        row = run_cell(Cell(sc, name, sc.seeds[0])).row
        assert row is not None
        med = reach_stat([row])[0]
        out.append(
            [
                name,
                "fell" if row["falls"] else "ok",
                fmt(row["ultimate_bound"]),
                fmt(row["cost"]),
                fmt(row["control_effort"]),
                fmt(row["chattering_energy"]),
                fmt(row["peak_input"]),
                fmt(med) if math.isfinite(med) else f"> {sc.horizon:g}",
                f"{row['compute_time_per_step'] * row['steps'] * 1e3:.1f}",
            ]
        )
    return out


def demo(
    env_ids: Sequence[str], controllers: Sequence[str] | None, dt: float | None = None, out: TextIO = sys.stdout
) -> None:
    """Print a table per scenario: each controller's closed loop, run in Rust, measured as by ``oasmc-bench``."""
    for env_id in env_ids:
        _, horizon, text = SCENARIOS[env_id]
        step = 1e-3 if dt is None else dt
        where = TABLE_SCENARIOS[env_id] + ("" if dt is None else f" with dt = {dt:g} s")
        print(
            f"\n{env_id}: {text}; {horizon:g} s at {1 / step:g} Hz, RK4, no actuator limit "
            f"(the `paper` suite's {where})",
            file=out,
        )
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


#: Where ``oasmc-gym demo`` writes its animation when no display is available and ``--out`` is not given.
DEFAULT_DEMO_DIR = "figures"


def display_available(environ: Mapping[str, str] | None = None) -> bool:
    """Whether a pygame window would be shown: False on Linux and the BSDs without ``DISPLAY`` or
    ``WAYLAND_DISPLAY``, and wherever ``SDL_VIDEODRIVER`` names a driver that shows nothing
    (``dummy``, ``offscreen``, ``evdev``: SDL would draw into memory and the demo would show nothing)."""
    env = os.environ if environ is None else environ
    driver = env.get("SDL_VIDEODRIVER", "").strip().lower()
    if driver in ("dummy", "offscreen", "evdev"):
        return False
    if driver:
        return True  # the user chose a driver (x11, wayland, kmsdrm, windows, cocoa, ...)
    if sys.platform.startswith(("win", "darwin", "cygwin")):
        return True
    return bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))


def default_demo_path(env_id: str, controller: str) -> Path:
    """``figures/demo-<env>-<controller>.gif``: the file the demo writes when it cannot open a window."""
    return Path(DEFAULT_DEMO_DIR) / f"demo-{env_id}-{controller}.gif"


def demo_frames(env_id: str, controller: str, seconds: float, fps: int = 30) -> list[NDArray[np.uint8]]:
    """The frames of one controller's episode on the paper's scenario at 100 Hz, ``fps`` frames per second.

    The episode runs in Rust through :func:`oasmc_gym.rollout` (the engine of the benchmark and
    the tests); each frame then draws one state of the trajectory with the input and disturbance
    applied at that instant, as ``env.render()`` does while stepping."""
    state, horizon, _ = SCENARIOS[env_id]
    seconds = horizon if seconds <= 0 else seconds
    dt = 0.01
    env = gym.make(env_id, dt=dt, render_mode="rgb_array", max_episode_steps=max(1, round(seconds / dt)))
    ctrl = CONTROLLERS[controller].from_env(env)
    traj = oasmc_gym.rollout(env, ctrl, state=list(state), seed=0)
    every = max(1, round(1.0 / (dt * fps)))
    base = _oasmc_env(env)
    frames = []
    for k in range(0, traj.steps + 1, every):
        base._core.reset(state=[float(v) for v in traj.x[k]], low=None, high=None)
        # As after env.step: the input applied and the disturbance at the start of the last step.
        u, d = (float(traj.u[k - 1]), float(traj.d[k - 1])) if k > 0 else (0.0, float(traj.d[0]))
        base._last_ud = (u, d, float(traj.t[k]))
        frames.append(base._frame())
    env.close()
    return frames


def show(frames: Sequence[NDArray[np.uint8]], fps: int = 30, title: str = "oasmc-gym demo") -> None:
    """Play ``frames`` in a pygame window at ``fps``."""
    try:
        import pygame
    except ImportError as exc:
        raise SystemExit(
            "the demo window needs pygame: pip install 'oasmc-gym[render]' (or pass --out FILE.gif)"
        ) from exc
    pygame.display.init()
    try:
        h, w = frames[0].shape[:2]
        window = pygame.display.set_mode((w, h))
        pygame.display.set_caption(title)
        clock = pygame.time.Clock()
        for frame in frames:
            if any(e.type == pygame.QUIT for e in pygame.event.get()):
                break
            window.blit(pygame.surfarray.make_surface(np.transpose(frame, (1, 0, 2))), (0, 0))
            pygame.display.flip()
            clock.tick(fps)
    finally:
        pygame.display.quit()


def write_animation(frames: Sequence[NDArray[np.uint8]], out: str | Path, fps: int = 30) -> Path:
    """Write ``frames`` to ``out`` (.gif with Pillow, .mp4 with moviepy), creating its folder."""
    path = Path(out)
    if path.suffix not in (".gif", ".mp4"):
        raise SystemExit(f"--out must end in .gif or .mp4, got {str(out)!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    else:
        try:
            from moviepy import ImageSequenceClip
        except ImportError as exc:
            raise SystemExit("writing .mp4 needs moviepy: pip install 'oasmc-gym[render]'") from exc
        ImageSequenceClip(list(frames), fps=fps).write_videofile(str(path), logger=None)
    return path


def animate(
    env_id: str, controller: str, out: str | None, seconds: float, fps: int = 30, stream: TextIO | None = None
) -> Path | None:
    """Run one controller on the paper's scenario and show it in a pygame window, or write ``out``
    (.gif or .mp4). Without ``out`` and without a display (see :func:`display_available`) it says
    so in one line on ``stream`` (default stderr) and writes :func:`default_demo_path` instead."""
    if out is None and not display_available():
        out = str(default_demo_path(env_id, controller))
        print(
            f"oasmc-gym demo: no display (DISPLAY and WAYLAND_DISPLAY unset, or SDL_VIDEODRIVER shows nothing): "
            f"writing the animation to {out} instead of a window (choose the file with --out)",
            file=sys.stderr if stream is None else stream,
        )
    if out is not None and Path(out).suffix not in (".gif", ".mp4"):
        raise SystemExit(f"--out must end in .gif or .mp4, got {out!r}")
    frames = demo_frames(env_id, controller, seconds, fps)
    if out is None:
        try:
            show(frames, fps, f"{env_id}, {controller}")
        except Exception as exc:  # pygame.error: a display is set but no window can be opened on it
            if type(exc).__name__ != "error":
                raise
            path = default_demo_path(env_id, controller)
            raise SystemExit(
                f"oasmc-gym demo: cannot open a window ({exc}); write the animation instead: "
                f"oasmc-gym demo --env {env_id} --controller {controller} --out {path}"
            ) from exc
        return None
    return write_animation(frames, out, fps)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="oasmc-gym",
        description=__doc__.split("\n\n")[0],
        epilog="Without a command: the table of every controller on the paper's scenarios (see `table`).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {oasmc_gym.__version__}")
    sub = parser.add_subparsers(dest="command")
    t = sub.add_parser("table", help="every controller on the paper's scenarios, one table per plant (the default)")
    t.add_argument("--env", choices=[*SCENARIOS, "all"], default="all")
    t.add_argument("--controller", choices=[*CONTROLLERS, "all"], default="all")
    t.add_argument("--dt", type=float, default=None, help="control period in s (default: the suite's, 1e-3)")
    d = sub.add_parser("demo", help="animate one controller on the paper's scenario (window, or --out .gif/.mp4)")
    d.add_argument("--env", choices=list(SCENARIOS), default="OasmcCartPole-v0")
    d.add_argument("--controller", choices=list(CONTROLLERS), default="oasmc")
    d.add_argument(
        "--out",
        default=None,
        help="write an animation (.gif or .mp4) instead of opening a window "
        f"(without a display: {DEFAULT_DEMO_DIR}/demo-ENV-CONTROLLER.gif)",
    )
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
