"""``oasmc-bench``: run a benchmark suite, list the suites, train learned agents.

``oasmc-bench`` with no arguments runs the built-in ``paper`` suite: the paper's
two scenarios with every controller at 1 kHz, and at 100 Hz with PPO, writing a
fresh run folder under ``runs/`` with ``report.md``, ``results.csv``,
``results.json``, ``results.jsonl`` and ``figures/`` (and ``targets.json``, the learned
agents against their targets, for a suite that states targets).
"""

from __future__ import annotations

import argparse
import errno
import hashlib
import io
import json
import re
import signal
import sys
import time
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from oasmc_gym.bench.report import (
    ResultLog,
    RunFolderBusy,
    RunLock,
    atomic_write,
    markdown_report,
    new_run_dir,
    suite_config,
    suite_hash,
    versions,
    write_tables,
)
from oasmc_gym.bench.runner import (
    RAY_CONNECT_TIMEOUT,
    Cell,
    RayConnectError,
    cells_of,
    check_ray_address,
    run_cells,
)
from oasmc_gym.bench.scenarios import ScenarioError, builtin_suites, load_suite
from oasmc_gym.bench.sweeps import sweeps_document
from oasmc_gym.bench.targets import targets_document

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


#: Exit codes of ``oasmc-bench run``.
EXIT_OK = 0
EXIT_CELLS_FAILED = 1  # the run finished and its report is written, but some cells raised
EXIT_USAGE = 2  # a bad suite, argument or run folder (nothing was run)
EXIT_IO = 3  # the run folder cannot be written (read-only, full disk); every finished cell is kept
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT)
EXIT_TERMINATED = 143  # SIGTERM (128 + SIGTERM)


class _Terminated(KeyboardInterrupt):
    """SIGTERM, handled like Ctrl-C: stop the workers, keep what finished, write the report."""


class _RunFolderError(Exception):
    """A run folder that cannot be resumed (the message says why)."""


def _trace_path(run_dir: Path, cell: Cell) -> Path:
    """``traces/<scenario>__<controller>.npz``, with any character outside ``[A-Za-z0-9._=,+-]``
    replaced, and a short hash of the cell so two names never share a file."""
    safe = re.sub(r"[^A-Za-z0-9._=,+-]", "_", f"{cell.scenario.name}__{cell.controller}")[:150]
    tag = hashlib.sha256(f"{cell.scenario.name}\0{cell.controller}".encode()).hexdigest()[:8]
    return run_dir / "traces" / f"{safe}-{tag}.npz"


def _finish(
    run_dir: Path, suite: Any, config: dict[str, Any], log: ResultLog, all_cells: list[Cell], figures: bool
) -> tuple[Path, list[str], list[dict[str, Any]]]:
    """Write the tables, figures and report; return the report's path, the missing cells and the failures."""
    by_key = {c.key: c for c in all_cells}
    finished, failed, warnings = log.load(by_key)
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    # The suite's cell order, not the log's: parallel cells finish in any order, and the tables,
    # summaries and documents must be the same for the same cells.
    rows = [finished[c.key] for c in all_cells if c.key in finished]
    missing = [c.key for c in all_cells if c.key not in finished]
    write_tables(run_dir, rows, config)
    targets = targets_document(suite, rows, config, missing_cells=len(missing))
    if targets["scenarios"]:
        atomic_write(run_dir / "targets.json", json.dumps(targets, indent=1, allow_nan=False))
    sweeps = sweeps_document(suite, rows, config, missing_cells=len(missing))
    if sweeps["scenarios"]:
        atomic_write(run_dir / "sweeps.json", json.dumps(sweeps, indent=1, allow_nan=False))
    fig_files: list[str] = []
    if figures and rows:
        from oasmc_gym.bench.figures import make_figures

        traces = {}
        for r in rows:
            p = _trace_path(run_dir, by_key[r["cell"]])
            if p.exists():
                try:
                    with np.load(p) as z:
                        traces[(r["scenario"], r["controller"])] = {k: z[k] for k in z.files}
                except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:  # damaged from outside
                    print(f"warning: {p}: unreadable trace ({exc}); its figures are left out", file=sys.stderr)
        names = {sc.name: sc.make_env().unwrapped.state_names for sc in suite.scenarios}
        # The settings sweeps behind the claims feed the verdicts, not the figures.
        settings = {sc.base_name for sc in suite.scenarios if sc.claims}
        # The per-training-seed entries feed the targets table, not the figures.
        seed_entries = {(sc.name, e) for sc in suite.scenarios for e in sc.seed_entries}
        shown = [
            r
            for r in rows
            if str(r.get("scenario_base", "")) not in settings and (r["scenario"], r["controller"]) not in seed_entries
        ]
        files, why = make_figures(run_dir / "figures", traces, shown, names)
        ppo_envs = sorted({sc.env for sc in suite.scenarios if any(c.startswith("ppo") for c in sc.controllers)})
        from oasmc_gym.bench.figures import learning_curves

        files += learning_curves(run_dir / "figures", ppo_envs)
        fig_files = [f"figures/{f}" for f in files]
        if why:
            print(f"no figures: {why}", file=sys.stderr)
    report = markdown_report(suite, rows, config, fig_files, missing)
    errors = list(failed.values())
    if errors:
        report += "\n## Cells that failed\n\n" + "\n".join(f"- `{e['cell']}`: {e['error']}" for e in errors) + "\n"
    atomic_write(run_dir / "report.md", report)
    return run_dir / "report.md", missing, errors


