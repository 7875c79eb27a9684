"""Chattering against the boundary-layer thickness φ and against the control period dt.

SMC on the paper's pendulum scenario (x(0) = [-1, 1], d = 2 sin t, k1 = 2,
λ = 2), with the chattering energy ∫u̇²dt ≈ Σ(Δu)²/dt of
:func:`oasmc_gym.bench.metrics.chattering_energy`.

What a student should see:

* Left, at 1 kHz, ``switching="sat"`` with φ from 1e-4 to 1: a thick layer
  gives a smooth input (low chattering) but lets s, and so the state, wander
  in a band |s| ≲ φ (the dashed line, right axis). Inside the layer the
  sampled loop is s_{k+1} ≈ (1 - dt·k1/φ)·s_k: below φ = k1·dt (dotted red)
  it alternates in sign from sample to sample, and below φ = k1·dt/2 (dotted
  black) it no longer contracts, so the chattering jumps by orders of
  magnitude to the ``sign`` level (grey line). φ = k1·dt is the floor the
  corrected OASMC puts under φ (``phi_min = k1_max·dt``, docs/errata.md, erratum 5).
* Middle, ``sign`` against ``sat`` (φ = 0.5) for control rates from 1 kHz to
  50 Hz (physics at 1 kHz throughout). ``sign`` switches about once per period,
  each jump of size ~2·k1 contributing (2k1)²/dt, with ~1/dt jumps: its
  chattering energy grows like 1/dt² as the loop gets *faster*. ``sat`` is flat:
  its input is smooth and the estimate converges to the true ∫u̇²dt.
  Compare chattering energies only at equal dt.
* Right, the price of sampling for ``sign``: the band in which s stays after
  reaching grows in proportion to dt (about (k1 + γ)·dt), while ``sat`` keeps
  its band ~φ independently of dt.

Run: ``python examples/boundary_layer_and_sampling.py --out figures/``.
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
from oasmc_gym.bench.metrics import chattering_energy
from oasmc_gym.control import SMC

#: Control periods: 1 kHz to 50 Hz (each a whole number of 1 ms physics steps).
PERIODS = (0.001, 0.002, 0.005, 0.01, 0.02)


def run(dt: float, horizon: float, **params: object) -> oasmc_gym.Trajectory:
    """One SMC episode from the paper's x(0), physics at 1 kHz (RK4)."""
    steps = round(horizon / dt)
    env = gym.make("OasmcPendulum-v0", dt=dt, substeps=max(1, round(dt / 0.001)), max_episode_steps=steps)
    return oasmc_gym.rollout(env, SMC.from_env(env, **params), state=oasmc_gym.PAPER_PENDULUM_STATE)


def _inverse(x: np.ndarray) -> np.ndarray:
    """1/x for the secondary axis (period <-> rate), quiet at 0."""
    with np.errstate(divide="ignore"):
        return 1.0 / np.asarray(x, dtype=float)


def band(tr: oasmc_gym.Trajectory, after: float) -> float:
    """max |s| after time ``after``: the band s stays in once it has reached."""
    return float(np.abs(tr.s[tr.t[:-1] >= after]).max())


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="figures", help="folder for the PNG (default: figures/, created)")
    parser.add_argument("--horizon", type=float, default=10.0, help="episode length in s (default 10)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    after = args.horizon / 2  # well past the reaching phase (< 1 s here)

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))

    # (a) φ sweep at 1 kHz.
    dt = 0.001
    phis = np.logspace(-4, 0, 25)
    runs = [run(dt, args.horizon, switching="sat", phi=float(p)) for p in phis]
    sign = run(dt, args.horizon)
    k1 = sign.k1[0]
    ax = axes[0]
    ax.loglog(phis, [chattering_energy(tr.u, dt) for tr in runs], "o-", color="tab:blue", ms=4, label="sat(s/φ)")
    ax.axhline(chattering_energy(sign.u, dt), color="0.5", lw=1.5, label="sign(s) (the φ → 0 limit)")
    ax.axvline(k1 * dt, color="crimson", ls=":", lw=1.5, label=f"φ = k1·dt = {k1 * dt:g} (OASMC's φ floor)")
    ax.axvline(k1 * dt / 2, color="k", ls=":", lw=1.0, label="φ = k1·dt/2: the layer stops contracting")
    ax.set(
        xlabel="boundary layer φ",
        ylabel="chattering energy ∫u̇²dt (N²m²/s)",
        title=f"SMC at {1 / dt:g} Hz: thicker layer, smoother input",
    )
    ax.grid(alpha=0.3, which="both")
    twin = ax.twinx()
    twin.loglog(phis, [band(tr, after) for tr in runs], "--", color="tab:green", label="max |s| after reaching")
    twin.set_ylabel(f"max |s| for t ≥ {after:g} s", color="tab:green")
    twin.tick_params(axis="y", colors="tab:green")
    lines = ax.get_legend_handles_labels()
    lines2 = twin.get_legend_handles_labels()
    # Below the panel: inside, it would cover the curves.
    ax.legend(
        lines[0] + lines2[0], lines[1] + lines2[1], fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.24), ncol=2
    )

    # (b), (c) control period sweep, sign vs sat.
    results = {sw: [run(p, args.horizon, switching=sw) for p in PERIODS] for sw in ("sign", "sat")}
    colors = {"sign": "tab:red", "sat": "tab:blue"}
    periods = np.asarray(PERIODS)
    for sw, trs in results.items():
        ce = [chattering_energy(tr.u, p) for tr, p in zip(trs, PERIODS, strict=True)]
        axes[1].loglog(periods, ce, "o-", color=colors[sw], label=sw if sw == "sign" else "sat, φ = 0.5")
        axes[2].loglog(
            periods,
            [band(tr, after) for tr in trs],
            "o-",
            color=colors[sw],
            label=sw if sw == "sign" else "sat, φ = 0.5",
        )
    ce0 = chattering_energy(results["sign"][0].u, PERIODS[0])
    axes[1].loglog(periods, ce0 * (periods / periods[0]) ** -2, "k:", lw=1, label="∝ 1/dt²")
    b0 = band(results["sign"][0], after)
    axes[2].loglog(periods, b0 * periods / periods[0], "k:", lw=1, label="∝ dt")
    axes[1].set(
        xlabel="control period dt (s)",
        ylabel="chattering energy ∫u̇²dt (N²m²/s)",
        title="sign vs sat from 1 kHz to 50 Hz",
    )
    axes[2].set(
        xlabel="control period dt (s)",
        ylabel=f"max |s| for t ≥ {after:g} s",
        title="the sliding band: sampling vs boundary layer",
    )
    for ax in axes[1:]:
        sec = ax.secondary_xaxis("top", functions=(_inverse, _inverse))
        sec.set_xlabel("control rate (Hz)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle("Pendulum SMC (k1 = 2, λ = 2, d = 2 sin t): chattering, boundary layer and sampling")
    fig.tight_layout()
    path = out / "boundary_layer_and_sampling.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path} (folder: --out, default figures/)")


if __name__ == "__main__":
    main()
