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
    files.extend(_sweep_figures(plt, out_dir, rows))
    return files, None


#: Axis labels of the swept keys (others are labelled with the key itself).
_SWEEP_LABELS = {
    "dt": "control rate (Hz)",
    "env_kwargs.obs_noise_std": "measurement noise std",
    "env_kwargs.max_force": "actuator limit (N)",
    "env_kwargs.max_torque": "actuator limit (N·m)",
    "disturbance.amplitude": "disturbance amplitude",
    "disturbance.frequency": "disturbance frequency (rad/s)",
    "true_kwargs.m": "true mass m (controllers: nominal)",
}


def sweep_series(rows: Sequence[Mapping[str, Any]], metric: str) -> dict[tuple[str, str], dict[str, list[tuple[float, float]]]]:
    """``{(scenario base, sweep key): {controller: [(value, mean of metric over seeds), ...]}}``, values sorted.

    A dt sweep is returned against the control rate 1/dt. Rows whose metric or
    sweep value is not a finite number are left out (a failed or non-numeric point).
    """
    acc: dict[tuple[str, str], dict[str, dict[float, list[float]]]] = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for r in rows:
        key = r.get("sweep_key")
        if not key:
            continue
        try:
            v, y = float(r["sweep_value"]), float(r[metric])
        except (TypeError, ValueError, KeyError):
            continue
        if not (math.isfinite(v) and math.isfinite(y)):
            continue
        if key == "dt":
            v = 1.0 / v
        base = str(r["scenario"]).split("[", 1)[0]
        acc[(base, str(key))][str(r["controller"])][v].append(y)
    return {
        k: {c: sorted((v, float(np.mean(ys))) for v, ys in pts.items()) for c, pts in per.items()}
        for k, per in acc.items()
    }


def _sweep_figures(plt: Any, out_dir: Path, rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """For each sweep: chattering energy and cost (means over seeds) against the swept value."""
    metrics = ("chattering_energy", "cost")
    series = {m: sweep_series(rows, m) for m in metrics}
    files = []
    for base, key in sorted(set().union(*series.values())):
        fig, axes = plt.subplots(1, len(metrics), figsize=(10.5, 3.4), layout="constrained")
        for ax, m in zip(axes, metrics):
            for ctrl, pts in series[m].get((base, key), {}).items():
                pos = [p for p in pts if p[1] > 0]  # log scale: a zero (the zero input's chattering) is left out
                if pos:
                    ax.plot([p[0] for p in pos], [p[1] for p in pos], "o-", label=ctrl, color=_color(ctrl))
            xs_all = [p[0] for per in series[m].get((base, key), {}).values() for p in per]
            ax.set_yscale("log")
            if key == "dt" or (xs_all and min(xs_all) > 0 and max(xs_all) / min(xs_all) >= 10):
                ax.set_xscale("log")
            elif xs_all and min(xs_all) == 0 and max(xs_all) > 0:
                ax.set_xscale("symlog", linthresh=min(x for x in xs_all if x > 0))
                ax.set_xlim(left=0.0)
            ax.set(xlabel=_SWEEP_LABELS.get(key, key), ylabel="∫u̇²dt" if m == "chattering_energy" else "cost (−Σ reward)")
        axes[-1].legend(fontsize=7)
        fig.suptitle(f"{base}: against {_SWEEP_LABELS.get(key, key)} (means over seeds)", fontsize=10)
        name = "chattering_vs_period" if key == "dt" else "sweep__" + key.replace(".", "_")
        files.append(_save(fig, out_dir / f"{base}__{name}.png"))
    return files


def learning_curves(out_dir: Path, env_ids: Sequence[str], shipped_dir: Path | None = None) -> list[str]:
    """The shipped learned agents' learning curves: mean validation cost over timesteps, one
    line per algorithm, variant and training seed (log scale), one figure per env id whose
    curves ship with the package (``oasmc_gym/agents/shipped/<agent>_seed<k>_learning_curve.csv``,
    where ``<agent>`` is ``<algo>-<env_id>`` or ``<algo>-<env_id>-<variant>``)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    root = shipped_dir if shipped_dir is not None else Path(__file__).resolve().parent.parent / "agents" / "shipped"
    if not root.is_dir():
        return []
    files = []
    colors = {"ppo": "tab:purple", "sac": "tab:orange", "td3": "tab:cyan"}
    styles = ["-", "--", ":", "-."]
    for env_id in env_ids:
        curves = sorted(p for p in root.glob("*_seed*_learning_curve.csv") if f"-{env_id}" in p.name)
        if not curves:
            continue
        fig, ax = plt.subplots(figsize=(6.4, 3.6))
        for path in curves:
            agent, seed = path.name[: -len("_learning_curve.csv")].rsplit("_seed", 1)
            algo = agent.split("-", 1)[0]
            robust = agent.endswith("-robust")
            data = np.genfromtxt(str(path), delimiter=",", names=True)
            ax.plot(np.atleast_1d(data["timesteps"]), np.atleast_1d(data["mean_cost"]), lw=1.1,
                    color=colors.get(algo, "0.4"), ls=styles[int(seed) % len(styles)], alpha=0.6 if robust else 1.0,
                    label=f"{algo}{' robust' if robust else ''} seed {seed}")
        ax.set(xlabel="timesteps", ylabel="mean validation cost", yscale="log",
               title=f"learning curves: {env_id}")
        ax.legend(fontsize=6, ncol=2)
        out_dir.mkdir(parents=True, exist_ok=True)
        files.append(_save(fig, out_dir / f"learning_curves__{env_id}.png"))
    return files
