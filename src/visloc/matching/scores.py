"""Image scores from match counts (the thesis' sum, max and 2·min, and mutual matches)."""

from __future__ import annotations

from typing import Literal

import numpy as np

from visloc.errors import OptionError

ScoreName = Literal["2min", "sum", "max", "mutual"]

SCORE_NAMES: tuple[ScoreName, ...] = ("2min", "sum", "max", "mutual")


def image_scores(
    forward: np.ndarray, reverse: np.ndarray, mutual: np.ndarray, name: ScoreName
) -> np.ndarray:
    """Score of each image from arrays of its forward, reverse and mutual match counts."""
    forward = np.asarray(forward, dtype=np.float64)
    reverse = np.asarray(reverse, dtype=np.float64)
    if name == "2min":
        return 2.0 * np.minimum(forward, reverse)
    if name == "sum":
        return forward + reverse
    if name == "max":
        return np.maximum(forward, reverse)
    if name == "mutual":
        return np.asarray(mutual, dtype=np.float64)
    raise OptionError(f"unknown score {name!r}; choose one of {', '.join(SCORE_NAMES)}")
