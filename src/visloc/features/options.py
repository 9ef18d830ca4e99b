"""What decides the features a map holds: the extractor, its parameters, and ASIFT's
view sampling; stored on the map (:class:`FeatureSettings`) and checked at query time."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from visloc.config import bounded
from visloc.errors import IncompatibleMapError, OptionError
from visloc.features.registry import local_feature
from visloc.io.images import ImageOptions

#: The local feature a map holds unless its build chose another (``features.extractor``).
EXTRACTOR = "sift"


@dataclass(frozen=True)
class SiftOptions:
    """OpenCV SIFT parameters (``cv2.SIFT_create``), the feature budget, and the thesis'
    training rule."""

    #: Keep at most this many features, strongest first (0: all; bounds every later cost).
    n_features: int = bounded(2000, 0, 1_000_000)
    n_octave_layers: int = bounded(3, 1, 10)
    contrast_threshold: float = bounded(0.04, 0.0, 1.0)
    #: An image with fewer features is described again at half the contrast threshold, down
    #: to ``min_contrast_threshold`` (small or low-texture images: 160x120 corridor frames
    #: give 114 features at 0.04, 197 at 0.005). 0: one pass at ``contrast_threshold``.
    target_features: int = bounded(800, 0, 1_000_000)
    min_contrast_threshold: float = bounded(0.005, 0.0, 1.0)
    edge_threshold: float = bounded(10.0, 0.0, 1000.0)
    sigma: float = bounded(1.6, 0.1, 10.0)
    #: Images with fewer features are uninformative: skipped at build time, refused at query time.
    min_features: int = bounded(25, 0, 100_000)


@dataclass(frozen=True)
class OrbOptions:
    """OpenCV's ORB keypoints (``cv2.ORB_create``) described by TEBLID
    (``cv2.xfeatures2d.TEBLID``, 256 bits), with the same budget rule as SIFT's."""

    #: Keep at most this many keypoints (ORB's own cap, by Harris score).
    n_features: int = bounded(2000, 1, 1_000_000)
    scale_factor: float = bounded(1.2, 1.01, 4.0)
    n_levels: int = bounded(8, 1, 32)
    fast_threshold: int = bounded(20, 1, 255)
    #: An image with fewer keypoints is detected again at half the FAST threshold, down to
    #: ``min_fast_threshold`` (0: one pass), as SIFT lowers its contrast threshold.
    target_features: int = bounded(800, 0, 1_000_000)
    min_fast_threshold: int = bounded(5, 1, 255)
    #: Border without keypoints, in pixels of each pyramid level. Half ORB's 31-pixel patch
    #: keeps the orientation patch inside the image; OpenCV's default (31) leaves only a
    #: third of a 160x120 frame.
    edge_threshold: int = bounded(16, 0, 255)
    min_features: int = bounded(25, 0, 100_000)


@dataclass(frozen=True)
class AsiftOptions:
    """ASIFT view sampling (cv2.AffineFeature; OpenCV's defaults) and 2D-3D pose estimation."""

    max_tilt: int = bounded(5, 0, 12)
    min_tilt: int = bounded(0, 0, 12)
    tilt_step: float = bounded(1.4142135623730951, 1.0001, 10.0)
    rotate_step_base: float = bounded(72.0, 1.0, 360.0)
    #: Feature budget, so that one noisy image cannot cost unbounded memory and time: at
    #: most this many per simulated view (OpenCV's own cap) and in all (strongest first;
    #: 0: no cap). A 640x480 7-Scenes frame gives ~1,000 per view and ~25,000 in all.
    max_features_per_view: int = bounded(2000, 0, 1_000_000)
    max_features: int = bounded(40000, 0, 10_000_000)
    #: Simulated views per executor task (0: one cv2.AffineFeature call runs them all).
    views_per_task: int = bounded(1, 0, 10_000)
    #: PnP is run on this many scans with most ratio-test matches; most inliers wins.
    scans_considered: int = bounded(5, 1, 100_000)
    reprojection_px: float = bounded(4.0, 0.01, 1000.0)
    min_inliers: int = bounded(12, 4, 1_000_000)
    #: A query whose camera is not known (none given, no EXIF focal length): "map" takes the
    #: matched scan's intrinsics (the same sensor); "estimate" finds the focal length with the
    #: pose (pycolmap: P4Pf RANSAC, then refinement of pose and focal length).
    unknown_camera: Literal["map", "estimate"] = "map"


@dataclass(frozen=True)
class FeatureSettings:
    """Everything that decides what features a map holds; stored on the map and checked."""

    image: ImageOptions = field(default_factory=ImageOptions)
    sift: SiftOptions = field(default_factory=SiftOptions)
    extractor: str = EXTRACTOR
    orb: OrbOptions = field(default_factory=OrbOptions)

    @property
    def min_features(self) -> int:
        """Images with fewer features are skipped at build time and refused at query time
        (the chosen extractor's own ``min_features``)."""
        return int(getattr(self, local_feature(self.extractor).section).min_features)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FeatureSettings:
        """The settings stored by :meth:`to_dict`; unknown ones mean another visloc built it."""
        try:
            # Maps from before the feature budget: one pass, every feature.
            sift = {"target_features": 0, "n_features": 0} | dict(data["sift"])
            settings = cls(
                image=ImageOptions(**data["image"]),
                sift=SiftOptions(**sift),
                extractor=data.get("extractor", EXTRACTOR),
                orb=OrbOptions(**data.get("orb", {})),
            )
            local_feature(settings.extractor)
            return settings
        except (KeyError, TypeError, OptionError) as exc:
            raise IncompatibleMapError(
                f"the map's feature settings are not ones this visloc knows ({exc}): "
                "rebuild the map with this version"
            ) from exc
