"""The ROS bag layout: bags written with ``rosbags`` itself (ROS 1 and ROS 2; raw and
compressed images, depth, camera info, poses) build the same map as the frames they hold."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.io.test_tum import _build, _maps_agree
from tests.methods.test_asift3d import MAP_POSES
from tests.synthetic import write_rgbd_frames
from visloc.errors import DatasetError
from visloc.io.layouts import read_dataset
from visloc.io.layouts.rosbag import RosbagOptions
from visloc.io.layouts.sevenscenes import SevenScenesOptions


def write_bag(
    frames: list[Path], K: np.ndarray, bag: Path, *, ros1: bool, compressed: bool
) -> Path:
    """A bag of 7-Scenes frames: colour, depth (16UC1 mm), camera info and PoseStamped at
    10 Hz, the depth 5 ms and the pose 3 ms off the colour stamp."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    t = store.types
    Time, Header = t["builtin_interfaces/msg/Time"], t["std_msgs/msg/Header"]

    def header(seconds: float, frame: str = "camera"):
        stamp = Time(sec=int(seconds), nanosec=round((seconds % 1) * 1e9))
        return (
            Header(seq=0, stamp=stamp, frame_id=frame)
            if ros1
            else Header(stamp=stamp, frame_id=frame)
        )

    def image(array: np.ndarray, seconds: float, encoding: str):
        height, width = array.shape[:2]
        data = np.ascontiguousarray(array).view(np.uint8).reshape(-1)
        return t["sensor_msgs/msg/Image"](
            header=header(seconds),
            height=height,
            width=width,
            encoding=encoding,
            is_bigendian=0,
            step=len(data) // height,
            data=data,
        )

    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(bag)
    else:
        from rosbags.rosbag2 import Writer

        writer = Writer(bag, version=9)
    colour_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    serialize = store.serialize_ros1 if ros1 else store.serialize_cdr
    with writer:
        topics = {
            "colour": writer.add_connection("/camera/color", colour_type, typestore=store),
            "depth": writer.add_connection(
                "/camera/depth", "sensor_msgs/msg/Image", typestore=store
            ),
            "info": writer.add_connection(
                "/camera/info", "sensor_msgs/msg/CameraInfo", typestore=store
            ),
            "pose": writer.add_connection(
                "/camera/pose", "geometry_msgs/msg/PoseStamped", typestore=store
            ),
        }

        def put(role, seconds, message):
            writer.write(topics[role], int(seconds * 1e9), serialize(message, message.__msgtype__))

        for k, colour in enumerate(frames):
            seconds = 1000.0 + k / 10.0
            stem = colour.name.split(".")[0]
            rgb = cv2.cvtColor(cv2.imread(str(colour)), cv2.COLOR_BGR2RGB)
            if compressed:
                data = np.frombuffer(cv2.imencode(".png", rgb[:, :, ::-1])[1].tobytes(), np.uint8)
                put(
                    "colour",
                    seconds,
                    t["sensor_msgs/msg/CompressedImage"](
                        header=header(seconds), format="png", data=data
                    ),
                )
            else:
                put("colour", seconds, image(rgb, seconds, "rgb8"))
            depth = cv2.imread(str(colour.with_name(f"{stem}.depth.png")), cv2.IMREAD_UNCHANGED)
            put("depth", seconds + 0.005, image(depth, seconds + 0.005, "16UC1"))
            if k == 0:
                info = t["sensor_msgs/msg/CameraInfo"]
                fields = dict(
                    header=header(seconds),
                    height=rgb.shape[0],
                    width=rgb.shape[1],
                    distortion_model="plumb_bob",
                    d=np.zeros(5),
                    k=K.reshape(-1).astype(np.float64),
                    r=np.eye(3).reshape(-1),
                    p=np.hstack([K, np.zeros((3, 1))]).reshape(-1),
                    binning_x=0,
                    binning_y=0,
                    roi=t["sensor_msgs/msg/RegionOfInterest"](
                        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                    ),
                )
                if ros1:
                    fields = {
                        {"d": "D", "k": "K", "r": "R", "p": "P"}.get(k2, k2): v
                        for k2, v in fields.items()
                    }
                put("info", seconds, info(**fields))
            pose = np.loadtxt(colour.with_name(f"{stem}.pose.txt"))
            qx, qy, qz, qw = Rotation.from_matrix(pose[:3, :3]).as_quat()
            geometry = t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=pose[0, 3], y=pose[1, 3], z=pose[2, 3]),
                orientation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
            )
            put(
                "pose",
                seconds - 0.003,
                t["geometry_msgs/msg/PoseStamped"](header=header(seconds - 0.003), pose=geometry),
            )
    return bag


