"""Localization of streams: a belief over the map's images carried from frame to frame
(``belief.py``: the filter's stages on arrays; ``judge.py``: the tracker's judgements, pure;
``state.py``: what a stream carries and answers; ``tracker.py``: the loop over them)."""

from visloc.tracking.state import TrackedFrame, TrackState, state_bytes
from visloc.tracking.tracker import Observed, Plan, Tracker, open_tracker, split_settings

__all__ = [
    "Observed",
    "Plan",
    "TrackState",
    "TrackedFrame",
    "Tracker",
    "open_tracker",
    "split_settings",
    "state_bytes",
]
