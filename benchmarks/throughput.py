"""Throughput of oasmc-gym against Gymnasium's classic control (and EnvPool where installed).

Method (every row that has an anchor):

* **Interleaved.** Ours and its anchor run in alternating batches (A B A B ...,
  about 20 ms each) in the same process, so the machine's drift (other tenants,
  clock changes) hits both alike. A row prints the median over rounds of the
  ratio anchor time / our time and its range (min-max), for CPU time
  (``time.process_time``) and for wall time (``time.perf_counter``).
* **Same actions.** Both sides replay one pre-generated random action sequence
  (a fixed seed): bit ``b`` is Gymnasium's discrete action ``b`` (∓10 N) and our
  continuous action ``2b - 1`` at ``max_force = 10`` (the same ∓10 N); the
  pendulums get one sequence of torques in [-1, 1] (ours normalized, ×2 N·m for
  Gymnasium's). The mean episode length of each side is printed next to it.
* **Equal physics is Gymnasium's CartPole-v1.** ``EQUAL_PHYSICS`` configures our
  cart-pole as Gymnasium's: rigid rod of length L = 1.0 (Gymnasium's ``length``
  0.5 is the half length), masses 1.0 / 0.1, g = 9.8, 10 N, explicit Euler,
  dt 0.02, one substep, no disturbance (no friction in either), the same
  termination (|x| > 2.4, |θ| > 12°), start distribution (U(±0.05)) and time
  limit (500). Before anything is timed, the script asserts that the two
  trajectories agree (max |Δstate| <= 1e-9 over 50 steps from the same states,
  single and vector env) and prints the deviation of the old L = 0.5 setting
  as the control that the check can fail. What still differs: the reward (ours
  is the LQR stage cost, Gymnasium's +1 per step), the observation bounds and
  our ``info`` dict; our sin/cos is a polynomial (equal to libm within a few
  ulp). The pendulum has no equal-physics row: Gymnasium's Pendulum is
  semi-implicit Euler with a speed clip, ours explicit Euler or RK4.

Run: ``python benchmarks/throughput.py`` (``--quick`` for a short smoke run,
``--no-ppo`` to skip PPO). Targets (issue: vector envs and throughput): vector env
>= 2x ``CartPoleVectorEnv`` at N = 16 ... 65536 at equal physics and one thread;
building N = 65536 < 0.2 s, reset < 50 ms, <= 500 bytes per sub-env; single raw
step >= 5x Gymnasium's; controllers < 100 ns per sub-env per step in batch.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.cartpole import CartPoleEnv, CartPoleVectorEnv
from gymnasium.envs.classic_control.pendulum import PendulumEnv

import oasmc_gym
from oasmc_gym.control import LQR, OASMC, OSMC, SMC
from oasmc_gym.vector import OasmcCartPoleVectorEnv

#: Our cart-pole configured as Gymnasium's CartPole-v1 (see the module docstring).
EQUAL_PHYSICS: dict[str, object] = {
    "g": 9.8,
    "M": 1.0,
    "m": 0.1,
    "L": 1.0,
    "model": "rigid_rod",
    "integrator": "euler",
    "substeps": 1,
    "dt": 0.02,
    "max_force": 10.0,
    "disturbance": None,
    "x_threshold": 2.4,
    "theta_threshold": 12 * 2 * math.pi / 360,
    "max_speed": 1e6,  # Gymnasium has no speed limit
    "init_low": (-0.05,) * 4,
    "init_high": (0.05,) * 4,
}
CARTPOLE_V1_STEPS = 500
#: Tolerance of the trajectory match. Both sides compute the same formulas in
#: float64, so they differ by rounding (a few 1e-15 over 50 steps, and our
#: polynomial sin/cos within a few ulp); any model difference is orders larger
#: (L = 0.5 instead of 1.0 deviates by ~1e-1 within 50 steps).
MATCH_TOL = 1e-9
MATCH_STEPS = 50
BATCH_SECONDS = 0.02


# -- timing -------------------------------------------------------------------
@dataclass
class Ratio:
    """One interleaved comparison: seconds per call (medians) and anchor/ours ratios."""

    anchor_cpu: float
    anchor_wall: float
    cpu: float
    wall: float
    cpu_ratio: tuple[float, float, float]  # median, min, max over rounds
    wall_ratio: tuple[float, float, float]


def _batch_size(fn: Callable[[], object]) -> int:
    """Calls of ``fn`` that take about BATCH_SECONDS of wall time (after one warm-up call)."""
    fn()
    n, t = 1, 0.0
    while t < BATCH_SECONDS:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        t = time.perf_counter() - t0
        n *= 2
    return max(1, n // 2)


def _timed(fn: Callable[[], object], n: int) -> tuple[float, float]:
    """(CPU, wall) seconds per call over ``n`` calls."""
    c0, w0 = time.process_time(), time.perf_counter()
    for _ in range(n):
        fn()
    return (time.process_time() - c0) / n, (time.perf_counter() - w0) / n


def _stats(r: np.ndarray) -> tuple[float, float, float]:
    return float(np.median(r)), float(np.min(r)), float(np.max(r))


def interleaved(
    anchor: Callable[[], object], others: list[Callable[[], object]], seconds: float, pause: float = 0.0
) -> list[Ratio]:
    """Times ``anchor`` and each of ``others`` in alternating batches (A B C A B C ...).

    Returns, for each other function, the medians of both sides' seconds per
    call and the median, min and max over rounds of anchor time / its time, in
    CPU and in wall time. ``pause`` seconds of sleep (untimed) separate batches
    (for thread pools whose idle workers spin for a moment).
    """
    fns = [anchor, *others]
    sizes = [_batch_size(f) for f in fns]
    rounds = max(5, int(seconds / BATCH_SECONDS))
    cpu: list[list[float]] = [[] for _ in fns]
    wall: list[list[float]] = [[] for _ in fns]
    for _ in range(rounds):
        for k, f in enumerate(fns):
            if pause:
                time.sleep(pause)
            c, w = _timed(f, sizes[k])
            cpu[k].append(c)
            wall[k].append(w)
    ac, aw = np.asarray(cpu[0]), np.asarray(wall[0])
    out = []
    for c_list, w_list in zip(cpu[1:], wall[1:], strict=True):
        c, w = np.asarray(c_list), np.asarray(w_list)
        # A CPU batch can read 0 on a coarse process clock: those rounds give no ratio.
        ok = c > 0
        cr = ac[ok] / c[ok] if ok.any() else np.asarray([math.nan])
        out.append(
            Ratio(
                float(np.median(ac)),
                float(np.median(aw)),
                float(np.median(c)),
                float(np.median(w)),
                _stats(cr),
                _stats(aw / w),
            )
        )
    return out


def absolute(fn: Callable[[], object], seconds: float) -> tuple[float, float, float]:
    """Median, min and max wall seconds per call over repeated batches (no anchor)."""
    n = _batch_size(fn)
    reps = max(5, int(seconds / BATCH_SECONDS))
    return _stats(np.asarray([_timed(fn, n)[1] for _ in range(reps)]))


# -- action sequences and steppers -----------------------------------------------
def action_bits(steps: int, n: int, seed: int = 0) -> np.ndarray:
    """The shared random sequence: ``steps`` rows of ``n`` bits."""
    return np.random.default_rng(seed).integers(0, 2, size=(steps, n))


def _rows(n: int) -> int:
    """Rows of the cyclic action sequence for N sub-envs (at most ~8 M entries)."""
    return int(max(16, min(1024, 2**23 // n)))


class Episodes:
    """Counts steps and finished episodes of one side (mean episode length)."""

    def __init__(self) -> None:
        self.steps = 0
        self.done = 0

    def mean(self) -> float:
        return self.steps / max(1, self.done)


def single_stepper(env: gym.Env, actions: list[object], ep: Episodes) -> Callable[[], object]:
    env.reset(seed=0)
    k = [0]
    size = len(actions)

    def step() -> object:
        i = k[0]
        k[0] = i + 1 if i + 1 < size else 0
        out = env.step(actions[i])
        ep.steps += 1
        if out[2] or out[3]:
            ep.done += 1
            env.reset()
        return out

    return step


def vector_stepper(env: gym.vector.VectorEnv, actions: list[np.ndarray], ep: Episodes) -> Callable[[], object]:
    env.reset(seed=0)
    k = [0]
    size = len(actions)

    def step() -> object:
        i = k[0]
        k[0] = i + 1 if i + 1 < size else 0
        out = env.step(actions[i])
        ep.steps += env.num_envs
        ep.done += int(np.count_nonzero(out[2] | out[3]))
        return out

    return step


# -- printing -----------------------------------------------------------------
def _rng(r: tuple[float, float, float]) -> str:
    return f"{r[0]:6.2f}x [{r[1]:.2f}-{r[2]:.2f}]"


def ratio_row(name: str, ours: str, anchor: str, r: Ratio, target: str = "") -> str:
    return f"  {name:<50} {ours:>14} {anchor:>14}  cpu {_rng(r.cpu_ratio):<20} wall {_rng(r.wall_ratio):<20} {target}"


def plain_row(name: str, value: str, note: str = "") -> str:
    return f"  {name:<50} {value:>14}  {note}"


def section(title: str) -> None:
    print(f"\n{title}")


def ratio_header() -> None:
    print(f"  {'':<50} {'ours':>14} {'anchor':>14}  ratio anchor/ours: median [min-max] over rounds")


# -- equal physics check ---------------------------------------------------------
def _balancing_actions(s0: np.ndarray, steps: int) -> list[int]:
    """A bang-bang sequence (from Gymnasium's trajectory) that keeps the pole up for ``steps``."""
    env = CartPoleEnv()
    env.reset(seed=0)
    env.state = s0.copy()
    acts = []
    for _ in range(steps):
        a = int(env.state[2] + 0.5 * env.state[3] > 0)
        acts.append(a)
        env.step(a)
    return acts


def _single_deviation(kw: dict[str, object], s0: np.ndarray, acts: list[int]) -> tuple[float, bool]:
    a = CartPoleEnv()
    a.reset(seed=0)
    a.state = s0.copy()
    b = oasmc_gym.OasmcCartPoleEnv(**kw)  # type: ignore[arg-type]
    b.reset(seed=0, options={"state": s0})
    dev, same_end = 0.0, True
    for act in acts:
        _, _, ta, _, _ = a.step(act)
        _, _, tb, _, _ = b.step(np.array([2.0 * act - 1.0], dtype=np.float32))
        dev = max(dev, float(np.max(np.abs(np.asarray(a.state) - np.asarray(b.state)))))
        same_end &= bool(ta) == bool(tb)
        if ta or tb:
            break
    return dev, same_end


def check_equal_physics() -> None:
    """Asserts that EQUAL_PHYSICS reproduces Gymnasium's CartPole (single and vector env)."""
    section(f"Equal physics: our cart-pole against Gymnasium's CartPole-v1 over {MATCH_STEPS} steps, same states")
    rng = np.random.default_rng(1)
    starts = rng.uniform(-0.05, 0.05, size=(8, 4))
    worst, worst_old = 0.0, 0.0
    for s0 in starts:
        acts = _balancing_actions(s0, MATCH_STEPS)
        dev, same_end = _single_deviation(EQUAL_PHYSICS, s0, acts)
        assert same_end, "termination differs from Gymnasium's CartPole"
        worst = max(worst, dev)
        worst_old = max(worst_old, _single_deviation({**EQUAL_PHYSICS, "L": 0.5}, s0, acts)[0])
    # Random actions (the timed sequence) until the pole falls: the same step ends both.
    bits = action_bits(MATCH_STEPS, 1)[:, 0]
    for s0 in starts:
        dev, same_end = _single_deviation(EQUAL_PHYSICS, s0, [int(b) for b in bits])
        assert same_end, "termination under random actions differs from Gymnasium's CartPole"
        worst = max(worst, dev)
    assert worst <= MATCH_TOL, f"single env deviates from Gymnasium's CartPole by {worst:.3g} > {MATCH_TOL}"
    # Vector envs: sub-env i starts from starts[i] and replays its own balancing sequence.
    n = len(starts)
    acts = np.array([_balancing_actions(s0, MATCH_STEPS) for s0 in starts]).T  # (steps, n)
    av = CartPoleVectorEnv(num_envs=n)
    av.reset(seed=0)
    av.state = starts.T.copy()
    ov = OasmcCartPoleVectorEnv(n, max_episode_steps=CARTPOLE_V1_STEPS, **EQUAL_PHYSICS)
    ov.reset(seed=0, options={"state": starts})
    vworst = 0.0
    for row in acts:
        oa, _, ta, _, _ = av.step(row.astype(np.int64))
        ob, _, tb, _, _ = ov.step((2.0 * row - 1.0).astype(np.float32)[:, None])
        assert np.array_equal(ta, tb), "vector termination differs"
        vworst = max(vworst, float(np.max(np.abs(oa.astype(np.float64) - ob.astype(np.float64)))))
    # The vector observations are float32 (both sides): compare at float32 resolution.
    assert vworst <= 1e-6, f"vector env deviates from CartPoleVectorEnv by {vworst:.3g}"
    print(
        plain_row(
            "trajectory match asserted (single env, float64 state)",
            f"{worst:.2e}",
            f"max |Δstate| <= {MATCH_TOL:g}; with L = 0.5 (Gymnasium's half length) it is {worst_old:.2e}",
        )
    )
    print(
        plain_row(
            "trajectory match asserted (vector env, float32 obs)",
            f"{vworst:.2e}",
            f"max |Δobs| <= 1e-06 over {n} sub-envs, same terminations",
        )
    )


# -- single envs ------------------------------------------------------------------
def bench_single(seconds: float) -> None:
    section("Single env, one step (µs per step, wall; ratio = anchor time / our time, same action sequence)")
    ratio_header()
    bits = [int(b) for b in action_bits(4096, 1)[:, 0]]
    ours_acts: list[object] = [np.array([2.0 * b - 1.0], dtype=np.float32) for b in bits]
    gym_acts: list[object] = list(bits)
    cases = [
        ("raw env.unwrapped.step (equal physics)", CartPoleEnv(), oasmc_gym.OasmcCartPoleEnv(**EQUAL_PHYSICS)),  # type: ignore[arg-type]
        (
            "via gymnasium.make (equal physics)",
            gym.make("CartPole-v1"),
            gym.make("OasmcCartPole-v0", max_episode_steps=CARTPOLE_V1_STEPS, **EQUAL_PHYSICS),
        ),
    ]
    for label, anchor_env, our_env in cases:
        ea, eo = Episodes(), Episodes()
        [r] = interleaved(single_stepper(anchor_env, gym_acts, ea), [single_stepper(our_env, ours_acts, eo)], seconds)
        target = "target >= 5x" if label.startswith("raw") else ""
        print(ratio_row(f"CartPole {label}", f"{r.wall * 1e6:.3f} µs", f"{r.anchor_wall * 1e6:.3f} µs", r, target))
        print(plain_row("  mean episode length, ours / anchor", f"{eo.mean():.1f} / {ea.mean():.1f}", "steps"))
    # Defaults: RK4, 10 substeps, the paper's disturbance (not Gymnasium's physics).
    ea, eo = Episodes(), Episodes()
    [r] = interleaved(
        single_stepper(CartPoleEnv(), gym_acts, ea),
        [single_stepper(oasmc_gym.OasmcCartPoleEnv(), ours_acts, eo)],
        seconds,
    )
    print(
        ratio_row(
            "CartPole raw step, our defaults (RK4 x 10)", f"{r.wall * 1e6:.3f} µs", f"{r.anchor_wall * 1e6:.3f} µs", r
        )
    )
    torques = np.random.default_rng(0).uniform(-1.0, 1.0, size=4096)
    p_ours: list[object] = [np.array([t], dtype=np.float32) for t in torques]
    p_gym: list[object] = [np.array([2.0 * t], dtype=np.float32) for t in torques]
    for label, kw in (
        ("Euler, dt 0.05", {"integrator": "euler", "substeps": 1, "dt": 0.05, "disturbance": None}),
        ("defaults", {}),
    ):
        [r] = interleaved(
            single_stepper(PendulumEnv(), p_gym, Episodes()),
            [single_stepper(oasmc_gym.OasmcPendulumEnv(**kw), p_ours, Episodes())],  # type: ignore[arg-type]
            seconds,
        )
        print(ratio_row(f"Pendulum raw step ({label})", f"{r.wall * 1e6:.3f} µs", f"{r.anchor_wall * 1e6:.3f} µs", r))


# -- vector envs: scaling -------------------------------------------------------------
_CHILD = r"""
import gc, json, resource, sys, time
import numpy as np
import gymnasium as gym
import oasmc_gym
side, n, kw = sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3])
# Memory from Linux's /proc (nan elsewhere: the table then prints nan and -).
def rss():
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize()
    except OSError:
        return float("nan")
def hwm():  # peak RSS of this process image (ru_maxrss would carry the parent's peak across exec)
    try:
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmHWM:"))
    except OSError:
        return float("nan")
gc.collect()
r0, p0 = rss(), hwm()
t0 = time.perf_counter()
if side == "ours":
    env = gym.make_vec("OasmcCartPole-v0", num_envs=n, vectorization_mode="vector_entry_point", **kw)
else:
    env = gym.make_vec("CartPole-v1", num_envs=n, vectorization_mode="vector_entry_point")
build = time.perf_counter() - t0
gc.collect()
r1 = rss()
t0 = time.perf_counter()
env.reset(seed=0)
reset1 = time.perf_counter() - t0
t0 = time.perf_counter()
env.reset(seed=1)
reset2 = time.perf_counter() - t0
r2 = rss()
p1 = hwm()
print(json.dumps({"build": build, "reset": reset2, "reset_first": reset1, "rss": r1 - r0, "rss_reset": r2 - r0,
                  "peak": p1 - r0 if p1 > p0 else -1}))
"""


def construction(n: int, rounds: int) -> dict[str, dict[str, float]]:
    """Build and reset times and RSS deltas of both sides in fresh processes, alternating A B."""
    kw = {**EQUAL_PHYSICS, "max_episode_steps": CARTPOLE_V1_STEPS}
    runs: dict[str, list[dict[str, float]]] = {"anchor": [], "ours": []}
    for _ in range(rounds):
        for side in ("anchor", "ours"):
            out = subprocess.run(
                [sys.executable, "-c", _CHILD, side, str(n), json.dumps(kw)],
                capture_output=True,
                text=True,
                check=True,
            )
            runs[side].append(json.loads(out.stdout.strip().splitlines()[-1]))
    return {side: {k: float(np.median([r[k] for r in rs])) for k in rs[0]} for side, rs in runs.items()}


_SCALING_WIDTHS = (6, 10, 10, 22, 22, 11, 9, 11, 9, 10, 8, 10)


def _scaling_line(cells: tuple[str, ...]) -> str:
    out = []
    for k, (cell, w) in enumerate(zip(cells, _SCALING_WIDTHS, strict=True)):
        out.append(f"{cell:<{w}}" if k in (3, 4) else f"{cell:>{w}}")
    return "  " + " ".join(out)


def bench_vector(sizes: list[int], seconds: float, rounds: int) -> None:
    section(
        "Vector env, equal physics, one thread: gym.make_vec('OasmcCartPole-v0', vectorization_mode="
        "'vector_entry_point') against CartPoleVectorEnv"
    )
    print(
        "  step: ns per sub-env step (wall); ratio anchor/ours, median [min-max] over rounds. build, reset and RSS:\n"
        "  medians of fresh processes (alternating sides); RSS = resident-set delta around construction (after\n"
        "  gc, includes the allocator's retained pages; small N shows page granularity), peak = VmHWM after\n"
        "  construction and reset minus RSS before (- where the peak was set before construction, by the imports)."
    )
    cols = ("N", "step ours", "anchor", "cpu ratio", "wall ratio", "build ours", "anchor", "reset ours", "anchor")
    cols += ("B/env ours", "anchor", "peak ours")
    print(_scaling_line(cols))
    for n in sizes:
        rows = _rows(n)
        bits = action_bits(rows, n)
        gym_acts = [b.astype(np.int64) for b in bits]
        ours_acts = [(2.0 * b - 1.0).astype(np.float32)[:, None] for b in bits]
        ea, eo = Episodes(), Episodes()
        anchor = gym.make_vec("CartPole-v1", num_envs=n, vectorization_mode="vector_entry_point")
        ours = gym.make_vec(
            "OasmcCartPole-v0",
            num_envs=n,
            vectorization_mode="vector_entry_point",
            max_episode_steps=CARTPOLE_V1_STEPS,
            **EQUAL_PHYSICS,
        )
        # make_vec returns the bare vector envs (no wrappers) on both sides.
        assert isinstance(anchor, CartPoleVectorEnv) and isinstance(ours, OasmcCartPoleVectorEnv)
        [r] = interleaved(vector_stepper(anchor, gym_acts, ea), [vector_stepper(ours, ours_acts, eo)], seconds)
        del anchor, ours
        gc.collect()
        c = construction(n, rounds)
        co, ca = c["ours"], c["anchor"]
        peak = f"{co['peak'] / n:.0f}" if co["peak"] >= 0 else "-"
        print(
            _scaling_line(
                (
                    str(n),
                    f"{r.wall / n * 1e9:.1f}ns",
                    f"{r.anchor_wall / n * 1e9:.1f}ns",
                    _rng(r.cpu_ratio),
                    _rng(r.wall_ratio),
                    f"{co['build'] * 1e3:.2f}ms",
                    f"{ca['build'] * 1e3:.2f}ms",
                    f"{co['reset'] * 1e3:.3f}ms",
                    f"{ca['reset'] * 1e3:.3f}ms",
                    f"{co['rss'] / n:.0f}",
                    f"{ca['rss'] / n:.0f}",
                    peak,
                )
            )
        )
        print(
            f"  {'':>6} mean episode length ours / anchor: {eo.mean():.1f} / {ea.mean():.1f} steps; "
            f"first reset ours / anchor {co['reset_first'] * 1e3:.3f} / {ca['reset_first'] * 1e3:.3f} ms"
        )
    print("  targets: ratio >= 2x at N >= 16; N = 65536: build < 200 ms, reset < 50 ms, <= 500 B per sub-env")


def bench_vector_variants(sizes: list[int], seconds: float) -> None:
    section("Vector env variants (M sub-env steps per second, wall; ratio = CartPoleVectorEnv time / ours)")
    ratio_header()
    try:
        import envpool  # type: ignore[import-not-found]
    except ImportError:
        envpool = None
        print("  (EnvPool is not installed: pip install envpool to include it)")
    for n in sizes:
        bits = action_bits(_rows(n), n)
        gym_acts = [b.astype(np.int64) for b in bits]
        ours_acts = [(2.0 * b - 1.0).astype(np.float32)[:, None] for b in bits]
        anchor = CartPoleVectorEnv(num_envs=n)
        [r] = interleaved(
            vector_stepper(anchor, gym_acts, Episodes()),
            [vector_stepper(OasmcCartPoleVectorEnv(n), ours_acts, Episodes())],
            seconds,
        )
        print(
            ratio_row(
                f"N={n}, our defaults (RK4 x 10, disturbance)",
                f"{n / r.wall / 1e6:.2f} M/s",
                f"{n / r.anchor_wall / 1e6:.2f} M/s",
                r,
            )
        )
        if (os.cpu_count() or 1) > 1:
            two = OasmcCartPoleVectorEnv(n, num_threads=2, max_episode_steps=CARTPOLE_V1_STEPS, **EQUAL_PHYSICS)
            [r] = interleaved(
                vector_stepper(anchor, gym_acts, Episodes()),
                [vector_stepper(two, ours_acts, Episodes())],
                seconds,
                pause=0.005,
            )
            print(
                ratio_row(
                    f"N={n}, 2 threads (equal physics; cpu = both threads)",
                    f"{n / r.wall / 1e6:.2f} M/s",
                    f"{n / r.anchor_wall / 1e6:.2f} M/s",
                    r,
                )
            )
            # Two threads against one thread of ours, same physics and actions: the wall ratio is
            # the speed-up (the CPU ratio counts both threads' time, so it is below 1 by design).
            one = OasmcCartPoleVectorEnv(n, max_episode_steps=CARTPOLE_V1_STEPS, **EQUAL_PHYSICS)
            [r] = interleaved(
                vector_stepper(one, ours_acts, Episodes()),
                [vector_stepper(two, ours_acts, Episodes())],
                seconds,
                pause=0.005,
            )
            print(
                ratio_row(
                    f"N={n}, 2 threads vs our 1 thread (read wall)",
                    f"{n / r.wall / 1e6:.2f} M/s",
                    f"{n / r.anchor_wall / 1e6:.2f} M/s",
                    r,
                    "target >= 1.6x wall for N >= 16384 on 2 idle cores" if n >= 16384 else "",
                )
            )
        if envpool is not None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ep = envpool.make("CartPole-v1", env_type="gymnasium", num_envs=n)
            ep_acts = [a.astype(np.int32) for a in gym_acts]
            [r] = interleaved(
                vector_stepper(anchor, gym_acts, Episodes()), [vector_stepper(ep, ep_acts, Episodes())], seconds
            )
            print(
                ratio_row(
                    f"EnvPool CartPole-v1 N={n} (its default threads)",
                    f"{n / r.wall / 1e6:.2f} M/s",
                    f"{n / r.anchor_wall / 1e6:.2f} M/s",
                    r,
                )
            )


# -- controllers -------------------------------------------------------------------
def bench_controllers(seconds: float) -> None:
    section("Controllers in batch (ns per sub-env per step, wall: median [min-max])")
    for n in (16, 4096):
        vec = OasmcCartPoleVectorEnv(n)
        obs, _ = vec.reset(seed=0)
        for cls in (LQR, SMC, OSMC, OASMC):
            ctrl = cls.from_env(vec.single_env)
            ctrl.predict(obs)
            med, lo, hi = absolute(lambda ctrl=ctrl, obs=obs: ctrl.predict(obs), seconds)
            target = "" if n != 4096 else ("target: as fast as numpy (next row)" if cls is LQR else "target <= 30 ns")
            print(
                plain_row(
                    f"{cls.__name__}.predict on ({n}, 4)",
                    f"{med / n * 1e9:.1f} ns",
                    f"[{lo / n * 1e9:.1f}-{hi / n * 1e9:.1f}]  {target}",
                )
            )
    # LQR against what a user would write in numpy: the same law, u = -K x, normalized and clipped.
    n = 4096
    vec = OasmcCartPoleVectorEnv(n)
    obs, _ = vec.reset(seed=0)
    lqr = LQR.from_env(vec.single_env)
    gain = -np.asarray(lqr.gain, dtype=np.float32)[:, None] / np.float32(vec.single_env.unwrapped.max_input)
    ours, theirs = lqr.predict(obs)[0], np.clip(obs @ gain, -1.0, 1.0)
    assert np.allclose(ours, theirs, atol=1e-5), "LQR.predict is not obs @ -K.T / max_input, clipped"
    (r,) = interleaved(lambda: np.clip(obs @ gain, -1.0, 1.0), [lambda: lqr.predict(obs)], seconds)
    print(
        ratio_row(
            f"LQR.predict vs numpy clip(obs @ -K.T / u_max), N={n}",
            f"{r.wall / n * 1e9:.1f} ns",
            f"{r.anchor_wall / n * 1e9:.1f} ns",
            r,
            "target >= 1x",
        )
    )
    # rollout against the loop a user writes: predict, step, until the episode ends (OASMC on the
    # cart-pole from the paper's start, 1 kHz with 10 RK4 substeps, 2000 steps), interleaved.
    env = gym.make("OasmcCartPole-v0", dt=0.001, substeps=10, max_episode_steps=2000)
    ctrl = OASMC.from_env(env)
    start = {"state": oasmc_gym.PAPER_CARTPOLE_STATE}

    def python_loop() -> object:
        obs, _ = env.reset(seed=0, options=start)
        ctrl.reset()
        steps, done = 0, False
        while not done:
            action, _ = ctrl.predict(obs)
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
            steps += 1
        return steps

    def native_rollout() -> object:
        return oasmc_gym.rollout(env, ctrl, seed=0, state=oasmc_gym.PAPER_CARTPOLE_STATE).steps

    steps = native_rollout()
    assert python_loop() == steps, "the Python loop and rollout ran episodes of different lengths"
    (r,) = interleaved(python_loop, [native_rollout], seconds)
    print(
        ratio_row(
            f"rollout vs Python predict/step loop, {steps} steps",
            f"{r.wall / steps * 1e6:.2f} us/step",
            f"{r.anchor_wall / steps * 1e6:.2f} us/step",
            r,
            "target >= 8x (OASMC, cart-pole, 1 kHz, RK4 x 10)",
        )
    )


# -- PPO -------------------------------------------------------------------------
def _ppo_run(venv: Any, kw: dict[str, Any], timesteps: int) -> tuple[float, float, float]:
    """One PPO run of ``timesteps`` on ``venv``: CPU seconds, wall seconds, and the share of the
    wall time spent in the innermost VecEnv's ``step_wait``."""
    from stable_baselines3 import PPO

    env_time = [0.0]
    inner = venv
    while hasattr(inner, "venv"):
        inner = inner.venv
    original = inner.step_wait

    def timed() -> object:
        t0 = time.perf_counter()
        out = original()
        env_time[0] += time.perf_counter() - t0
        return out

    inner.step_wait = timed
    model = PPO(env=venv, seed=0, device="cpu", verbose=0, **kw)
    c0, w0 = time.process_time(), time.perf_counter()
    model.learn(timesteps)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    return cpu, wall, env_time[0] / wall


def bench_ppo(pairs: int, quick: bool) -> None:
    """PPO end to end on our SB3 VecEnv against ``DummyVecEnv(Pendulum-v1)``, twice: with SB3's
    defaults (8 envs, raw), and with our training hyperparameters (``ppo.toml``'s pendulum
    table: its n_envs, n_steps, batch size, epochs, network and VecNormalize), the same on
    both sides. The anchor and ours run in alternating pairs, one rollout and its update each."""
    try:
        import torch
        from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env
        from stable_baselines3.common.vec_env import VecNormalize
    except ImportError:
        print("  (stable-baselines3 is not installed: pip install 'oasmc-gym[rl]')")
        return
    import oasmc_gym.sb3
    from oasmc_gym.agents.train import load_hyperparams, make_training_env, model_kwargs

    torch.set_num_threads(1)
    quick_kw = {"n_steps": 64, "batch_size": 64, "n_epochs": 1} if quick else {}
    hp = load_hyperparams("ppo", "OasmcPendulum-v0")
    n_hp = int(hp["n_envs"])
    kw_hp = model_kwargs("ppo", hp, 1)
    table = f"{n_hp} envs, n_steps {kw_hp['n_steps']}, batch {kw_hp['batch_size']}, {kw_hp['n_epochs']} epochs"
    kw_hp.update(quick_kw)
    vn = dict(hp["vecnormalize"])
    vn.setdefault("gamma", hp["algo"].get("gamma", 0.99))  # as make_training_env does
    # (name, detail, n_envs, PPO keywords, anchor env, our env)
    configs: list[tuple[str, str, int, dict[str, Any], Callable[[], Any], Callable[[], Any]]] = [
        (
            "SB3 defaults",
            "",
            8,
            {"policy": "MlpPolicy", **quick_kw},
            lambda: sb3_make_vec_env("Pendulum-v1", n_envs=8, seed=0),
            lambda: oasmc_gym.sb3.make_vec_env("OasmcPendulum-v0", n_envs=8, seed=0),
        ),
        (
            "our training hyperparameters",
            f" (ppo.toml, pendulum: {table}, VecNormalize)",
            n_hp,
            kw_hp,
            lambda: VecNormalize(sb3_make_vec_env("Pendulum-v1", n_envs=n_hp, seed=0), **vn),
            lambda: make_training_env(hp, "OasmcPendulum-v0", 0),
        ),
    ]
    for name, detail, n_envs, kw, make_anchor, make_ours in configs:
        timesteps = n_envs * int(kw.get("n_steps", 2048))
        section(
            f"PPO training, {name}{detail}{' (n_steps 64, 1 epoch: quick)' if quick else ''}, {timesteps} timesteps, "
            f"{n_envs} envs, torch 1 thread; {pairs} alternating pair(s) (anchor, ours)"
        )
        res: dict[str, list[tuple[float, float, float]]] = {"anchor": [], "ours": []}
        for _ in range(pairs):
            res["anchor"].append(_ppo_run(make_anchor(), kw, timesteps))
            res["ours"].append(_ppo_run(make_ours(), kw, timesteps))
        a, o = np.asarray(res["anchor"]), np.asarray(res["ours"])
        r = Ratio(
            float(np.median(a[:, 0])),
            float(np.median(a[:, 1])),
            float(np.median(o[:, 0])),
            float(np.median(o[:, 1])),
            _stats(a[:, 0] / o[:, 0]),
            _stats(a[:, 1] / o[:, 1]),
        )
        ratio_header()
        print(
            ratio_row(
                f"PPO ({name}): oasmc_gym.sb3 OasmcPendulum-v0 vs DummyVecEnv(Pendulum-v1)",
                f"{timesteps / r.wall:.0f} st/s",
                f"{timesteps / r.anchor_wall:.0f} st/s",
                r,
            )
        )
        print(
            plain_row(
                "  env share of wall time, ours / anchor",
                f"{np.median(o[:, 2]) * 100:.1f} / {np.median(a[:, 2]) * 100:.1f} %",
                "(step_wait time / learn time, medians)",
            )
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="short timings (smoke test)")
    parser.add_argument("--no-ppo", action="store_true", help="skip the PPO comparison")
    parts = ("single", "vector", "variants", "controllers", "ppo")
    parser.add_argument(
        "--only",
        default=",".join(parts),
        help=f"comma-separated parts to run, of {', '.join(parts)} (default: all; the equal-physics check always runs)",
    )
    parser.add_argument(
        "--sizes", default=None, help="comma-separated N of the vector table (default 1,16,256,4096,16384,65536)"
    )
    args = parser.parse_args()
    only = {p.strip() for p in args.only.split(",") if p.strip()}
    if unknown := only - set(parts):
        parser.error(f"--only: unknown part(s) {', '.join(sorted(unknown))}; choose from {', '.join(parts)}")
    seconds = 0.1 if args.quick else 1.0
    print(
        f"oasmc-gym {oasmc_gym.__version__}, gymnasium {gym.__version__}, numpy {np.__version__}, "
        f"Python {sys.version.split()[0]}, {os.cpu_count()} CPUs, load average {os.getloadavg()}"
    )
    check_equal_physics()
    if "single" in only:
        bench_single(seconds)
    sizes = [1, 16, 256, 4096] if args.quick else [1, 16, 256, 4096, 16384, 65536]
    if args.sizes:
        sizes = [int(v) for v in args.sizes.split(",")]
    if "vector" in only:
        bench_vector(sizes, seconds, rounds=1 if args.quick else 3)
    if "variants" in only:
        bench_vector_variants([16, 4096] if args.quick else [16, 4096, 16384, 65536], seconds / 2)
    if "controllers" in only:
        bench_controllers(seconds / 2)
    if "ppo" in only and not args.no_ppo:
        bench_ppo(pairs=1 if args.quick else 3, quick=args.quick)
    print(f"\nload average at the end {os.getloadavg()}")


if __name__ == "__main__":
    main()
