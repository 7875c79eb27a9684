"""LQR and PPO on the same quadratic cost, for the cart-pole at 100 Hz.

The env's reward is r_k = -(e_kᵀQe_k + R u_k²)·dt (Q = I4, R = 1), the sampled
LQR cost of eq. (19), so LQR and a PPO agent trained on this env optimize the
*same* objective. This script measures the per-episode cost Σ(xᵀQx + Ru²)dt
of both, and of the zero-input baseline, on seeded initial states drawn from
the env's default box (|x| ≤ 1 m, |θ| ≤ 0.2 rad, ...), 20 s at 100 Hz, with
the default disturbance 0.2 sin t. An episode that terminates (the pole
falls) is charged the env's remaining-horizon fall penalty (the terminal
stage cost at full force until the time limit); hollow circles show what the
same episode costs without it: falling early would otherwise look cheap.

The PPO agent is the one shipped in ``oasmc_gym/agents/shipped/`` (its
``.json`` record gives the ``oasmc-bench train ppo OasmcCartPole-v0 ...``
command that reproduces it), run without torch by
``oasmc_gym.control.LearnedPolicy``. If it is missing, or when
``--train-steps N`` is given, the script trains a tiny PPO for N steps
(default 20 000, a few seconds; this needs the ``[rl]`` extra) with the
shipped hyperparameters instead, and says so in the figure: such a policy has
barely started learning.

What a student should see:

* Zero input: the upright pole is unstable, every episode falls.
* LQR is the exact optimum of this cost for the *linearized*, undisturbed,
  unsaturated plant (eqs. 19-21). Near the upright equilibrium that is almost
  the real problem, so LQR is very hard to beat. The middle panel compares
  the two state by state: points above the diagonal are states where PPO
  pays more than LQR, points below where it found something cheaper (the
  nonlinearity, the disturbance or the sampling leave LQR some room).
* PPO's input (right) is a learned approximation of a feedback law; LQR's is
  the linear law u = -K x. Differences show where the network has not
  converged (or, with a tiny policy, that it has not learned yet).

Run: ``python examples/lqr_and_ppo_cost.py --out figures/``.
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np

import oasmc_gym  # noqa: F401  (registers the env ids)
from oasmc_gym.agents.evaluate import evaluate
from oasmc_gym.control import LQR, ZeroInput

ENV_ID = "OasmcCartPole-v0"
#: Evaluation seeds, disjoint from PPO's training (0, 1, ...) and validation (10 000, ...) seeds.
SEED_START = 20_000


def get_policy(train_steps: int | None, policy_path: str | None) -> tuple[object, str]:
    """The PPO policy and a label saying where it came from."""
    from oasmc_gym.agents import shipped_agents
    from oasmc_gym.control import LearnedPolicy

    env = gym.make(ENV_ID)
    if policy_path is not None:
        return LearnedPolicy.from_file(env, policy_path), f"PPO ({policy_path})"
    shipped = [p for p in shipped_agents() if p.stem == f"ppo-{ENV_ID}"]
    if train_steps is None and shipped:
        return LearnedPolicy.from_file(env, shipped[0]), "PPO (shipped agent)"
    from oasmc_gym.agents.train import load_sb3_policy, train

    steps = 20_000 if train_steps is None else train_steps
    with tempfile.TemporaryDirectory() as tmp:
        res = train("ppo", ENV_ID, seed=0, total_timesteps=steps, out_dir=tmp, overrides={"eval.every": steps})
        policy = load_sb3_policy("ppo", ENV_ID, res.out_dir / "best_model.zip")
    why = "" if train_steps is not None else ", no shipped agent found"
    return policy, f"PPO (tiny: trained here for {res.total_timesteps} steps{why})"


def trace(env: gym.Env, policy: object, seed: int, steps: int) -> tuple[np.ndarray, np.ndarray, bool]:
    """(t, u, fell) of the first ``steps`` steps of one episode, stepping the env from Python."""
    if hasattr(policy, "reset"):
        policy.reset(1)
    obs, info = env.reset(seed=seed)
    t, u = [], []
    terminated = False
    for _ in range(steps):
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        t.append(info["t"] - env.unwrapped.dt)
        u.append(info["u"])
        if terminated or truncated:
            break
    return np.asarray(t), np.asarray(u), bool(terminated)


def log_ticks(axis: object, lo: float, hi: float, most: int = 6) -> None:
    """Label a log axis on [lo, hi] with at most ``most`` plain 1-2-5 values and no minor labels.

    Matplotlib labels the minor ticks of a log axis that spans less than a decade or so, and those
    labels (2×10⁰, 3×10⁰, ...) run into each other on a narrow panel."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter

    e0, e1 = int(np.floor(np.log10(lo))), int(np.ceil(np.log10(hi)))
    ticks: list[float] = []
    for mantissas in ((1, 2, 5), range(1, 10)):  # 1-2-5, or every integer on a range under a decade
        ticks = [m * 10.0**e for e in range(e0, e1 + 1) for m in mantissas if lo <= m * 10.0**e <= hi]
        if len(ticks) >= 3:
            break
    while len(ticks) > most:
        ticks = ticks[::2]
    axis.set_major_locator(FixedLocator(ticks))  # type: ignore[attr-defined]
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))  # type: ignore[attr-defined]
    axis.set_minor_formatter(NullFormatter())  # type: ignore[attr-defined]


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="figures", help="folder for the PNG (default: figures/, created)")
    parser.add_argument("--episodes", type=int, default=20, help="seeded episodes per controller (default 20)")
    parser.add_argument(
        "--train-steps",
        type=int,
        default=None,
        help="train a tiny PPO for this many steps instead of loading the shipped policy "
        "(default: the shipped policy, else 20000)",
    )
    parser.add_argument("--policy", default=None, help="a policy file (.npz, oasmc_gym.agents.export) to load instead")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    ppo, ppo_label = get_policy(args.train_steps, args.policy)
    env = gym.make(ENV_ID)  # 100 Hz (dt = 0.01 s, RK4 with 10 substeps), 2000 steps
    policies = {"zero input": ZeroInput.from_env(env), "LQR": LQR.from_env(env), "PPO": ppo}
    colors = dict(zip(policies, ("0.5", "tab:green", "tab:purple"), strict=True))
    seeds = list(range(SEED_START, SEED_START + args.episodes))
    cost, quad, fell = {}, {}, {}
    for name, pol in policies.items():
        res = evaluate(pol, ENV_ID, seeds)  # cost = -Σ reward, fall penalty included
        # The same episodes without the penalty: the quadratic part Σ(xᵀQx + Ru²)dt until the end or the fall.
        res0 = evaluate(pol, ENV_ID, seeds, {"fall_penalty": 0.0})
        cost[name] = np.array([r.cost for r in res])
        quad[name] = np.array([r.cost for r in res0])
        fell[name] = np.array([r.terminated for r in res])

    fig, axes = plt.subplots(1, 3, figsize=(16, 5), gridspec_kw={"width_ratios": [1.1, 1, 1.2]})
    ax = axes[0]
    rng = np.random.default_rng(0)
    for j, name in enumerate(policies):
        x = j + rng.uniform(-0.18, 0.18, len(seeds))
        ok, f = ~fell[name], fell[name]
        ax.plot(x[ok], cost[name][ok], "o", color=colors[name], ms=5)
        ax.plot(x[f], cost[name][f], "X", color=colors[name], ms=7)
        if f.any():  # what the same episodes would cost without the fall penalty
            ax.plot(x[f], quad[name][f], "o", mfc="none", color=colors[name], ms=5)
        ax.hlines(cost[name].mean(), j - 0.3, j + 0.3, color="k", lw=2)
        ax.annotate(
            f"mean {cost[name].mean():.3g}\n{int(f.sum())}/{len(seeds)} fell",
            (j, cost[name].max()),
            xytext=(0, 8),
            textcoords="offset points",
            ha="center",
            fontsize=8,
        )
    ax.plot([], [], "ko", ms=5, label="episode cost (stayed up)")
    ax.plot([], [], "kX", ms=7, label="episode cost (fell: fall penalty included)")
    ax.plot([], [], "o", mfc="none", color="k", ms=5, label="same episode without the penalty")
    ax.plot([], [], "k-", lw=2, label="mean")
    ax.set_yscale("log")
    ax.set_xticks(range(len(policies)), ["zero input", "LQR", "PPO"])
    ax.set_ylim(top=ax.get_ylim()[1] * 20)
    ax.set(ylabel="episode cost Σ(xᵀQx + Ru²)dt", title=f"{len(seeds)} seeded initial states, 20 s each")
    ax.legend(fontsize=7, loc="center left")
    ax.grid(alpha=0.3, axis="y", which="both")

    ax = axes[1]
    lqr_c, ppo_c = cost["LQR"], cost["PPO"]
    both_up = ~fell["PPO"] & ~fell["LQR"]
    ax.loglog(lqr_c[both_up], ppo_c[both_up], "o", color="tab:purple", ms=5, label="both stayed up")
    if (~both_up).any():
        ax.loglog(lqr_c[~both_up], ppo_c[~both_up], "X", color="tab:purple", ms=7, label="one of them fell")
    lo = min(lqr_c.min(), ppo_c.min()) / 1.5
    hi = max(lqr_c.max(), ppo_c.max()) * 1.5
    ax.plot([lo, hi], [lo, hi], "k--", lw=1, label="equal cost")
    log_ticks(ax.xaxis, lo, hi)
    log_ticks(ax.yaxis, lo, hi)
    ax.set(
        xlim=(lo, hi),
        ylim=(lo, hi),
        xlabel="LQR episode cost",
        ylabel="PPO episode cost",
        title=f"same states: PPO cheaper in {int((ppo_c < lqr_c).sum())}/{len(seeds)} episodes",
    )
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3, which="both")

    ax = axes[2]
    for name in ("LQR", "PPO"):
        t, u, fell_here = trace(env, policies[name], seeds[0], 500)
        label = name + (f" (fell at t = {t[-1] + env.unwrapped.dt:.2f} s)" if fell_here else "")
        ax.plot(t, u, color=colors[name], lw=1.2, label=label)
    ax.set(xlabel="t (s)", ylabel="u (N)", title=f"input, first 5 s of episode seed {seeds[0]}")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.suptitle(f"Cart-pole at 100 Hz, d = 0.2 sin t: LQR vs PPO on the env's own cost (Q = I4, R = 1)\n{ppo_label}")
    fig.tight_layout()
    path = out / "lqr_and_ppo_cost.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path} (folder: --out, default figures/)")


if __name__ == "__main__":
    main()
