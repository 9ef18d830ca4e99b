"""Frames of a video file (OpenCV's ``VideoCapture``), in order, optionally subsampled to a
frame rate: what ``visloc track --layout video`` tracks."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from visloc.errors import ImageError, NotFoundError, OptionError

#: A video that does not say its frame rate is read as this many frames a second.
DEFAULT_FPS = 30.0


@dataclass(frozen=True)
class VideoFrame:
    """One frame: its name (``frame-NNNNNN``, its index in the file), RGB pixels and time (s)."""

    name: str
    rgb: np.ndarray
    timestamp: float


class Video:
    """An opened video: its frame rate and length, and its frames at ``fps`` (None: every
    frame). One that cannot be opened or decoded is an ImageError (exit 3)."""

    def __init__(self, path: Path, fps: float | None = None) -> None:
        if fps is not None and not (np.isfinite(fps) and 0 < fps <= 1000):
            raise OptionError(f"--fps must be a number of frames a second in (0, 1000], got {fps}")
        if not Path(path).is_file():
            raise NotFoundError(f"no video at {path}")
        self.path = Path(path)
        self._capture = cv2.VideoCapture(str(path))
        if not self._capture.isOpened():
            raise ImageError(f"{path}: not a video OpenCV can open")
        rate = float(self._capture.get(cv2.CAP_PROP_FPS) or 0.0)
        self.source_fps = rate if np.isfinite(rate) and rate > 0 else DEFAULT_FPS
        self.fps = fps
        self.frame_count = max(0, int(self._capture.get(cv2.CAP_PROP_FRAME_COUNT) or 0))
        #: Frames decoded so far (all of them once :meth:`frames` is done): fewer than
        #: ``frame_count`` says the file ends early.
        self.decoded = 0

    @property
    def expected_frames(self) -> int:
        """About how many frames :meth:`frames` yields (from the container's frame count)."""
        step = 1.0 if self.fps is None else max(1.0, self.source_fps / self.fps)
        return int(np.ceil(self.frame_count / step)) if self.frame_count else 0

    def frames(self) -> Iterator[VideoFrame]:
        """The frames in order, one every 1/fps seconds of the video's own time."""
        index, next_time, yielded = 0, 0.0, 0
        try:
            while True:
                ok, bgr = self._capture.read()
                if not ok:
                    break
                stamp = index / self.source_fps
                index += 1
                self.decoded = index
                if self.fps is not None and stamp + 1e-9 < next_time:
                    continue
                next_time = stamp + (0.0 if self.fps is None else 1.0 / self.fps)
                yielded += 1
                rgb = np.ascontiguousarray(bgr[:, :, ::-1])
                yield VideoFrame(f"frame-{index - 1:06d}", rgb, stamp)
        finally:
            self._capture.release()
        if yielded == 0:
            raise ImageError(f"{self.path}: no frame could be decoded")
