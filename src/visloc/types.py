"""Plain data carried between stages: features, cameras, poses and localization answers."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

#: What a query can be: an RGB uint8 array, a file path, or an encoded image's bytes.
Query = np.ndarray | str | Path | bytes

#: Columns of :attr:`Features.keypoints`.
KEYPOINT_COLUMNS = ("x", "y", "size", "angle")

#: Version of the answer's JSON; bumped when a field changes meaning or goes away.
LOCALIZATION_SCHEMA = "visloc.localization/2"

#: ``localized``: one place is clearly best. ``ambiguous``: several places are close (named,
#: ranked, in ``places``). ``uncertain``: the best score is below the method's threshold (the
#: seed methods' own rule). ``not_found``: nothing agrees with the query (probably not this
#: map). ``insufficient_features``: too little texture to try.
Status = Literal["localized", "ambiguous", "uncertain", "not_found", "insufficient_features"]

#: Every status that is not a confident answer.
NOT_CONFIDENT: tuple[Status, ...] = ("ambiguous", "uncertain", "not_found", "insufficient_features")
#: The statuses that name a place with confidence: a single frame's ``localized``, and a
#: tracked frame's ``localized_place_only`` (a map with 3-D, and the frame has no pose).
LOCALIZED_STATUSES = ("localized", "localized_place_only")


@dataclass(frozen=True)
class Features:
    """Local features of one image, strongest first.

    ``keypoints`` is float32 (N, 4) with columns x, y, size, angle (pixels, pixels, pixels,
    degrees); ``descriptors`` is uint8 (N, 128). Rows are sorted by decreasing detector
    response, so ``subset(k)`` keeps the k strongest. ``points3d`` (float32 (N, 3), NaN where
    unknown) are world points in a stored map.
    """

    keypoints: np.ndarray
    descriptors: np.ndarray
    points3d: np.ndarray | None = None
    colours: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.keypoints.ndim != 2 or self.keypoints.shape[1] != len(KEYPOINT_COLUMNS):
            raise ValueError(f"keypoints must be (N, 4), got {self.keypoints.shape}")
        if self.descriptors.ndim != 2 or len(self.descriptors) != len(self.keypoints):
            raise ValueError(
                f"descriptors {self.descriptors.shape} do not match keypoints "
                f"{self.keypoints.shape}"
            )
        if self.descriptors.dtype != np.uint8:
            raise ValueError(f"descriptors must be uint8, got {self.descriptors.dtype}")

    def __len__(self) -> int:
        return len(self.keypoints)

    @property
    def nbytes(self) -> int:
        """Bytes held by the arrays."""
        arrays = (self.keypoints, self.descriptors, self.points3d, self.colours)
        return sum(a.nbytes for a in arrays if a is not None)

    def subset(self, k: int | None) -> Features:
        """The k strongest features (all of them when k is None or larger than N)."""
        if k is None or k >= len(self):
            return self
        return Features(
            self.keypoints[:k],
            self.descriptors[:k],
            None if self.points3d is None else self.points3d[:k],
            None if self.colours is None else self.colours[:k],
        )


#: Where a query camera's intrinsics came from.
CameraSource = Literal["given", "exif", "map", "estimated"]


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics of an image (pixels), and where they came from."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    source: CameraSource = "given"

    def matrix(self) -> np.ndarray:
        """The 3x3 calibration matrix K."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )


@dataclass
class Candidate:
    """One ranked map image. Every field means the same for every method; a method leaves
    what it does not measure as None."""

    image_id: int
    image: str
    place: str
    #: The method's ranking score (higher is better).
    score: float
    #: Ratio-test matches from the query to this image, and from this image to the query.
    forward: int | None = None
    reverse: int | None = None
    #: Matches that are each other's nearest neighbour (both ratio tests passed).
    mutual: int | None = None
    #: Matches consistent with one geometric model (fundamental matrix, homography or pose).
    inliers: int | None = None


@dataclass
class View:
    """The matched map image: the answer to "which stored view is this?"."""

    image_id: int
    image: str
    place: str
    score: float
    #: The map image's stored camera-to-world pose (4x4, metres), where the map has poses.
    pose: list[list[float]] | None = None
    position: list[float] | None = None


