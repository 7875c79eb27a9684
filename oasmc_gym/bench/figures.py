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

from oasmc_gym.bench.metrics import REACH_CURVE_FRACTIONS, curve_keys
from oasmc_gym.bench.report import atomic_write, reach_stat, summarize

__all__ = ["make_figures"]

#: One colour per controller entry, the same in every figure. Variants of a
#: kind get their own colour (``oasmc:paper`` differs from ``oasmc``); an entry
#: not listed gets a colour from its name (stable across runs and figures).
_COLORS = {
    "zero": "0.55",
    "lqr": "tab:blue",
    "smc": "tab:red",
    "osmc": "tab:orange",
    "oasmc": "tab:green",
    "oasmc:paper": "tab:olive",
    "smc:paper": "tab:pink",
    "ppo": "tab:purple",
    "sac": "tab:brown",
    "td3": "tab:cyan",
    "ppo:robust": "indigo",
}
_SPARE = ("#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e", "#e6ab02", "#a6761d", "#666666")


def _color(entry: str) -> str:
    if entry in _COLORS:
        return _COLORS[entry]
    import zlib

    return _SPARE[zlib.crc32(entry.encode()) % len(_SPARE)]


def _order(entry: str) -> tuple[int, str]:
    """Controllers in a fixed order in every figure: the listed ones first, then by name."""
    keys = list(_COLORS)
    return (keys.index(entry) if entry in keys else len(keys), entry)


def _style(entry: str) -> str:
    """Paper-law variants dashed, everything else solid."""
    return "--" if entry.endswith(":paper") else "-"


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
            ax.plot(tr["t"][: len(tr["s"])], tr["s"], label=ctrl, color=_color(ctrl), ls=_style(ctrl), lw=1)
        ax.set(xlabel="t (s)", ylabel="s", title=f"{sc}: sliding surface")
        ax.set_yscale("symlog", linthresh=1e-2)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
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
                a1.plot(t, tr["k1"], label=ctrl, lw=1, color=_color(ctrl), ls=_style(ctrl))
                a2.plot(t, tr["phi"], label=ctrl, lw=1, color=_color(ctrl), ls=_style(ctrl))
            bounds = {
                float(r["disturbance_bound"])
                for r in rows
                if r["scenario"] == sc
                and str(r["controller"]).startswith("oasmc")
                and math.isfinite(float(r.get("disturbance_bound", math.nan)))
            }
            for b in sorted(bounds)[:1]:
                a1.axhline(b, color="0.3", lw=0.8, ls=":", label=f"γ_d·max|d| = {b:.3g}")
            k1_all = np.concatenate([tr["k1"][np.isfinite(tr["k1"])] for _, tr in adaptive])
            if k1_all.size and k1_all.min() > 0 and k1_all.max() / k1_all.min() > 100:
                a1.set_yscale("log")
            a1.set_ylabel("k1")
            a2.set_ylabel("φ")
            a2.set_xlabel("t (s)")
            a1.set_title(f"{sc}: OASMC adaptation")
            a1.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
            files.append(_save(fig, out_dir / f"{sc}__adaptation.png"))
    # Metrics per controller with error bars, one figure per scenario.
    summary = summarize(rows)
    by_sc: dict[str, list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        by_sc[str(r["scenario"])].append(r)
    for sc in sorted(by_sc):
        ctrls = sorted(dict.fromkeys(str(r["controller"]) for r in by_sc[sc]), key=_order)
        files.append(_metrics_figure(plt, out_dir, sc, ctrls, summary, by_sc[sc]))
        files.append(_reaching_curve(plt, out_dir, sc, ctrls, by_sc[sc]))
    files.extend(_sweep_figures(plt, out_dir, rows))
    return files, None


def _metrics_figure(
    plt: Any,
    out_dir: Path,
    sc: str,
    ctrls: Sequence[str],
    summary: Mapping[Any, Any],
    rows: Sequence[Mapping[str, Any]],
) -> str:
    """Cost, chattering, effort (means with 95 % CI) and the reaching time (KM median; runs
    that do not reach drawn at T, hatched, labelled "not reached k/n")."""
    metrics = ("cost", "chattering_energy", "control_effort", "reaching_time_s")
    titles = {
        "cost": "cost",
        "chattering_energy": "chattering ∫u̇²dt",
        "control_effort": "effort ∫u²dt",
        "reaching_time_s": "reaching time of s (s)",
    }
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.4 * len(metrics), 3.4), layout="constrained")
    x = np.arange(len(ctrls))
    for ax, m in zip(axes, metrics, strict=True):
        if m == "reaching_time_s":
            horizon = float(rows[0].get("horizon", rows[0].get("duration", 1.0)))
            for i, c in enumerate(ctrls):
                med, lo, hi, k, n = reach_stat([r for r in rows if r["controller"] == c], m)
                if n == 0:
                    continue
                if math.isfinite(med):
                    err = None
                    if math.isfinite(lo) and math.isfinite(hi):
                        err = [[med - lo], [hi - med]]
                    ax.bar(i, med, color=_color(c), yerr=err)
                    ax.text(i, med, f"{k}/{n}", ha="center", va="bottom", fontsize=6)
                else:
                    ax.bar(i, horizon, color="none", edgecolor=_color(c), hatch="///", lw=1)
                    ax.text(
                        i, horizon * 0.5, f"not reached\n{n - k}/{n}", ha="center", va="center", fontsize=6, rotation=90
                    )
            ax.axhline(horizon, color="0.3", lw=0.6, ls=":")
            ax.set_ylim(0, horizon * 1.08)
        else:
            means = np.array([summary[(sc, c)][m][0] for c in ctrls])
            lows = np.array([summary[(sc, c)][m][1] for c in ctrls])
            highs = np.array([summary[(sc, c)][m][2] for c in ctrls])
            err = np.nan_to_num(np.array([means - lows, highs - means]), nan=0.0)
            shown = np.where(np.isfinite(means), means, 0.0)
            ax.bar(x, shown, yerr=err, color=[_color(c) for c in ctrls])
            pos = [v for v in means if math.isfinite(v) and v > 0]
            if len(pos) >= 2 and max(pos) / min(pos) > 100:
                ax.set_yscale("log")
                for i, v in enumerate(means):  # a zero (the zero input's chattering) has no bar on a log axis
                    if not (math.isfinite(v) and v > 0):
                        ax.text(i, min(pos), "0", ha="center", va="bottom", fontsize=7)
        ax.set_xticks(x, ctrls, rotation=45, ha="right", fontsize=7)
        ax.set_title(titles[m], fontsize=9)
    fig.suptitle(sc, fontsize=10)
    return _save(fig, out_dir / f"{sc}__metrics.png")


