"""Tracking a stream of frames through a map: each frame's single-frame evidence folded into
the belief of :mod:`visloc.tracking.belief`, and an answer per frame.

Statuses: ``initializing`` until the belief first gathers behind one image; then
``localized`` while it stays there, ``ambiguous`` for a frame it does not, and ``lost`` after
``tracking.lost_after`` such frames in a row or when "not in this map" holds most of it (the
camera left the map, or was carried elsewhere: the belief relocalizes by itself, since every
frame is also searched globally). A frame's metric pose is kept only when the frame's own
answer agrees with the tracked one (the same place, a view within the answer's window, or the
pose near the tracked view); a frame that cannot be read answers its error and the belief
stays as it was.
"""

from __future__ import annotations

import base64
import time
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from visloc.config import apply_overrides
from visloc.errors import IncompatibleMapError, OptionError
from visloc.geometry.places import NEAR_METRES
from visloc.tracking.belief import (
    SPEEDS,
    Estimate,
    TrackingOptions,
    background,
    estimate,
    image_rows,
    log_likelihood,
    most_likely,
    predict,
    scores,
    uniform_belief,
    update,
    verify_rate,
)
from visloc.types import CameraPose, FrameEvidence, Localization

if TYPE_CHECKING:
    from visloc.session import MapSession, Query

TrackStatus = Literal["localized", "ambiguous", "lost", "initializing"]

#: Version of a tracked frame's JSON.
TRACK_SCHEMA = "visloc.track/1"
#: More than this between two frames is not odometry but a mistake (metres).
MAX_ODOMETRY_M = 10.0


#: The state's bytes besides the belief (its counters and times).
STATE_OVERHEAD_BYTES = 64


def state_bytes(n_images: int) -> int:
    """What a stream's state holds over a map of ``n_images``: the float32 belief over
    (pace, image), 4 x 11 x images, and its counters."""
    return 4 * len(SPEEDS) * n_images + STATE_OVERHEAD_BYTES


def map_spacing(images: list[Any]) -> float | None:
    """The median distance between consecutive posed map images in capture order (metres),
    None where the map has no poses (or no step between them)."""
    positions = np.array([i.pose[:3, 3] for i in images if i.pose is not None])
    if len(positions) < 2:
        return None
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    step = float(np.median(steps))
    return step if step > 0 else None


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

    @property
    def nbytes(self) -> int:
        """Bytes the state holds (:func:`state_bytes`)."""
        return int(self.belief.nbytes) + STATE_OVERHEAD_BYTES

    def to_json(self) -> dict[str, Any]:
        """JSON types; the belief as little-endian float32 bytes (base64) with its shape."""
        data = np.ascontiguousarray(self.belief, dtype="<f4")
        numbers = {name: getattr(self, name) for name in _STATE_NUMBERS}
        belief = base64.b64encode(data.tobytes()).decode("ascii")
        return {"belief": belief, "shape": list(data.shape), **numbers}

    @classmethod
    def from_json(cls, data: dict[str, Any], n_images: int) -> TrackState:
        """A state from :meth:`to_json`, checked against the map it tracks over."""
        try:
            shape = tuple(int(v) for v in data["shape"])
            raw = base64.b64decode(data["belief"], validate=True)
            numbers = {name: _STATE_NUMBERS[name](data[name]) for name in _STATE_NUMBERS}
        except (KeyError, TypeError, ValueError) as exc:
            raise OptionError(f"not a tracking state: {exc}") from None
        if shape != (len(SPEEDS), n_images) or len(raw) != 4 * len(SPEEDS) * n_images:
            raise IncompatibleMapError(
                f"a tracking state over {shape[-1:]} images does not fit a map of {n_images}"
            )
        belief = np.frombuffer(raw, dtype="<f4").reshape(shape).astype(np.float32)
        return cls(belief, **numbers)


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
    status: TrackStatus | Literal["error"]
    place: str | None = None
    #: The map image the belief is behind, and the belief within the window around it.
    view: str | None = None
    view_id: int | None = None
    mass: float = 0.0
    off_map: float = 0.0
    camera_pose: CameraPose | None = None
    #: The frame's own single-frame answer (status, place, view).
    frame_status: str | None = None
    frame_place: str | None = None
    frame_view: str | None = None
    #: The frame was answered by verifying only where the belief is (no global search).
    followed: bool = False
    error: str | None = None
    timings: dict[str, float] = field(default_factory=dict)
    schema: str = TRACK_SCHEMA

    def to_dict(self) -> dict[str, Any]:
        """A plain dict of JSON types."""
        return asdict(self)


