"""``oasmc-bench``: run a benchmark suite, list the suites, train PPO.

``oasmc-bench`` with no arguments runs the built-in ``paper`` suite: the paper's
two scenarios with every controller at 1 kHz, and at 100 Hz with PPO, writing a
fresh run folder under ``runs/`` with ``report.md``, ``results.csv``,
``results.json``, ``results.jsonl`` and ``figures/``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from oasmc_gym.bench.report import (
    ResultLog,
    atomic_write,
    markdown_report,
    new_run_dir,
    suite_config,
    versions,
    write_tables,
)
from oasmc_gym.bench.runner import Cell, cells_of, run_cells
from oasmc_gym.bench.scenarios import ScenarioError, builtin_suites, load_suite

__all__ = ["main"]


def _progress(total: int, desc: str) -> Any:
    try:
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit="cell", file=sys.stderr)
    except ImportError:

        class _Plain:
            def __init__(self) -> None:
                self.n = 0

            def update(self, k: int = 1) -> None:
                self.n += k
                print(f"\r{desc}: {self.n}/{total} cells", end="", file=sys.stderr, flush=True)

            def close(self) -> None:
                print(file=sys.stderr)

        return _Plain()


def _trace_path(run_dir: Path, cell_key: str) -> Path:
    scenario, controller, _ = cell_key.split("|")
    safe = f"{scenario}__{controller}".replace("/", "_").replace(":", "-")
    return run_dir / "traces" / f"{safe}.npz"


def _finish(run_dir: Path, suite: Any, config: dict[str, Any], log: ResultLog, all_cells: list[Cell],
            figures: bool) -> tuple[Path, list[str]]:
    rows = [r for r in log.read() if "error" not in r]
    done = {r["cell"] for r in rows}
    missing = [c.key for c in all_cells if c.key not in done]
    write_tables(run_dir, rows, config)
    fig_files: list[str] = []
    if figures and rows:
        from oasmc_gym.bench.figures import make_figures

        traces = {}
        for r in rows:
            p = _trace_path(run_dir, r["cell"])
            if p.exists():
                with np.load(p) as z:
                    traces[(r["scenario"], r["controller"])] = {k: z[k] for k in z.files}
        names = {sc.name: sc.make_env().unwrapped.state_names for sc in suite.scenarios}
        # The settings sweeps behind the claims feed the verdicts, not the figures.
        settings = {sc.base_name for sc in suite.scenarios if sc.claims}
        shown = [r for r in rows if str(r.get("scenario_base", "")) not in settings]
        files, why = make_figures(run_dir / "figures", traces, shown, names)
        ppo_envs = sorted({sc.env for sc in suite.scenarios if any(c.startswith("ppo") for c in sc.controllers)})
        from oasmc_gym.bench.figures import learning_curves

        files += learning_curves(run_dir / "figures", ppo_envs)
        fig_files = [f"figures/{f}" for f in files]
        if why:
            print(f"no figures: {why}", file=sys.stderr)
    report = markdown_report(suite, rows, config, fig_files, missing)
    errors = [r for r in log.read() if "error" in r]
    if errors:
        report += "\n## Cells that failed\n\n" + "\n".join(f"- `{e['cell']}`: {e['error']}" for e in errors) + "\n"
    atomic_write(run_dir / "report.md", report)
    return run_dir / "report.md", missing


def cmd_run(args: argparse.Namespace) -> int:
    try:
        suite = load_suite(args.suite)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.resume:
        run_dir = Path(args.resume)
        if not (run_dir / "config.json").exists():
            print(f"error: {run_dir} is not a run folder (no config.json)", file=sys.stderr)
            return 2
        config = json.loads((run_dir / "config.json").read_text(encoding="utf-8"))
    else:
        run_dir = new_run_dir(args.out, suite.name)
        config = {"suite": suite_config(suite), "versions": versions(),
                  "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "argv": sys.argv[1:]}
        atomic_write(run_dir / "config.json", json.dumps(config, indent=1))
    log = ResultLog(run_dir / "results.jsonl")
    all_cells = cells_of(suite.scenarios)
    done = {r["cell"] for r in log.read() if "error" not in r}
    todo = [c for c in all_cells if c.key not in done]
    # Traces (for figures) of the first seed, except in the settings sweeps behind the claims.
    first_seed = {(c.scenario.name, c.controller): c.scenario.seeds[0] for c in all_cells if not c.scenario.claims}
    print(f"{suite.name}: {len(all_cells)} cells ({len(todo)} to run) -> {run_dir}", file=sys.stderr)
    for w in dict.fromkeys(w for sc in suite.scenarios for w in sc.warnings):
        print(f"warning: {w}", file=sys.stderr)
    bar = _progress(len(todo), suite.name)
    interrupted = False
    try:
        for res in run_cells(todo, workers=args.workers, ray_address=args.ray,
                             keep_trace=lambda c: c.seed == first_seed.get((c.scenario.name, c.controller))):
            if res.row is None:
                log.append(res.cell_key, {"error": res.error})
            else:
                if res.trace is not None:
                    p = _trace_path(run_dir, res.cell_key)
                    p.parent.mkdir(exist_ok=True)
                    import io

                    buf = io.BytesIO()
                    np.savez_compressed(buf, **res.trace)
                    atomic_write(p, buf.getvalue())
                log.append(res.cell_key, res.row)
            bar.update(1)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    report, missing = _finish(run_dir, suite, config, log, all_cells, not args.no_figures)
    print(f"report: {report}", file=sys.stderr)
    if interrupted:
        print(f"interrupted: {len(missing)} cell(s) left; finish with: oasmc-bench run {args.suite} "
              f"--resume {run_dir}", file=sys.stderr)
        return 130
    print(report.read_text(encoding="utf-8") if args.print_report else "", end="")
    return 0


def cmd_list(_: argparse.Namespace) -> int:
    for name, path in sorted(builtin_suites().items()):
        suite = load_suite(path)
        n = sum(len(s.controllers) * len(s.seeds) for s in suite.scenarios)
        print(f"{name:<15} {len(suite.scenarios):3d} scenarios {n:5d} cells  {suite.description}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from oasmc_gym.bench.ppo import train

    res = train(args.env, seed=args.seed, total_timesteps=args.timesteps, out_dir=args.out, progress_bar=True)
    print(f"model: {res.model_path}\nbest checkpoint: {res.best_model_path}\n"
          f"learning curve: {res.learning_curve_csv}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="oasmc-bench", description=__doc__.split("\n\n")[0],
        epilog="Without a command, `run` is assumed: `oasmc-bench` runs the paper suite.")
    sub = parser.add_subparsers(dest="command")
    run = sub.add_parser("run", help="run a suite (the default command)")
    run.add_argument("suite", nargs="?", default="paper", help="a built-in suite name or a TOML file (default: paper)")
    run.add_argument("--out", default="runs", help="parent folder of run folders (default: runs)")
    run.add_argument("--workers", type=int, default=None, help="parallel processes (default: CPU count)")
    run.add_argument("--resume", default=None, help="complete the missing cells of an earlier run folder")
    run.add_argument("--ray", default=None, metavar="ADDRESS",
                     help="run one Ray task per cell on the cluster at ADDRESS ('local': a Ray instance here)")
    run.add_argument("--no-figures", action="store_true", help="skip the figures")
    run.add_argument("--print-report", action="store_true", help="print report.md when done")
    sub.add_parser("list", help="list the built-in suites")
    tr = sub.add_parser("train", help="train PPO for one env (reproduces the shipped policy)")
    tr.add_argument("env", choices=["OasmcPendulum-v0", "OasmcCartPole-v0"])
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--timesteps", type=int, default=None, help="default: the hyperparameter file's")
    tr.add_argument("--out", default=None, help="output folder (default: runs/ppo-<env>-<seed>)")
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("run", "list", "train", "-h", "--help"):
        argv = ["run", *argv]
    args = parser.parse_args(argv)
    if args.command == "list":
        return cmd_list(args)
    if args.command == "train":
        return cmd_train(args)
    if args.workers is not None and args.workers < 1:
        run.error("--workers must be >= 1")
    return cmd_run(args)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
