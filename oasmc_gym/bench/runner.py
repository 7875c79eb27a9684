"""Running benchmark cells: one episode of one controller in one scenario with one seed.

Every controller, learned agents (PPO, SAC, TD3 from their policy files)
included, runs in Rust through one episode engine (:func:`oasmc_gym.rollout`),
and every cell returns the same metrics (defined once in
:mod:`oasmc_gym.bench.metrics`), so all controllers are measured identically:
the sliding variable of a learned agent and of LQR is the one of the plant's
default SMC surface.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any

import numpy as np

from oasmc_gym.bench.metrics import episode_metrics
from oasmc_gym.bench.scenarios import Scenario
from oasmc_gym.agents import ALGORITHMS
from oasmc_gym.control import CONTROLLERS, Controller, LearnedPolicy
from oasmc_gym.rollout import rollout

__all__ = ["Cell", "CellResult", "cells_of", "run_cell", "run_cell_safe", "run_cells"]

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
        """A stable identifier, also used to resume a run."""
        return f"{self.scenario.name}|{self.controller}|{self.seed}"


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
    that algorithm for the scenario's env. It runs in Rust like the others.
    """
    kind = sc.controller_kind(entry)
    params = dict(sc.params.get(entry, {}))
    if kind in ALGORITHMS:
        path = params.pop("path", None)
        if params:
            raise ValueError(f"{kind} takes only the parameter 'path', got {sorted(params)}")
        return LearnedPolicy.from_env(env, path, algorithm=kind)
    return CONTROLLERS[kind].from_env(env, **params)


def _classical_episode(cell: Cell) -> tuple[dict[str, Any], float]:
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
    return traj, wall


def _stability(x: np.ndarray, terminated: bool) -> dict[str, float]:
    """Boundedness of the closed loop: ``stable`` is 1 when the episode did not
    terminate and the largest ‖x‖ over its last quarter is below ‖x(0)‖ (the
    state came back and stays back, residual oscillation allowed)."""
    norms = np.linalg.norm(x, axis=1)
    tail = float(norms[-max(1, len(norms) // 4):].max())
    initial = float(norms[0])
    ok = (not terminated) and np.isfinite(tail) and tail < max(initial, 1e-12)
    return {"initial_error": initial, "tail_error": tail, "stable": float(ok)}


def run_cell(cell: Cell, keep_trace: bool = False) -> CellResult:
    """Run one cell and compute its metrics."""
    sc = cell.scenario
    traj, wall = _classical_episode(cell)
    env = sc.make_env(cell.seed)
    u_max = env.unwrapped.max_input
    steps = int(traj["steps"])
    metrics = episode_metrics(traj, dt=sc.dt, u_max=u_max, compute_time_per_step=wall / max(steps, 1))
    row: dict[str, Any] = {
        "scenario": sc.name,
        "env": sc.env,
        "controller": cell.controller,
        "seed": cell.seed,
        "dt": sc.dt,
        "sweep_key": sc.sweep_point[0] if sc.sweep_point else "",
        "sweep_value": sc.sweep_point[1] if sc.sweep_point else "",
        "steps": steps,
        "terminated": bool(traj["terminated"]),
        **{k: float(v) for k, v in metrics.items()},
        **_stability(np.asarray(traj["x"]), bool(traj["terminated"])),
        "final_k1": float(traj["k1"][-1]) if steps else float("nan"),
        "final_phi": float(traj["phi"][-1]) if steps else float("nan"),
    }
    trace = {k: np.asarray(traj[k]) for k in TRACE_KEYS} if keep_trace else None
    return CellResult(cell.key, row, trace)


def run_cell_safe(cell: Cell, keep_trace: bool = False) -> CellResult:
    """:func:`run_cell`, with an exception turned into a failed :class:`CellResult`."""
    try:
        return run_cell(cell, keep_trace)
    except Exception as exc:  # noqa: BLE001 - reported per cell, the run goes on
        return CellResult(cell.key, None, None, f"{type(exc).__name__}: {exc}")


def _run_indexed(args: tuple[Cell, bool]) -> CellResult:
    return run_cell_safe(*args)


def _run_cells_ray(cells: list[Cell], keep_trace: Callable[[Cell], bool], address: str) -> Iterator[CellResult]:
    """One Ray task per cell; ``address="local"`` starts a Ray instance on this machine.

    (Ray's old ``local_mode`` is gone from current Ray; a local instance is the
    same code path as a cluster, with workers on this machine.)
    """
    try:
        import ray
    except ImportError:
        raise RuntimeError("--ray needs Ray: pip install 'oasmc-gym[ray]'") from None
    started = not ray.is_initialized()
    if started:
        ray.init(address=None if address == "local" else address, include_dashboard=False,
                 log_to_driver=False, configure_logging=False)
    try:
        task = ray.remote(num_cpus=1)(_run_indexed)
        pending = {task.remote((c, keep_trace(c))): c for c in cells}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            cell = pending.pop(done[0])
            try:
                yield ray.get(done[0])
            except Exception as exc:  # noqa: BLE001 - a task or its worker died
                yield CellResult(cell.key, None, None, f"{type(exc).__name__}: {exc}")
    finally:
        if started:
            ray.shutdown()


def run_cells(
    cells: list[Cell],
    *,
    workers: int | None = None,
    keep_trace: Callable[[Cell], bool] = lambda c: False,
    ray_address: str | None = None,
) -> Iterator[CellResult]:
    """Run cells, yielding results as they finish: in parallel processes when
    ``workers > 1``, or as Ray tasks when ``ray_address`` is given (an address or
    ``"local"``). Every cell is deterministic, so all ways give the same rows."""
    if ray_address is not None:
        yield from _run_cells_ray(cells, keep_trace, ray_address)
        return
    if workers is None:
        workers = os.cpu_count() or 1
    if workers <= 1 or len(cells) <= 1:
        for c in cells:
            yield run_cell_safe(c, keep_trace(c))
        return
    import multiprocessing as mp

    ctx = mp.get_context("forkserver")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {pool.submit(_run_indexed, (c, keep_trace(c))): c for c in cells}
        try:
            for fut in as_completed(futures):
                try:
                    yield fut.result()
                except Exception as exc:  # noqa: BLE001 - a worker died
                    yield CellResult(futures[fut].key, None, None, f"{type(exc).__name__}: {exc}")
        except BaseException:
            for f in futures:
                f.cancel()
            raise