def _reaching_curve(plt: Any, out_dir: Path, sc: str, ctrls: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> str:
    """Reaching time of s against the band (10 % down to 0.1 % of |s(0)|), KM median over seeds,
    one line per controller; a band not reached by half the runs is drawn at T with an open marker."""
    fig, ax = plt.subplots(figsize=(6.4, 3.8), layout="constrained")
    horizon = float(rows[0].get("horizon", rows[0].get("duration", 1.0)))
    for c in ctrls:
        rs = [r for r in rows if r["controller"] == c]
        pts = []
        for f in REACH_CURVE_FRACTIONS:
            key = curve_keys(f)[0]
            if key not in rs[0]:
                continue
            med, _, _, _k, n = reach_stat(rs, key)
            if n:
                pts.append((f, med))
        if not pts:
            continue
        fs = [p[0] for p in pts]
        ys = [p[1] if math.isfinite(p[1]) else horizon for p in pts]
        ax.plot(fs, ys, color=_color(c), ls=_style(c), lw=1.2, label=c)
        reached = [(f, y) for (f, m), y in zip(pts, ys, strict=True) if math.isfinite(m)]
        censored = [(f, y) for (f, m), y in zip(pts, ys, strict=True) if not math.isfinite(m)]
        if reached:
            ax.plot(*zip(*reached, strict=True), "o", color=_color(c), ms=4)
        if censored:
            ax.plot(*zip(*censored, strict=True), "o", mfc="none", color=_color(c), ms=6)
    ax.axhline(horizon, color="0.3", lw=0.6, ls=":")
    ax.plot([], [], "o", mfc="none", color="0.3", label=f"not reached by half (drawn at T = {horizon:g} s)")
    ax.set_xscale("log")
    ax.invert_xaxis()
    ax.set_ylim(0, horizon * 1.1)
    ax.set(
        xlabel="band |s| <= f·|s(0)| (f, smaller to the right)",
        ylabel="reaching time (s), KM median",
        title=f"{sc}: reaching time against the band",
    )
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return _save(fig, out_dir / f"{sc}__reaching_curve.png")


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


def sweep_series(
    rows: Sequence[Mapping[str, Any]], metric: str
) -> dict[tuple[str, str], dict[str, list[tuple[float, float]]]]:
    """``{(scenario base, sweep key): {controller: [(value, mean of metric over seeds), ...]}}``, values sorted.

    A dt sweep is returned against the control rate 1/dt. Rows whose metric or
    sweep value is not a finite number are left out (a failed or non-numeric point).
    """
    acc: dict[tuple[str, str], dict[str, dict[float, list[float]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list))
    )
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
        for ax, m in zip(axes, metrics, strict=True):
            for ctrl, pts in series[m].get((base, key), {}).items():
                pos = [p for p in pts if p[1] > 0]  # log scale: a zero (the zero input's chattering) is left out
                if pos:
                    ax.plot(
                        [p[0] for p in pos], [p[1] for p in pos], "o", ls=_style(ctrl), label=ctrl, color=_color(ctrl)
                    )
            xs_all = [p[0] for per in series[m].get((base, key), {}).values() for p in per]
            ax.set_yscale("log")
            if key == "dt" or (xs_all and min(xs_all) > 0 and max(xs_all) / min(xs_all) >= 10):
                ax.set_xscale("log")
            elif xs_all and min(xs_all) == 0 and max(xs_all) > 0:
                ax.set_xscale("symlog", linthresh=min(x for x in xs_all if x > 0))
                ax.set_xlim(left=0.0)
            ax.set(
                xlabel=_SWEEP_LABELS.get(key, key), ylabel="∫u̇²dt" if m == "chattering_energy" else "cost (−Σ reward)"
            )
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
            ax.plot(
                np.atleast_1d(data["timesteps"]),
                np.atleast_1d(data["mean_cost"]),
                lw=1.1,
                color=_color(algo),
                ls=styles[int(seed) % len(styles)],
                alpha=0.6 if robust else 1.0,
                label=f"{algo}{' robust' if robust else ''} seed {seed}",
            )
        ax.set(xlabel="timesteps", ylabel="mean validation cost", yscale="log", title=f"learning curves: {env_id}")
        ax.legend(fontsize=6, ncol=2)
        out_dir.mkdir(parents=True, exist_ok=True)
        files.append(_save(fig, out_dir / f"learning_curves__{env_id}.png"))
    return files
