"""Typed options shared by stages, and the machinery that sets them.

Every option tree (a build's, each method's) is a frozen dataclass whose fields are values or
sections (nested dataclasses). ``--set section.field=value`` changes one field and
``--config FILE`` (TOML or YAML) sets many; both go through :func:`apply_overrides`, which
checks the path, the type, the allowed values of ``Literal`` fields and the bounds a field
declares with :func:`bounded`.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

from visloc.errors import IncompatibleMapError, NotFoundError, OptionError

#: Images wider or taller than this are refused before decoding (decompression bombs).
DEFAULT_MAX_PIXELS = 50_000_000

#: The environment variable every command (and every service worker) reads the database URL
#: from when ``--db`` is not given: a password in a URL on a command line is shown by ``ps``.
DB_ENVIRONMENT = "VISLOC_DB"

#: The local feature extractor every stored map holds.
EXTRACTOR = "sift"


def bounded(default: Any, low: float | None = None, high: float | None = None) -> Any:
    """A dataclass field whose overrides must lie in [low, high]."""
    return field(default=default, metadata={"low": low, "high": high})


def check_bounds(options: Any, names: Callable[[str], str] = lambda name: name) -> None:
    """Refuse (OptionError) an options dataclass whose :func:`bounded` fields lie outside their
    range; ``names`` turns a field's name into the one the user typed (a CLI flag, say)."""
    for spec in dataclasses.fields(options):
        low, high = spec.metadata.get("low"), spec.metadata.get("high")
        value = getattr(options, spec.name)
        if low is None or isinstance(value, bool) or not isinstance(value, int | float):
            continue
        if value != value or value < low or (high is not None and value > high):
            upper = "" if high is None else f", {high:g}"
            raise OptionError(f"{names(spec.name)} must lie in [{low:g}{upper}], got {value:g}")


@dataclass(frozen=True)
class ImageOptions:
    """Decoding limits and the working resolution."""

    max_pixels: int = bounded(DEFAULT_MAX_PIXELS, 1, 500_000_000)
    #: Pixels actually decoded, at most (after a JPEG's in-decoder reduction; other formats
    #: decode whole): bounds a query's decoding memory to ~4 bytes a pixel.
    max_decoded_pixels: int = bounded(25_000_000, 1, 500_000_000)
    #: The longer side is scaled down to this many pixels before feature extraction (0 = never).
    max_side: int = bounded(1024, 0, 16384)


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
class FeatureSettings:
    """Everything that decides what features a map holds; stored on the map and checked."""

    image: ImageOptions = field(default_factory=ImageOptions)
    sift: SiftOptions = field(default_factory=SiftOptions)
    extractor: str = EXTRACTOR

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FeatureSettings:
        """The settings stored by :meth:`to_dict`; unknown ones mean another visloc built it."""
        try:
            # Maps from before the feature budget: one pass, every feature.
            sift = {"target_features": 0, "n_features": 0} | dict(data["sift"])
            return cls(
                image=ImageOptions(**data["image"]),
                sift=SiftOptions(**sift),
                extractor=data.get("extractor", EXTRACTOR),
            )
        except (KeyError, TypeError) as exc:
            raise IncompatibleMapError(
                f"the map's feature settings are not ones this visloc knows ({exc}): "
                "rebuild the map with this version"
            ) from exc


@dataclass(frozen=True)
class MatchOptions:
    """Nearest-neighbour matching between two descriptor sets."""

    #: Keep a match when (d_best / d_second)^2 < ratio_squared (the thesis: t = 0.49).
    ratio_squared: float = bounded(0.49, 0.0, 1.0)
    #: "flann" (k-d trees), "brute" (exact, one matrix product) or "auto" (by problem size).
    matcher: Literal["auto", "flann", "brute"] = "auto"
    flann_trees: int = bounded(4, 1, 64)
    flann_checks: int = bounded(32, 1, 100_000)
    #: Match RootSIFT (square root of the L1-normalised SIFT) instead of SIFT.
    rootsift: bool = False
    #: Count only matches that are each other's nearest neighbour (forward and reverse agree).
    mutual: bool = False


@dataclass(frozen=True)
class SegmentOptions:
    """Colour-segment signatures (Tseng et al.): segmentation and expanded colour histograms."""

    width: int = bounded(320, 8, 4096)
    height: int = bounded(240, 8, 4096)
    #: Felzenszwalb-Huttenlocher: Gaussian sigma, the scale k and the minimum segment size.
    sigma: float = bounded(0.5, 0.0, 100.0)
    k: float = bounded(500.0, 0.0, 1e6)
    min_size: int = bounded(50, 1, 1_000_000)
    #: The S largest segments are kept per image.
    n_segments: int = bounded(12, 1, 1000)
    #: Hue bins (plus one achromatic bin for pixels below this HSI saturation).
    n_bins: int = bounded(8, 1, 360)
    achromatic_saturation: float = bounded(0.1, 0.0, 1.0)


@dataclass(frozen=True)
class ColourClusterOptions:
    """Algorithm 1's thresholds: centroid distance, histogram dissimilarity, similar segments."""

    max_distance: float = bounded(0.1, 0.0, 10.0)
    max_difference: float = bounded(0.1, 0.0, 10.0)
    min_similar: int = bounded(4, 0, 10_000)


@dataclass(frozen=True)
class VocabularyOptions:
    """Visual vocabularies by Lloyd's k-means (per Place and global)."""

    features_per_word: float = bounded(10.0, 0.001, 1e9)
    min_words: int = bounded(50, 1, 10_000_000)
    max_words: int = bounded(1000, 1, 10_000_000)
    global_max_words: int = bounded(4096, 1, 10_000_000)
    iterations: int = bounded(20, 1, 1000)
    #: Each vocabulary is trained on at most this many features, drawn evenly over its
    #: images (0: every feature); every feature is still assigned a word. Lloyd's iterations
    #: cost features x words, and the global vocabulary of a building has millions of each.
    training_sample: int = bounded(300_000, 0, 100_000_000)
    seed: int = 0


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


