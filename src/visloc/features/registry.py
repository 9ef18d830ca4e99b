"""The feature seam: every local feature a map can hold, by the name its build stored
(``FeatureSettings.extractor``).

A local feature is one module that defines ``FEATURE`` (a :class:`LocalFeature`) and one line
in :data:`_MODULES`. It declares its *metric*, which the stages dispatch on: a float feature
(``l2``) is matched on its *unit rows* — float32 rows of norm one whose squared Euclidean
distance orders pairs as the descriptor's own distance does (RootSIFT's Hellinger distance) —
and a binary one (``hamming``) on its packed bits by Hamming distance
(:mod:`visloc.matching.hamming`), given on its unit rows' scale, so that a threshold means the
same for both; its vocabulary is a tree of bits (:mod:`visloc.index.binary_tree`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib import import_module
from typing import Any, Literal

import numpy as np

from visloc.errors import OptionError
from visloc.types import Features

#: Stored descriptors (uint8) -> float32 unit rows times ``scale``.
UnitRows = Callable[[np.ndarray, float], np.ndarray]
Metric = Literal["l2", "hamming"]


@dataclass(frozen=True)
class LocalFeature:
    """One local feature: how it is detected and described, and how its descriptors are
    compared."""

    name: str
    description: str
    #: The :class:`~visloc.features.options.FeatureSettings` section of its parameters
    #: (which also holds its ``min_features``).
    section: str
    #: A uint8 grey image and that section -> Features (strongest first, in its pixels).
    describe: Callable[[np.ndarray, Any], Features]
    unit_rows: UnitRows
    #: Bytes of one stored descriptor.
    descriptor_bytes: int
    #: The unit rows' squared distance is the descriptor's own distance to this power
    #: (RootSIFT: 2, a Euclidean distance; binary: 1, the Hamming distance).
    distance_power: float = 2.0
    #: How descriptors are compared where they are matched: ``l2`` on unit rows, or
    #: ``hamming`` on the packed bits as stored (:mod:`visloc.matching.hamming`; the
    #: vocabulary tree still descends on unit rows).
    metric: Metric = "l2"

    @property
    def binary(self) -> bool:
        """Whether it is matched by Hamming distance on packed bits."""
        return self.metric == "hamming"

    def row_ratio(self, ratio_squared: float) -> float:
        """A ratio test's threshold on the unit rows' squared distances, for a squared ratio
        ``ratio_squared`` of the descriptor's own distances (options say the latter, so that
        one setting means the same test for every local feature)."""
        return float(ratio_squared ** (self.distance_power / 2.0))


# One line per local feature module.
_MODULES = {
    "sift": "visloc.features.sift",
    "orb-teblid": "visloc.features.orb",
}


def feature_names() -> list[str]:
    """Every local feature a map may hold."""
    return list(_MODULES)


def local_feature(name: str) -> LocalFeature:
    """The named local feature, or an OptionError listing the known ones."""
    module = _MODULES.get(name)
    if module is None:
        shown = name if len(name) <= 40 else name[:40] + "..."
        raise OptionError(
            f"unknown local feature {shown!r}; choose one of {', '.join(feature_names())}"
        )
    feature: LocalFeature = import_module(module).FEATURE
    return feature
