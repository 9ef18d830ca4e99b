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

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from visloc.config import apply_overrides
from visloc.errors import FrameOrderError, OptionError
from visloc.geometry.places import capture_spacing
from visloc.methods.base import Localizer, Observer
from visloc.store import MapData
from visloc.store.records import StoredImage
from visloc.tracking.belief import (
    SPEEDS,
    Estimate,
    TrackingOptions,
    estimate,
    log_likelihood,
    most_likely,
    predict,
    uniform_belief,
    update,
    verify_rate,
)
from visloc.tracking.judge import (
    agrees,
    folded,
    judge,
    own_match,
    supports,
    unposed_reason,
)
from visloc.tracking.state import FrameStatus, TrackedFrame, TrackState, TrackStatus
from visloc.tracking.trail import follow
from visloc.tracking.walk import PlaceWalk
from visloc.types import Camera, CameraPose, FrameEvidence, Localization, Query

#: More than this between two frames is not odometry but a mistake (metres).
MAX_ODOMETRY_M = 10.0

#: A frame as RGB and its camera where the upload tells it, from a query and a focal length.
FrameReader = Callable[[Query, float | None], tuple[np.ndarray, Camera | None]]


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
class Plan:
    """The next frame's prediction, made once from one state: the belief moved by the pace,
    its "not in this map" share, the map images to verify first (``within``; None: search
    the whole map), the frame's timestamp and the ms the prediction took."""

    state: TrackState
    timestamp: float | None
    belief: np.ndarray
    off_map: float
    within: np.ndarray | None
    elapsed_ms: float
    #: The frame's camera-to-world pose by the motion model, where ``within`` is set and
    #: the stream has a posed frame (matched by projection from it).
    predicted: np.ndarray | None = None


class TrackedMap(Protocol):
    """What a tracker is opened on: a map session (:class:`visloc.session.MapSession`)."""

    data: MapData

    def localizer(self, method: str = ..., settings: list[str] | None = None) -> Localizer[Any]: ...

    def frame(
        self, image: Query, localizer: Localizer[Any], *, focal: float | None = None
    ) -> tuple[np.ndarray, Camera | None]: ...


def open_tracker(
    source: TrackedMap,
    settings: list[str] | None = None,
    state: TrackState | None = None,
    *,
    focal: float | None = None,
) -> Tracker:
    """A tracker over a session's map with its default localizer: ``tracking.*`` settings go
    to the tracker, the others to the localizer; ``focal`` (pixels) is the frames' camera
    where a frame does not give its own."""
    tracking, method_settings = split_settings(settings or [])
    options = tracking_options(tracking)
    localizer = source.localizer("visloc", method_settings)
    if not isinstance(localizer, Observer):
        raise OptionError("tracking needs the default method's evidence (method visloc)")

    def read(image: Query, given: float | None) -> tuple[np.ndarray, Camera | None]:
        return source.frame(image, localizer, focal=focal if given is None else given)

    return Tracker(localizer, source.data, read, options, state)


