"""Typed options for every stage, and the named methods ("recipes") composed from them.

A method is data: a :class:`MethodConfig` names the stage options it uses. ``visloc methods``
prints them, and ``--set section.field=value`` changes one on the command line.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any, Literal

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


@dataclass(frozen=True)
class MethodConfig:
    """A localization method: which Localizer runs it and with which stage options."""

    name: str
    description: str
    localizer: str
    matching: MatchOptions = field(default_factory=MatchOptions)
    decision: DecisionOptions = field(default_factory=DecisionOptions)

    def to_dict(self) -> dict[str, Any]:
        """All options as plain JSON types."""
        return dataclasses.asdict(self)

    def with_overrides(self, assignments: list[str]) -> MethodConfig:
        """A copy with ``section.field=value`` assignments applied (values parsed as JSON)."""
        config = self
        for assignment in assignments:
            config = _apply_override(config, assignment)
        return config


def _apply_override(config: MethodConfig, assignment: str) -> MethodConfig:
    key, sep, raw = assignment.partition("=")
    section_name, dot, field_name = key.strip().partition(".")
    if not sep or not dot:
        raise OptionError(f"--set expects section.field=value, got {assignment!r}")
    section = getattr(config, section_name, None)
    if not dataclasses.is_dataclass(section):
        raise OptionError(f"unknown option section {section_name!r} in {assignment!r}")
    known = {f.name: f for f in dataclasses.fields(section)}
    if field_name not in known:
        raise OptionError(f"unknown option {key!r}; {section_name} has {', '.join(sorted(known))}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    current = getattr(section, field_name)
    if isinstance(current, bool) != isinstance(value, bool) or (
        isinstance(current, int | float) and not isinstance(value, int | float)
    ):
        raise OptionError(f"option {key!r} expects a value like {current!r}, got {raw!r}")
    if isinstance(current, float):
        value = float(value)
    return dataclasses.replace(
        config, **{section_name: dataclasses.replace(section, **{field_name: value})}
    )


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
}

DEFAULT_METHOD = "visloc"


def get_method(name: str, overrides: list[str] | None = None) -> MethodConfig:
    """The named method, with optional ``--set`` overrides applied."""
    if name not in METHODS:
        raise OptionError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}")
    return METHODS[name].with_overrides(overrides or [])
