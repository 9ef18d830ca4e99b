"""What a tracked stream carries from frame to frame and what it answers per frame: the
state (a float32 belief and a few counters, JSON both ways, so any worker can take the next
frame) and the tracked frame's answer."""

from __future__ import annotations

import base64
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal

import numpy as np

from visloc.errors import IncompatibleMapError, OptionError
from visloc.tracking.belief import SPEEDS
from visloc.tracking.trail import Trail
from visloc.types import LOCALIZED_STATUSES, CameraPose

TrackStatus = Literal["localized", "ambiguous", "lost", "initializing"]
#: A tracked frame's status: the stream's, or ``localized_place_only`` for a localized frame
#: of a map with 3-D that has no pose (its ``reason`` says why), or ``error``.
FrameStatus = TrackStatus | Literal["localized_place_only", "error"]

#: Version of a tracked frame's JSON.
TRACK_SCHEMA = "visloc.track/1"
#: The state's bytes besides the belief (its counters and times, two 4x4 poses, the trail's
#: position and velocity).
STATE_OVERHEAD_BYTES = 64 + 2 * 128 + 48


def state_bytes(n_images: int) -> int:
    """What a stream's state holds over a map of ``n_images``: the float32 belief over
    (pace, image), 4 x 11 x images, and its counters."""
    return 4 * len(SPEEDS) * n_images + STATE_OVERHEAD_BYTES


@dataclass
class TrackState:
    """Everything the next frame needs, small and explicit: the belief over (speed, map
    image) as float32, "not in this map", and where the stream stands."""

    belief: np.ndarray
    off_map: float = 0.0
    frames: int = 0
    fixed: bool = False
    below: int = 0
    timestamp: float | None = None
    #: Frames since one whose own search supported the answer (``tracking.support_votes``).
    unsupported: int = 1_000_000
    #: Of the frames searched, how many verified an image above the floor (the stream's
    #: :func:`~visloc.tracking.belief.verify_rate`: a stream off the map lowers it, and then
    #: silence counts for less, never more).
    verified_frames: int = 0
    observed_frames: int = 0
    #: The last frame's answered camera-to-world pose (None: it had none), and the motion
    #: from the frame before it where both were posed: the next frame's prediction.
    pose: np.ndarray | None = None
    motion: np.ndarray | None = None
    #: The trail's position and velocity (:mod:`visloc.tracking.trail`; None: no trail).
    trail: Trail | None = None

    @property
    def predicted(self) -> np.ndarray | None:
        """The next frame's camera-to-world pose by constant velocity (ORB-SLAM's motion
        model), or where the stream has one posed frame its pose; None without."""
        if self.pose is None:
            return None
        return self.pose if self.motion is None else self.pose @ self.motion

    def posed(self, camera_to_world: np.ndarray | None) -> TrackState:
        """The state with a frame's answered pose (None: it had none) as the last one."""
        pose = None if camera_to_world is None else np.asarray(camera_to_world, np.float64)
        motion = None
        if pose is not None and self.pose is not None:
            motion = np.linalg.inv(self.pose) @ pose
        return replace(self, pose=pose, motion=motion)

    @property
    def nbytes(self) -> int:
        """Bytes the state holds (:func:`state_bytes`)."""
        return int(self.belief.nbytes) + STATE_OVERHEAD_BYTES

    def to_json(self) -> dict[str, Any]:
        """JSON types; the belief as little-endian float32 bytes (base64) with its shape."""
        data = np.ascontiguousarray(self.belief, dtype="<f4")
        numbers = {name: getattr(self, name) for name in _STATE_NUMBERS}
        belief = base64.b64encode(data.tobytes()).decode("ascii")
        poses = {name: _matrix_json(getattr(self, name)) for name in _STATE_POSES}
        trail = None
        if self.trail is not None:
            trail = [float(v) for v in (*self.trail.position, *self.trail.velocity)]
        return {"belief": belief, "shape": list(data.shape), **numbers, **poses, "trail": trail}

    @classmethod
    def from_json(cls, data: dict[str, Any], n_images: int) -> TrackState:
        """A state from :meth:`to_json`, checked against the map it tracks over."""
        try:
            shape = tuple(int(v) for v in data["shape"])
            raw = base64.b64decode(data["belief"], validate=True)
            numbers = {name: _STATE_NUMBERS[name](data[name]) for name in _STATE_NUMBERS}
            # Absent in the states of streams begun before the motion model: no prediction.
            poses = {name: _matrix(data.get(name)) for name in _STATE_POSES}
            trail = _trail(data.get("trail"))
        except (KeyError, TypeError, ValueError) as exc:
            raise OptionError(f"not a tracking state: {exc}") from None
        if shape != (len(SPEEDS), n_images) or len(raw) != 4 * len(SPEEDS) * n_images:
            raise IncompatibleMapError(
                f"a tracking state over {shape[-1:]} images does not fit a map of {n_images}"
            )
        belief = np.frombuffer(raw, dtype="<f4").reshape(shape).astype(np.float32)
        return cls(belief, **numbers, pose=poses["pose"], motion=poses["motion"], trail=trail)


