"""Options of descriptor matching."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from visloc.config import bounded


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
