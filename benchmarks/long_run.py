"""Long runs: 10⁷ vector-env steps and 10⁵ episodes with resets, with memory before and after.

Prints the resident set size and the number of live Python objects before and
after each phase; both must stay flat (no leak in the core or in the bindings).
Run: ``python benchmarks/long_run.py`` (``--scale 0.1`` for a shorter run).
"""

from __future__ import annotations

import argparse
import gc
import resource
import time

import numpy as np

import oasmc_gym
from oasmc_gym.control import OASMC
from oasmc_gym.vector import OasmcCartPoleVectorEnv


def rss_mib() -> float:
    """Current resident set size (MiB), from /proc (falls back to the peak)."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        return pages * resource.getpagesize() / 2**20
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def snapshot() -> tuple[float, int]:
    gc.collect()
    return rss_mib(), len(gc.get_objects())


def report(name: str, before: tuple[float, int], after: tuple[float, int], seconds: float, work: str) -> None:
    print(f"{name}: {work} in {seconds:.1f} s")
    print(
        f"  RSS {before[0]:.1f} -> {after[0]:.1f} MiB ({after[0] - before[0]:+.1f}), "
        f"Python objects {before[1]} -> {after[1]} ({after[1] - before[1]:+d})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scale", type=float, default=1.0, help="fraction of the full run (default 1)")
    args = parser.parse_args()

    # Phase 1: 10^7 sub-env steps of the vector env (with autoresets), controllers in the loop.
    n_envs = 1000
    batch_steps = int(10_000 * args.scale)
    vec = OasmcCartPoleVectorEnv(n_envs, disturbance={"kind": "ou", "std": 0.3, "tau": 0.5}, max_episode_steps=500)
    ctrl = OASMC.from_env(vec.single_env)
    obs, _ = vec.reset(seed=0)
    for _ in range(100):  # warm up allocators before the first snapshot
        obs, *_ = vec.step(ctrl.predict(obs)[0])
    before = snapshot()
    t0 = time.perf_counter()
    done = np.zeros(n_envs, dtype=bool)
    for _ in range(batch_steps):
        actions, _ = ctrl.predict(obs, episode_start=done)
        obs, _, term, trunc, _ = vec.step(actions)
        done = term | trunc
    report("vector env", before, snapshot(), time.perf_counter() - t0, f"{n_envs * batch_steps:.2e} sub-env steps")

    # Phase 2: 10^5 short episodes with resets on a single env, plus a Rust rollout each 100th.
    env = oasmc_gym.OasmcPendulumEnv(disturbance={"kind": "white_noise", "std": 0.5})
    episodes = int(100_000 * args.scale)
    a = np.zeros(1, dtype=np.float32)
    for _ in range(100):
        env.reset()
        env.step(a)
    before = snapshot()
    t0 = time.perf_counter()
    pend_ctrl = OASMC.from_env(env)
    for k in range(episodes):
        env.reset(seed=k if k % 1000 == 0 else None)
        for _ in range(10):
            env.step(a)
        if k % 100 == 0:
            oasmc_gym.rollout(env, pend_ctrl, steps=100)
    report("single env", before, snapshot(), time.perf_counter() - t0, f"{episodes:.1e} episodes of 10 steps")


if __name__ == "__main__":
    main()