TOPICS = RosbagOptions(
    image_topic="/camera/color",
    depth_topic="/camera/depth",
    camera_info_topic="/camera/info",
    pose_topic="/camera/pose",
)


@pytest.mark.parametrize(
    ("ros1", "compressed"), [(False, False), (True, True)], ids=["ros2-raw", "ros1-png"]
)
def test_a_bag_builds_the_map_of_its_frames(tmp_path, ros1, compressed):
    from tests.synthetic import RGBD_K

    seven = write_rgbd_frames(tmp_path / "seven", MAP_POSES)
    frames = sorted((seven / "frames").glob("*.color.png"))
    bag = write_bag(
        frames,
        RGBD_K,
        tmp_path / ("scan.bag" if ros1 else "scan"),
        ros1=ros1,
        compressed=compressed,
    )
    dataset = read_dataset("rosbag", bag, TOPICS)
    assert len(dataset.images) == len(frames) and dataset.place_policy == "poses"
    assert all(r.depth_path is not None for r in dataset.images)
    np.testing.assert_allclose(dataset.images[0].intrinsics, RGBD_K)
    _maps_agree(
        _build("7scenes", seven, None, tmp_path / "a.db"),
        _build("rosbag", bag, TOPICS, tmp_path / "b.db"),
    )


def test_bag_options_are_checked(tmp_path):
    from tests.synthetic import RGBD_K

    seven = write_rgbd_frames(tmp_path / "seven", MAP_POSES[:2])
    bag = write_bag(
        sorted((seven / "frames").glob("*.color.png")),
        RGBD_K,
        tmp_path / "b",
        ros1=False,
        compressed=False,
    )
    with pytest.raises(DatasetError, match=r"image topics: .*'/camera/color'"):
        read_dataset("rosbag", bag, RosbagOptions())
    with pytest.raises(DatasetError, match="no pose topic '/odom'"):
        read_dataset("rosbag", bag, RosbagOptions(image_topic="/camera/color", pose_topic="/odom"))
    with pytest.raises(DatasetError, match="not a readable ROS bag"):
        (tmp_path / "junk.bag").write_bytes(b"not a bag")
        read_dataset("rosbag", tmp_path / "junk.bag", TOPICS)
    # Colour alone, no poses: one place per run of frames without a pause.
    plain = read_dataset("rosbag", bag, RosbagOptions(image_topic="/camera/color"))
    assert [r.place for r in plain.images] == ["place-00", "place-00"]
    spaced = read_dataset("rosbag", bag, RosbagOptions(image_topic="/camera/color", place_gap=0.05))
    assert [r.place for r in spaced.images] == ["place-00", "place-01"]


@pytest.mark.data
def test_a_bag_of_7scenes_frames_builds_the_same_map(shared_data, tmp_path):
    scene = shared_data / "7scenes-redkitchen"
    frames = sorted((scene / "frames").glob("frame-*.color.jpg"))[0:400:40]
    K = np.loadtxt(scene / "camera-intrinsics.txt")
    bag = write_bag(frames, K, tmp_path / "kitchen", ros1=False, compressed=False)
    _maps_agree(
        _build("7scenes", scene, SevenScenesOptions(stride=40, until=400), tmp_path / "a.db"),
        _build("rosbag", bag, TOPICS, tmp_path / "b.db"),
        pose_atol=2e-4,
        point_atol=5e-3,
    )


def test_map_build_from_a_bag_on_the_command_line(tmp_path):
    import json

    from tests.synthetic import RGBD_K
    from tests.test_cli import visloc

    seven = write_rgbd_frames(tmp_path / "seven", MAP_POSES)
    frames = sorted((seven / "frames").glob("*.color.png"))
    bag = write_bag(frames, RGBD_K, tmp_path / "scan", ros1=False, compressed=False)
    run = visloc(
        "map", "build", str(bag), "--layout", "rosbag", "--db", str(tmp_path / "m.db"),
        "--image-topic", "/camera/color", "--depth-topic", "/camera/depth",
        "--camera-info-topic", "/camera/info", "--pose-topic", "/camera/pose",
        "--min-distance", "0.3", "--json",
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    # The map cameras stand 0.2 m apart: with 0.3 m between kept frames, every other one.
    assert json.loads(run.stdout)["images"] == 3
