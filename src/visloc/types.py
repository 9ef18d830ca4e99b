"""Plain data carried between stages: features, cameras, poses and localization results."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

#: Columns of :attr:`Features.keypoints`.
KEYPOINT_COLUMNS = ("x", "y", "size", "angle")

Status = Literal["localized", "uncertain", "insufficient_features"]


@dataclass(frozen=True)
class Features:
    """Local features of one image, strongest first.

    ``keypoints`` is float32 (N, 4) with columns x, y, size, angle (pixels, pixels, pixels,
    degrees); ``descriptors`` is uint8 (N, 128). Rows are sorted by decreasing detector
    response, so ``subset(k)`` keeps the k strongest.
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


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics of an image (pixels)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def matrix(self) -> np.ndarray:
        """The 3x3 calibration matrix K."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )


@dataclass(frozen=True)
class Pose:
    """A camera-to-world rigid transform (4x4, metres)."""

    matrix: np.ndarray

    @property
    def position(self) -> np.ndarray:
        """Camera centre in world coordinates."""
        return self.matrix[:3, 3]

    @property
    def viewing_direction(self) -> np.ndarray:
        """Unit optical axis (camera +z) in world coordinates."""
        z = self.matrix[:3, 2]
        return z / np.linalg.norm(z)


@dataclass
class Candidate:
    """One ranked answer: a map image, its place and its score."""

    score: float
    image_id: int
    image: str
    place: str
    forward: int | None = None
    reverse: int | None = None


@dataclass
class Localization:
    """What `locate` answers for one query image; JSON-serialisable through :meth:`to_dict`."""

    status: Status
    method: str
    n_features: int
    place: str | None = None
    image: str | None = None
    image_id: int | None = None
    score: float | None = None
    candidates: list[Candidate] = field(default_factory=list)
    position: list[float] | None = None
    pose: list[list[float]] | None = None
    reason: str | None = None
    timings: dict[str, float] = field(default_factory=dict)
    #: Method-specific detail (e.g. the Places the hierarchical method searched).
    details: dict[str, Any] = field(default_factory=dict)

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
