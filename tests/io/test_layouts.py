import numpy as np
import pytest

from tests.synthetic import textured_scene, write_image, write_places
from visloc.errors import DatasetError, NotFoundError, OptionError
from visloc.io.layouts import get_reader, read_dataset, read_truth_csv
from visloc.io.layouts.sevenscenes import SevenScenesOptions
from visloc.mapping.places import PlaceOptions, assign_places


def read_folders(root):
    return read_dataset("folders", root)


def read_sequence(root, group=1):
    return assign_places(read_dataset("sequence", root), PlaceOptions(group=group))


def read_7scenes(root, options=None, n_places=10):
    dataset = read_dataset("7scenes", root, options or SevenScenesOptions())
    return assign_places(dataset, PlaceOptions(n_places=n_places))


def test_folders_layout(tmp_path):
    write_places(tmp_path, n_places=2, views=2)
    (tmp_path / "room-1" / "notes.txt").write_text("not an image")
    dataset = read_dataset("folders", tmp_path)
    assert [p.name for p in dataset.places] == ["room-0", "room-1"]
    assert [(i.name, i.place) for i in dataset.images] == [
        ("room-0/view-0.png", "room-0"),
        ("room-0/view-1.png", "room-0"),
        ("room-1/view-0.png", "room-1"),
        ("room-1/view-1.png", "room-1"),
    ]
    assert [i.sequence_index for i in dataset.images] == [0, 1, 2, 3]


def test_empty_place_folder_is_an_error(tmp_path):
    write_places(tmp_path, n_places=1, views=1)
    (tmp_path / "empty-room").mkdir()
    with pytest.raises(DatasetError, match="empty-room holds no images"):
        read_dataset("folders", tmp_path)


def test_flat_folder_hints_at_sequence(tmp_path):
    write_image(tmp_path / "a.png", textured_scene(0, (40, 40)))
    with pytest.raises(DatasetError, match="--layout sequence"):
        read_dataset("folders", tmp_path)
    with pytest.raises(NotFoundError):
        read_dataset("folders", tmp_path / "missing")


def test_sequence_is_in_natural_order(tmp_path):
    for i in (10, 2, 1):
        write_image(tmp_path / f"{i}.jpg", textured_scene(i, (40, 40)))
    assert [i.name for i in read_sequence(tmp_path).images] == ["1.jpg", "2.jpg", "10.jpg"]


def test_sequence_groups_and_edges(tmp_path):
    for i in range(5):
        write_image(tmp_path / f"{i:03d}.png", textured_scene(i, (40, 40)))
    single = read_sequence(tmp_path)
    assert [p.name for p in single.places] == ["000", "001", "002", "003", "004"]
    grouped = read_sequence(tmp_path, group=2)
    assert [p.name for p in grouped.places] == ["000", "002", "004"]
    assert [i.place for i in grouped.images] == ["000", "000", "002", "002", "004"]
    assert grouped.edges == [("000", "002", 1.0), ("002", "004", 1.0)]


def _write_7scenes(root, positions):
    frames = root / "frames"
    np.savetxt(root / "camera-intrinsics.txt", [[585, 0, 320], [0, 585, 240], [0, 0, 1]])
    for i, position in enumerate(positions):
        write_image(frames / f"frame-{i:06d}.color.jpg", textured_scene(i, (48, 64)))
        pose = np.eye(4)
        pose[:3, 3] = position
        np.savetxt(frames / f"frame-{i:06d}.pose.txt", pose)


