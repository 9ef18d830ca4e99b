"""Tracks for a map's 3-D points: the same surface point seen by several views, one point.

A map with depth (or a reconstruction) gives every keypoint its own world point, so a point
is observed once. Neighbouring views (nearest camera centres, looking the same way) are
matched and verified (:func:`~visloc.matching.verify.verified_matches`); a verified match
whose two points agree — each reprojects onto the other's keypoint and lies at the same
depth — joins the two observations. The joined observations (connected components) are one
point at the mean of their world points; a view keeps one observation of a point (the one
that reprojects best), observations that reproject far from the merged point leave it, and
the point's error is its mean reprojection error in pixels, as COLMAP's ``ERROR`` column.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from visloc.config import bounded
from visloc.engine import LocalExecutor
from visloc.features.registry import LocalFeature
from visloc.geometry.rgbd import project_with_depth
from visloc.matching.verify import verified_feature_matches
from visloc.types import Features


@dataclass(frozen=True)
class TrackOptions:
    """How a map's views are paired and their points merged into tracks."""

    #: Each view is matched with this many views whose cameras are nearest.
    neighbours: int = bounded(8, 1, 100)
    #: ...among those whose optical axes lie within this angle of its own.
    max_angle_deg: float = bounded(60.0, 0.0, 180.0)
    #: A point joins a match, and stays in its track, within this many pixels.
    max_reprojection_px: float = bounded(4.0, 0.1, 100.0)
    #: Two matched points' depths seen from one camera differ by at most this share.
    max_depth_ratio: float = bounded(0.05, 0.0, 1.0)
    #: Points seen by fewer views are left out (COLMAP's own points are seen at least twice).
    min_track_length: int = bounded(2, 1, 1000)
    #: Lowe's ratio, squared, of the matches verified between views.
    ratio_squared: float = bounded(0.64, 0.01, 1.0)


@dataclass(frozen=True)
class View:
    """A posed view: camera-to-world pose, K, and its keypoints' world points (NaN: none)."""

    pose: np.ndarray
    K: np.ndarray
    keypoints: np.ndarray
    points3d: np.ndarray | None


@dataclass(frozen=True)
class Tracks:
    """Merged points: each observation's view and keypoint row, its point (-1: none), and per
    point the world position, mean reprojection error (px) and number of views."""

    view: np.ndarray
    keypoint: np.ndarray
    point: np.ndarray
    xyz: np.ndarray
    error_px: np.ndarray
    length: np.ndarray

    @property
    def mean_length(self) -> float:
        """Mean track length (COLMAP's ``compute_mean_track_length``)."""
        return float(self.length.mean()) if len(self.length) else 0.0


def neighbour_pairs(poses: np.ndarray, options: TrackOptions) -> np.ndarray:
    """(a, b) view pairs, a < b: each view with the ``neighbours`` nearest camera centres
    among those whose optical axes lie within ``max_angle_deg`` of its own (looked for among
    three times as many nearest)."""
    from scipy.spatial import cKDTree

    if len(poses) < 2:
        return np.zeros((0, 2), np.int64)
    centres, axes = poses[:, :3, 3], poses[:, :3, 2]
    k = min(3 * options.neighbours + 1, len(poses))
    _, nearest = cKDTree(centres).query(centres, k=k)
    others = nearest[:, 1:]
    cosine = np.einsum("nj,nkj->nk", axes, axes[others])
    aligned = cosine >= np.cos(np.radians(options.max_angle_deg))
    chosen = aligned & (np.cumsum(aligned, axis=1) <= options.neighbours)
    rows, columns = np.nonzero(chosen)
    pairs = np.sort(np.stack([rows, others[rows, columns]], axis=1), axis=1)
    return np.unique(pairs, axis=0)


