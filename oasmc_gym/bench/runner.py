"""Running benchmark cells: one episode of one controller in one scenario with one seed.

Every controller, learned agents (PPO, SAC, TD3 from their policy files)
included, runs in Rust through one episode engine (:func:`oasmc_gym.rollout`),
and every cell returns the same metrics (defined once in
:mod:`oasmc_gym.bench.metrics`), so all controllers are measured identically:
the sliding variable of a learned agent and of LQR is the one of the plant's
default SMC surface.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Generator, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any

import numpy as np

from oasmc_gym._ray import RAY_CONNECT_TIMEOUT, RayConnectError, check_ray_address, ray_tasks
from oasmc_gym.agents import ALGORITHMS, agent_variant
from oasmc_gym.bench.metrics import episode_metrics
from oasmc_gym.bench.scenarios import LEARNED_KINDS, Scenario, disturbance_bound, gain_check
from oasmc_gym.control import CONTROLLERS, Controller, LearnedPolicy
from oasmc_gym.rollout import rollout

__all__ = [
    "Cell",
    "CellResult",
    "RayConnectError",
    "cell_key",
    "cells_of",
    "check_ray_address",
    "run_cell",
    "run_cell_safe",
    "run_cells",
]

#: Trajectory arrays kept for figures (per cell, first seed only).
TRACE_KEYS = ("t", "x", "u", "s", "k1", "phi", "d")


@dataclass(frozen=True)
class Cell:
    """What one episode runs."""

    scenario: Scenario
    controller: str
    seed: int

    @property
    def key(self) -> str:
        """A stable identifier, also used to resume a run: the JSON array
        ``[scenario, controller, seed]`` (unambiguous whatever characters the names hold)."""
        return cell_key(self.scenario.name, self.controller, self.seed)


def cell_key(scenario: str, controller: str, seed: int) -> str:
    """The key of the cell ``(scenario, controller, seed)`` (see :attr:`Cell.key`)."""
    return json.dumps([scenario, controller, int(seed)], ensure_ascii=False)


@dataclass
class CellResult:
    """The metrics of one cell, plus its trajectory when it is kept for figures.

    A cell that raised has ``row = None`` and the error's text in ``error``:
    one failing controller never takes the finished cells down with it.
    """

    cell_key: str
    row: dict[str, Any] | None
    trace: dict[str, np.ndarray] | None
    error: str | None = None


def cells_of(scenarios: Iterable[Scenario]) -> list[Cell]:
    """Every (scenario, controller, seed) cell, in a fixed order."""
    return [Cell(sc, c, seed) for sc in scenarios for c in sc.controllers for seed in sc.seeds]


def _controller(sc: Scenario, entry: str, env: Any) -> Controller:
    """The controller of a scenario entry, built from ``env`` (the nominal design env).

    A learned agent's entry (``ppo``, ``sac``, ``td3``) takes one optional
    parameter, ``path``, a policy file; by default it is the shipped agent of
    that algorithm for the scenario's env, or its variant when the entry's label
    names a shipped one (``ppo:robust``). It runs in Rust like the others.
    """
    kind = sc.controller_kind(entry)
    params = dict(sc.params.get(entry, {}))
    if kind in ALGORITHMS:
        path = params.pop("path", None)
        if params:
            raise ValueError(f"{kind} takes only the parameter 'path', got {sorted(params)}")
        label = entry.split(":", 1)[1] if ":" in entry else None
        variant = None if path is not None else agent_variant(kind, sc.env, label)
        return LearnedPolicy.from_env(env, path, algorithm=kind, variant=variant)
    return CONTROLLERS[kind].from_env(env, **params)


def _episode(cell: Cell) -> tuple[dict[str, Any], float, Controller, Any]:
    """One closed-loop episode: the trajectory, the controller's wall time, the
    controller and the design env it was built from (reused for the row's
    gain and training-box fields, so no cell builds either twice)."""
    sc = cell.scenario
    design_env = sc.make_env(cell.seed)
    ctrl = _controller(sc, cell.controller, design_env)
    env = sc.make_env(cell.seed, true_plant=True) if sc.true_kwargs else design_env
    t0 = time.perf_counter()
    tr = rollout(env, ctrl, state=list(sc.state) if sc.state is not None else None, seed=cell.seed)
    wall = time.perf_counter() - t0
    traj = tr.as_dict()
    # Reaching is measured on the true state, not on the controller's noisy
    # measurement of it.
    traj["s"] = traj["s_true"]
    return traj, wall, ctrl, design_env


def _stability(x: np.ndarray, terminated: bool) -> dict[str, float]:
    """Boundedness of the closed loop: ``stable`` is 1 when the episode did not
    terminate and the largest ‖x‖ over its last quarter is below ‖x(0)‖ (the
    state came back and stays back, residual oscillation allowed)."""
    norms = np.linalg.norm(x, axis=1)
    tail = float(norms[-max(1, len(norms) // 4) :].max())
    initial = float(norms[0])
    ok = (not terminated) and np.isfinite(tail) and tail < max(initial, 1e-12)
    return {"initial_error": initial, "tail_error": tail, "stable": float(ok)}


def _adaptation(traj: dict[str, Any]) -> dict[str, float]:
    """What the adaptation laws did: k1 and φ at the start and end, their extremes,
    the first time φ reached 0 (nan if never), and φ's spread over the last
    quarter (0 when φ has converged). All nan for a controller without k1, φ."""
    t = np.asarray(traj["t"], dtype=float)
    k1 = np.asarray(traj["k1"], dtype=float)
    phi = np.asarray(traj["phi"], dtype=float)
    nan = float("nan")
    out = dict.fromkeys(
        (
            "k1_initial",
            "final_k1",
            "k1_lowest",
            "k1_highest",
            "phi_initial",
            "final_phi",
            "phi_lowest",
            "phi_zero_time",
            "phi_tail_spread",
        ),
        nan,
    )
    if k1.size and np.isfinite(k1).any():
        out.update(
            k1_initial=float(k1[0]),
            final_k1=float(k1[-1]),
            k1_lowest=float(np.nanmin(k1)),
            k1_highest=float(np.nanmax(k1)),
        )
    if phi.size and np.isfinite(phi).any():
        tail = phi[-max(1, phi.size // 4) :]
        zero = np.flatnonzero(phi <= 0.0)
        out.update(
            phi_initial=float(phi[0]),
            final_phi=float(phi[-1]),
            phi_lowest=float(np.nanmin(phi)),
            phi_zero_time=float(t[zero[0]] - t[0]) if zero.size else nan,
            phi_tail_spread=float(np.nanmax(tail) - np.nanmin(tail)),
        )
    return out


def _gains(ctrl: Controller, env: Any) -> dict[str, float]:
    """The disturbance bound the sliding gain must dominate (γ_d·max|d|, γ_d of the
    entry's own surface: the default SMC surface for learned agents and LQR) and the
    largest gain the entry's law can use (nan for a controller without one)."""
    dist = disturbance_bound(env.unwrapped.disturbance)
    bound, gain, _ = gain_check(ctrl, dist)
    if math.isnan(bound) and dist is not None:
        bound = float(ctrl._core.disturbance_gain) * dist
    return {"disturbance_bound": bound, "gain_limit": gain}


def _default_box(sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """The env class's default initial-state box (its ``init_low``/``init_high`` defaults)."""
    import inspect

    cls = type(sc.make_env().unwrapped)
    params = inspect.signature(cls.__init__).parameters
    return (np.asarray(params["init_low"].default, dtype=float), np.asarray(params["init_high"].default, dtype=float))


def _training_box(sc: Scenario, policy: Controller) -> tuple[np.ndarray, np.ndarray]:
    """The initial-state box a learned agent was trained on: the ``init_low``/``init_high``
    of its training env as recorded in its policy file (``training.hyperparams.env``),
    else the env's default box (the registered env's reset distribution)."""
    lo, hi = _default_box(sc)
    meta: Any = getattr(policy, "metadata", {}) or {}
    env_hp = ((meta.get("training") or {}).get("hyperparams") or {}).get("env") or {}
    if "init_low" in env_hp and "init_high" in env_hp:
        lo = np.asarray(env_hp["init_low"], dtype=float)
        hi = np.asarray(env_hp["init_high"], dtype=float)
    return lo, hi


def _in_training_box(sc: Scenario, policy: Controller) -> float:
    """1 if the scenario's initial state (or its whole start box) lies inside the box the
    learned agent ``policy`` was trained on; else 0."""
    lo, hi = _training_box(sc, policy)
    if sc.state is not None:
        x_lo = x_hi = np.asarray(sc.state, dtype=float)
    else:
        d_lo, d_hi = _default_box(sc)
        x_lo = np.asarray(sc.env_kwargs.get("init_low", d_lo), dtype=float)
        x_hi = np.asarray(sc.env_kwargs.get("init_high", d_hi), dtype=float)
    return float(bool(np.all(x_lo >= lo - 1e-12) and np.all(x_hi <= hi + 1e-12)))


def run_cell(cell: Cell, keep_trace: bool = False) -> CellResult:
    """Run one cell and compute its metrics (the same ones for every controller)."""
    sc = cell.scenario
    traj, wall, ctrl, env = _episode(cell)
    u_max = env.unwrapped.max_input
    steps = int(traj["steps"])
    metrics = episode_metrics(
        traj,
        dt=sc.dt,
        u_max=u_max,
        horizon=sc.horizon,
        bands=sc.bands,
        success_tol=sc.success_tol,
        compute_time_per_step=wall / max(steps, 1),
    )
    row: dict[str, Any] = {
        "scenario": sc.name,
        "scenario_base": sc.base_name,
        "env": sc.env,
        "controller": cell.controller,
        "seed": cell.seed,
        "dt": sc.dt,
        "horizon": sc.horizon,
        "success_tol": sc.success_tol,
        "sweep_key": sc.sweep_point[0] if sc.sweep_point else "",
        "sweep_value": sc.sweep_point[1] if sc.sweep_point else "",
        "steps": steps,
        "terminated": bool(traj["terminated"]),
        **{k: float(v) for k, v in metrics.items()},
        **_stability(np.asarray(traj["x"]), bool(traj["terminated"])),
        **_adaptation(traj),
        **_gains(ctrl, env),
    }
    if sc.controller_kind(cell.controller) in LEARNED_KINDS:
        row["start_in_training_box"] = _in_training_box(sc, ctrl)
    trace = {k: np.asarray(traj[k]) for k in TRACE_KEYS} if keep_trace else None
    return CellResult(cell.key, row, trace)


def run_cell_safe(cell: Cell, keep_trace: bool = False) -> CellResult:
    """:func:`run_cell`, with an exception turned into a failed :class:`CellResult`."""
    try:
        return run_cell(cell, keep_trace)
    except Exception as exc:  # reported per cell, the run goes on
        return CellResult(cell.key, None, None, f"{type(exc).__name__}: {exc}")


def _die_with(parent: int) -> None:
    """Worker initializer: end this worker when the process that started the run dies.

    A daemon thread checks once a second that the run's process ``parent`` is
    still alive and that this worker's parent is unchanged, and exits the
    worker when not; so a ``kill -9`` of ``oasmc-bench`` leaves no worker
    behind. (The workers' parent is the forkserver, not the run, and the
    forkserver outlives a killed run, so a parent-death signal alone does not
    do it; on Linux one is still set, ``prctl(PR_SET_PDEATHSIG)``, for when
    the forkserver itself is killed.) SIGINT is ignored: Ctrl-C reaches the
    whole process group, and the run, not each worker, decides what to do.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass
    ppid = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(1.0)
            try:
                os.kill(parent, 0)
                alive = os.getppid() == ppid
            except ProcessLookupError:
                alive = False
            except PermissionError:  # the pid exists (reused by another user's process: cannot tell)
                alive = os.getppid() == ppid
            if not alive:
                os._exit(1)

    threading.Thread(target=watch, name="oasmc-bench-parent-watch", daemon=True).start()


def _run_indexed(args: tuple[Cell, bool]) -> CellResult:
    return run_cell_safe(*args)


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Stop a pool at once: cancel what has not started and end the workers mid-cell
    (a cell is deterministic and is run again on resume).

    A worker ended while it was sending a result leaves half a message in the
    result pipe, and the pool's manager thread then waits for the rest forever;
    ``shutdown(wait=True)`` would wait for that thread. So the workers are ended
    and reaped first, then the parent's copy of the pipe's write end is closed
    (the manager thread sees end-of-file and stops), and the pool is shut down
    without waiting.
    """
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for proc in procs:
        with contextlib.suppress(OSError, AttributeError):
            proc.terminate()
    for proc in procs:
        try:
            proc.join(timeout=5.0)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=5.0)
        except (OSError, AttributeError, AssertionError):
            pass
    writer = getattr(getattr(pool, "_result_queue", None), "_writer", None)
    if writer is not None:
        with contextlib.suppress(OSError):
            writer.close()
    pool.shutdown(wait=False, cancel_futures=True)


def _run_cells_ray(
    cells: list[Cell], keep_trace: Callable[[Cell], bool], address: str, timeout: float = RAY_CONNECT_TIMEOUT
) -> Iterator[CellResult]:
    """One Ray task per cell (:func:`oasmc_gym._ray.ray_tasks`)."""
    for (cell, _), res, err in ray_tasks(_run_indexed, [(c, keep_trace(c)) for c in cells], address, timeout=timeout):
        yield res if err is None else CellResult(cell.key, None, None, err)


def run_cells(
    cells: list[Cell],
    *,
    workers: int | None = None,
    keep_trace: Callable[[Cell], bool] = lambda c: False,
    ray_address: str | None = None,
    ray_timeout: float = RAY_CONNECT_TIMEOUT,
) -> Generator[CellResult, None, None]:
    """Run cells, yielding results as they finish: in parallel processes when
    ``workers > 1``, or as Ray tasks when ``ray_address`` is given (an address or
    ``"local"``). Every cell is deterministic, so all ways give the same rows.

    Worker processes end with the process that started them (even after a
    SIGKILL of it), and an exception in the consumer (Ctrl-C, SIGTERM, a full
    disk) ends them at once."""
    if ray_address is not None:
        yield from _run_cells_ray(cells, keep_trace, ray_address, ray_timeout)
        return
    if workers is None:
        workers = os.cpu_count() or 1
    if workers <= 1 or len(cells) <= 1:
        for c in cells:
            yield run_cell_safe(c, keep_trace(c))
        return
    import multiprocessing as mp

    ctx = mp.get_context("forkserver")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_die_with, initargs=(os.getpid(),))
    try:
        futures = {pool.submit(_run_indexed, (c, keep_trace(c))): c for c in cells}
        for fut in as_completed(futures):
            try:
                res = fut.result()
            except Exception as exc:  # a worker died (e.g. a crashing PPO run)
                res = CellResult(futures[fut].key, None, None, f"{type(exc).__name__}: {exc}")
            yield res
    except BaseException:  # Ctrl-C, SIGTERM, a full disk in the consumer, or the consumer stopped early
        _terminate(pool)
        raise
    pool.shutdown(wait=True)
