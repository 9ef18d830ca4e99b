"""The ``rosbag`` layout: a ROS 1 ``.bag`` or a ROS 2 bag (``.db3``/``.mcap`` folder), read
with the pure-Python ``rosbags`` package.

The colour topic (``sensor_msgs/Image`` or ``CompressedImage``) gives the frames; a depth
topic (``16UC1`` millimetres or ``32FC1`` metres), a ``CameraInfo`` topic and a pose topic
(``geometry_msgs/PoseStamped``, ``PoseWithCovarianceStamped`` or ``nav_msgs/Odometry``: the
camera's optical frame in the world) are associated with each frame by header time. The chosen
frames are written once as PNG files (``frame-NNNNNN.color.png``, ``.depth.png`` in mm) into a
folder beside the bag, so building, thumbnails and re-runs read ordinary images. Places come
from the poses, as for 7-Scenes; without poses, from gaps in time.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from visloc.config import bounded
from visloc.errors import DatasetError, NotFoundError
from visloc.io.layouts.base import (
    Dataset,
    ImageRecord,
    PlaceSpec,
    Query,
    frames_folder,
    pose_from_quaternion,
)
from visloc.io.layouts.tum import nearest

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
POSE_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "nav_msgs/msg/Odometry",
)


@dataclass(frozen=True)
class RosbagOptions:
    """Which topics and frames of a bag are read."""

    image_topic: str = ""
    depth_topic: str = ""
    camera_info_topic: str = ""
    pose_topic: str = ""
    #: Keep every N-th colour frame...
    every: int = bounded(1, 1, 1_000_000)
    #: ...and, with poses, only frames this many metres from the last one kept (0: all).
    min_distance: float = bounded(0.0, 0.0, 1000.0)
    #: Largest time gap (seconds) between a frame and its depth image or pose.
    max_difference: float = bounded(0.05, 0.0, 10.0)
    #: Without poses, a pause longer than this (seconds) starts a new place.
    place_gap: float = bounded(2.0, 0.0, 1e6)
    #: Where the frames are written (default: ``<bag>.frames`` beside the bag).
    frames: str | None = None
    #: Set the recorded poses aside: the build registers the scans instead.
    ignore_poses: bool = False


def _stamp(header: Any) -> float:
    return float(header.stamp.sec) + float(header.stamp.nanosec) * 1e-9


def _decode_image(message: Any, msgtype: str, depth: bool) -> np.ndarray:
    """RGB uint8 (colour) or uint16 millimetres (depth) from an Image or CompressedImage."""
    if msgtype.endswith("CompressedImage"):
        flags = cv2.IMREAD_UNCHANGED if depth else cv2.IMREAD_COLOR
        decoded = cv2.imdecode(np.asarray(message.data, np.uint8), flags)
        if decoded is None:
            raise DatasetError(f"a compressed image ({message.format[:40]}) cannot be decoded")
        return decoded if depth else cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)
    encoding = message.encoding.lower()
    data = np.asarray(message.data, np.uint8)
    height, width, step = int(message.height), int(message.width), int(message.step)
    kinds = {
        "rgb8": (np.uint8, 3),
        "bgr8": (np.uint8, 3),
        "rgba8": (np.uint8, 4),
        "bgra8": (np.uint8, 4),
        "mono8": (np.uint8, 1),
        "8uc1": (np.uint8, 1),
        "16uc1": (np.uint16, 1),
        "mono16": (np.uint16, 1),
        "32fc1": (np.float32, 1),
    }
    if encoding not in kinds:
        raise DatasetError(f"image encoding {encoding[:20]!r} is not supported")
    dtype, channels = kinds[encoding]
    if len(data) < height * step:
        raise DatasetError(f"a {width}x{height} {encoding} image message is truncated")
    rows = data[: height * step].reshape(height, step)[
        :, : width * channels * np.dtype(dtype).itemsize
    ]
    order: Literal[">", "<"] = ">" if message.is_bigendian else "<"
    array = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(order)).astype(dtype)
    array = array.reshape(height, width, channels) if channels > 1 else array.reshape(height, width)
    if depth:
        if dtype == np.float32:  # metres -> millimetres, invalid as 0
            millimetres = np.nan_to_num(array * 1000.0, nan=0.0, posinf=0.0, neginf=0.0)
            return np.clip(np.round(millimetres), 0, 65535).astype(np.uint16)
        return array.astype(np.uint16)
    if encoding.startswith("bgr"):
        return cv2.cvtColor(array[:, :, :3], cv2.COLOR_BGR2RGB)
    if channels == 1:
        return cv2.cvtColor(array.astype(np.uint8), cv2.COLOR_GRAY2RGB)
    return np.ascontiguousarray(array[:, :, :3])


def _pose(message: Any, msgtype: str) -> np.ndarray:
    pose = (
        message.pose.pose if msgtype.endswith(("Odometry", "CovarianceStamped")) else message.pose
    )
    o, p = pose.orientation, pose.position
    return pose_from_quaternion([p.x, p.y, p.z], [o.x, o.y, o.z, o.w])


def _read_bag(path: Path, options: RosbagOptions) -> dict[str, Any]:
    """Every wanted message's time and content, by role."""
    from rosbags.highlevel import AnyReader

    if not path.exists():
        raise NotFoundError(f"no bag at {path}")
    try:
        reader = AnyReader([path])
        reader.open()
    except Exception as exc:  # rosbags raises its own error types per format
        raise DatasetError(f"{path} is not a readable ROS bag: {exc}") from exc
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        if not options.image_topic:
            images = [t for t, m in topics.items() if m in IMAGE_TYPES]
            raise DatasetError(f"say which --set layout.image_topic=...; image topics: {images}")
        roles = {
            "image": options.image_topic,
            "depth": options.depth_topic,
            "info": options.camera_info_topic,
            "pose": options.pose_topic,
        }
        for role, topic in roles.items():
            if topic and topic not in topics:
                raise DatasetError(
                    f"the bag has no {role} topic {topic!r}; it has {sorted(topics)}"
                )
        if topics[options.image_topic] not in IMAGE_TYPES:
            raise DatasetError(
                f"{options.image_topic} is a {topics[options.image_topic]}, not an image"
            )
        if options.pose_topic and topics[options.pose_topic] not in POSE_TYPES:
            raise DatasetError(
                f"{options.pose_topic} is a {topics[options.pose_topic]}: use {POSE_TYPES}"
            )
        by_topic = {topic: role for role, topic in roles.items() if topic}
        found: dict[str, list[tuple[float, str, Any]]] = {role: [] for role in roles}
        wanted = [c for c in reader.connections if c.topic in by_topic]
        for connection, _time, raw in reader.messages(connections=wanted):
            role = by_topic[connection.topic]
            message: Any = reader.deserialize(raw, connection.msgtype)
            # Images keep only their time and position in the bag (memory stays bounded by
            # one message): the chosen ones are read again and written by _write_frames.
            kept = len(found[role]) if role in IMAGE_ROLES else message
            found[role].append((_stamp(message.header), connection.msgtype, kept))
        return found
    finally:
        reader.close()