def agreeing(
    view_a: View, view_b: View, rows_a: np.ndarray, rows_b: np.ndarray, options: TrackOptions
) -> np.ndarray:
    """Which matched keypoints (rows of a, rows of b) are one surface point: both have a
    world point, each reprojects within ``max_reprojection_px`` of the other keypoint, at a
    depth within ``max_depth_ratio`` of the other's."""
    if view_a.points3d is None or view_b.points3d is None:
        return np.zeros(len(rows_a), bool)
    xa, xb = view_a.points3d[rows_a], view_b.points3d[rows_b]
    ok = np.isfinite(xa).all(axis=1) & np.isfinite(xb).all(axis=1)
    for camera, rows, own, other in ((view_a, rows_a, xa, xb), (view_b, rows_b, xb, xa)):
        # Depth 0 projects to infinity, which no tolerance accepts: the same as behind.
        pixels, depth = project_with_depth(other, camera.pose, camera.K, min_depth_m=0.0)
        _, own_depth = project_with_depth(own, camera.pose, camera.K, min_depth_m=0.0)
        with np.errstate(invalid="ignore"):
            offset = np.linalg.norm(pixels - camera.keypoints[rows, :2], axis=1)
            ok &= offset <= options.max_reprojection_px
            ok &= np.abs(depth - own_depth) <= options.max_depth_ratio * np.abs(own_depth)
    return ok


