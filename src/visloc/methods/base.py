"""The Localizer protocol and the factory that builds one from a method config."""

from __future__ import annotations

import time
from typing import Any, Protocol

import numpy as np

from visloc.config import MethodConfig
from visloc.features import extract_features
from visloc.mapping.build import FeatureSettings
from visloc.store import MapData
from visloc.types import Camera, Candidate, Features, Localization


class Localizer(Protocol):
    """Prepare once from a map, then answer queries."""

    config: MethodConfig

    def prepare(self, map_data: MapData) -> None:
        """Load what queries need from the map (indexes, descriptor arrays...)."""

    def locate(self, rgb: np.ndarray, camera: Camera | None = None) -> Localization:
        """Where was this RGB image taken?"""

    def close(self) -> None:
        """Release worker pools."""


def map_bytes_needed(config: MethodConfig, stored: dict[str, int]) -> int:
    """Bytes of a map's stored arrays that the method localizes from (see MapStore.stored_bytes).

    Node matching needs every keypoint and descriptor; the hierarchical method only its
    signatures, vocabularies and inverted indexes.
    """
    if config.localizer == "hierarchical":
        return stored.get("artefacts:hierarchical", 0)
    if config.localizer == "compact-topological":
        return stored.get("artefacts:compact-topological", 0)
    return stored.get("keypoints", 0) + stored.get("descriptors", 0)


def create_localizer(config: MethodConfig) -> Localizer:
    """A Localizer for the method's ``localizer`` kind."""
    if config.localizer == "node-matching":
        from visloc.methods.node_matching import NodeMatchingLocalizer

        return NodeMatchingLocalizer(config)
    if config.localizer == "hierarchical":
        from visloc.methods.hierarchical import HierarchicalLocalizer

        return HierarchicalLocalizer(config)
    if config.localizer == "compact-topological":
        from visloc.methods.compact import CompactLocalizer

        return CompactLocalizer(config)
    if config.localizer == "asift-3d":
        from visloc.methods.asift3d import Asift3dLocalizer

        return Asift3dLocalizer(config)
    raise ValueError(f"no localizer of kind {config.localizer!r}")


class FeatureLocalizer:
    """Shared steps of the localizers: query features with the map's settings, the
    too-few-features answer, and the answer from ranked candidates."""

    def __init__(self, config: MethodConfig) -> None:
        self.config = config
        self._settings: FeatureSettings | None = None

    @property
    def settings(self) -> FeatureSettings:
        """The map's feature settings, which queries are extracted with."""
        if self._settings is None:
            raise RuntimeError("prepare() the localizer with a map first")
        return self._settings

    def use_map_settings(self, map_data: MapData) -> None:
        """Adopt the feature settings the map was built with."""
        self._settings = FeatureSettings.from_dict(map_data.info.feature_options)

    def close(self) -> None:
        """Release resources (none by default)."""

    def extract(self, rgb: np.ndarray) -> tuple[Features, dict[str, float]]:
        """The query's features and the time they took."""
        started = time.perf_counter()
        features = extract_features(rgb, self.settings.image, self.settings.sift)
        return features, {"features_ms": elapsed_ms(started)}

    def too_few_features(
        self, features: Features, timings: dict[str, float]
    ) -> Localization | None:
        """The ``insufficient_features`` answer, or None when there are enough features."""
        minimum = self.settings.sift.min_features
        if len(features) >= minimum:
            return None
        return Localization(
            status="insufficient_features",
            method=self.config.name,
            n_features=len(features),
            reason=f"{len(features)} features, fewer than {minimum}: turn and try again",
            timings=timings,
        )

    def answer(
        self,
        features: Features,
        candidates: list[Candidate],
        *,
        pose: np.ndarray | None,
        uncertain_reason: str,
        timings: dict[str, float],
        score: float | None = None,
        place: str | None = None,
        details: dict[str, Any] | None = None,
    ) -> Localization:
        """The answer from ranked candidates: the best one, 'uncertain' below the threshold.

        ``score`` and ``place`` default to the best candidate's; ``pose`` is the returned
        view's (its position is where the map says the place was seen from).
        """
        best = candidates[0]
        score = best.score if score is None else score
        confident = score >= self.config.decision.uncertain_below
        return Localization(
            status="localized" if confident else "uncertain",
            method=self.config.name,
            n_features=len(features),
            place=best.place if place is None else place,
            image=best.image,
            image_id=best.image_id,
            score=score,
            candidates=candidates,
            position=None if pose is None else [float(v) for v in pose[:3, 3]],
            reason=None if confident else uncertain_reason,
            timings=timings,
            details=details or {},
        )


def elapsed_ms(start: float) -> float:
    """Milliseconds since a perf_counter() reading, rounded to microseconds."""
    return round((time.perf_counter() - start) * 1000.0, 3)
