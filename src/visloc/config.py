"""Typed options for every stage, and the named methods ("recipes") composed from them.

A method is data: a :class:`MethodConfig` names the stage options it uses. ``visloc methods``
prints them, and ``--set section.field=value`` changes one on the command line.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

from visloc.errors import OptionError

#: Images wider or taller than this are refused before decoding (decompression bombs).
DEFAULT_MAX_PIXELS = 50_000_000


@dataclass(frozen=True)
class ImageOptions:
    """Decoding limits and the working resolution."""

    max_pixels: int = DEFAULT_MAX_PIXELS
    #: The longer side is scaled down to this many pixels before feature extraction (0 = never).
    max_side: int = 1024


@dataclass(frozen=True)
class SiftOptions:
    """OpenCV SIFT parameters (``cv2.SIFT_create``) and the thesis' training rule."""

    n_features: int = 0
    n_octave_layers: int = 3
    contrast_threshold: float = 0.04
    edge_threshold: float = 10.0
    sigma: float = 1.6
    #: Images with fewer features are uninformative: skipped at build time, refused at query time.
    min_features: int = 25


@dataclass(frozen=True)
class MatchOptions:
    """Nearest-neighbour matching between two descriptor sets."""

    #: Keep a match when (d_best / d_second)^2 < ratio_squared (the thesis: t = 0.49).
    ratio_squared: float = 0.49
    #: "flann" (k-d trees), "brute" (exact, one matrix product) or "auto" (by problem size).
    matcher: Literal["auto", "flann", "brute"] = "auto"
    flann_trees: int = 4
    flann_checks: int = 32
    #: Match RootSIFT (square root of the L1-normalised SIFT) instead of SIFT.
    rootsift: bool = False
    #: Count only matches that are each other's nearest neighbour (forward and reverse agree).
    mutual: bool = False


@dataclass(frozen=True)
class SegmentOptions:
    """Colour-segment signatures (Tseng et al.): segmentation and expanded colour histograms."""

    width: int = 320
    height: int = 240
    #: Felzenszwalb-Huttenlocher: Gaussian sigma, the scale k and the minimum segment size.
    sigma: float = 0.5
    k: float = 500.0
    min_size: int = 50
    #: The S largest segments are kept per image.
    n_segments: int = 12
    #: Hue bins (plus one achromatic bin for pixels below this HSI saturation).
    n_bins: int = 8
    achromatic_saturation: float = 0.1


@dataclass(frozen=True)
class ColourClusterOptions:
    """Algorithm 1's thresholds: centroid distance, histogram dissimilarity, similar segments."""

    max_distance: float = 0.1
    max_difference: float = 0.1
    min_similar: int = 4


@dataclass(frozen=True)
class VocabularyOptions:
    """Per-Place (and global) visual vocabularies by Lloyd's k-means."""

    features_per_word: float = 10.0
    min_words: int = 50
    max_words: int = 1000
    global_max_words: int = 4096
    iterations: int = 20
    seed: int = 0


ScoreName = Literal["2min", "sum", "max", "mutual"]


@dataclass(frozen=True)
class DecisionOptions:
    """How image scores become an answer."""

    #: "2min" = 2·min(forward, reverse) (the thesis), "sum", "max", or "mutual" (mutual matches).
    score: ScoreName = "2min"
    #: Below this best score the answer is "uncertain".
    uncertain_below: float = 20.0
    top_k: int = 5
    #: Size of the worker pool that matches places in parallel (0 = one per CPU).
    workers: int = 0
    #: Where asift-3d's per-query tasks (views, scans) run: "local" threads or "ray" tasks.
    executor: str = "local"
    #: The Ray cluster's address ("": start one on this machine).
    ray_address: str = ""


@dataclass(frozen=True)
class RetrievalOptions:
    """Image retrieval by visual words (the hierarchical method)."""

    #: "paper": u_k = log(N_i / N_k) (Tseng et al.); "idf": log(n_images / N_k).
    weighting: Literal["paper", "idf"] = "paper"
    #: Search the images of this many most similar Places (the paper: 1).
    places_considered: int = 1
    #: Off: skip the colour-signature Place stage and rank all images with one vocabulary.
    place_stage: bool = True


@dataclass(frozen=True)
class CompactOptions:
    """Matching and voting of the compact topological map."""

    #: Map features matched: "plain" (all), "outliers" (after outlier removal), "selected".
    stage: Literal["plain", "outliers", "selected"] = "selected"
    #: Match codewords instead of keypoints.
    codebook: bool = False
    #: Similarities as the paper states them (see visloc.matching.cosine for the cosine).
    keypoint_similarity: float = 0.6
    codeword_similarity: float = 0.5


@dataclass(frozen=True)
class AsiftOptions:
    """ASIFT view sampling (cv2.AffineFeature; OpenCV's defaults) and 2D-3D pose estimation."""

    max_tilt: int = 5
    min_tilt: int = 0
    tilt_step: float = 1.4142135623730951
    rotate_step_base: float = 72.0
    #: Simulated views per executor task (0: one cv2.AffineFeature call runs them all).
    views_per_task: int = 1
    #: PnP is run on this many scans with most ratio-test matches; most inliers wins.
    scans_considered: int = 5
    reprojection_px: float = 4.0
    min_inliers: int = 12
    #: A query whose camera is not known (none given, no EXIF focal length): "map" takes the
    #: matched scan's intrinsics (the same sensor); "estimate" finds the focal length with the
    #: pose (pycolmap: P4Pf RANSAC, then refinement of pose and focal length).
    unknown_camera: Literal["map", "estimate"] = "map"


