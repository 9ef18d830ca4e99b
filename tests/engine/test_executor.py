"""The local executor's pool holds the native libraries to one thread each while it runs."""

from __future__ import annotations

import cv2
import pytest
from threadpoolctl import threadpool_info

from visloc.engine.executor import LocalExecutor, single_threaded_libraries


def _blas_threads() -> list[int]:
    """Threads of each pthreads-built BLAS: an OpenMP-built one (faiss's OpenBLAS) keeps its
    thread count per calling thread, so the pool's threads would report their own default."""
    return [
        pool["num_threads"]
        for pool in threadpool_info()
        if pool["user_api"] == "blas" and pool.get("threading_layer") != "openmp"
    ]


@pytest.fixture
def two_opencv_threads():
    """OpenCV at two threads for the test (the machine's default may differ), then back."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    yield
    cv2.setNumThreads(before)


def test_pool_runs_opencv_and_blas_single_threaded_then_restores(two_opencv_threads):
    blas_before = _blas_threads()
    with LocalExecutor(2) as pool:
        seen = list(pool.map(lambda _: (cv2.getNumThreads(), _blas_threads()), range(4)))
    assert all(opencv == 1 for opencv, _ in seen)
    assert all(blas and set(blas) == {1} for _, blas in seen), seen
    assert cv2.getNumThreads() == 2
    assert _blas_threads() == blas_before


def test_one_worker_leaves_the_libraries_alone(two_opencv_threads):
    with LocalExecutor(1) as pool:
        seen = list(pool.map(lambda _: cv2.getNumThreads(), range(2)))
    assert seen == [2, 2]


def test_overlapping_holds_restore_only_when_the_last_ends(two_opencv_threads):
    first, second = single_threaded_libraries(), single_threaded_libraries()
    first.__enter__()
    second.__enter__()
    first.__exit__(None, None, None)
    assert cv2.getNumThreads() == 1  # the second pool still runs
    second.__exit__(None, None, None)
    assert cv2.getNumThreads() == 2
