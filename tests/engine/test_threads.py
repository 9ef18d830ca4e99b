import json
import textwrap

from tests.subprocess_probe import fresh_python

# Matrix products, each followed by 50 ms asleep (after a first product and a pause): the CPU
# the process burns while its main thread sleeps is what BLAS worker threads spend spinning
# for the next product.
PROBE = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from visloc.engine.threads import single_thread_blas
    if sys.argv[1] == "single":
        assert single_thread_blas() >= 1
    rows = np.ones((600, 128), np.float32)
    rows @ rows.T
    time.sleep(0.5)  # a worker spinning from before the limit (imports' products) times out
    spent = 0.0
    for _ in range(5):
        rows @ rows.T
        before = time.process_time()
        time.sleep(0.05)
        spent += time.process_time() - before
    print(spent)
    """
)


def _cpu_while_asleep(mode: str) -> float:
    return float(fresh_python(PROBE, mode))


def test_no_blas_worker_spins_after_a_product():
    default, single = _cpu_while_asleep("default"), _cpu_while_asleep("single")
    # NumPy's OpenBLAS keeps a worker spinning through the 250 ms of sleep (measured 0.24 s of
    # CPU); held to one thread it has none (measured 0.0004 s).
    assert default > 0.05
    assert single * 10 < default


LIMITS = textwrap.dedent(
    """
    import json
    import faiss, numpy
    from threadpoolctl import threadpool_info
    from visloc.engine.threads import single_thread_blas
    before = {lib["filepath"]: lib for lib in threadpool_info()}
    limited = single_thread_blas()
    again = single_thread_blas()
    after = {lib["filepath"]: lib for lib in threadpool_info()}
    print(json.dumps({"limited": limited, "again": again, "before": before, "after": after}))
    """
)


def test_only_libraries_with_spinning_threads_are_limited():
    found = json.loads(fresh_python(LIMITS))
    spinning = [p for p, lib in found["before"].items() if lib.get("threading_layer") == "pthreads"]
    assert found["limited"] == found["again"] == len(spinning) >= 1
    for path, lib in found["after"].items():
        expected = 1 if path in spinning else found["before"][path]["num_threads"]
        assert lib["num_threads"] == expected, path
    # faiss's OpenMP runtime keeps its threads (a vocabulary training after queries).
    assert any(lib["user_api"] == "openmp" for lib in found["after"].values())