@dataclass(frozen=True)
class MethodConfig:
    """A localization method: which Localizer runs it and with which stage options."""

    name: str
    description: str
    localizer: str
    matching: MatchOptions = field(default_factory=MatchOptions)
    decision: DecisionOptions = field(default_factory=DecisionOptions)
    retrieval: RetrievalOptions = field(default_factory=RetrievalOptions)
    compact: CompactOptions = field(default_factory=CompactOptions)
    asift: AsiftOptions = field(default_factory=AsiftOptions)

    def to_dict(self) -> dict[str, Any]:
        """All options as plain JSON types."""
        return dataclasses.asdict(self)

    def with_overrides(self, assignments: list[str]) -> MethodConfig:
        """A copy with ``section.field=value`` assignments applied (values parsed as JSON)."""
        return apply_overrides(self, assignments)


Options = TypeVar("Options")


def apply_overrides(options: Options, assignments: list[str]) -> Options:
    """A copy of an options dataclass with ``[section.]field=value`` assignments applied.

    Values are parsed as JSON (``true``, ``0.5``, ``"brute"``; a bare word is a string) and must
    have the type of the value they replace.
    """
    for assignment in assignments:
        options = _apply_override(options, assignment)
    return options


def _apply_override(options: Any, assignment: str) -> Any:
    key, sep, raw = assignment.partition("=")
    path = key.strip().split(".")
    if not sep or not all(path):
        raise OptionError(f"--set expects section.field=value, got {assignment!r}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return _replace_path(options, path, value, key, raw)


def _replace_path(options: Any, path: list[str], value: Any, key: str, raw: str) -> Any:
    known = {f.name for f in dataclasses.fields(options)}
    name = path[0]
    if name not in known:
        raise OptionError(f"unknown option {key!r}; choose among {', '.join(sorted(known))}")
    current = getattr(options, name)
    if len(path) > 1:
        if not dataclasses.is_dataclass(current):
            raise OptionError(f"unknown option {key!r}: {name} has no fields")
        return dataclasses.replace(
            options, **{name: _replace_path(current, path[1:], value, key, raw)}
        )
    if dataclasses.is_dataclass(current):
        raise OptionError(f"{key!r} is a section: set one of its fields, as {key}.field=value")
    wrong_type = (
        isinstance(current, bool) != isinstance(value, bool)
        or (isinstance(current, int | float) and not isinstance(value, int | float))
        or (isinstance(current, str) and not isinstance(value, str))
    )
    if wrong_type:
        raise OptionError(f"option {key!r} expects a value like {current!r}, got {raw!r}")
    if isinstance(current, float):
        value = float(value)
    return dataclasses.replace(options, **{name: value})


METHODS: dict[str, MethodConfig] = {
    "thesis-sift": MethodConfig(
        name="thesis-sift",
        description=(
            "SIFT node matching (the thesis): k-d tree matching with the squared ratio test "
            "t = 0.49, forward and reverse, image score 2·min(forward, reverse), best place wins, "
            "'uncertain' below 20."
        ),
        localizer="node-matching",
    ),
    "visloc": MethodConfig(
        name="visloc",
        description=(
            "visloc's default: RootSIFT, ratio 0.8, mutual nearest neighbours; the image score "
            "is the number of mutual matches."
        ),
        localizer="node-matching",
        matching=MatchOptions(ratio_squared=0.64, rootsift=True, mutual=True),
        decision=DecisionOptions(score="mutual", uncertain_below=12.0),
    ),
    "hierarchical": MethodConfig(
        name="hierarchical",
        description=(
            "Hierarchical map (Tseng et al.): colour-segment signatures pick the Place, then "
            "cosine similarity of weighted visual words in that Place's inverted index picks "
            "the image; 'uncertain' (insufficient information) below 0.1."
        ),
        localizer="hierarchical",
        decision=DecisionOptions(uncertain_below=0.1),
    ),
    "hierarchical-global": MethodConfig(
        name="hierarchical-global",
        description=(
            "The hierarchical method with its Place stage off: one global vocabulary ranks "
            "every map image."
        ),
        localizer="hierarchical",
        decision=DecisionOptions(uncertain_below=0.1),
        retrieval=RetrievalOptions(place_stage=False),
    ),
    "compact-topological": MethodConfig(
        name="compact-topological",
        description=(
            "Compact topological map (COLD study): k-means outlier removal, entropy-selected "
            "features (48 % kept, Ψ = 500), cosine matching at similarity 60 %; each query "
            "keypoint votes for the place of its match. --codebook matches codewords (50 %)."
        ),
        localizer="compact-topological",
        decision=DecisionOptions(uncertain_below=8.0),
    ),
    "asift-3d": MethodConfig(
        name="asift-3d",
        description=(
            "ASIFT on a 3D feature map (Hsiang et al.): ASIFT query features ratio-matched to "
            "every RGB-D scan, PnP + RANSAC on the best scans, most inliers wins; metric pose "
            "by PnP, triangulation from angular relations reported beside it."
        ),
        localizer="asift-3d",
        # Exact matching: as fast as k-d trees at ASIFT's ~15,000 query features per scan, and
        # deterministic (FLANN trees built in parallel tasks differ from run to run).
        matching=MatchOptions(ratio_squared=0.64, matcher="brute"),
        # scripts/inlier_study.py: second-pass kitchen frames keep 116-848 PnP inliers against
        # a kitchen map, images of other buildings 0-38 (ASIFT's ~15,000 features find a few
        # chance agreements).
        decision=DecisionOptions(uncertain_below=60.0),
    ),
}

DEFAULT_METHOD = "visloc"


def get_method(name: str, overrides: list[str] | None = None) -> MethodConfig:
    """The named method, with optional ``--set`` overrides applied."""
    if name not in METHODS:
        raise OptionError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}")
    return METHODS[name].with_overrides(overrides or [])
