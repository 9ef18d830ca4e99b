import textwrap
import threading

import pytest

from tests.subprocess_probe import fresh_python
from visloc.features.options import FeatureSettings
from visloc.methods.indexing import IndexImage, IndexInput


def test_extras_missing_from_the_build_are_computed_on_threads_in_map_order():
    images = [IndexImage(i, f"{i}.png", f"/maps/{i}.png", "p") for i in range(10, 16)]
    source = IndexInput(
        map_name="m",
        images=images,
        features=lambda _id: None,
        settings=FeatureSettings(),
        extras={11: {"sig": "kept-11"}, 14: {"sig": "kept-14"}, 12: {"other": 0}},
    )
    calls, threads, updates = [], set(), []

    def compute(image: IndexImage) -> str:
        calls.append(image.id)
        threads.add(threading.get_ident())
        return f"new-{image.id}"

    values = source.extra("sig", compute, lambda done, total: updates.append((done, total)))
    assert values == ["new-10", "kept-11", "new-12", "new-13", "kept-14", "new-15"]
    assert sorted(calls) == [10, 12, 13, 15]  # once each, never for a stored extra
    assert threading.get_ident() not in threads  # on the executor's threads
    assert updates == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert source.extra("sig", compute) == values and len(calls) == 8  # without a progress bar


# A fresh process's process-wide settings before and after a localizer's first extraction.
FIRST_QUERY = textwrap.dedent(
    """
    import types
    import numpy as np
    from visloc.features.options import FeatureSettings
    from visloc.engine import heap, threads
    from visloc.methods import configure
    def calls():
        return heap.retain_freed_memory.cache_info().misses + (
            threads.single_thread_blas.cache_info().misses
        )
    localizer = configure("thesis-sift").create()
    options = FeatureSettings().to_dict()
    info = types.SimpleNamespace(feature_options=options, name="m")
    localizer.use_map_settings(types.SimpleNamespace(info=info))
    before = calls()
    image = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    localizer.extract(image)
    localizer.extract(image)
    print(before, calls())
    """
)


def test_the_first_query_sets_the_process_wide_blas_and_allocator_limits_once():
    assert fresh_python(FIRST_QUERY) == "0 2"


def test_a_cluster_is_refused_for_a_method_that_runs_on_local_threads_only():
    import types

    from visloc.errors import OptionError
    from visloc.features.options import FeatureSettings
    from visloc.methods import configure

    info = types.SimpleNamespace(feature_options=FeatureSettings().to_dict(), name="m")
    local_only = configure("thesis-sift", ["executor.kind=ray"]).create()
    with pytest.raises(OptionError, match="'thesis-sift' runs on local threads only"):
        local_only.use_map_settings(types.SimpleNamespace(info=info))
    assert configure("thesis-sift").create().runs_on_cluster is False
    assert configure("asift-3d", ["executor.kind=ray"]).create().runs_on_cluster is True
