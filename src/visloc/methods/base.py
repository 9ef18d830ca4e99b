"""The Localizer protocol and the factory that builds one from a method config."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from visloc.config import MethodConfig
from visloc.store import MapData
from visloc.types import Camera, Localization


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
    raise ValueError(f"no localizer of kind {config.localizer!r}")