def _read_config(run_dir: Path, suite: Any) -> dict[str, Any]:
    """config.json of a run folder to resume, checked to belong to ``suite``."""
    path = run_dir / "config.json"
    try:
        config = json.loads(path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _RunFolderError(f"{path} is damaged (not JSON: {exc}); it cannot be resumed: start a fresh run") from None
    if not isinstance(config, dict) or not isinstance(config.get("suite"), dict):
        raise _RunFolderError(f"{path} holds no suite; it cannot be resumed: start a fresh run")
    stored = config.get("suite_hash")
    if not isinstance(stored, str):  # written before config.json stored the hash: hash what it stores
        stored = suite_hash(config["suite"])
    current = suite_hash(suite_config(suite))
    if stored != current:
        raise _RunFolderError(
            f"{run_dir} belongs to suite {config['suite'].get('name')!r} (hash {stored[:12]}) but this is suite "
            f"{suite.name!r} from {suite.source} (hash {current[:12]}): resume it with the suite it was started "
            "with, or start a fresh run"
        )
    return config


def _resumed_suite(run_dir: Path) -> str:
    """The suite a run folder was started with (its config.json's source), for ``--resume`` without a suite;
    ``paper`` when config.json cannot tell (the resume then reports what is wrong with the folder)."""
    try:
        source = json.loads((run_dir / "config.json").read_bytes().decode("utf-8"))["suite"]["source"]
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
        return "paper"
    if not isinstance(source, str):
        return "paper"
    builtin = {str(v): k for k, v in builtin_suites().items()}
    return builtin.get(source, source)


def _io_error(exc: OSError) -> str:
    where = exc.filename if exc.filename is not None else "the run folder"
    verb = "write" if exc.errno in _WRITE_ERRORS else "use"
    return f"cannot {verb} {where}: {exc.strerror or exc}"


_WRITE_ERRORS = {errno.ENOSPC, errno.EROFS, errno.EDQUOT, errno.EFBIG, errno.EACCES, errno.EPERM}


def cmd_run(args: argparse.Namespace) -> int:
    """``oasmc-bench run``: see the exit codes above."""
    if args.suite is None:
        args.suite = _resumed_suite(Path(args.resume)) if args.resume else "paper"
    try:
        suite = load_suite(args.suite)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.ray is not None:
        try:
            check_ray_address(args.ray, args.ray_timeout)
        except RayConnectError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_USAGE
    lock: RunLock | None = None
    run_dir: Path | None = None
    try:
        if args.resume:
            run_dir = Path(args.resume)
            if not (run_dir / "config.json").is_file():
                print(f"error: {run_dir} is not a run folder (no config.json)", file=sys.stderr)
                return EXIT_USAGE
            lock = RunLock(run_dir).acquire()
            config = _read_config(run_dir, suite)
        else:
            run_dir = new_run_dir(args.out, suite.name)
            lock = RunLock(run_dir).acquire()
            cfg = suite_config(suite)
            config = {
                "suite": cfg,
                "suite_hash": suite_hash(cfg),
                "versions": versions(),
                "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "argv": sys.argv[1:],
            }
            atomic_write(run_dir / "config.json", json.dumps(config, indent=1))
        return _run(args, suite, run_dir, config)
    except (RunFolderBusy, _RunFolderError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"error: {_io_error(exc)}", file=sys.stderr)
        if run_dir is not None and (run_dir / "config.json").is_file():
            print(
                f"every finished cell is kept in {run_dir / 'results.jsonl'}; when the disk is writable, "
                f"finish with: oasmc-bench run {args.suite} --resume {run_dir}",
                file=sys.stderr,
            )
        return EXIT_IO
    finally:
        if lock is not None:
            lock.release()


def _run(args: argparse.Namespace, suite: Any, run_dir: Path, config: dict[str, Any]) -> int:
    log = ResultLog(run_dir / "results.jsonl")
    all_cells = cells_of(suite.scenarios)
    finished, _, warnings = log.load({c.key: c for c in all_cells})
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    todo = [c for c in all_cells if c.key not in finished]
    # Traces (for figures) of the first seed, except in the settings sweeps behind the claims.
    first_seed = {(c.scenario.name, c.controller): c.scenario.seeds[0] for c in all_cells if not c.scenario.claims}
    print(f"{suite.name}: {len(all_cells)} cells ({len(todo)} to run) -> {run_dir}", file=sys.stderr)
    for w in dict.fromkeys(w for sc in suite.scenarios for w in sc.warnings):
        print(f"warning: {w}", file=sys.stderr)
    bar = _progress(len(todo), suite.name)
    by_key = {c.key: c for c in todo}
    interrupted: int | None = None

    def on_term(signum: int, frame: Any) -> None:
        raise _Terminated

    try:
        previous = signal.signal(signal.SIGTERM, on_term)
    except ValueError:  # not the main thread: SIGTERM keeps its default action
        previous = None
    results = run_cells(
        todo,
        workers=args.workers,
        ray_address=args.ray,
        ray_timeout=args.ray_timeout,
        keep_trace=lambda c: (
            c.seed == first_seed.get((c.scenario.name, c.controller)) and c.controller not in c.scenario.seed_entries
        ),
    )
    try:
        for res in results:
            if res.row is None:
                log.append(res.cell_key, {"error": res.error})
            else:
                if res.trace is not None:
                    p = _trace_path(run_dir, by_key[res.cell_key])
                    p.parent.mkdir(exist_ok=True)
                    buf = io.BytesIO()
                    np.savez_compressed(buf, allow_pickle=False, **res.trace)
                    atomic_write(p, buf.getvalue())
                log.append(res.cell_key, res.row)
            bar.update(1)
    except _Terminated:
        interrupted = EXIT_TERMINATED
    except KeyboardInterrupt:
        interrupted = EXIT_INTERRUPTED
    finally:
        results.close()  # ends the worker processes now, whatever happened
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        bar.close()
    report, missing, errors = _finish(run_dir, suite, config, log, all_cells, not args.no_figures)
    print(f"report: {report}", file=sys.stderr)
    if interrupted is not None:
        print(
            f"interrupted: {len(missing)} cell(s) left; finish with: oasmc-bench run {args.suite} --resume {run_dir}",
            file=sys.stderr,
        )
        return interrupted
    print(report.read_text(encoding="utf-8") if args.print_report else "", end="")
    if errors:
        print(
            f"error: {len(errors)} cell(s) failed (listed in {report}); rerun them with: oasmc-bench run "
            f"{args.suite} --resume {run_dir}",
            file=sys.stderr,
        )
        return EXIT_CELLS_FAILED
    return EXIT_OK


def cmd_list(_: argparse.Namespace) -> int:
    for name, path in sorted(builtin_suites().items()):
        suite = load_suite(path)
        n = sum(len(s.controllers) * len(s.seeds) for s in suite.scenarios)
        print(f"{name:<15} {len(suite.scenarios):3d} scenarios {n:5d} cells  {suite.description}")
    return 0


def _seed_list(text: str) -> list[int]:
    """``"0-4"``, ``"3"``, ``"0,2,5"`` or ``"0-2,7"`` -> sorted distinct seeds >= 0."""
    seeds: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        a, dash, b = part.partition("-")
        try:
            lo = int(a)
            hi = int(b) if dash else lo
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"invalid seed range {text!r}: expected N, A-B with 0 <= A <= B, or a comma-separated list of them"
            ) from None
        if lo > hi:
            raise argparse.ArgumentTypeError(f"invalid seed range {part!r}: the first seed must not exceed the last")
        seeds.update(range(lo, hi + 1))
    return sorted(seeds)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid --timesteps {text!r}: expected an integer >= 1") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"invalid --timesteps {value}: must be >= 1")
    return value