@dataclass(frozen=True)
class TrackerSettings:
    """The tracker's section, so that ``--set tracking.field=value`` is named in full."""

    tracking: TrackingOptions = field(default_factory=TrackingOptions)


def split_settings(settings: list[str]) -> tuple[list[str], list[str]]:
    """``--set`` assignments as (the tracker's ``tracking.*``, the method's others)."""
    tracking = [s for s in settings if s.strip().startswith("tracking.")]
    return tracking, [s for s in settings if not s.strip().startswith("tracking.")]


def tracking_options(settings: list[str]) -> TrackingOptions:
    """The tracker's options with ``tracking.*`` assignments applied (an OptionError names a
    bad one)."""
    return apply_overrides(TrackerSettings(), settings).tracking


@dataclass(frozen=True)
class Observed:
    """One frame's single-frame answer, its evidence (None: too few features) and the time
    both took."""

    answer: Localization
    evidence: FrameEvidence | None
    elapsed_ms: float

    @property
    def followed(self) -> bool:
        """Answered by verifying only where the belief is (not searched over the whole map)."""
        return self.evidence is not None and self.evidence.followed


@dataclass(frozen=True)
class _Planned:
    """The prediction a plan made from one state."""

    state: TrackState
    pace: float | None
    belief: np.ndarray
    off_map: float
    elapsed_ms: float


