"""A disturbance the controllers were not designed for: LQR vs OSMC vs OASMC.

The paper's pendulum (x(0) = [-1, 1], 1 kHz) with the paper's sliding gain
k1 = 2, sized for its disturbance 2 sin t (Theorem 2: k1 >= γ = 2). Here the
disturbance is instead a step of 8 rad/s² at t = 3 s plus band-limited noise
(an Ornstein-Uhlenbeck process, std 3, correlation time 50 ms): four times the
design bound, and random.

What a student should see:

* Before the step all three regulate the pendulum.
* LQR does not cancel gravity: gravity and the feedback -K x together hold the
  pendulum at a constant offset (about 1 rad) against the step. Not robust,
  but bounded.
* OSMC (LQR + SMC, fixed k1 = 2) cancels gravity in u_eq, so once d exceeds
  k1 nothing is left to resist it: ṡ = -k1·sign(s) + d > 0, s grows, and the
  pendulum is driven over the top, again and again (θ is shown unwrapped).
  Cancelling the model makes the closed loop depend entirely on k1 >= |d|.
* OASMC starts with the same k1 = 2 but adapts it: k̇1 = ψ2 s sat(s/φ) grows
  while |s| is large, until k1 dominates the disturbance (bottom panel); the
  pendulum comes back to a small band around 0 and φ shrinks to its floor
  k1_max·dt. The adaptation here is the corrected law (docs/errata.md, erratum 4); the
  paper's eq. (41), k̇1 = ψ2 sat(s/φ), would lower k1 whenever s < 0.
* The input panel shows what robustness costs: OASMC's torque settles around
  -8 N·m (cancelling the step) plus the noise, with visible high-frequency
  content. LQR's torque stays small: in the env's cost Σ(xᵀQx + Ru²)dt its
  offset is *cheaper* than OASMC's effort; robustness is not optimality.

Run: ``python examples/unmodelled_disturbance.py --out figures/``
(``--seed`` picks another noise realization).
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
from oasmc_gym.control import LQR, OASMC, OSMC

#: A step far above the design bound γ = 2, plus OU noise (random, seeded).
DISTURBANCE = [
    {"kind": "step", "amplitude": 8.0, "time": 3.0},
    {"kind": "ou", "std": 3.0, "tau": 0.05},
]


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="figures", help="folder for the PNG (default: figures/, created)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the noise (default 0)")
    parser.add_argument("--horizon", type=float, default=15.0, help="episode length in s (default 15)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    dt = 0.001
    env = gym.make(
        "OasmcPendulum-v0", dt=dt, substeps=1, max_episode_steps=round(args.horizon / dt), disturbance=DISTURBANCE
    )
    controllers = {"LQR": LQR, "OSMC (k1 = 2 fixed)": OSMC, "OASMC (k1, φ adapted)": OASMC}
    colors = dict(zip(controllers, ("tab:green", "tab:red", "tab:blue"), strict=True))
    trajs = {}
    for name, cls in controllers.items():
        ctrl = cls.from_env(env)  # designed for the nominal model; knows nothing of d
        # The same seed gives every controller the same noise realization.
        trajs[name] = oasmc_gym.rollout(env, ctrl, state=oasmc_gym.PAPER_PENDULUM_STATE, seed=args.seed)

    fig, axes = plt.subplots(4, 1, figsize=(10, 10), sharex=True, gridspec_kw={"height_ratios": [1, 1.6, 1.3, 1]})
    any_tr = next(iter(trajs.values()))
    axes[0].plot(any_tr.t[:-1], any_tr.d, color="0.3", lw=0.6)
    axes[0].axhspan(-2, 2, color="tab:orange", alpha=0.2, label="design bound |d| ≤ γ = 2 (k1(0) = 2)")
    axes[0].set(ylabel="d(t) (rad/s²)", title="disturbance: step 8 at t = 3 s + OU noise (std 3, τ = 50 ms)")
    axes[0].legend(loc="upper left", fontsize=8)
    for name, tr in trajs.items():
        theta = np.unwrap(tr.x[:, 0])  # the env wraps θ to [-π, π); unwrap to show full turns
        axes[1].plot(tr.t, theta, color=colors[name], lw=1.2, label=name)
        axes[2].plot(tr.t[:-1], tr.u, color=colors[name], lw=0.6, label=name)
    axes[1].set(ylabel="θ, unwrapped (rad)", title="pendulum angle θ, unwrapped (2π = one full turn over the top)")
    axes[1].legend(loc="upper left", fontsize=8)
    axes[2].set(ylabel="u (N·m)", title="input torque (actuator limit ±20 N·m)")
    oasmc = trajs["OASMC (k1, φ adapted)"]
    axes[3].plot(oasmc.t[:-1], oasmc.k1, color="tab:blue", label="OASMC k1")
    axes[3].axhline(2.0, color="tab:red", ls="--", lw=1, label="OSMC k1 = 2")
    axes[3].set(ylabel="k1", xlabel="t (s)", title="adapted sliding gain (left) and boundary layer (right)")
    twin = axes[3].twinx()
    twin.plot(oasmc.t[:-1], oasmc.phi, color="tab:purple", ls=":", label="OASMC φ")
    # φ falls by decades: a log axis, with room below its floor (at the axis' bottom it would hide under
    # the OSMC line) and only the decades labelled (minor labels crowd a short axis).
    twin.set_yscale("log")
    twin.set_ylim(float(np.min(oasmc.phi)) / 4, float(np.max(oasmc.phi)) * 1.5)
    twin.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    twin.set_ylabel("φ", color="tab:purple")
    lines = [*axes[3].get_legend_handles_labels()[0], *twin.get_legend_handles_labels()[0]]
    axes[3].legend(lines, [ln.get_label() for ln in lines], loc="center right", fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle("Pendulum under an unmodelled disturbance (4× the design bound), 1 kHz")
    fig.tight_layout()
    path = out / "unmodelled_disturbance.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path} (folder: --out, default figures/)")


if __name__ == "__main__":
    main()
