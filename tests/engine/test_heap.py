import textwrap

import pytest

from tests.subprocess_probe import fresh_python
from visloc.engine import heap

# Three 10 MiB buffers made and freed 20 times, as a SIFT pass does with its scale space; the
# page faults of those rounds (after a first, warming one).
PROBE = textwrap.dedent(
    """
    import resource, sys
    import numpy as np
    from visloc.engine.heap import retain_freed_memory
    if sys.argv[1] == "retain":
        assert retain_freed_memory()
    def rounds(n):
        for _ in range(n):
            buffers = [np.ones(10 * 2**20, np.uint8) for _ in range(3)]
            del buffers
    rounds(1)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    rounds(20)
    print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
    """
)

glibc_only = pytest.mark.skipif(heap._glibc() is None, reason="the C library is not glibc")


def _page_faults(mode: str) -> int:
    return int(fresh_python(PROBE, mode))


@glibc_only
def test_freed_buffers_are_reused_instead_of_faulted_in_again():
    default, retained = _page_faults("default"), _page_faults("retain")
    # glibc's defaults hand the freed 30 MiB back and fault pages in on every round
    # (measured ~20,000 faults); kept, the rounds reuse them (measured 0).
    assert default > 5_000
    assert retained * 10 < default


@glibc_only
def test_thresholds_are_set_once_per_process():
    assert heap.retain_freed_memory() is True
    assert heap.retain_freed_memory() is True
    assert heap.retain_freed_memory.cache_info().misses <= 1
