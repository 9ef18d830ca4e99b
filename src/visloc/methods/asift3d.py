"""ASIFT queries on a 3D feature map (Hsiang et al.): winner-take-all over RGB-D scans.

The query's ASIFT features (computed once, shared by every scan's matching) are ratio-matched
to each scan's SIFT features that have a 3-D point; the scans with most matches get PnP with
RANSAC (their 2D-3D correspondences), and the scan with most inliers wins. The camera pose comes
from PnP (refined by Levenberg-Marquardt); the paper's triangulation from angular relations,
started at the winning scan's centre, is reported beside it. When no scan gives a pose, the
answer names the best scan's place and says the pose is unknown — it never passes off the
scan's own pose as the query's.

The query camera is the one given (``--focal``, EXIF), else the matched scan's
(``asift.unknown_camera = "map"``, the same sensor), else its focal length is estimated with the
pose (``"estimate"``: pycolmap's P4Pf RANSAC and refinement). The ASIFT views, the matching
against each scan and the PnP per candidate scan are tasks on the localizer's executor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from visloc.config import bounded
from visloc.engine.executor import ExecutorOptions, create_executor
from visloc.errors import IncompatibleMapError
from visloc.features import extract_features
from visloc.features.options import AsiftOptions
from visloc.features.sift import descriptors_for_matching, rootsift
from visloc.geometry.pose import (
    PoseEstimate,
    estimate_pose_pnp,
    estimate_pose_unknown_focal,
    triangulate_centre,
)
from visloc.io.images import centred_camera
from visloc.matching.nn import KdTreeIndex, ratio_matches, tree_if_needed
from visloc.matching.options import MatchOptions
from visloc.methods.base import FeatureLocalizer, StageClock
from visloc.methods.registry import MethodSpec
from visloc.store import MapData
from visloc.types import Camera, CameraPose, CameraSource, Candidate, Features, Localization


@dataclass(frozen=True)
class Asift3dDecision:
    """When a pose is reported."""

    #: Fewer PnP inliers than this: "pose unknown" (answered as uncertain).
    uncertain_below: float = bounded(60.0, 0.0, 1e9)
    top_k: int = bounded(5, 1, 1000)


@dataclass(frozen=True)
class ScanShortlist:
    """Which scans the query is matched against."""

    #: 0: every scan (the paper's way); K: the K scans the default method's image index
    #: (tf-idf over its vocabulary tree) ranks first.
    shortlist: int = bounded(0, 0, 100_000)


@dataclass(frozen=True)
class Asift3dOptions:
    """Options of the 3D-feature-map method."""

    retrieval: ScanShortlist = field(default_factory=ScanShortlist)
    # Exact matching: as fast as k-d trees at ASIFT's ~15,000 query features per scan, and
    # deterministic (FLANN trees built in parallel tasks differ from run to run).
    matching: MatchOptions = field(
        default_factory=lambda: MatchOptions(ratio_squared=0.64, matcher="brute")
    )
    asift: AsiftOptions = field(default_factory=AsiftOptions)
    # scripts/inlier_study.py: second-pass kitchen frames keep 116-848 PnP inliers against
    # a kitchen map, images of other buildings 0-38 (ASIFT's ~15,000 features find a few
    # chance agreements).
    decision: Asift3dDecision = field(default_factory=Asift3dDecision)
    executor: ExecutorOptions = field(default_factory=ExecutorOptions)


@dataclass
class _Scan:
    id: int
    name: str
    place: str
    descriptors: np.ndarray  # float32, only keypoints with a valid 3-D point
    points: np.ndarray  # (M, 3) world
    pose: np.ndarray | None
    intrinsics: np.ndarray | None
    tree: KdTreeIndex | None = None


def _match_scan(
    scan: _Scan, query: np.ndarray, matching: MatchOptions
) -> tuple[np.ndarray, np.ndarray]:
    """Ratio-test matches of the query's descriptors to one scan's (a task: the query's
    descriptors are shared by every scan's task)."""
    scan.tree = tree_if_needed(scan.tree, scan.descriptors, len(query), matching)
    return ratio_matches(query, scan.descriptors, matching, scan.tree)


#: A scan's pose estimate, the K it used, and where K came from.
_ScanPose = tuple[PoseEstimate, np.ndarray, CameraSource]


@dataclass(frozen=True)
class _Answered:
    """What every answer of a query carries: its features, the ranked scans, the winning
    scan, the stage timings and details."""

    features: Features
    candidates: list[Candidate]
    scan: _Scan
    timings: dict[str, float]
    details: dict[str, object]


class Asift3dLocalizer(FeatureLocalizer):
    """Metric localization against the scans of a 3D feature map."""

    options: Asift3dOptions
    runs_on_cluster = True

    def prepare(self, map_data: MapData) -> None:
        """Keep each scan's descriptors that have world points; start the task pool that
        runs the ASIFT views, the per-scan matching and the per-scan PnP."""
        self.use_map_settings(map_data)
        self._scans: list[_Scan] = []
        for image in map_data.images:
            features = map_data.features[image.id]
            if features.points3d is None:
                continue
            valid = np.isfinite(features.points3d).all(axis=1)
            self._scans.append(
                _Scan(
                    image.id,
                    image.name,
                    map_data.place_name(image.place_id),
                    descriptors_for_matching(
                        features.descriptors[valid], self.options.matching.rootsift
                    ),
                    features.points3d[valid].astype(np.float64),
                    image.pose,
                    image.intrinsics,
                )
            )
        if not self._scans:
            raise IncompatibleMapError(
                f"map {map_data.info.name!r} has no 3-D points: build it from RGB-D frames "
                "(--layout 7scenes)"
            )
        self._index = None
        if self.options.retrieval.shortlist > 0:
            from visloc.methods.indexing import stored_artefact
            from visloc.methods.placevote.index import KEY, RetrievalIndex

            self._index = stored_artefact(map_data, KEY, RetrievalIndex, "visloc")
        self._scan_position = {scan.id: k for k, scan in enumerate(self._scans)}
        where = self.options.executor
        self._executor = create_executor(where.kind, where.workers, where.ray_address or None)

    def close(self) -> None:
        """Stop the task pool."""
        executor = getattr(self, "_executor", None)
        if executor is not None:
            executor.close()

    def locate(self, rgb: np.ndarray, camera: Camera | None = None) -> Localization:
        """ASIFT, matching to every scan, PnP on the best scans, winner-take-all."""
        stage = StageClock({})
        with stage("asift"):
            # Computed once and shared by every scan's matching task (the paper's cache file).
            features = extract_features(rgb, self.settings, self.options.asift, self._executor)
        too_few = self.too_few_features(features, stage.timings)
        if too_few is not None:
            return too_few
        matching = self.options.matching
        query = descriptors_for_matching(features.descriptors, matching.rootsift)
        pixels = features.keypoints[:, :2].astype(np.float64)
        scans = self._scans
        if self._index is not None:
            with stage("retrieval"):
                scans = self._shortlist(features)
        with stage("matching"):
            matches = list(self._executor.map(_match_scan, scans, query, matching))
        with stage("pose"):
            counts = np.array([len(q) for q, _ in matches])
            ranked = [int(k) for k in np.argsort(-counts, kind="stable")]
            ranked = ranked[: self.options.asift.scans_considered]
            shape = (rgb.shape[1], rgb.shape[0])

            def pose_from_scan(k: int) -> _ScanPose | None:
                return self._scan_pose(scans[k], matches[k], pixels, camera, shape)

            estimates = dict(zip(ranked, self._executor.map(pose_from_scan, ranked), strict=True))
            inliers = {
                k: (0 if e is None else int(e[0].inliers.sum())) for k, e in estimates.items()
            }
            winner = max(ranked, key=lambda k: (inliers[k], counts[k]))
        candidates = [
            Candidate(
                image_id=scans[k].id,
                image=scans[k].name,
                place=scans[k].place,
                score=float(inliers[k]),
                forward=int(counts[k]),
                inliers=inliers[k],
            )
            for k in sorted(ranked, key=lambda k: (-inliers[k], -counts[k]))
        ]
        details: dict[str, object] = {"matches": int(counts[winner]), "inliers": inliers[winner]}
        answered = _Answered(features, candidates, scans[winner], stage.timings, details)
        return self._decide(answered, estimates[winner], inliers[winner], matches[winner], pixels)

    def _shortlist(self, features: Features) -> list[_Scan]:
        """The scans the map's retrieval index ranks highest for the query (where it has one)."""
        assert self._index is not None
        words = self._index.tree.assign(rootsift(features.descriptors))
        ids, _ = self._index.inverted.top(words, self.options.retrieval.shortlist)
        return [
            self._scans[self._scan_position[int(i)]] for i in ids if int(i) in self._scan_position
        ]

    def _scan_pose(
        self,
        scan: _Scan,
        match: tuple[np.ndarray, np.ndarray],
        pixels: np.ndarray,
        camera: Camera | None,
        size: tuple[int, int],
    ) -> _ScanPose | None:
        """The pose from one scan's matches, the K it used, and where K came from: the
        query's camera, else the scan's (``unknown_camera=map``), else estimated (P4Pf)."""
        options, (qi, si) = self.options.asift, match
        width, height = size
        source: CameraSource
        if camera is not None:
            K, source = camera.matrix(), camera.source
        elif options.unknown_camera == "map" and scan.intrinsics is not None:
            K, source = scan.intrinsics, "map"
        else:
            solved = estimate_pose_unknown_focal(
                scan.points[si],
                pixels[qi],
                (width, height),
                # COLMAP's prior for an unknown camera; the estimate moves away from it.
                initial_focal=1.2 * max(width, height),
                reprojection_px=options.reprojection_px,
                min_inliers=options.min_inliers,
            )
            if solved is None:
                return None
            estimate, focal = solved
            return estimate, centred_camera(focal, width, height).matrix(), "estimated"
        found = estimate_pose_pnp(
            scan.points[si],
            pixels[qi],
            K,
            reprojection_px=options.reprojection_px,
            min_inliers=options.min_inliers,
        )
        return None if found is None else (found, K, source)

    def _decide(
        self,
        answered: _Answered,
        found: _ScanPose | None,
        inliers: int,
        match: tuple[np.ndarray, np.ndarray],
        pixels: np.ndarray,
    ) -> Localization:
        """The winner's answer: its PnP pose (the paper's triangulation beside it), or
        "pose unknown" below the decision threshold."""
        scan = answered.scan
        # Below the decision threshold a PnP solution is as likely chance agreement as the
        # query's pose (images of other buildings keep up to 38 ASIFT inliers): not reported.
        needed = max(float(self.options.asift.min_inliers), self.options.decision.uncertain_below)
        if found is None or inliers < needed:
            return self.answer(
                answered.features,
                answered.candidates,
                view_pose=scan.pose,
                timings=answered.timings,
                score=float(inliers),
                uncertain_reason=(
                    f"pose unknown: the best scan, {scan.name} ({scan.place}), gave "
                    f"{inliers} PnP inliers, fewer than {needed:g}"
                ),
                details=answered.details,
            )
        estimate, K, source = found
        camera_pose = CameraPose.of(
            estimate.camera_to_world, estimator="pnp", inliers=inliers, K=K, camera=source
        )
        qi, si = match
        chosen = estimate.inliers
        alternatives = []
        if scan.pose is not None and chosen.sum() >= 3:
            triangulated = triangulate_centre(
                scan.points[si][chosen], pixels[qi][chosen], K, initial=scan.pose[:3, 3]
            )
            alternatives.append(
                CameraPose.of(
                    triangulated.camera_to_world,
                    estimator="triangulation",
                    inliers=int(triangulated.inliers.sum()),
                    K=K,
                    camera=source,
                )
            )
        return self.answer(
            answered.features,
            answered.candidates,
            view_pose=scan.pose,
            camera_pose=camera_pose,
            alternatives=alternatives,
            timings=answered.timings,
            uncertain_reason=(
                f"{inliers} PnP inliers, fewer than {self.options.decision.uncertain_below:g}"
            ),
            details=answered.details,
        )


ASIFT_3D = MethodSpec(
    name="asift-3d",
    description=(
        "ASIFT on a 3D feature map (Hsiang et al.): ASIFT query features ratio-matched to "
        "every RGB-D scan, PnP + RANSAC on the best scans, most inliers wins; metric pose "
        "by PnP, triangulation from angular relations reported beside it. Matches every scan "
        "(linear in the map)."
    ),
    options=Asift3dOptions(),
    localizer=Asift3dLocalizer,
    uses=("keypoints", "descriptors", "points3d"),
    reproduces="ASIFT on a 3D feature map (Hsiang et al.)",
)

SIFT_3D = MethodSpec(
    name="sift-3d",
    description=(
        "asift-3d with plain SIFT queries (one view): the same exact matching, RANSAC and "
        "winner-take-all; a pose needs 20 PnP inliers (SIFT's ~1,000 features find no chance "
        "inliers in other buildings, true answers keep 34-205)."
    ),
    options=Asift3dOptions(
        asift=AsiftOptions(max_tilt=0, min_tilt=0),
        decision=Asift3dDecision(uncertain_below=20.0),
    ),
    localizer=Asift3dLocalizer,
    uses=("keypoints", "descriptors", "points3d"),
    reproduces="ASIFT on a 3D feature map (Hsiang et al.), SIFT queries",
)

METHODS = [ASIFT_3D, SIFT_3D]
