"""What limits asift-3d's rotation accuracy on 7-Scenes (docs/results.md, section 4).

Run: python scripts/rotation_study.py DB MAP [--data DIR] [--until 400]
1. Rotation error of every 16th frame (from 5) located against MAP with SIFT queries (the
   asift-3d pipeline with one view), split into frames inside the mapped part of the
   trajectory (before --until) and frames of the later pass.
2. Depth-only registration (RootSIFT matches with depth, rigid RANSAC; no PnP) of frame pairs
   against the recorded relative rotation: frames 10 apart in the same pass, and later-pass
   frames against the map scan that sees most of their scene.
Prints one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from visloc.eval.scene_depth import SceneDepth
from visloc.features.options import FeatureSettings
from visloc.geometry.places import rotation_angle_deg
from visloc.io.images import load_image
from visloc.io.layouts import Query
from visloc.io.layouts.sevenscenes import SevenScenesOptions
from visloc.io.layouts.sevenscenes import records as seven_scenes_records
from visloc.mapping.extract import extract_image
from visloc.mapping.register import RegistrationOptions, relative_pose
from visloc.methods import configure
from visloc.store import MapStore


def _summary(values: list[float]) -> dict[str, float | int]:
    array = np.array(values)
    return {
        "n": len(array),
        "median": float(np.median(array)),
        "min": float(array.min()),
        "max": float(array.max()),
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("db")
    parser.add_argument("map")
    parser.add_argument("--data", default="../shared/data")
    parser.add_argument("--until", type=int, default=400)
    args = parser.parse_args()
    root = Path(args.data) / "7scenes-redkitchen"
    with MapStore.open(args.db) as store:
        map_data = store.load_map(args.map)
    focal = float(map_data.images[0].intrinsics[0, 0])
    records = seven_scenes_records(root, SevenScenesOptions(focal=focal))
    localizer = configure("sift-3d").create()  # SIFT queries
    localizer.prepare(map_data)
    inside, later = [], []
    for index in range(5, len(records), 16):
        result = localizer.locate(load_image(records[index].path))
        if result.camera_pose is not None:
            estimate = np.array(result.camera_pose.camera_to_world)
            error = float(rotation_angle_deg(estimate, records[index].pose))
            (inside if index < args.until else later).append(error)
    localizer.close()

    unposed = [dataclasses.replace(r, pose=None) for r in records]
    features: dict[int, object] = {}

    def scan(index: int):
        if index not in features:
            features[index] = extract_image(unposed[index], FeatureSettings()).features
        return features[index]

    def disagreement(pairs: list[tuple[int, int]]) -> list[float]:
        out = []
        for a, b in pairs:
            link = relative_pose(scan(a), scan(b), RegistrationOptions())
            if link is not None:
                recorded = np.linalg.inv(records[a].pose) @ records[b].pose
                out.append(float(rotation_angle_deg(link[0], recorded)))
        return out

    scene = SceneDepth.of_map(map_data, root)
    frame_of = {Path(r.name).name: k for k, r in enumerate(records)}
    later_frames = range(args.until + 5, len(records), 32)
    best = [
        frame_of[
            Path(
                scene.names[int(np.argmax(scene.overlaps(Query(r.name, r.path, pose=r.pose))))]
            ).name
        ]
        for r in (records[k] for k in later_frames)
    ]
    report = {
        "map": args.map,
        "colour_focal": focal,
        "pnp_rotation_error_deg": {
            "inside_mapped_pass": _summary(inside),
            "later_pass": _summary(later),
        },
        "depth_only_vs_recorded_rotation_deg": {
            "same_pass_10_apart": _summary(disagreement([(k, k - 10) for k in later_frames])),
            "later_pass_vs_best_map_scan": _summary(
                disagreement(list(zip(later_frames, best, strict=True)))
            ),
        },
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
