"""Register RGB-D scans without poses: SIFT matches with depth give 3D-3D correspondences,
RANSAC over rigid transforms links consecutive scans, scans that match well beyond their
neighbours add loop closures, and a pose graph (gtsam) reconciles them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from visloc.config import bounded
from visloc.errors import DatasetError
from visloc.features.sift import descriptors_for_matching
from visloc.geometry.posegraph import Constraint, optimise_pose_graph, trajectory_errors
from visloc.geometry.rigid import ransac_rigid
from visloc.index.vocabulary import InvertedIndex, Quantizer, train_vocabulary
from visloc.matching.nn import ratio_matches
from visloc.matching.options import MatchOptions
from visloc.types import Features


@dataclass(frozen=True)
class RegistrationOptions:
    """Thresholds of scan registration (the build step for RGB-D scans without poses)."""

    inlier_metres: float = bounded(0.03, 0.0001, 10.0)
    min_inliers: int = bounded(20, 3, 1_000_000)
    #: Loop closures: scans at least this many apart in the sequence...
    loop_gap: int = bounded(3, 1, 1_000_000)
    #: ...whose RANSAC keeps at least this many inliers.
    loop_min_inliers: int = bounded(60, 3, 1_000_000)
    ratio_squared: float = bounded(0.64, 0.0, 1.0)
    pose_graph: bool = True
    #: Beyond this many allowed pairs, loop closures are tried only with each scan's
    #: ``loop_candidates`` most similar earlier scans by visual words (tf-idf cosine); below
    #: it every pair is cheaper than training the vocabulary (docs/benchmarks.md).
    loop_all_pairs_up_to: int = bounded(2000, 0, 100_000_000)
    loop_candidates: int = bounded(8, 1, 100_000)
    vocabulary_words: int = bounded(1024, 2, 1_000_000)


@dataclass
class Registration:
    """Camera-to-world poses (the first scan's frame is the world) and how they were made."""

    poses: list[np.ndarray]
    odometry_poses: list[np.ndarray]
    constraints: list[Constraint]
    failed_links: list[int]
    loop_pairs_tried: int = 0


def relative_pose(
    a: Features, b: Features, options: RegistrationOptions
) -> tuple[np.ndarray, int] | None:
    """T with a's camera-frame points ≈ T @ b's (so pose_b = pose_a @ T), and its inliers."""
    if a.points3d is None or b.points3d is None:
        return None  # scans without depth cannot be registered rigidly
    valid_a = np.isfinite(a.points3d).all(axis=1)
    valid_b = np.isfinite(b.points3d).all(axis=1)
    da = descriptors_for_matching(a.descriptors[valid_a], True)
    db = descriptors_for_matching(b.descriptors[valid_b], True)
    ia, ib = ratio_matches(db, da, MatchOptions(ratio_squared=options.ratio_squared))
    fit = ransac_rigid(
        b.points3d[valid_b][ia], a.points3d[valid_a][ib], threshold=options.inlier_metres
    )
    if fit is None or fit.inliers.sum() < options.min_inliers:
        return None
    return fit.matrix(), int(fit.inliers.sum())


def loop_closure_pairs(
    scans: list[Features], options: RegistrationOptions
) -> list[tuple[int, int]]:
    """(i, j) pairs, i at least ``loop_gap`` before j, to try as loop closures: all of them
    while they are few, else each scan's ``loop_candidates`` most similar earlier scans by
    tf-idf visual words."""
    n = len(scans)
    allowed = [(i, j) for j in range(n) for i in range(j - options.loop_gap + 1)]
    if len(allowed) <= max(options.loop_all_pairs_up_to, options.loop_candidates * n):
        return allowed
    descriptors = [descriptors_for_matching(s.descriptors, True) for s in scans]
    stacked = np.concatenate(descriptors)
    words = train_vocabulary(stacked, min(options.vocabulary_words, len(stacked)))
    quantizer = Quantizer(words)
    word_lists = [quantizer.assign(d) for d in descriptors]
    index = InvertedIndex.build(words, word_lists, np.arange(n)).weighted("idf")
    pairs: list[tuple[int, int]] = []
    for j in range(options.loop_gap, n):
        similarity = index.cosine(word_lists[j])[: j - options.loop_gap + 1]
        best = np.argsort(-similarity, kind="stable")[: options.loop_candidates]
        pairs.extend((int(i), j) for i in sorted(best))
    return pairs


def register_scans(
    scans: list[Features], options: RegistrationOptions | None = None
) -> Registration:
    """Poses of scans (features with camera-frame points3d) in sequence order."""
    options = options or RegistrationOptions()
    constraints: list[Constraint] = []
    failed: list[int] = []
    poses = [np.eye(4)]
    for k in range(1, len(scans)):
        link = relative_pose(scans[k - 1], scans[k], options)
        if link is None:  # keep going from the last pose; the pose graph may repair it
            failed.append(k)
            poses.append(poses[-1].copy())
            continue
        constraints.append(Constraint(k - 1, k, link[0]))
        poses.append(poses[-1] @ link[0])
    odometry = [p.copy() for p in poses]
    tried = loop_closure_pairs(scans, options)
    for i, j in tried:
        link = relative_pose(scans[i], scans[j], options)
        if link is not None and link[1] >= options.loop_min_inliers:
            constraints.append(Constraint(i, j, link[0], loop=True))
    if options.pose_graph and any(c.loop for c in constraints):
        poses = optimise_pose_graph(poses, constraints)
    return Registration(poses, odometry, constraints, failed, len(tried))


def register_images(
    scans: list[Features], truth: list[np.ndarray | None], options: RegistrationOptions
) -> tuple[list[np.ndarray], dict[str, Any]]:
    """Camera-to-world poses of scans (features with camera-frame points, in sequence order)
    and a report: link and loop-closure counts and, where the recorded poses were kept aside
    (``truth``), the trajectory errors with and without the pose graph."""
    if any(f.points3d is None for f in scans):
        raise DatasetError("every scan needs depth to be registered")
    registration = register_scans(scans, options)
    report: dict[str, Any] = {
        "scans": len(scans),
        "odometry_links": sum(not c.loop for c in registration.constraints),
        "failed_links": registration.failed_links,
        "loop_pairs_tried": registration.loop_pairs_tried,
        "loop_closures": sum(c.loop for c in registration.constraints),
        "pose_graph": options.pose_graph,
    }
    if truth and all(t is not None for t in truth):
        stacked = np.stack(truth)  # type: ignore[arg-type]  # no None: checked above
        report["odometry_error"] = trajectory_errors(np.stack(registration.odometry_poses), stacked)
        report["error"] = trajectory_errors(np.stack(registration.poses), stacked)
    return registration.poses, report
