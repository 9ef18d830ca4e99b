"""Structure from motion as a build step: a 3-D map from 7-Scenes colour frames alone (depth
ignored), scaled onto the recorded poses, localizes a held-out frame metrically."""

from __future__ import annotations

import numpy as np
import pytest

from visloc.engine import LocalExecutor
from visloc.errors import OptionError
from visloc.geometry.places import rotation_angle_deg
from visloc.io.images import load_image
from visloc.io.layouts import read_dataset
from visloc.io.layouts.sevenscenes import SevenScenesOptions
from visloc.mapping.build import BuildOptions, build_map
from visloc.mapping.sfm import SfmOptions, _scale_choice
from visloc.methods import configure
from visloc.store import MapStore


def test_scale_choices_are_checked():
    assert _scale_choice("poses") == "poses" and _scale_choice("0.35") == 0.35
    for bad in ("-1", "0", "nan", "metres"):
        with pytest.raises(OptionError, match="scale_from"):
            _scale_choice(bad)


@pytest.mark.data
def test_a_map_from_photos_alone(shared_data, tmp_path):
    scene = shared_data / "7scenes-redkitchen"
    dataset = read_dataset("7scenes", scene, SevenScenesOptions(stride=20, until=400, focal=518.2))
    options = BuildOptions(sfm=SfmOptions(enabled=True, scale_from="poses"))
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        summary = build_map(dataset, store, ex, name="sfm", options=options)
        map_data = store.load_map()
    assert summary.sfm["registered_share"] >= 0.9 and summary.steps[0] == "sfm"
    recorded = {r.name: r.pose for r in dataset.images}
    position = [np.linalg.norm(i.pose[:3, 3] - recorded[i.name][:3, 3]) for i in map_data.images]
    rotation = [rotation_angle_deg(i.pose, recorded[i.name]) for i in map_data.images]
    # Scaled and aligned onto the recorded poses (measured: 1-3 cm, ~1-2 degrees).
    assert np.median(position) < 0.05 and np.median(rotation) < 3.0
    with_points = np.mean(
        [np.isfinite(map_data.features[i.id].points3d).all(axis=1).mean() for i in map_data.images]
    )
    assert with_points > 0.1
    localizer = configure("visloc").create()
    localizer.prepare(map_data)
    frame = scene / "frames" / "frame-000110.color.jpg"
    truth = np.loadtxt(scene / "frames" / "frame-000110.pose.txt")
    answer = localizer.locate(load_image(frame))
    assert answer.camera_pose is not None
    assert np.linalg.norm(np.array(answer.camera_pose.position) - truth[:3, 3]) < 0.1