#: Roles whose messages are images, read twice rather than held in memory.
IMAGE_ROLES = ("image", "depth")


def _write_frames(
    path: Path, options: RosbagOptions, jobs: dict[str, dict[int, list[Path]]]
) -> None:
    """Decode and write the images ``jobs`` names (role -> position in the bag -> files: a
    depth image can serve two colour frames), in one more pass over the image topics."""
    from rosbags.highlevel import AnyReader

    topics = {"image": options.image_topic, "depth": options.depth_topic}
    by_topic = {topic: role for role, topic in topics.items() if topic}
    seen = dict.fromkeys(IMAGE_ROLES, 0)
    with AnyReader([path]) as reader:
        wanted = [c for c in reader.connections if c.topic in by_topic]
        for connection, _time, raw in reader.messages(connections=wanted):
            role = by_topic[connection.topic]
            targets = jobs[role].get(seen[role], [])
            seen[role] += 1
            if not targets:
                continue
            message = reader.deserialize(raw, connection.msgtype)
            array = _decode_image(message, connection.msgtype, role == "depth")
            for target in targets:
                cv2.imwrite(str(target), array if role == "depth" else array[:, :, ::-1])


def records(bag: Path, options: RosbagOptions) -> list[tuple[ImageRecord, float]]:
    """The chosen frames, written as images, with their pose, depth, K and time."""
    found = _read_bag(bag, options)
    colour = sorted(found["image"], key=lambda item: item[0])
    if not colour:
        raise DatasetError(f"{bag}: no message on {options.image_topic}")
    stamps = np.array([s for s, _, _ in colour])
    depth = sorted(found["depth"], key=lambda item: item[0])
    poses = sorted(found["pose"], key=lambda item: item[0])
    depth_of = nearest(np.array([s for s, _, _ in depth]), stamps, options.max_difference)
    pose_of = nearest(np.array([s for s, _, _ in poses]), stamps, options.max_difference)
    K = None
    if found["info"]:
        info = found["info"][0][2]
        # ROS 2 names the matrix k, ROS 1 K.
        K = np.asarray(getattr(info, "k", None) if hasattr(info, "k") else info.K, np.float64)
        K = K.reshape(3, 3)
    if depth and K is None:
        raise DatasetError("depth needs the camera's K: give --set layout.camera_info_topic=...")
    keep = np.arange(0, len(colour), options.every)
    if poses:
        keep = keep[pose_of[keep] >= 0]
    if options.min_distance > 0 and poses:
        chosen, last = [], None
        for k in keep.tolist():
            position = _pose(poses[pose_of[k]][2], poses[pose_of[k]][1])[:3, 3]
            if last is None or np.linalg.norm(position - last) >= options.min_distance:
                chosen.append(k)
                last = position
        keep = np.array(chosen, np.int64)
    if len(keep) == 0:
        raise DatasetError(f"{bag}: no frame has a pose within {options.max_difference} s")
    folder = frames_folder(bag, options.frames)
    result = []
    jobs: dict[str, dict[int, list[Path]]] = {role: {} for role in IMAGE_ROLES}
    for index, k in enumerate(keep.tolist()):
        stamp, _, position = colour[k]
        colour_path = folder / f"frame-{index:06d}.color.png"
        jobs["image"].setdefault(position, []).append(colour_path)
        depth_path = None
        if depth_of[k] >= 0:
            depth_path = folder / f"frame-{index:06d}.depth.png"
            jobs["depth"].setdefault(depth[depth_of[k]][2], []).append(depth_path)
        pose = _pose(poses[pose_of[k]][2], poses[pose_of[k]][1]) if poses else None
        record = ImageRecord(
            name=colour_path.name,
            path=colour_path,
            place="",
            sequence_index=index,
            pose=None if options.ignore_poses else pose,
            intrinsics=K,
            depth_path=depth_path,
            truth_pose=pose if options.ignore_poses else None,
        )
        result.append((record, stamp))
    _write_frames(bag, options, jobs)
    (folder / "frames.json").write_text(
        json.dumps({"bag": str(bag), "stamps": [s for _, s in result]}, indent=1)
    )
    return result


