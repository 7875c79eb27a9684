"""When in an episode each controller pays: the cart-pole's cost split into time windows.

A total cost ratio (a learned agent costs 1.1x LQR) says how much, not where. This
script splits the episode cost Σ(eᵀQe + Ru²)·dt of the cart-pole at 100 Hz into
four windows, the catch (0-1 s), the settling of the pole (1-3 s), the return
of the cart (3-8 s) and the steady state under the disturbance (8-20 s), summed
over the wide starts of the benchmark's ``rl-vs-control`` suite (x ±6 m,
ẋ ±0.5 m/s, θ ±1.1 rad, θ̇ ±0.5 rad/s; seeds 100-119, the env's default
disturbance 0.2 sin t), and prints each window's cost as a multiple of LQR's.

The learned agents are the shipped ones (``oasmc_gym/agents/shipped/``), run without
torch by ``oasmc_gym.control.LearnedPolicy``; ``--all-seeds`` runs every
shipped training seed of each algorithm as well and prints the median over the
seeds that do not fall.

What a student should see:

* Nearly all of LQR's cost is the catch: the first second, where the input is
  large (R u² with u up to 50 N is up to 25 per 10 ms step).
* A learned agent can beat LQR in one window and lose in another, because it
  optimizes the whole nonlinear, saturated problem while LQR is optimal only for
  the linearization. The windows show *which* part of the task a learner has
  not learned: the catch (SAC) or bringing the cart home and keeping it there
  (SAC's other seeds), where the cost per step is a thousandth of the catch's
  and the learning signal is as small. The shipped PPO and TD3 are odd
  networks (they cannot push at the centre, so they do not park the cart off
  it): both are cheaper than LQR in the steady state; PPO pays more in the
  catch and brings the cart home about as fast as LQR, TD3 is within a few
  percent of LQR in the catch but brings the cart home more slowly.

Run: ``python examples/cost_over_time.py --out figures/`` (``--all-seeds``: every
training seed, about a minute).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np

import oasmc_gym
from oasmc_gym.agents import ALGORITHMS, seed_label, shipped_agent, shipped_seeds
from oasmc_gym.control import LQR, Controller, LearnedPolicy

ENV_ID = "OasmcCartPole-v0"
#: The rl-vs-control suite's wide cart-pole starts and seeds.
LOW, HIGH, SEEDS = [-6.0, -0.5, -1.1, -0.5], [6.0, 0.5, 1.1, 0.5], list(range(100, 120))
#: The windows, in 10 ms steps: [start, end).
WINDOWS = {"catch 0-1 s": (0, 100), "pole 1-3 s": (100, 300), "cart 3-8 s": (300, 800), "steady 8-20 s": (800, 2000)}


def window_costs(env: gym.Env, controller: Controller) -> tuple[np.ndarray, int]:
    """The cost of each window summed over the episodes of :data:`SEEDS` (each starts where
    ``env.reset(seed=seed)`` puts it), and the number of falls."""
    total, falls = np.zeros(len(WINDOWS)), 0
    for seed in SEEDS:
        traj = oasmc_gym.rollout(env, controller, seed=seed)
        cost = -traj.reward
        falls += int(traj.terminated)
        for k, (a, b) in enumerate(WINDOWS.values()):
            total[k] += cost[a:b].sum()
    return total, falls


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("figures"), help="folder for cost_over_time.png")
    parser.add_argument("--all-seeds", action="store_true", help="every shipped training seed too (median)")
    args = parser.parse_args(argv)

    env = gym.make(ENV_ID, init_low=LOW, init_high=HIGH, max_episode_steps=2000)
    lqr, _ = window_costs(env, LQR.from_env(env))
    windows = ", ".join(f"{n} {c:.1f}" for n, c in zip(WINDOWS, lqr, strict=True))
    print(f"LQR, cost per window over {len(SEEDS)} wide starts: {windows}")
    print(f"{'controller':<22} {'total':>7} " + " ".join(f"{n:>14}" for n in WINDOWS) + "  falls")
    rows: dict[str, np.ndarray] = {}
    for algo in ALGORITHMS:
        try:
            path = shipped_agent(algo, ENV_ID)
        except ValueError:
            continue  # not shipped
        cost, falls = window_costs(env, LearnedPolicy(env, path))
        rows[algo] = cost / lqr
        ratios = " ".join(f"{r:>13.2f}x" for r in cost / lqr)
        print(f"{algo + ' (shipped)':<22} {cost.sum() / lqr.sum():>6.3f}x {ratios}  {falls}")
        if args.all_seeds:
            per_seed = []
            for s in shipped_seeds(algo, ENV_ID):
                c, f = window_costs(env, LearnedPolicy(env, shipped_agent(algo, ENV_ID, seed_label(None, s))))
                if f == 0:
                    per_seed.append(c / lqr)
            if per_seed:
                med = np.median(per_seed, axis=0)
                label = f"{algo} median of {len(per_seed)}"
                print(f"{label:<22} {'':>7} " + " ".join(f"{r:>13.2f}x" for r in med))
    if not rows:
        print("no learned agent is shipped: nothing to compare")

    fig, ax = plt.subplots(figsize=(7, 3.6))
    width = 0.8 / max(len(rows), 1)
    for j, (algo, ratio) in enumerate(rows.items()):
        ax.bar(np.arange(len(WINDOWS)) + j * width, ratio, width, label=algo)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_yscale("log")
    ax.set_xticks(np.arange(len(WINDOWS)) + 0.4 - width / 2, list(WINDOWS))
    ax.set_ylabel("cost of the window / LQR's")
    ax.set_title(f"Cart-pole, {len(SEEDS)} wide starts: where the cost is paid (LQR = 1)")
    if rows:
        ax.legend()
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "cost_over_time.png", dpi=120)
    print(f"wrote {args.out / 'cost_over_time.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
