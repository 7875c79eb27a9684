"""Figures in the manner of the paper's Figures 1–8, plus comparison plots.

matplotlib is optional (the ``plot`` extra); without it, :func:`make_figures`
returns no figures and says why.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from oasmc_gym.bench.report import atomic_write, summarize

__all__ = ["make_figures"]

_COLORS = {"zero": "0.6", "lqr": "C0", "smc": "C3", "osmc": "C1", "oasmc": "C2", "ppo": "C4"}


def _color(entry: str) -> str:
    return _COLORS.get(entry.split(":", 1)[0], "C5")


def _save(fig: Any, path: Path) -> str:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    atomic_write(path, buf.getvalue())
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path.name


def make_figures(
    out_dir: Path,
    traces: Mapping[tuple[str, str], Mapping[str, np.ndarray]],
    rows: Sequence[Mapping[str, Any]],
    state_names: Mapping[str, Sequence[str]],
) -> tuple[list[str], str | None]:
    """Write the figures into ``out_dir``; returns (file names, reason when none could be drawn)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return [], "matplotlib is not installed (pip install 'oasmc-gym[plot]')"
    out_dir.mkdir(parents=True, exist_ok=True)
    files: list[str] = []
    by_scenario: dict[str, list[tuple[str, Mapping[str, np.ndarray]]]] = defaultdict(list)
    for (sc, ctrl), tr in traces.items():
        by_scenario[sc].append((ctrl, tr))
    for sc, items in by_scenario.items():
        # Paper Figs. 1 and 5: the sliding surface of every controller.
        fig, ax = plt.subplots(figsize=(7, 3.2))
        for ctrl, tr in items:
            ax.plot(tr["t"][: len(tr["s"])], tr["s"], label=ctrl, color=_color(ctrl), lw=1)
        ax.set(xlabel="t (s)", ylabel="s", title=f"{sc}: sliding surface")
        ax.legend(fontsize=7, ncol=3)
        files.append(_save(fig, out_dir / f"{sc}__surface.png"))
        # Paper Figs. 2–4 and 6–8: control input and states per controller.
        names = state_names.get(sc, ())
        for ctrl, tr in items:
            n = tr["x"].shape[1]
            fig, axes = plt.subplots(1 + n, 1, figsize=(7, 1.6 * (1 + n)), sharex=True)
            axes[0].plot(tr["t"][: len(tr["u"])], tr["u"], color=_color(ctrl), lw=0.8)
            axes[0].set_ylabel("u")
            axes[0].set_title(f"{sc}: {ctrl}")
            for i in range(n):
                axes[1 + i].plot(tr["t"], tr["x"][:, i], color=_color(ctrl), lw=1)
                axes[1 + i].set_ylabel(names[i] if i < len(names) else f"x{i}")
            axes[-1].set_xlabel("t (s)")
            files.append(_save(fig, out_dir / f"{sc}__{ctrl.replace(':', '-')}__input_states.png"))
        # OASMC adaptation traces.
        adaptive = [(c, tr) for c, tr in items if np.isfinite(tr["k1"]).any() and c.startswith("oasmc")]
        if adaptive:
            fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 4), sharex=True)
            for ctrl, tr in adaptive:
                t = tr["t"][: len(tr["k1"])]
                a1.plot(t, tr["k1"], label=ctrl, lw=1)
                a2.plot(t, tr["phi"], label=ctrl, lw=1)
            a1.set_ylabel("k1")
            a2.set_ylabel("φ")
            a2.set_xlabel("t (s)")
            a1.set_title(f"{sc}: OASMC adaptation")
            a1.legend(fontsize=7)
            files.append(_save(fig, out_dir / f"{sc}__adaptation.png"))
    # Metrics per controller with error bars, one figure per scenario.
    summary = summarize(rows)
    scenarios = sorted({k[0] for k in summary})
    for sc in scenarios:
        ctrls = [c for (s, c) in summary if s == sc]
        metrics = ("cost", "chattering_energy", "control_effort", "reaching_time_s")
        fig, axes = plt.subplots(1, len(metrics), figsize=(3.2 * len(metrics), 3))
        for ax, m in zip(axes, metrics):
            means = [summary[(sc, c)][m][0] for c in ctrls]
            lo = [summary[(sc, c)][m][0] - summary[(sc, c)][m][1] for c in ctrls]
            hi = [summary[(sc, c)][m][2] - summary[(sc, c)][m][0] for c in ctrls]
            err = np.nan_to_num(np.array([lo, hi]), nan=0.0)
            ax.bar(range(len(ctrls)), np.nan_to_num(means, nan=0.0), yerr=err, color=[_color(c) for c in ctrls])
            ax.set_xticks(range(len(ctrls)), ctrls, rotation=45, fontsize=7)
            ax.set_title(m, fontsize=9)
            if m in ("chattering_energy", "cost") and all(v > 0 for v in means if not math.isnan(v)):
                ax.set_yscale("log")
        fig.suptitle(sc, fontsize=10)
        files.append(_save(fig, out_dir / f"{sc}__metrics.png"))
    # Chattering against the control period (dt sweeps).
    sweeps: dict[str, dict[str, list[tuple[float, float]]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        if r.get("sweep_key") == "dt":
            base = str(r["scenario"]).split("[", 1)[0]
            sweeps[base][r["controller"]].append((float(r["sweep_value"]), float(r["chattering_energy"])))
    for base, per_ctrl in sweeps.items():
        fig, ax = plt.subplots(figsize=(5, 3.2))
        for ctrl, pts in per_ctrl.items():
            pts.sort()
            ax.loglog([1 / p[0] for p in pts], [max(p[1], 1e-12) for p in pts], "o-", label=ctrl, color=_color(ctrl))
        ax.set(xlabel="control rate (Hz)", ylabel="∫u̇²dt", title=f"{base}: chattering against control period")
        ax.legend(fontsize=7)
        files.append(_save(fig, out_dir / f"{base}__chattering_vs_period.png"))
    return files, None


def learning_curves(out_dir: Path, env_ids: Sequence[str]) -> list[str]:
    """The shipped PPO policies' learning curves (validation cost over timesteps, one line per
    training seed, log scale), one figure per env id whose curves ship with the package."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    from importlib import resources

    root = resources.files("oasmc_gym.bench") / "policies"
    files = []
    for env_id in env_ids:
        curves = sorted(p for p in root.iterdir() if p.name.startswith(f"{env_id}_seed") and p.name.endswith(".csv"))
        if not curves:
            continue
        fig, ax = plt.subplots(figsize=(6, 3.4))
        for path in curves:
            data = np.genfromtxt(str(path), delimiter=",", names=True)
            seed = path.name.split("_seed", 1)[1].split("_", 1)[0]
            ax.plot(data["timesteps"], data["mean_cost"], label=f"seed {seed}", lw=1.2)
        ax.set(xlabel="timesteps", ylabel="mean validation cost", yscale="log",
               title=f"PPO learning curves: {env_id}")
        ax.legend(fontsize=7)
        out_dir.mkdir(parents=True, exist_ok=True)
        files.append(_save(fig, out_dir / f"ppo_learning_curve__{env_id}.png"))
    return files