def _matrix_json(matrix: np.ndarray | None) -> list[float] | None:
    return None if matrix is None else [float(v) for v in np.asarray(matrix).ravel()]


def _numbers(value: Any, count: int, what: str) -> np.ndarray | None:
    """``count`` finite numbers from JSON (None stays None), or a ValueError naming ``what``."""
    if value is None:
        return None
    numbers = np.array([float(v) for v in value], np.float64)
    if numbers.shape != (count,) or not np.isfinite(numbers).all():
        raise ValueError(f"{what} is {count} finite numbers")
    return numbers


def _matrix(value: Any) -> np.ndarray | None:
    """A 4x4 pose from its 16 numbers (row-major), checked finite."""
    numbers = _numbers(value, 16, "a pose")
    return None if numbers is None else numbers.reshape(4, 4)


def _trail(value: Any) -> Trail | None:
    """A trail from its 6 numbers (position, velocity), checked finite."""
    numbers = _numbers(value, 6, "a trail")
    return None if numbers is None else Trail(numbers[:3], numbers[3:])


#: The state's poses (4x4, as 16 numbers or null).
_STATE_POSES = ("pose", "motion")


def _seconds(value: Any) -> float | None:
    return None if value is None else float(value)


#: The state's fields besides the belief, and how each is read back from JSON.
_STATE_NUMBERS: dict[str, Any] = {
    "off_map": float,
    "frames": int,
    "fixed": bool,
    "below": int,
    "timestamp": _seconds,
    "unsupported": int,
    "verified_frames": int,
    "observed_frames": int,
}


@dataclass
class TrackedFrame:
    """The answer for one frame of a stream."""

    #: The frame's number among those this belief has folded (None: a frame that could not
    #: be read, which the belief never saw).
    frame: int | None
    timestamp: float | None
    status: FrameStatus
    place: str | None = None
    #: The map image the belief is behind, and the belief within the window around it.
    view: str | None = None
    view_id: int | None = None
    mass: float = 0.0
    off_map: float = 0.0
    camera_pose: CameraPose | None = None
    #: The stream's smoothed position at this frame (m; :mod:`visloc.tracking.trail`), what
    #: a trail is drawn through; None where the frame has no pose (a gap).
    trail: list[float] | None = None
    #: The frame's own single-frame answer (status, place, view).
    frame_status: str | None = None
    frame_place: str | None = None
    frame_view: str | None = None
    #: The frame was answered by verifying only where the belief is (no global search).
    followed: bool = False
    #: Why a ``localized_place_only`` frame has no pose.
    reason: str | None = None
    error: str | None = None
    timings: dict[str, float] = field(default_factory=dict)
    schema: str = TRACK_SCHEMA

    @property
    def localized(self) -> bool:
        """Whether the frame names its place with confidence (with a pose or without)."""
        return self.status in LOCALIZED_STATUSES

    def to_dict(self) -> dict[str, Any]:
        """A plain dict of JSON types."""
        return asdict(self)
