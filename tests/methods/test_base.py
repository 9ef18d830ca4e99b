import threading

from visloc.config import FeatureSettings
from visloc.methods.base import IndexImage, IndexInput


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