class Tracker:
    """A stream's tracker over one map session's default localizer (``Map.tracker()``)."""

    def __init__(
        self,
        session: MapSession,
        settings: list[str] | None = None,
        state: TrackState | None = None,
    ) -> None:
        tracking, self._settings = split_settings(settings or [])
        self.options: TrackingOptions = tracking_options(tracking)
        self._session = session
        localizer = session.localizer("visloc", self._settings)
        if not hasattr(localizer, "observe"):
            raise OptionError("tracking needs the default method's evidence (method visloc)")
        images = sorted(session.data.images, key=lambda i: i.id)  # capture order
        if len(images) > self.options.max_images:
            raise OptionError(
                f"map {session.name!r} has {len(images)} images; a stream is tracked over at "
                f"most tracking.max_images={self.options.max_images}"
            )
        self._images = images
        self._position = {image.id: k for k, image in enumerate(images)}
        self._spacing = map_spacing(images)
        self.state = state or self._fresh()
        self._planned: _Planned | None = None

    def reset(self) -> None:
        """Forget the stream: the next frame starts from no idea where."""
        self.state = self._fresh()

    def _fresh(self) -> TrackState:
        """No idea where (the first frame's state)."""
        return TrackState(uniform_belief(len(SPEEDS), len(self._images))[0].astype(np.float32))

    def update(
        self,
        image: Query,
        *,
        timestamp: float | None = None,
        focal: float | None = None,
        odometry: float | None = None,
    ) -> TrackedFrame:
        """Fold one frame (an RGB array, a path or encoded bytes; ``focal`` in pixels, else
        its EXIF; ``odometry``: metres moved since the previous frame) into the belief and
        answer for it. Frames must come in time order; a frame that cannot be read, or bad
        odometry, raises its error and leaves the state as it was."""
        self._check_time(timestamp)
        seen = self.observe(image, focal=focal, within=self.plan(odometry))
        return self.fold(seen, timestamp=timestamp, odometry=odometry)

    def _pace(self, odometry: float | None) -> float | None:
        """Odometry's distance as map images along the capture order (the map's median step
        between consecutive posed images), checked."""
        if odometry is None:
            return None
        if not (np.isfinite(odometry) and 0.0 <= odometry <= MAX_ODOMETRY_M):
            raise OptionError(
                f"odometry is the metres moved since the previous frame, 0-{MAX_ODOMETRY_M:g}; "
                f"got {odometry}"
            )
        if self._spacing is None:
            raise OptionError("odometry needs a map with camera poses to scale it by")
        return float(odometry) / self._spacing

    def plan(self, odometry: float | None = None) -> np.ndarray | None:
        """Where the next frame is expected: the ``tracking.local_images`` map images with
        most predicted belief (moved by ``odometry``, metres, where given) while the stream
        is localized, verified first; None: searched over the whole map."""
        pace = self._pace(odometry)
        state, options = self.state, self.options
        localized = state.fixed and state.below == 0 and state.frames > 0
        if not options.local_images or not localized or state.frames % options.global_every == 0:
            return None
        started = time.perf_counter()
        belief, off_map = predict(state.belief, state.off_map, options, pace)
        rows = most_likely(belief, options.local_images)
        # Kept for the fold of this frame (the same prediction, and its time counted there).
        elapsed = (time.perf_counter() - started) * 1e3
        self._planned = _Planned(state, pace, belief, off_map, elapsed)
        return np.array([self._images[int(k)].id for k in rows], np.int64)

    def _predicted(self, pace: float | None) -> tuple[np.ndarray, float, float]:
        """The belief predicted for the next frame, its "not in this map" share and the ms
        the plan spent on it (the plan's own where it predicted from this state)."""
        planned, state = self._planned, self.state
        if planned is not None and planned.state is state and planned.pace == pace:
            return planned.belief, planned.off_map, planned.elapsed_ms
        belief, off_map = predict(state.belief, state.off_map, self.options, pace)
        return belief, off_map, 0.0

    def observe(
        self, image: Query, *, focal: float | None = None, within: np.ndarray | None = None
    ) -> Observed:
        """The frame's single-frame answer and evidence (the belief is not touched), searched
        over the whole map, or first verified ``within`` these map images (followed)."""
        localizer = self._session.localizer("visloc", self._settings)
        started = time.perf_counter()
        rgb, camera = self._session.frame(image, localizer, focal=focal)
        answer, evidence = localizer.observe(rgb, camera, within)  # type: ignore[attr-defined]
        elapsed = (time.perf_counter() - started) * 1000.0
        return Observed(answer, evidence, elapsed)

    def fold(
        self, seen: Observed, *, timestamp: float | None = None, odometry: float | None = None
    ) -> TrackedFrame:
        """One observed frame folded into the belief (predict, update, estimate, judge)."""
        self._check_time(timestamp)
        pace = self._pace(odometry)
        started = time.perf_counter()
        state = self.state
        belief, off_map, planning_ms = self._predicted(pace)
        rate = verify_rate(state.verified_frames, state.observed_frames)
        if seen.evidence is not None:
            per_image, off_log = log_likelihood(
                seen.evidence, self._position, len(self._images), self.options, rate
            )
            belief, off_map = update(belief, off_map, per_image, off_log)
        found = estimate(belief, off_map, self.options)
        supported = seen.evidence is not None and self._supports(seen.evidence, found.image)
        unsupported = 0 if supported else state.unsupported + 1
        verified = seen.evidence is not None and bool(seen.evidence.verified.any())
        status, fixed, below = self._judge(found, unsupported)
        self.state = replace(
            state,
            belief=belief.astype(np.float32),  # the state's stated size: 4 bytes an entry
            off_map=off_map,
            frames=state.frames + 1,
            fixed=fixed,
            below=below,
            timestamp=timestamp if timestamp is not None else state.timestamp,
            unsupported=unsupported,
            verified_frames=state.verified_frames + int(verified),
            observed_frames=state.observed_frames + int(seen.evidence is not None),
        )
        timings = dict(seen.answer.timings)
        timings["filter_ms"] = (time.perf_counter() - started) * 1000.0 + planning_ms
        timings["frame_ms"] = seen.elapsed_ms + timings["filter_ms"]
        return self._answer(found, status, seen, timestamp, timings)

    def _check_time(self, timestamp: float | None) -> None:
        """Refuse a timestamp that is not a number or comes before the stream's last one."""
        last = self.state.timestamp
        if timestamp is not None and not np.isfinite(timestamp):
            raise OptionError(f"a frame's timestamp must be a finite number, got {timestamp}")
        if timestamp is not None and last is not None and timestamp < last:
            raise OptionError(f"frames out of time order: {timestamp} after {last} (reset first)")

    def _supports(self, evidence: FrameEvidence, position: int) -> bool:
        """Whether the frame's own search verified an image within the answer's window with
        at least the chance-level floor of inliers, or scored one more than ``support_votes``
        above the shortlist's background."""
        options = self.options
        rows = image_rows(evidence, self._position)
        near = (rows >= 0) & (np.abs(rows - position) <= options.window)
        level = background(evidence, options) + options.support_votes
        standing = scores(evidence, options) > level
        return bool((near & (evidence.verified | standing)).any())

    def _behind(self, found: Estimate) -> bool:
        """Whether the belief stands behind one image (and not off the map)."""
        return found.mass >= self.options.localized_mass and found.off_map < 0.5

    def _judge(self, found: Estimate, unsupported: int) -> tuple[TrackStatus, bool, int]:
        """The status, whether the stream has had its fix, and frames in a row without."""
        state, options = self.state, self.options
        recent = options.support_frames == 0 or unsupported < options.support_frames
        behind = self._behind(found) and recent
        if not state.fixed:
            return ("localized", True, 0) if behind else ("initializing", False, 0)
        if behind:
            return "localized", True, 0
        below = state.below + 1
        lost = below >= options.lost_after or found.off_map >= 0.5
        return ("lost" if lost else "ambiguous"), True, below

    def _answer(
        self,
        found: Estimate,
        status: TrackStatus,
        seen: Observed,
        timestamp: float | None,
        timings: dict[str, float],
    ) -> TrackedFrame:
        """The frame's answer: the tracked image and place, and the frame's own pose where
        its view agrees with the tracked image."""
        answer = seen.answer
        image = self._images[found.image]
        answered = status != "lost"
        own_view = answer.view.image if answer.view is not None else None
        tracked_place = self._session.data.place_name(image.place_id)
        own_row = self._position.get(answer.view.image_id, -1) if answer.view else -1
        agrees = own_view is not None and (
            answer.place == tracked_place
            or (own_row >= 0 and abs(own_row - found.image) <= self.options.window)
            or self._near_view(answer, image.pose)
        )
        pose = answer.camera_pose if status == "localized" and agrees else None
        if pose is not None and answer.place is not None:
            tracked_place = answer.place  # named by the pose, as the single-frame answer is
        return TrackedFrame(
            frame=self.state.frames - 1,
            timestamp=timestamp,
            status=status,
            place=tracked_place if answered else None,
            view=image.name if answered else None,
            view_id=image.id if answered else None,
            mass=found.mass,
            off_map=found.off_map,
            camera_pose=pose,
            frame_status=answer.status,
            frame_place=answer.place,
            frame_view=own_view,
            followed=seen.followed,
            timings=timings,
        )

    @staticmethod
    def _near_view(answer: Localization, view_pose: np.ndarray | None) -> bool:
        """Whether the frame's own pose lies within :data:`NEAR_METRES` of the tracked view's
        (the distance of :func:`~visloc.geometry.places.view_is_near` alone: a pose whose
        heading differs from the view's still agrees with the tracked place)."""
        if answer.camera_pose is None or view_pose is None:
            return False
        where = np.asarray(answer.camera_pose.position, np.float64)
        return float(np.linalg.norm(where - np.asarray(view_pose)[:3, 3])) <= NEAR_METRES
