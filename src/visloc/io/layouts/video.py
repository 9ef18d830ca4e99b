"""The ``video`` layout: a video file sampled every N-th frame (``stride``) or every S seconds
(``every_seconds``). The sampled frames are written once as JPEG files into ``frames`` (by
default ``<video>.frames`` beside it, as a bag's are), so that a map's views, thumbnails and
exports are files as in any other layout; queries take their truth by video time from a TUM
trajectory or a CSV."""

from __future__ import annotations

import csv
import itertools
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from visloc.config import bounded
from visloc.errors import DatasetError, NotFoundError, OptionError
from visloc.io.images import centred_camera
from visloc.io.layouts.base import (
    NO_CAMERA,
    Dataset,
    ImageRecord,
    Query,
    frames_folder,
    read_matrix,
)
from visloc.io.layouts.tum import nearest, pose_matrix, read_stamped
from visloc.io.video import Video, VideoFrame

#: JPEG quality of the written frames: visually lossless, a fifth of a PNG's size.
FRAME_QUALITY = 95


@dataclass(frozen=True)
class VideoOptions:
    """Which frames of a video are read, where they are written, and with which camera."""

    #: Every N-th frame of the video (with ``every_seconds`` unset).
    stride: int = bounded(1, 1, 1_000_000)
    #: The first frame taken (a frame number of the video).
    offset: int = bounded(0, 0, 1_000_000_000)
    #: One frame every this many seconds of video time, instead of ``stride``.
    every_seconds: float | None = bounded(None, 0.001, 86_400.0)
    #: fx = fy in pixels, the principal point at the frame's centre.
    focal: float | None = bounded(None, 1.0, 1e6)
    #: A file with the camera's 3x3 K (whitespace-separated, as 7-Scenes ships it) or JSON
    #: ``{"fx": .., "fy": .., "cx": .., "cy": ..}``.
    camera: str | None = None
    #: The folder the sampled frames are written to (default: ``<video>.frames`` beside it).
    frames: str | None = None
    #: At most this many frames are sampled: a longer video needs a larger stride.
    max_frames: int = bounded(20_000, 1, 10_000_000)
    #: Largest gap (seconds) between a frame and the pose of a TUM truth file it takes.
    max_difference: float = bounded(0.02, 0.0, 10.0)


@dataclass(frozen=True)
class SampledFrame:
    """A frame written to disk: its file, its time in the video (seconds) and its size."""

    path: Path
    timestamp: float
    width: int
    height: int


def camera_file(options: VideoOptions) -> np.ndarray | None:
    """The K of the ``camera`` file (None without one); read before any frame is decoded so
    that a bad file stops the build at once."""
    if options.camera is not None and options.focal is not None:
        raise OptionError("give the camera by --focal or by --camera, not both")
    if options.camera is None:
        return None
    path = Path(options.camera)
    if path.suffix.lower() != ".json":
        return read_matrix(path, (3, 3))
    if not path.is_file():
        raise NotFoundError(f"no camera file at {path}")
    try:
        values = json.loads(path.read_text())
        K = np.array(
            [[values["fx"], 0, values["cx"]], [0, values["fy"], values["cy"]], [0, 0, 1]],
            np.float64,
        )
    except (ValueError, KeyError, TypeError) as exc:
        raise DatasetError(f"{path}: expected JSON with numbers fx, fy, cx, cy ({exc})") from None
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DatasetError(f"{path}: the focal lengths must be positive numbers")
    return K