class Tracker:
    """A stream's tracker: a localizer that observes frames, the map it was prepared on, and
    how frames are read. Each frame: plan (predict), observe, fold (update, judge, answer)."""

    def __init__(
        self,
        localizer: Observer,
        data: MapData,
        read: FrameReader,
        options: TrackingOptions,
        state: TrackState | None = None,
    ) -> None:
        self.options = options
        self._localizer = localizer
        self._data = data
        self._read = read
        images = sorted(data.images, key=lambda i: i.id)  # capture order
        if len(images) > options.max_images:
            raise OptionError(
                f"map {data.info.name!r} has {len(images)} images; a stream is tracked over at "
                f"most tracking.max_images={options.max_images}"
            )
        self._images: list[StoredImage] = images
        self._position = {image.id: k for k, image in enumerate(images)}
        self._spacing = capture_spacing([i.pose for i in images])
        number = {p.id: k for k, p in enumerate(data.places)}
        self._walk = PlaceWalk.of(
            np.array([number[i.place_id] for i in images], np.int64),
            [(number[a], number[b]) for a, b, _ in data.edges],
            len(number),
        )
        # A localized frame of a map with 3-D answers a pose, or says why it has none.
        self._poses_frames = localizer.gives_poses
        self.state = state or self._fresh()

    @property
    def data(self) -> MapData:
        """The map the stream is tracked through."""
        return self._data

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
        plan = self.plan(timestamp=timestamp, odometry=odometry)
        seen = self.observe(image, focal=focal, within=plan.within, predicted=plan.predicted)
        return self.fold(seen, plan)

    def plan(self, *, timestamp: float | None = None, odometry: float | None = None) -> Plan:
        """The next frame's prediction (moved by ``odometry``, metres, where given), and
        while the stream is localized the ``tracking.local_images`` map images with most
        predicted belief, verified first. Refuses a timestamp before the stream's last."""
        self._check_time(timestamp)
        pace = self._pace(odometry)
        started = time.perf_counter()
        state, options = self.state, self.options
        belief, off_map = predict(state.belief, state.off_map, options, pace, self._walk)
        localized = state.fixed and state.below == 0 and state.frames > 0
        within, predicted = None, None
        if options.local_images and localized and state.frames % options.global_every != 0:
            rows = most_likely(belief, options.local_images)
            within = np.array([self._images[int(k)].id for k in rows], np.int64)
            predicted = state.predicted
        elapsed = (time.perf_counter() - started) * 1e3
        return Plan(state, timestamp, belief, off_map, within, elapsed, predicted)

    def observe(
        self,
        image: Query,
        *,
        focal: float | None = None,
        within: np.ndarray | None = None,
        predicted: np.ndarray | None = None,
    ) -> Observed:
        """The frame's single-frame answer and evidence (the belief is not touched), searched
        over the whole map, or first verified ``within`` these map images (followed; by
        projection from the ``predicted`` pose where the map has 3-D)."""
        started = time.perf_counter()
        rgb, camera = self._read(image, focal)
        answer, evidence = self._localizer.observe(rgb, camera, within, predicted)
        elapsed = (time.perf_counter() - started) * 1000.0
        return Observed(answer, evidence, elapsed)

    def fold(self, seen: Observed, plan: Plan) -> TrackedFrame:
        """One observed frame folded into the belief its plan predicted (update, estimate,
        judge) and answered."""
        if plan.state is not self.state:
            raise OptionError("a plan folds into the state it was made from (plan again)")
        started = time.perf_counter()
        state, belief, off_map = self.state, plan.belief, plan.off_map
        rate = verify_rate(state.verified_frames, state.observed_frames)
        if seen.evidence is not None:
            per_image, off_log = log_likelihood(
                seen.evidence, self._position, len(self._images), self.options, rate
            )
            belief, off_map = update(belief, off_map, per_image, off_log)
        found = estimate(belief, off_map, self.options)
        supported = seen.evidence is not None and supports(
            seen.evidence, self._position, found.image, self.options
        )
        unsupported = 0 if supported else state.unsupported + 1
        judged = judge(state, found, unsupported, self.options)
        self.state = folded(
            state,
            belief,
            off_map,
            judged,
            timestamp=plan.timestamp,
            unsupported=unsupported,
            evidence=seen.evidence,
        )
        timings = dict(seen.answer.timings)
        timings["filter_ms"] = (time.perf_counter() - started) * 1000.0 + plan.elapsed_ms
        timings["frame_ms"] = seen.elapsed_ms + timings["filter_ms"]
        tracked = self._answer(found, judged[0], seen, plan.timestamp, timings, not state.fixed)
        answered = tracked.camera_pose
        self.state = self.state.posed(
            None if answered is None else np.asarray(answered.camera_to_world)
        )
        return self._trailed(tracked, state.timestamp)

    def _trailed(self, tracked: TrackedFrame, last_time: float | None) -> TrackedFrame:
        """The frame with the trail's position, the state with the trail after it."""
        pose = tracked.camera_pose
        elapsed = None
        if tracked.timestamp is not None and last_time is not None:
            elapsed = tracked.timestamp - last_time
        trail = follow(
            self.state.trail,
            None if pose is None else np.asarray(pose.position, np.float64),
            elapsed,
            gain=self.options.trail_gain,
            max_speed=self.options.trail_max_speed,
        )
        self.state = dataclasses.replace(self.state, trail=trail)
        if trail is None:
            return tracked
        return dataclasses.replace(tracked, trail=[float(v) for v in trail.position])

    def _check_time(self, timestamp: float | None) -> None:
        """Refuse a timestamp that is not a number or comes before the stream's last one."""
        last = self.state.timestamp
        if timestamp is not None and not np.isfinite(timestamp):
            raise OptionError(f"a frame's timestamp must be a finite number, got {timestamp}")
        if timestamp is not None and last is not None and timestamp < last:
            raise FrameOrderError(
                f"frames out of time order: {timestamp} after {last} (reset first)"
            )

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

    def _answer(
        self,
        found: Estimate,
        status: TrackStatus,
        seen: Observed,
        timestamp: float | None,
        timings: dict[str, float],
        before_fix: bool = False,
    ) -> TrackedFrame:
        """The frame's answer: the tracked image and place, and the frame's own pose where
        its best match agrees with the tracked image. Until the stream's first fix (``before_fix``:
        none before this frame), a frame the single-frame path localizes is answered as that
        path answers it."""
        answer = seen.answer
        own = own_match(answer, seen.evidence, self._position)
        if before_fix and status != "lost" and answer.status == "localized" and answer.view:
            status, pose = "localized", answer.camera_pose
            place, view = answer.place, (answer.view.image, answer.view.image_id)
        else:
            image = self._images[found.image]
            place = self._data.place_name(image.place_id)
            agreed = agrees(own, place, found.image, image.pose, self.options.window)
            pose = own.pose if status == "localized" and agreed else None
            if pose is not None and answer.place is not None:
                place = answer.place  # named by the pose, as the single-frame answer is
            view = (image.name, image.id)
            if status == "lost":
                place, view = None, None
        frame_status: FrameStatus = status
        reason = None
        if status == "localized" and pose is None and self._poses_frames:
            frame_status, reason = "localized_place_only", unposed_reason(answer, own)
        return self._frame(
            frame_status, seen, timestamp, timings, place=place, view=view, pose=pose,
            mass=found.mass, off_map=found.off_map, reason=reason,
        )  # fmt: skip

    def _frame(
        self,
        status: FrameStatus,
        seen: Observed,
        timestamp: float | None,
        timings: dict[str, float],
        *,
        place: str | None,
        view: tuple[str, int] | None,
        pose: CameraPose | None,
        mass: float,
        off_map: float,
        reason: str | None,
    ) -> TrackedFrame:
        """A tracked frame's answer beside its own single-frame answer."""
        answer = seen.answer
        return TrackedFrame(
            frame=self.state.frames - 1,
            timestamp=timestamp,
            status=status,
            place=place,
            view=None if view is None else view[0],
            view_id=None if view is None else view[1],
            mass=mass,
            off_map=off_map,
            camera_pose=pose,
            frame_status=answer.status,
            frame_place=answer.place,
            frame_view=answer.view.image if answer.view is not None else None,
            followed=seen.followed,
            reason=reason,
            timings=timings,
        )
