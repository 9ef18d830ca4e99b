"""The Ray executor: each item is a Ray task, on a local cluster started here or on an
existing cluster by address (the paper's MapReduce layers: ASIFT views, scans, images).

Shared values go into Ray's object store once per ``map`` and reach every task as zero-copy
NumPy views. Task functions and their items travel by Ray's own serialisation inside the
cluster; nothing visloc stores or receives from users is ever unpickled.
"""

from __future__ import annotations

import socket
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

from visloc.errors import OptionError

T = TypeVar("T")
R = TypeVar("R")


#: Every visloc actor and job lives in this Ray namespace.
NAMESPACE = "visloc"


def ray_module() -> Any:
    """The ray package, or an error saying how to install it."""
    try:
        import ray
    except ImportError as exc:
        raise OptionError(
            "the ray executor needs the ray package: pip install 'visloc[ray]'"
        ) from exc
    return ray


def connect(address: str = "", num_cpus: int | None = None) -> Any:
    """This process's connection to a Ray cluster (``address`` "": start one here)."""
    ray = ray_module()
    if not ray.is_initialized():
        _check_reachable(address)
        try:
            ray.init(
                # "local": a new cluster here, never one another process left running.
                address=address or "local",
                num_cpus=num_cpus if not address else None,
                namespace=NAMESPACE,
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
            )
        except (ConnectionError, ValueError, RuntimeError) as exc:
            where = f"at {address}" if address else "on this machine"
            raise OptionError(f"cannot start or reach a Ray cluster {where}: {exc}") from exc
    return ray


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Refuse a ``host:port`` nobody answers at, at once: Ray itself would retry for minutes."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        return  # "", "auto", "ray://...": Ray's own checks answer quickly
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        raise OptionError(f"cannot start or reach a Ray cluster at {address}: {exc}") from None


class RayExecutor:
    """Tasks on a Ray cluster; results in input order, a task's own exception re-raised."""

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        self._started = not ray_module().is_initialized()
        self._ray = ray = connect(address or "", num_cpus)
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))

    def map(self, fn: Callable[..., R], items: Iterable[T], *shared: Any) -> Iterator[R]:
        """Results of ``fn(item, *shared)`` over ``items``, one Ray task per item."""
        ray = self._ray
        task = ray.remote(fn)
        handles = [ray.put(value) for value in shared]
        refs = [task.remote(item, *handles) for item in items]
        for ref in refs:
            try:
                yield ray.get(ref)
            except ray.exceptions.RayTaskError as exc:
                # The task's own error (an ImageError, say), not Ray's wrapper with its remote
                # traceback: callers handle it as if it had run here.
                cause = getattr(exc, "cause", None)
                if isinstance(cause, BaseException):
                    raise cause from None
                raise

    def close(self) -> None:
        """Shut the cluster down when this executor started it."""
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()

    def __enter__(self) -> RayExecutor:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