def chosen_frames(
    video_path: Path, options: VideoOptions, fps: float | None = None
) -> tuple[Video, Iterator[VideoFrame], int]:
    """The opened video, the frames ``options`` choose (decoded as they are taken) and about
    how many: every ``stride``-th from frame ``offset``, or one every ``every_seconds`` of
    video time (or ``fps`` a second, ``visloc track``'s way to say it)."""
    if fps is not None and options.every_seconds is not None:
        raise OptionError("sample a video by --fps or by --every-seconds, not both")
    if options.every_seconds is not None:
        fps = 1.0 / options.every_seconds
    if fps is not None and options.stride != 1:
        raise OptionError(
            "sample a video by --stride or by time (--every-seconds, --fps), not both"
        )
    video = Video(video_path, fps)
    frames = (f for f in video.frames() if int(f.name.removeprefix("frame-")) >= options.offset)
    expected = -(-max(0, video.expected_frames - options.offset) // options.stride)
    return video, itertools.islice(frames, 0, None, options.stride), expected


def sampled_frames(video_path: Path, options: VideoOptions) -> tuple[list[SampledFrame], str]:
    """Decode the chosen frames one at a time and write each as ``<stem>_frame_NNNNNN.jpg``
    (NNNNNN: its frame number in the video); and a note where the file ended before the
    frames its header announces ("" where it did not)."""
    video, frames, expected = chosen_frames(video_path, options)
    if expected > options.max_frames:
        raise OptionError(
            f"{video_path} gives about {expected} frames sampled this way, more than "
            f"layout.max_frames ({options.max_frames}): raise --stride or --every-seconds"
        )
    folder = frames_folder(video_path, options.frames)
    sampled = []
    for frame in itertools.islice(frames, options.max_frames):
        path = folder / f"{video_path.stem}_{frame.name.replace('-', '_')}.jpg"
        bgr = np.ascontiguousarray(frame.rgb[:, :, ::-1])
        if not cv2.imwrite(str(path), bgr, [cv2.IMWRITE_JPEG_QUALITY, FRAME_QUALITY]):
            raise DatasetError(f"cannot write {path}")
        sampled.append(SampledFrame(path, frame.timestamp, bgr.shape[1], bgr.shape[0]))
    note = ""
    if len(sampled) < options.max_frames and video.decoded < video.frame_count:
        note = (
            f"{video_path.name} ends after {video.decoded} of the {video.frame_count} frames "
            "its header announces (a truncated file?)"
        )
    return sampled, note


def video_file(root: Path) -> Path:
    """The video named on the command line (a folder is not one)."""
    root = Path(root)
    if root.is_dir():
        raise DatasetError(f"{root} is a folder: --layout video reads a video file")
    if not root.is_file():
        raise NotFoundError(f"no video at {root}")
    return root


class VideoReader:
    """A video's sampled frames in order; places are runs of consecutive frames (the
    ``sequence`` place policy, ``--group``); queries take their truth by time."""

    name = "video"
    options = VideoOptions()

    def read(self, root: Path, options: VideoOptions) -> Dataset:
        """The sampled frames, written to disk, with the camera's K where one was given."""
        K = camera_file(options)
        frames, truncated = sampled_frames(video_file(root), options)
        if not frames:
            raise DatasetError(f"{root}: no frame after frame {options.offset}")
        if options.focal is not None:
            K = centred_camera(options.focal, frames[0].width, frames[0].height).matrix()
        images = [
            ImageRecord(f.path.name, f.path, "", k, intrinsics=K) for k, f in enumerate(frames)
        ]
        notes = ([NO_CAMERA] if K is None else []) + ([truncated] if truncated else [])
        return Dataset(Path(root), self.name, images, [], [], place_policy="sequence", notes=notes)

    def queries(self, root: Path, options: VideoOptions, truth: Path | None) -> list[Query]:
        """The sampled frames with their truth at their video time: a TUM trajectory's pose
        nearest in time (within ``max_difference``), or the last row of a CSV ``time,
        matching_refs`` and/or ``time,place`` at or before the frame. Frames without truth
        are left out."""
        if truth is None:
            raise OptionError(
                "--truth FILE is needed with --layout video: a TUM trajectory (time tx ty tz "
                "qx qy qz qw) or a CSV with columns time and matching_refs or place"
            )
        frames, _ = sampled_frames(video_file(root), options)
        times = np.array([f.timestamp for f in frames], np.float64)
        if Path(truth).suffix.lower() == ".csv":
            queries = truth_by_rows(frames, times, Path(truth))
        else:
            stamps, rows = read_stamped(Path(truth), 7)
            pose_of = nearest(stamps, times, options.max_difference)
            queries = [
                Query(f.path.name, f.path, pose=pose_matrix(rows[k]), timestamp=f.timestamp)
                for f, k in zip(frames, pose_of.tolist(), strict=True)
                if k >= 0
            ]
        if not queries:
            raise DatasetError(f"no sampled frame of {root} has truth in {truth}")
        return queries


def truth_by_rows(frames: list[SampledFrame], times: np.ndarray, path: Path) -> list[Query]:
    """Queries whose truth is the CSV row in force at their time (a row holds from its time
    until the next row's)."""
    if not path.is_file():
        raise NotFoundError(f"no ground-truth file at {path}")
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    columns = set(rows[0]) if rows else set()
    if "time" not in columns or not columns & {"matching_refs", "place"}:
        raise DatasetError(f"{path}: expected a header with time and matching_refs or place")
    try:
        stamps = np.array([float(row["time"]) for row in rows], np.float64)
    except (TypeError, ValueError):
        raise DatasetError(f"{path}: every row's time must be a number of seconds") from None
    order = np.argsort(stamps, kind="stable")
    in_force = np.searchsorted(stamps[order], times + 1e-6, side="right") - 1
    queries = []
    for frame, k in zip(frames, in_force.tolist(), strict=True):
        if k < 0:
            continue
        row = rows[int(order[k])]
        queries.append(
            Query(
                frame.path.name,
                frame.path,
                truth_images=frozenset((row.get("matching_refs") or "").split()),
                truth_place=(row.get("place") or "").strip() or None,
                timestamp=frame.timestamp,
            )
        )
    return queries
