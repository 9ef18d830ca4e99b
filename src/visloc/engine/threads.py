"""The BLAS thread pool of a process that answers queries.

OpenBLAS built on its own threads (NumPy's wheels, OpenCV's) keeps its worker threads
spinning for a while after each matrix product, waiting for the next one. A query's
products (matching, verification) are followed by work that wants every core: the next
query's SIFT runs on OpenCV's thread pool, faiss's searches on OpenMP's. On a two-core machine
the spinning worker takes one of them: a SIFT pass right after a product took 79 ms instead
of 60 (its process burning 157 ms of CPU instead of 94), and queries on the 1k-10k maps took
19-34 % longer end to end (docs/benchmarks.md). With one BLAS thread there is no worker to
spin; a query's products are small enough that a second thread saved less than the spin cost.

Libraries whose threads sleep between calls (OpenMP builds such as faiss's) are left alone,
so a later vocabulary training in the same process keeps its threads.
"""

from __future__ import annotations

import functools


@functools.cache  # once per process: the limit is process-wide and is not put back
def single_thread_blas() -> int:
    """Hold every BLAS library loaded in this process that runs its own (spinning) threads to
    one thread; later calls do nothing. Returns how many libraries were limited (0 where
    none is loaded, or where threadpoolctl cannot see them)."""
    from threadpoolctl import ThreadpoolController

    spinning = ThreadpoolController().select(threading_layer="pthreads")
    spinning.limit(limits=1)
    return len(spinning.lib_controllers)