class RosbagReader:
    """ROS bags; places from the poses, or from pauses in time without them."""

    name = "rosbag"
    options = RosbagOptions()

    def read(self, root: Path, options: RosbagOptions) -> Dataset:
        """The chosen frames (see :func:`records`)."""
        chosen = records(Path(root), options)
        found = [r for r, _ in chosen]
        # Poses, or depth on every frame to register the scans by: places from the poses.
        if any(r.pose is not None for r in found) or all(r.depth_path is not None for r in found):
            return Dataset(Path(root), self.name, found, [], [], place_policy="poses")
        # No poses: a new place after every pause longer than place_gap.
        stamps = np.array([s for _, s in chosen])
        starts = np.concatenate([[0], np.flatnonzero(np.diff(stamps) > options.place_gap) + 1])
        place_of = np.searchsorted(starts, np.arange(len(found)), side="right") - 1
        names = [f"place-{k:02d}" for k in range(len(starts))]
        placed = [
            dataclasses.replace(r, place=names[p])
            for r, p in zip(found, place_of.tolist(), strict=True)
        ]
        edges = [(names[k], names[k + 1], 1.0) for k in range(len(names) - 1)]
        return Dataset(Path(root), self.name, placed, [PlaceSpec(n) for n in names], edges)

    def queries(self, root: Path, options: RosbagOptions, truth: Path | None) -> list[Query]:
        """The chosen frames with their recorded poses (true places come from the map)."""
        return [
            Query(r.name, r.path, pose=r.pose, timestamp=stamp)
            for r, stamp in records(Path(root), options)
        ]
