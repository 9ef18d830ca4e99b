"""The local executor: an ordered map over a bounded thread pool.

OpenCV, NumPy's BLAS and Pillow's decoders release the GIL, so threads give real parallelism
for visloc's stages without pickling images or maps into worker processes.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Literal, Protocol, TypeVar

import cv2
from threadpoolctl import threadpool_limits

from visloc.config import bounded

T = TypeVar("T")
R = TypeVar("R")


#: Holders of :func:`single_threaded_libraries` (several pools may run at once, or nest).
_holders = 0
_holders_lock = threading.Lock()
_released: list[Callable[[], None]] = []


@contextmanager
def single_threaded_libraries(enabled: bool = True) -> Iterator[None]:
    """Hold BLAS (OpenBLAS, MKL) and OpenCV to one thread each in this process for the
    duration: for a pool whose own threads already fill the CPUs.

    Both limits are process-wide, so the first holder sets them and the last one restores
    them: pools that overlap (a build's extraction inside a served process, ASIFT's view
    groups inside a build) do not leave a library at one thread, nor restore it early.
    """
    if not enabled:
        yield
        return
    global _holders
    with _holders_lock:
        if _holders == 0:
            opencv_threads = cv2.getNumThreads()
            cv2.setNumThreads(1)
            blas = threadpool_limits(limits=1, user_api="blas")
            _released[:] = [blas.restore_original_limits, lambda: cv2.setNumThreads(opencv_threads)]
        _holders += 1
    try:
        yield
    finally:
        with _holders_lock:
            _holders -= 1
            if _holders == 0:
                for restore in _released:
                    restore()
                _released.clear()


def default_workers() -> int:
    """One worker per CPU this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


class Executor(Protocol):
    """Runs a function over items, yielding results in input order.

    ``shared`` values are passed to every call after the item: an executor that ships work
    elsewhere sends them once (a cluster's object store), not once per item.
    """

    workers: int

    def map(self, fn: Callable[..., R], items: Iterable[T], *shared: Any) -> Iterator[R]: ...

    def close(self) -> None: ...


class LocalExecutor:
    """A bounded thread pool (``workers = 0`` means one per CPU)."""

    def __init__(self, workers: int = 0) -> None:
        self.workers = workers if workers > 0 else default_workers()
        self._pool = ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="visloc")

    def map(self, fn: Callable[..., R], items: Iterable[T], *shared: Any) -> Iterator[R]:
        """Results of ``fn(item, *shared)`` over ``items`` in order; the first exception is
        re-raised.

        While the results are consumed, BLAS and OpenCV run single-threaded: the pool's
        threads already fill the CPUs, and letting each matrix product or SIFT pass spawn its
        own threads as well oversubscribes them (leave-one-out ran 2.25x slower that way; a
        build's extraction gains a few per cent, inside the machine's noise; docs/benchmarks.md).
        """
        with single_threaded_libraries(self.workers > 1):
            yield from self._pool.map(lambda item: fn(item, *shared), items)

    def close(self) -> None:
        """Stop the pool."""
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


#: The executors a user can name (``--executor``).
EXECUTORS = ("local", "ray")


@dataclass(frozen=True)
class ExecutorOptions:
    """Where a method's heavy per-query work runs (every method's ``executor`` section, which
    ``visloc serve --executor`` sets too)."""

    #: "local": this process's threads; "ray": a Ray cluster (the default method searches its
    #: map in shards there, asift-3d runs its views, scan matching and PnP as tasks).
    kind: Literal["local", "ray"] = "local"
    #: Local threads (0: one per CPU).
    workers: int = bounded(0, 0, 256)
    #: With ``kind = "ray"``: the cluster ("host:port" or "auto"; "": start one here).
    ray_address: str = ""


def check_executor(kind: str) -> str:
    """``kind`` if it names an executor, else the error saying which do."""
    if kind not in EXECUTORS:
        from visloc.errors import OptionError

        raise OptionError(f"--executor must be 'local' or 'ray', got {kind!r}")
    return kind


def create_executor(kind: str = "local", workers: int = 0, address: str | None = None) -> Executor:
    """The executor a user chose: ``local`` (threads, ``workers`` of them, 0 = one per CPU) or
    ``ray`` (a Ray cluster at ``address``, or a local one with ``workers`` CPUs)."""
    if check_executor(kind) == "local":
        return LocalExecutor(workers)
    from visloc.engine.ray_executor import RayExecutor

    return RayExecutor(address=address, num_cpus=workers or None)