def test_7scenes_places_from_poses(tmp_path):
    _write_7scenes(tmp_path, [(0, 0, 0), (0.1, 0, 0), (3, 0, 0), (3.1, 0, 0), (0, 0.1, 0)])
    dataset = read_7scenes(tmp_path, n_places=2)
    assert [i.place for i in dataset.images] == [
        "place-00",
        "place-00",
        "place-01",
        "place-01",
        "place-00",
    ]
    assert dataset.edges == [("place-00", "place-01", 2.0)]
    assert dataset.images[2].pose[0, 3] == 3.0
    assert dataset.images[0].intrinsics[0, 0] == 585
    strided = read_7scenes(tmp_path, SevenScenesOptions(stride=2, offset=1), n_places=2)
    assert [i.name for i in strided.images] == [
        "frames/frame-000001.color.jpg",
        "frames/frame-000003.color.jpg",
    ]


def test_7scenes_focal_override(tmp_path):
    _write_7scenes(tmp_path, [(0, 0, 0), (1, 0, 0)])
    dataset = read_7scenes(tmp_path, SevenScenesOptions(focal=520.5), n_places=1)
    K = dataset.images[0].intrinsics
    assert K[0, 0] == K[1, 1] == 520.5 and K[0, 2] == 320
    with pytest.raises(OptionError, match="positive"):  # a bad option, not a bad dataset
        read_7scenes(tmp_path, SevenScenesOptions(focal=-1.0))


def test_7scenes_bad_pose_file(tmp_path):
    _write_7scenes(tmp_path, [(0, 0, 0), (1, 0, 0)])
    (tmp_path / "frames" / "frame-000001.pose.txt").write_text("1 2 3\n")
    with pytest.raises(DatasetError, match="4x4"):
        read_7scenes(tmp_path)


def test_truth_csv(tmp_path):
    path = tmp_path / "gt.csv"
    path.write_text("query,matching_refs\na.jpg,r1.jpg r2.jpg\nb.jpg,r3.jpg\n")
    assert read_truth_csv(path) == {"a.jpg": {"r1.jpg", "r2.jpg"}, "b.jpg": {"r3.jpg"}}
    path.write_text("query,matching_refs\n")
    with pytest.raises(DatasetError):
        read_truth_csv(path)


def test_7scenes_ignore_poses_keeps_them_aside(tmp_path):
    import cv2

    _write_7scenes(tmp_path, [(0, 0, 0), (1, 0, 0)])
    with pytest.raises(DatasetError, match="depth image"):
        read_dataset("7scenes", tmp_path, SevenScenesOptions(ignore_poses=True))
    for i in range(2):
        depth = np.full((48, 64), 1500, np.uint16)
        cv2.imwrite(str(tmp_path / "frames" / f"frame-{i:06d}.depth.png"), depth)
    plain = read_dataset("7scenes", tmp_path)
    assert not plain.needs_registration and plain.place_policy == "poses"
    unposed = read_dataset("7scenes", tmp_path, SevenScenesOptions(ignore_poses=True))
    assert unposed.needs_registration
    assert all(r.pose is None for r in unposed.images)
    assert unposed.images[1].truth_pose[0, 3] == 1.0


def test_one_reader_per_layout_for_maps_and_queries(tmp_path):
    write_places(tmp_path / "rooms", n_places=2, views=2)
    queries = get_reader("folders").queries(tmp_path / "rooms", None, None)
    assert [(q.name, q.truth_place) for q in queries][:2] == [
        ("room-0/view-0.png", "room-0"),
        ("room-0/view-1.png", "room-0"),
    ]
    for i in range(3):
        write_image(tmp_path / "seq" / f"{i}.jpg", textured_scene(i, (40, 40)))
    (tmp_path / "gt.csv").write_text("query,matching_refs\n1.jpg,0.jpg 1.jpg\n")
    sequence = get_reader("folder")  # the older name of the flat-folder query layout
    (query,) = sequence.queries(tmp_path / "seq", None, tmp_path / "gt.csv")
    assert query.truth_images == {"0.jpg", "1.jpg"}
    with pytest.raises(OptionError, match="--truth"):
        sequence.queries(tmp_path / "seq", None, None)
    with pytest.raises(OptionError, match="unknown layout"):
        get_reader("weird")