Options = TypeVar("Options")


def apply_overrides(options: Options, assignments: list[str]) -> Options:
    """A copy of an options dataclass with ``[section.]field=value`` assignments applied.

    Values are parsed as JSON (``true``, ``0.5``, ``"brute"``; a bare word is a string) and must
    have the type of the value they replace, one of a ``Literal`` field's values, and lie in a
    bounded field's range; anything else is an :class:`OptionError` naming what is valid.
    """
    for assignment in assignments:
        key, sep, raw = assignment.partition("=")
        path = key.strip().split(".")
        if not sep or not all(path):
            raise OptionError(f"--set expects section.field=value, got {_clip(assignment)!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        options = _replace_path(options, path, value, key.strip(), raw)
    return options


def option_names(options: Any, prefix: str = "") -> list[str]:
    """Every settable ``section.field`` path of an options dataclass."""
    names = []
    for f in dataclasses.fields(options):
        value = getattr(options, f.name)
        if dataclasses.is_dataclass(value):
            names.extend(option_names(value, f"{prefix}{f.name}."))
        else:
            names.append(prefix + f.name)
    return names


def _clip(text: str, limit: int = 80) -> str:
    return text if len(text) <= limit else text[:limit] + "..."


def _replace_path(options: Any, path: list[str], value: Any, key: str, raw: str) -> Any:
    fields = {f.name: f for f in dataclasses.fields(options)}
    name = path[0]
    if name not in fields:
        raise OptionError(
            f"unknown option {_clip(key)!r}; choose among {', '.join(sorted(fields))}"
        )
    current = getattr(options, name)
    if len(path) > 1:
        if not dataclasses.is_dataclass(current):
            raise OptionError(f"unknown option {_clip(key)!r}: {name} has no fields")
        return dataclasses.replace(
            options, **{name: _replace_path(current, path[1:], value, key, raw)}
        )
    if dataclasses.is_dataclass(current):
        raise OptionError(f"{key!r} is a section: set one of its fields, as {key}.field=value")
    value = _checked(value, current, _field_type(type(options), name), fields[name], key, raw)
    return dataclasses.replace(options, **{name: value})


def _field_type(cls: type, name: str) -> Any:
    return typing.get_type_hints(cls)[name]


def _checked(value: Any, current: Any, hint: Any, spec: dataclasses.Field, key: str, raw: str):
    allowed = _literal_values(hint)
    if allowed is not None:
        if value not in allowed:
            raise OptionError(
                f"option {key!r} must be one of {', '.join(map(repr, allowed))}, got {_clip(raw)!r}"
            )
        return value
    if value is None and _optional(hint):
        return None
    if current is None:  # an optional field left unset: check against its declared type
        declared = [a for a in typing.get_args(hint) if a is not type(None)]
        current = declared[0]() if declared and declared[0] in (int, float, str, bool) else value
    wrong_type = (
        isinstance(current, bool) != isinstance(value, bool)
        or (isinstance(current, int | float) and not isinstance(value, int | float))
        or (isinstance(current, int) and not isinstance(current, bool) and isinstance(value, float))
        or (isinstance(current, str) and not isinstance(value, str))
    )
    if wrong_type:
        raise OptionError(f"option {key!r} expects a value like {current!r}, got {_clip(raw)!r}")
    if isinstance(current, float):
        value = float(value)
    low, high = spec.metadata.get("low"), spec.metadata.get("high")
    if (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and (
            value != value
            or (low is not None and value < low)
            or (high is not None and value > high)
        )
    ):
        raise OptionError(
            f"option {key!r} must lie in [{low:g}, {high:g}], got {_clip(raw)}"
            if low is not None and high is not None
            else f"option {key!r} is out of range: {_clip(raw)}"
        )
    return value


def _literal_values(hint: Any) -> tuple[Any, ...] | None:
    if typing.get_origin(hint) is Literal:
        return typing.get_args(hint)
    return None


def _optional(hint: Any) -> bool:
    origin = typing.get_origin(hint)
    return origin in (typing.Union, types.UnionType) and type(None) in typing.get_args(hint)


def read_config_file(path: Path) -> dict[str, Any]:
    """A TOML (``.toml``) or YAML (``.yaml``/``.yml``) option file as a nested mapping."""
    path = Path(path)
    if not path.is_file():
        raise NotFoundError(f"no config file at {path}")
    text = path.read_bytes()
    try:
        if path.suffix.lower() == ".toml":
            import tomllib

            data = tomllib.loads(text.decode("utf-8"))
        elif path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text) or {}
        else:
            raise OptionError(f"{path}: a config file is .toml, .yaml or .yml")
    except OptionError:
        raise
    except Exception as exc:  # tomllib, yaml and UnicodeDecodeError all derive from it
        raise OptionError(f"{path} is not valid {path.suffix[1:]}: {_clip(str(exc), 200)}") from exc
    if not isinstance(data, dict):
        raise OptionError(f"{path} must hold a table of options at its top level")
    return data


def config_assignments(data: dict[str, Any], prefix: str = "") -> list[str]:
    """A nested option mapping as ``section.field=value`` assignments (values as JSON)."""
    assignments = []
    for key, value in data.items():
        if isinstance(value, dict):
            assignments.extend(config_assignments(value, f"{prefix}{key}."))
        else:
            assignments.append(f"{prefix}{key}={json.dumps(value)}")
    return assignments
