"""A video's frames in order, subsampled to a frame rate, and videos that cannot be read."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from visloc.errors import ImageError, NotFoundError, OptionError
from visloc.io.video import Video


def write_video(path, frames, fps):
    """Frames (H, W, 3 RGB) as an MJPEG AVI, OpenCV's own writer (no codec library needed)."""
    height, width = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (width, height))
    assert writer.isOpened()
    for frame in frames:
        writer.write(np.ascontiguousarray(frame[:, :, ::-1]))
    writer.release()


def grey_frames(count):
    return [np.full((48, 64, 3), 10 * k, np.uint8) for k in range(count)]


def test_every_frame_or_a_frame_rate(tmp_path):
    path = tmp_path / "walk.avi"
    write_video(path, grey_frames(20), fps=10)
    every = list(Video(path).frames())
    assert [f.name for f in every[:3]] == ["frame-000000", "frame-000001", "frame-000002"]
    assert len(every) == 20 and every[-1].timestamp == pytest.approx(1.9)
    halved = Video(path, fps=5)
    assert halved.expected_frames == 10
    frames = list(halved.frames())
    assert [f.name for f in frames] == [f"frame-{k:06d}" for k in range(0, 20, 2)]
    assert [f.timestamp for f in frames] == pytest.approx([k / 5 for k in range(10)])
    # RGB, in order: the grey level rises 10 a frame (JPEG keeps it within a few levels).
    assert np.allclose([f.rgb.mean() for f in frames], [20 * k for k in range(10)], atol=3)
    assert frames[0].rgb.shape == (48, 64, 3) and frames[0].rgb.dtype == np.uint8


def test_videos_that_cannot_be_read(tmp_path):
    with pytest.raises(NotFoundError):
        Video(tmp_path / "absent.avi")
    text = tmp_path / "notes.avi"
    text.write_text("not a video")
    with pytest.raises(ImageError, match="not a video"):
        Video(text)
    path = tmp_path / "walk.avi"
    write_video(path, grey_frames(3), fps=10)
    for fps in (0.0, -1.0, float("nan"), 5000.0):
        with pytest.raises(OptionError, match="--fps"):
            Video(path, fps)