@dataclass
class CameraPose:
    """An estimate of the query camera's own pose (metric, in the map's world frame)."""

    camera_to_world: list[list[float]]
    position: list[float]
    #: How the pose was found ("pnp", "triangulation") and the matches it explains.
    estimator: str
    inliers: int
    #: The 3x3 intrinsics used, and where they came from (given, exif, map, estimated).
    K: list[list[float]]
    camera: CameraSource
    #: 0-1: how far the inlier count is above the chance level measured on other buildings.
    confidence: float | None = None

    @classmethod
    def of(
        cls,
        camera_to_world: np.ndarray,
        *,
        estimator: str,
        inliers: int,
        K: np.ndarray,
        camera: CameraSource,
        confidence: float | None = None,
    ) -> CameraPose:
        """From NumPy arrays."""
        return cls(
            np.asarray(camera_to_world, dtype=float).tolist(),
            [float(v) for v in camera_to_world[:3, 3]],
            estimator,
            int(inliers),
            np.asarray(K, dtype=float).tolist(),
            camera,
            confidence,
        )

    @property
    def focal_px(self) -> float:
        """The focal length used (pixels)."""
        return float(self.K[0][0])

    @property
    def matrix(self) -> np.ndarray:
        """The 4x4 camera-to-world pose as a NumPy array (metres)."""
        return np.asarray(self.camera_to_world, np.float64)

    @property
    def xyz(self) -> np.ndarray:
        """The camera's position in the map's world, a NumPy array (metres)."""
        return self.matrix[:3, 3].copy()

    @property
    def rotation(self) -> np.ndarray:
        """The 3x3 camera-to-world rotation."""
        return self.matrix[:3, :3].copy()

    @property
    def quaternion_wxyz(self) -> np.ndarray:
        """The camera-to-world rotation as a unit quaternion, scalar first (w, x, y, z)."""
        from scipy.spatial.transform import Rotation

        x, y, z, w = Rotation.from_matrix(self.rotation).as_quat()
        return np.array([w, x, y, z]) * (1.0 if w >= 0 else -1.0)


@dataclass
class PlaceScore:
    """A place and the decision's score for it (ranked answers of ``ambiguous``)."""

    place: str
    score: float


@dataclass
class Localization:
    """What `locate` answers for one query image; JSON through :meth:`to_dict`.

    ``place`` is the answer's place; ``view`` the matched map image; ``camera_pose`` the
    estimated camera pose or None (retrieval-only methods, or the pose is unknown);
    ``alternatives`` other estimates of the same pose (e.g. the paper's triangulation).
    """

    status: Status
    method: str
    n_features: int
    place: str | None = None
    #: The decision's score (the method's own unit: matches, inliers, votes, cosine).
    score: float | None = None
    view: View | None = None
    camera_pose: CameraPose | None = None
    alternatives: list[CameraPose] = field(default_factory=list)
    candidates: list[Candidate] = field(default_factory=list)
    #: Places ranked by the decision's score, where the method scores places.
    places: list[PlaceScore] = field(default_factory=list)
    reason: str | None = None
    timings: dict[str, float] = field(default_factory=dict)
    #: Method-specific detail (e.g. the Places the hierarchical method searched).
    details: dict[str, Any] = field(default_factory=dict)
    schema: str = LOCALIZATION_SCHEMA

    @property
    def confident(self) -> bool:
        """Whether the answer is a confident one."""
        return self.status == "localized"

    def to_dict(self) -> dict[str, Any]:
        """A plain dict of JSON types."""
        return asdict(self)


@dataclass(frozen=True)
class MapInfo:
    """Summary of one stored map."""

    id: int
    name: str
    layout: str
    n_places: int
    n_edges: int
    n_images: int
    n_features: int
    feature_options: dict[str, Any]
    created_at: str
    summary: dict[str, Any]


@dataclass(frozen=True)
class FrameEvidence:
    """What one frame's single-frame search saw, per shortlisted map image (position k): the
    observation a tracker weighs (:mod:`visloc.tracking`). Methods that gather it answer
    ``observe``; the answer itself is unchanged."""

    #: The shortlist's map image ids.
    image_ids: np.ndarray
    #: The votes the image's place won on its own (not its neighbourhood's: features whose
    #: match there was clearly closer than in any competing place), shared among the place's
    #: images by where those features found their nearest match.
    votes: np.ndarray
    #: The score of the image's place in the decision: its neighbourhood's votes.
    neighbourhood: np.ndarray
    #: Verified inliers of the images verification checked, -1 for the others.
    inliers: np.ndarray
    #: The chance-level floor of verified inliers the decision was calibrated to.
    inlier_floor: int
    #: Only the images a tracker expected were verified (no retrieval, no vote): the
    #: shortlist holds no background.
    followed: bool = False
    #: The frame's best match whatever the answer's status (an ambiguous answer names no
    #: view): its map image id and the pose estimated from it, None where there is none.
    view_id: int | None = None
    camera_pose: CameraPose | None = None

    @property
    def verified(self) -> np.ndarray:
        """Which shortlisted images verification found above the floor."""
        return np.asarray(self.inliers) >= self.inlier_floor
