"""The Ray executor on a real local Ray cluster (two CPUs, started once for the module)."""

import dataclasses

import numpy as np
import pytest

from tests.synthetic import textured_scene, write_places
from visloc.engine import LocalExecutor, create_executor
from visloc.errors import ImageError
from visloc.features.asift import extract_asift
from visloc.features.options import AsiftOptions, SiftOptions
from visloc.io.images import to_gray
from visloc.io.layouts import read_dataset
from visloc.mapping.build import build_map
from visloc.store import MapStore

pytest.importorskip("ray", reason="the ray package is not installed")


@pytest.fixture(scope="module")
def ray_executor():
    executor = create_executor("ray", workers=2)
    yield executor
    executor.close()


def test_results_come_in_order_with_shared_values(ray_executor):
    offsets = np.arange(4.0)
    out = list(ray_executor.map(lambda k, shift: float(shift[k] + 10 * k), range(4), offsets))
    assert out == [0.0, 11.0, 22.0, 33.0]
    assert ray_executor.workers == 2


def test_a_task_error_arrives_as_itself(ray_executor):
    def fail(item):
        raise ImageError(f"frame {item}: corrupt")

    with pytest.raises(ImageError, match="frame 1: corrupt"):
        list(ray_executor.map(fail, [1, 2]))


def test_asift_views_as_ray_tasks_match_one_call(ray_executor):
    gray = to_gray(textured_scene(4))
    options = AsiftOptions(max_tilt=2)
    whole = extract_asift(gray, SiftOptions(), dataclasses.replace(options, views_per_task=0))
    split = extract_asift(gray, SiftOptions(), options, ray_executor)
    np.testing.assert_array_equal(split.keypoints, whole.keypoints)
    np.testing.assert_array_equal(split.descriptors, whole.descriptors)


def test_a_map_built_on_ray_equals_the_local_one(ray_executor, tmp_path):
    write_places(tmp_path / "data", n_places=2, views=2)
    dataset = read_dataset("folders", tmp_path / "data")
    maps = {}
    for name, executor in (("ray", ray_executor), ("local", LocalExecutor(2))):
        with MapStore.open(str(tmp_path / f"{name}.db"), create=True) as store:
            build_map(dataset, store, executor, name="rooms")
            maps[name] = store.load_map("rooms")
    ray_map, local_map = maps["ray"], maps["local"]
    assert [i.name for i in ray_map.images] == [i.name for i in local_map.images]
    for a, b in zip(ray_map.images, local_map.images, strict=True):
        np.testing.assert_array_equal(
            ray_map.features[a.id].descriptors, local_map.features[b.id].descriptors
        )