def _override(text: str) -> tuple[str, Any]:
    from oasmc_gym._compat import tomllib

    key, eq, value = text.partition("=")
    if not eq or not key.strip():
        raise argparse.ArgumentTypeError(f"invalid --set {text!r}: expected KEY=TOML_VALUE, e.g. algo.gamma=0.99")
    try:
        return key.strip(), tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError as exc:
        raise argparse.ArgumentTypeError(f"invalid --set {text!r}: the value is not TOML ({exc})") from None


def cmd_train(args: argparse.Namespace) -> int:
    try:
        from oasmc_gym.agents.train import default_run_dir, train_seeds
    except ImportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    root = default_run_dir(args.algo, args.env, args.variant, args.out)
    print(
        f"training {args.algo} on {args.env} ({args.variant}), seeds {args.seeds} -> {root}/seed<k>/", file=sys.stderr
    )
    try:
        outcomes = train_seeds(
            args.algo,
            args.env,
            args.seeds,
            root,
            total_timesteps=args.timesteps,
            variant=args.variant,
            overrides=dict(args.set),
            ray_address=args.ray,
            ray_timeout=args.ray_timeout,
            progress_bar=not args.no_progress and args.ray is None,
            verbose=args.verbose,
        )
    except (ConnectionError, ValueError, KeyError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    failed = [o for o in outcomes if o.error is not None]
    for o in outcomes:
        if o.error is None:
            s = o.summary or {}
            print(
                f"seed {o.seed}: best validation cost {s['best_validation_cost']:.4g} at {s['best_timesteps']} steps, "
                f"final {s['final_validation_cost']:.4g}, {s['total_timesteps']} steps in {s['wall_time_s']:.0f} s "
                f"-> {o.out_dir}"
            )
        else:
            print(f"seed {o.seed}: FAILED: {o.error} (traceback in {o.out_dir / 'error.txt'})")
    if failed:
        print(f"error: {len(failed)} of {len(outcomes)} seeds failed: {[o.seed for o in failed]}", file=sys.stderr)
        return 1
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="oasmc-bench",
        description=__doc__.split("\n\n")[0],
        epilog="Without a command, `run` is assumed: `oasmc-bench` runs the paper suite. Exit codes of run: "
        "0 every cell finished; 1 some cells failed (the report lists them); 2 a bad suite, argument or "
        "run folder; 3 the run folder cannot be written (read-only or full disk; finished cells kept); "
        "130 Ctrl-C; 143 SIGTERM.",
    )
    from oasmc_gym import __version__

    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command")
    run = sub.add_parser("run", help="run a suite (the default command)")
    run.add_argument(
        "suite",
        nargs="?",
        default=None,
        help="a built-in suite name or a TOML file (default: paper; with --resume: the folder's suite)",
    )
    run.add_argument("--out", default="runs", help="parent folder of run folders (default: runs)")
    run.add_argument("--workers", type=int, default=None, help="parallel processes (default: CPU count)")
    run.add_argument("--resume", default=None, help="complete the missing cells of an earlier run folder")
    run.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run one Ray task per cell on the cluster at ADDRESS ('local': a Ray instance here)",
    )
    run.add_argument(
        "--ray-timeout",
        type=float,
        default=RAY_CONNECT_TIMEOUT,
        metavar="SECONDS",
        help=f"give up when the Ray head at ADDRESS does not answer within SECONDS (default: {RAY_CONNECT_TIMEOUT:g})",
    )
    run.add_argument("--no-figures", action="store_true", help="skip the figures")
    run.add_argument("--print-report", action="store_true", help="print report.md when done")
    sub.add_parser("list", help="list the built-in suites")
    tr = sub.add_parser(
        "train",
        help="train PPO, SAC or TD3 over seeds (reproduces the shipped agents)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Train one algorithm on one env, one run per seed, with the hyperparameters of "
        "oasmc_gym/agents/hyperparams/<algo>.toml.",
        epilog="Each seed writes OUT/<algo>-<env>-<variant>/seed<k>/: model.zip and vecnormalize.pkl (final),\n"
        "best_model.zip and best_vecnormalize.pkl (the checkpoint with the lowest validation cost, the\n"
        "averaged policy's among the candidates with eval.average_steps; with selection.checkpoints = k\n"
        "the cheapest on the selection set of the k kept in checkpoints/), learning_curve.csv/.json,\n"
        "train_info.json (config, budget, wall time, versions), train.log, and policy.npz (the exported\n"
        "best checkpoint) when the exporter is installed.\n"
        "A seed that fails writes error.txt there; the others still run (exit status 1).\n"
        "Needs the [rl] extra (torch, stable-baselines3); --ray needs the [ray] extra.",
    )
    tr.add_argument("algo", choices=["ppo", "sac", "td3"], help="the algorithm")
    tr.add_argument("env", choices=["OasmcPendulum-v0", "OasmcCartPole-v0"], help="the env id")
    tr.add_argument(
        "--seeds",
        type=_seed_list,
        default=[0],
        metavar="RANGE",
        help="training seeds: N, A-B (inclusive) or a comma-separated list (default: 0)",
    )
    tr.add_argument(
        "--timesteps",
        type=_positive_int,
        default=None,
        metavar="N",
        help="env steps per seed (default: the hyperparameter file's total_timesteps)",
    )
    tr.add_argument(
        "--out", default="runs/train", metavar="DIR", help="parent folder of the run folders (default: runs/train)"
    )
    tr.add_argument(
        "--variant",
        choices=["default", "robust"],
        default="default",
        help="robust: domain randomization over masses and disturbances (default: default)",
    )
    tr.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="one Ray task per seed on the cluster at HOST:PORT, or 'local' (a Ray instance here)",
    )
    tr.add_argument(
        "--ray-timeout",
        type=float,
        default=30.0,
        metavar="S",
        help="seconds to wait for the Ray cluster's address to answer (default: 30)",
    )
    tr.add_argument(
        "--set",
        action="append",
        default=[],
        type=_override,
        metavar="KEY=VALUE",
        help="override one hyperparameter (dotted key, TOML value), e.g. --set algo.gamma=0.99",
    )
    tr.add_argument("--no-progress", action="store_true", help="no progress bar")
    tr.add_argument("--verbose", action="store_true", help="print the learning curve as it is measured")
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("run", "list", "train", "-h", "--help", "--version"):
        argv = ["run", *argv]
    args = parser.parse_args(argv)
    if args.command == "list":
        return cmd_list(args)
    if args.command == "train":
        return cmd_train(args)
    if args.workers is not None and not 1 <= args.workers <= 1024:
        run.error(f"--workers must be an integer in [1, 1024], got {args.workers}")
    if not (args.ray_timeout > 0 and args.ray_timeout <= 3600):
        run.error(f"--ray-timeout must be a number of seconds in (0, 3600], got {args.ray_timeout}")
    return cmd_run(args)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
