"""The trail a tracked stream draws: its posed frames' positions smoothed by a constant-
velocity alpha-beta filter, restarted where the stream lost its pose or jumped.

Each posed frame's position is a measurement; the trail predicts it from its last position
and velocity, then moves a share ``gain`` (alpha, ``tracking.trail_gain``) of the way to it
and corrects the velocity by beta = alpha² / (2 - alpha) (Benedict and Bordner's pairing for
a constant-velocity target: the least lag for the noise it removes). A frame without a pose
ends the trail (the next starts a new piece at its measurement), and so does one farther from
the last position than ``tracking.trail_max_speed`` allows in the time between (a
relocalization, not a walk).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Trail:
    """Where the trail stands: its last position (m) and velocity (m per second, or per
    frame without timestamps)."""

    position: np.ndarray
    velocity: np.ndarray


def follow(
    trail: Trail | None,
    measured: np.ndarray | None,
    elapsed: float | None,
    *,
    gain: float,
    max_speed: float,
) -> Trail | None:
    """The trail after a frame ``elapsed`` seconds after the last (None: unknown, a frame's
    step): None where the frame has no position; a new trail at the measurement where there
    was none or it jumped; else the alpha-beta step."""
    if measured is None:
        return None
    measured = np.asarray(measured, np.float64)
    if trail is None:
        return Trail(measured, np.zeros(3))
    step = 1.0 if elapsed is None else max(float(elapsed), 1e-3)
    if elapsed is not None and np.linalg.norm(measured - trail.position) > max_speed * step:
        return Trail(measured, np.zeros(3))
    predicted = trail.position + trail.velocity * step
    residual = measured - predicted
    beta = gain * gain / (2.0 - gain)
    return Trail(predicted + gain * residual, trail.velocity + beta * residual / step)
