"""The depth a 7-Scenes map's scans see, for judging answers by overlap: which share of a
query's depth points a scan sees (a hit), the angle from a query to its nearest overlapping
scan, queries spread over that angle, and the map's size in dense and feature points."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from visloc.errors import DatasetError
from visloc.geometry.rgbd import depth_points, to_world, viewing_angle_deg, visible_shares
from visloc.io.images import load_depth
from visloc.io.layouts import Query, read_matrix
from visloc.io.layouts.sevenscenes import depth_path as seven_scenes_depth_path
from visloc.store import MapData

#: Share of the query's depth points the returned scan must see for a hit.
HIT_OVERLAP = 0.25
DEPTH_TOLERANCE_M = 0.1
DEPTH_STEP = 8
#: Bins of the angle to the nearest map scan (degrees) for the hit-rate curve.
ANGLE_BINS = (0.0, 5.0, 10.0, 15.0, 20.0, 30.0, 180.0)


@dataclass(frozen=True)
class SceneDepth:
    """The map scans' depth images and poses, and the depth camera's K."""

    names: list[str]
    poses: np.ndarray  # (S, 4, 4)
    depths: np.ndarray  # (S, H, W) raw Kinect depth
    K: np.ndarray

    @classmethod
    def of_map(cls, map_data: MapData, root: Path) -> SceneDepth:
        """Depth of every map scan, read beside its colour frame; K from the dataset."""
        scans = [i for i in map_data.images if i.pose is not None]
        if not scans:
            raise DatasetError(f"map {map_data.info.name!r} has no poses to measure overlap")
        missing = [i.name for i in scans if not seven_scenes_depth_path(Path(i.path)).is_file()]
        if missing:
            raise DatasetError(f"no depth image beside {missing[0]} (and {len(missing) - 1} more)")
        return cls(
            [i.name for i in scans],
            np.stack([np.asarray(i.pose) for i in scans]),  # a 7-Scenes map is posed
            np.stack([load_depth(seven_scenes_depth_path(Path(i.path))) for i in scans]),
            read_matrix(root / "camera-intrinsics.txt", (3, 3)),
        )

    def overlaps(self, query: Query) -> np.ndarray:
        """Share of the query's depth points each scan sees (S,), from its true pose."""
        if query.pose is None:
            raise DatasetError(f"query {query.name} has no true pose")
        depth = load_depth(seven_scenes_depth_path(query.path))
        points = to_world(depth_points(depth, self.K, step=DEPTH_STEP), query.pose)
        return visible_shares(
            points, self.poses, self.depths, self.K, tolerance_m=DEPTH_TOLERANCE_M
        )


def nearest_scan_angle(query_pose: np.ndarray, scene: SceneDepth, overlaps: np.ndarray) -> float:
    """The smallest optical-axis angle to a scan that overlaps the query (NaN: none does)."""
    seen = overlaps >= HIT_OVERLAP
    if not seen.any():
        return float("nan")
    return float(viewing_angle_deg(query_pose, scene.poses[seen]).min())


def stratified_by_angle(angles: np.ndarray, count: int) -> np.ndarray:
    """Up to ``count`` query positions spread over the angle bins (equal shares, the rest to
    fuller bins), evenly spaced in sequence order within each bin: the rare far queries are
    all kept instead of being drowned by the many near ones."""
    finite = np.flatnonzero(np.isfinite(angles))
    if count >= len(finite):
        return finite
    bins = np.digitize(angles[finite], ANGLE_BINS[1:-1])
    members = [finite[bins == b] for b in range(len(ANGLE_BINS) - 1)]
    quota = np.zeros(len(members), dtype=int)
    left = count
    while left > 0:
        open_bins = [b for b, m in enumerate(members) if quota[b] < len(m)]
        share = max(1, left // len(open_bins))
        for b in open_bins:
            take = min(share, len(members[b]) - quota[b], left)
            quota[b] += take
            left -= take
            if left == 0:
                break
    chosen = [
        m[np.unique(np.linspace(0, len(m) - 1, q).round().astype(int))]
        for m, q in zip(members, quota, strict=True)
        if q > 0
    ]
    return np.sort(np.concatenate(chosen))


def map_size(map_data: MapData, scene: SceneDepth) -> dict[str, Any]:
    """Dense points (every valid depth pixel of every scan) against the stored feature points."""
    dense = int((scene.depths > 0).sum())
    features = [map_data.features[i.id] for i in map_data.images]
    with_points = sum(
        int(np.isfinite(f.points3d).all(axis=1).sum()) for f in features if f.points3d is not None
    )
    return {
        "scans": len(features),
        "dense_points": dense,
        "feature_points": with_points,
        "keypoints": sum(len(f) for f in features),
        "reduction": dense / max(with_points, 1),
    }
