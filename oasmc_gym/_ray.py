"""One Ray task per job, for the benchmark's cells and the trainer's seeds.

``ray_tasks(func, jobs, address)`` checks the address first (a ``HOST:PORT``
that does not accept a connection within ``timeout`` seconds raises
:class:`RayConnectError` before Ray is imported), starts or joins Ray, submits
``func(job)`` for every job and yields ``(job, result, error)`` as the tasks
finish (``error`` is the text of the exception when a task or its worker
died, and ``result`` is then None). ``address="local"`` starts a Ray instance
on this machine (Ray's old ``local_mode`` is gone from current Ray; a local
instance is the same code path as a cluster, with workers on this machine).
"""

from __future__ import annotations

import socket
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

__all__ = ["RAY_CONNECT_TIMEOUT", "RayConnectError", "check_ray_address", "ray_tasks"]

#: Seconds ``--ray ADDRESS`` waits for the cluster's head node to accept a connection.
RAY_CONNECT_TIMEOUT = 10.0

J = TypeVar("J")


class RayConnectError(RuntimeError):
    """The Ray cluster at the given address cannot be reached (or the address is malformed)."""


def check_ray_address(address: str, timeout: float = RAY_CONNECT_TIMEOUT) -> None:
    """Fail within ``timeout`` seconds, with a clear message, when nothing listens at a
    ``host:port`` (or ``ray://host:port``) Ray address; ``"local"`` and ``"auto"`` are not checked
    here (Ray itself finds or starts the instance)."""
    if address in ("local", "auto"):
        return
    hostport = address.split("://", 1)[1] if "://" in address else address
    host, sep, port = hostport.rstrip("/").rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise RayConnectError(
            f"--ray {address!r}: not an address of the form HOST:PORT, ray://HOST:PORT, 'auto' or 'local'"
        )
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except TimeoutError:
        raise RayConnectError(
            f"--ray {address}: no answer within {timeout:g} s (is the Ray head node up, and the port open?)"
        ) from None
    except OSError as exc:
        raise RayConnectError(f"--ray {address}: cannot connect: {exc.strerror or exc}") from None


def ray_tasks(
    func: Callable[[J], Any],
    jobs: Sequence[J],
    address: str,
    *,
    timeout: float = RAY_CONNECT_TIMEOUT,
    max_retries: int = 3,
) -> Iterator[tuple[J, Any, str | None]]:
    """Run ``func(job)`` as one Ray task (one CPU) per job; yield ``(job, result, error)`` as they finish."""
    check_ray_address(address, timeout)
    try:
        import ray
    except ImportError:
        raise RuntimeError("--ray needs Ray: pip install 'oasmc-gym[ray]'") from None
    started = not ray.is_initialized()
    if started:
        ray.init(
            address=None if address == "local" else address,
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
        )
    try:
        task = ray.remote(num_cpus=1, max_retries=max_retries)(func)
        pending = {task.remote(job): job for job in jobs}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            job = pending.pop(done[0])
            try:
                yield job, ray.get(done[0]), None
            except Exception as exc:  # a task or its worker died
                yield job, None, f"{type(exc).__name__}: {exc}"
    finally:
        if started:
            ray.shutdown()