def match_pairs(
    views: Sequence[View],
    pairs: np.ndarray,
    features: Callable[[int], Features],
    feature: LocalFeature,
    options: TrackOptions,
    workers: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each pair's verified matches whose points agree (:func:`agreeing`), as keypoint rows;
    ``progress(done, total)`` after each pair."""

    def one(pair: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a, b = int(pair[0]), int(pair[1])
        rows, columns, inliers = verified_feature_matches(
            features(a), features(b), feature, options.ratio_squared
        )
        rows, columns = rows[inliers], columns[inliers]
        keep = agreeing(views[a], views[b], rows, columns, options)
        return rows[keep], columns[keep]

    found = []
    with LocalExecutor(workers) as executor:
        for done, matched in enumerate(executor.map(one, list(pairs)), start=1):
            found.append(matched)
            if progress is not None:
                progress(done, len(pairs))
    return found


def build_tracks(
    views: Sequence[View],
    pairs: np.ndarray,
    matches: Sequence[tuple[np.ndarray, np.ndarray]],
    options: TrackOptions,
) -> Tracks:
    """Observations joined by agreeing matches merged into points (see the module's text)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    view, keypoint, xyz, lookup = _observations(views)
    edges = [
        (lookup[a][ra], lookup[b][rb])
        for (a, b), (ra, rb) in zip(pairs.tolist(), matches, strict=True)
    ]
    ea = np.concatenate([e[0] for e in edges] or [np.zeros(0, np.int64)])
    eb = np.concatenate([e[1] for e in edges] or [np.zeros(0, np.int64)])
    n = len(view)
    graph = coo_matrix((np.ones(len(ea)), (ea, eb)), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    cameras = np.stack([np.linalg.inv(v.pose)[:3] for v in views]) if views else np.zeros((0, 3, 4))
    Ks = np.stack([v.K for v in views]) if views else np.zeros((0, 3, 3))
    pixels = np.concatenate([v.keypoints[:, :2] for v in views])[_flat_rows(views, view, keypoint)]
    member = np.ones(n, bool)
    # A view's best observation of each point; then the ones far from the point out, twice
    # (an outlier drags the first mean towards itself).
    _, error = _merge(label, member, xyz, view, pixels, cameras, Ks)
    member &= _best_per_view(label, view, error, member)
    for _ in range(2):
        _, error = _merge(label, member, xyz, view, pixels, cameras, Ks)
        member &= error <= options.max_reprojection_px
    # An observation that left its track is a point of its own (kept with min_track_length 1).
    lonely = np.flatnonzero(~member)
    label = label.copy()
    label[lonely] = (label.max() + 1 if n else 0) + np.arange(len(lonely))
    everyone = np.ones(n, bool)
    centre, error = _merge(label, everyone, xyz, view, pixels, cameras, Ks)
    counts = np.bincount(label, minlength=label.max() + 1 if n else 0)
    kept_labels = np.flatnonzero(counts >= options.min_track_length)
    point_of_label = np.full(len(counts), -1, np.int64)
    point_of_label[kept_labels] = np.arange(len(kept_labels))
    sums = np.bincount(label, weights=error, minlength=len(counts))
    return Tracks(
        view=view,
        keypoint=keypoint,
        point=point_of_label[label],
        xyz=centre[kept_labels],
        error_px=sums[kept_labels] / np.maximum(counts[kept_labels], 1),
        length=counts[kept_labels],
    )


def _observations(
    views: Sequence[View],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]:
    """Every keypoint with a world point: its view, its keypoint row and its point, and per
    view each keypoint's observation (-1: none)."""
    rows = [
        np.flatnonzero(np.isfinite(v.points3d).all(axis=1)) if v.points3d is not None
        else np.zeros(0, np.int64)
        for v in views
    ]  # fmt: skip
    sizes = np.array([len(r) for r in rows], np.int64)
    starts = np.cumsum(sizes) - sizes
    lookup = []
    for v, r, start in zip(views, rows, starts.tolist(), strict=True):
        found = np.full(len(v.keypoints), -1, np.int64)
        found[r] = start + np.arange(len(r))
        lookup.append(found)
    xyz = [v.points3d[r] for v, r in zip(views, rows, strict=True) if v.points3d is not None]
    return (
        np.repeat(np.arange(len(views)), sizes),
        np.concatenate(rows or [np.zeros(0, np.int64)]),
        np.concatenate(xyz or [np.zeros((0, 3))]).astype(np.float64),
        lookup,
    )


def _flat_rows(views: Sequence[View], view: np.ndarray, keypoint: np.ndarray) -> np.ndarray:
    """Rows of every view's keypoints stacked, for each observation."""
    starts = np.concatenate([[0], np.cumsum([len(v.keypoints) for v in views])[:-1]])
    return starts[view].astype(np.int64) + keypoint if len(view) else keypoint


def _merge(
    label: np.ndarray,
    member: np.ndarray,
    xyz: np.ndarray,
    view: np.ndarray,
    pixels: np.ndarray,
    cameras: np.ndarray,
    Ks: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Each component's mean world point over its members, and every observation's
    reprojection error (px) of its component's point (inf behind the camera)."""
    n_labels = label.max() + 1 if len(label) else 0
    counts = np.maximum(np.bincount(label[member], minlength=n_labels), 1)
    centre = np.stack(
        [np.bincount(label[member], weights=xyz[member, c], minlength=n_labels) for c in range(3)],
        axis=1,
    ) / counts[:, None] if n_labels else np.zeros((0, 3))  # fmt: skip
    point = centre[label]
    local = np.einsum("nij,nj->ni", cameras[view, :, :3], point) + cameras[view, :, 3]
    z = local[:, 2]
    K = Ks[view]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[:, 0, 0] * local[:, 0] / z + K[:, 0, 2]
        v = K[:, 1, 1] * local[:, 1] / z + K[:, 1, 2]
        error = np.hypot(u - pixels[:, 0], v - pixels[:, 1])
    return centre, np.where(z > 0, error, np.inf)


def _best_per_view(
    label: np.ndarray, view: np.ndarray, error: np.ndarray, member: np.ndarray
) -> np.ndarray:
    """Members that are their view's best-reprojecting observation of their point."""
    best = np.zeros(len(label), bool)
    rows = np.flatnonzero(member)
    if len(rows) == 0:
        return best
    order = rows[np.lexsort((error[rows], view[rows], label[rows]))]
    first = np.ones(len(order), bool)
    first[1:] = (label[order][1:] != label[order][:-1]) | (view[order][1:] != view[order][:-1])
    best[order[first]] = True
    return best
