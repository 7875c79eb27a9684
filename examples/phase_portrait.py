"""Phase portrait of the pendulum under SMC and OASMC, with the sliding line.

The paper's pendulum (eq. 27, ``OasmcPendulum-v0``) at 1 kHz with its
disturbance d(t) = 2 sin t, started from several initial states (the paper's
x(0) = [-1, 1] among them). The sliding surface s = θ̇ + λθ (eq. 30, λ = 2 by
default) is the straight line θ̇ = -λθ in the (θ, θ̇) plane.

What a student should see:

* The *reaching phase*: every trajectory heads for the line s = 0 first, in
  finite time (Theorem 2), whatever its start.
* The *sliding phase*: on the line the motion obeys θ̇ = -λθ, a first-order
  decay to the origin that no longer depends on the plant (gravity and
  damping are cancelled by u_eq, eq. 33).
* SMC (fixed k1 = 2, ``sign``) reaches slowly from the starts where the
  disturbance pushes away from the line: the paper's k1 = 2 equals the bound
  of d = 2 sin t, the limit of Theorem 2's condition k1 >= γ. OASMC raises k1
  by gradient descent on s·ṡ (corrected law k̇1 = ψ2 s sat(s/φ)) and reaches
  sooner. Inside its boundary layer sat(s/φ) is linear, so the trajectory
  does not stay exactly on the line: it stays within a band |s| < φ around
  it (visible near the origin) instead of switching across it.
* The right panel shows |s(t)| on a log scale from the paper's x(0): SMC's
  sign switching keeps |s| at the sampling band (about (k1 + γ)·dt), OASMC's
  sat keeps it inside its (shrinking) boundary layer φ.

Run: ``python examples/phase_portrait.py --out figures/``.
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
from oasmc_gym.control import OASMC, SMC

#: Initial states (θ, θ̇); the paper's x(0) = [-1, 1] first.
STARTS = [(-1.0, 1.0), (-2.5, 0.0), (2.5, 0.0), (0.0, -4.0), (0.0, 4.0), (1.5, 3.0), (-1.5, -3.0)]


def first_hit(s: np.ndarray, phi: np.ndarray | None = None) -> int | None:
    """End of the reaching phase: the first sample with s = 0 (a sign change or
    |s| < 1e-3) or, with a boundary layer φ, with |s| <= φ. None if never.

    With ``sign`` this is T* of Theorems 1-2. With ``sat`` the layer is reached
    in finite time, but inside it ṡ ≈ -(k1/φ)s + γ_d·d: s decays exponentially
    and need not reach 0 at all.
    """
    inside = np.abs(s) < 1e-3 if phi is None else np.abs(s) <= phi
    hit = np.flatnonzero(inside | (np.sign(s) != np.sign(s[0])))
    return int(hit[0]) if hit.size else None


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="figures", help="folder for the PNG (default: figures/, created)")
    parser.add_argument("--dt", type=float, default=0.001, help="control period in s (default 0.001)")
    parser.add_argument("--horizon", type=float, default=6.0, help="episode length in s (default 6)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    steps = round(args.horizon / args.dt)
    env = gym.make("OasmcPendulum-v0", dt=args.dt, substeps=1, max_episode_steps=steps)
    controllers = {"SMC (sign, k1 = 2)": SMC.from_env(env), "OASMC (sat, k1 and φ adapted)": OASMC.from_env(env)}
    lam = controllers["SMC (sign, k1 = 2)"].params["lam"][0]

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8), gridspec_kw={"width_ratios": [1, 1, 1.1]})
    # The unforced pendulum's vector field (u = 0, d = 0) as a grey background.
    th, om = np.meshgrid(np.linspace(-3.2, 3.2, 25), np.linspace(-5.5, 5.5, 25))
    p = env.unwrapped.nominal_params
    dth, dom = om, -(p["g"] / p["l"]) * np.sin(th) - p["b"] / (p["m"] * p["l"] ** 2) * om
    colors = plt.cm.viridis(np.linspace(0.0, 0.9, len(STARTS)))
    traces = {}
    for ax, (name, ctrl) in zip(axes[:2], controllers.items(), strict=True):
        ax.streamplot(th, om, dth, dom, color="0.85", density=0.9, linewidth=0.6, arrowsize=0.7)
        line = np.linspace(-3.2, 3.2, 2)
        ax.plot(line, -lam * line, "k--", lw=1.5, label=f"s = 0: θ̇ = -{lam:g}θ")
        for x0, col in zip(STARTS, colors, strict=True):
            tr = oasmc_gym.rollout(env, ctrl, state=x0)
            x = tr.x
            ax.plot(x[:, 0], x[:, 1], color=col, lw=1.4)
            ax.plot(*x0, "o", color=col, ms=6)
            k = first_hit(tr.s, tr.phi if ctrl.params["switching"] == "sat" else None)
            if k is not None:
                ax.plot(x[k, 0], x[k, 1], "x", color="crimson", ms=7, mew=2)
            if x0 == STARTS[0]:
                traces[name] = tr
        reach = "|s| ≤ φ (enters the layer)" if ctrl.params["switching"] == "sat" else "s = 0"
        ax.plot([], [], "x", color="crimson", mew=2, label=f"end of reaching: {reach}")
        ax.plot([], [], "o", color="0.4", label="start")
        ax.set(xlim=(-3.2, 3.2), ylim=(-5.5, 5.5), xlabel="θ (rad)", ylabel="θ̇ (rad/s)", title=name)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), fontsize=8)  # below: inside, it covers data
        ax.grid(alpha=0.3)

    ax = axes[2]
    for (name, tr), col in zip(traces.items(), ("tab:blue", "tab:orange"), strict=True):
        ax.semilogy(tr.t[:-1], np.abs(tr.s) + 1e-12, color=col, lw=1.0, label=f"|s|, {name.split(' ')[0]}")
    oasmc_tr = traces["OASMC (sat, k1 and φ adapted)"]
    ax.semilogy(oasmc_tr.t[:-1], oasmc_tr.phi, color="tab:orange", ls=":", lw=1.5, label="φ (OASMC boundary layer)")
    ax.set(
        xlabel="t (s)",
        ylabel="|s|",
        title=f"from the paper's x(0) = [-1, 1], d = 2 sin t, {1 / args.dt:g} Hz",
        ylim=(1e-6, 10),
    )
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.suptitle("Pendulum phase portrait: reaching phase, then sliding along s = θ̇ + λθ = 0 to the origin")
    fig.tight_layout()
    path = out / "phase_portrait.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path} (folder: --out, default figures/)")


if __name__ == "__main__":
    main()
