"""The tracker on real streams (the corridor's second pass on its first): quality floors,
bad frames, time order and the state's round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from visloc.api import Map
from visloc.engine import LocalExecutor
from visloc.errors import ImageError, OptionError
from visloc.io.images import load_image
from visloc.io.layouts import read_dataset
from visloc.io.layouts.sevenscenes import SevenScenesOptions
from visloc.mapping.build import BuildOptions, ExtractorChoice, build_map
from visloc.store import MapStore
from visloc.tracking import TrackState

pytestmark = pytest.mark.data


@pytest.fixture(scope="module")
def corridor_db(shared_data, tmp_path_factory) -> str:
    db = str(tmp_path_factory.mktemp("track") / "map.db")
    with MapStore.open(db, create=True) as store, LocalExecutor(0) as executor:
        dataset = read_dataset("sequence", shared_data / "corridor" / "ref")
        build_map(dataset, store, executor, name="corridor")
    return db


def query_frames(shared_data: Path) -> list[Path]:
    return sorted((shared_data / "corridor" / "query").glob("*.jpg"))


def test_the_corridor_tracked_beats_single_frames(corridor_db, shared_data):
    # Query k sees reference k (the truth lists k-2..k+2). Single frames: right 0.784,
    # confident for 0.10 of the frames (docs/results.md).
    frames = query_frames(shared_data)
    with Map.open(corridor_db, "corridor") as m:
        tracker = m.tracker()
        answers = [tracker.update(p, timestamp=float(k)) for k, p in enumerate(frames)]
    right = [
        a.view is not None and abs(int(Path(a.view).stem) - int(p.stem)) <= 2
        for a, p in zip(answers, frames, strict=True)
    ]
    localized = [a.status == "localized" for a in answers]
    assert np.mean(right) >= 0.8
    assert np.mean(localized) >= 0.6
    assert np.mean([r for r, loc in zip(right, localized, strict=True) if loc]) >= 0.92
    assert answers[0].status == "initializing"


def test_a_bad_frame_answers_its_error_and_the_belief_carries_on(corridor_db, shared_data):
    frames = query_frames(shared_data)[:6]
    with Map.open(corridor_db, "corridor") as m:
        tracker = m.tracker()
        for k, path in enumerate(frames[:5]):
            tracker.update(path, timestamp=float(k))
        before = TrackState.from_json(tracker.state.to_json(), len(m.images))
        with pytest.raises(ImageError):
            tracker.update(b"\xff\xd8 not really a jpeg", timestamp=5.0)
        with pytest.raises(OptionError, match="RGB uint8"):
            tracker.update(np.zeros((1, 2048), np.uint8), timestamp=5.0)
        with pytest.raises(OptionError, match="out of time order"):
            tracker.update(frames[5], timestamp=1.0)
        with pytest.raises(OptionError, match="finite"):
            tracker.update(frames[5], timestamp=float("nan"))
        assert tracker.state.frames == before.frames
        np.testing.assert_allclose(tracker.state.belief, before.belief, rtol=1e-6, atol=1e-12)


def test_a_state_taken_elsewhere_answers_the_next_frame_alike(corridor_db, shared_data):
    frames = query_frames(shared_data)[:12]
    with Map.open(corridor_db, "corridor") as m:
        first = m.tracker()
        for k, path in enumerate(frames[:10]):
            first.update(path, timestamp=float(k))
        saved = first.state.to_json()
        second = m.tracker()
        second.state = TrackState.from_json(saved, len(m.images))
        for k, path in enumerate(frames[10:], start=10):
            a, b = first.update(path, timestamp=float(k)), second.update(path, timestamp=float(k))
            assert (a.status, a.view) == (b.status, b.view)
            assert a.mass == pytest.approx(b.mass, rel=1e-4)
        with pytest.raises(Exception, match="does not fit"):
            TrackState.from_json({**saved, "shape": [11, 5]}, len(m.images))
        assert first.state.nbytes < 11 * len(m.images) * 4 + 1024


@pytest.fixture(scope="module")
def kitchen(shared_data, tmp_path_factory) -> tuple[str, list[Path]]:
    """The kitchen's first 400 frames every 40th as a map, frames 400-799 every 20th."""
    scene = shared_data / "7scenes-redkitchen"
    db = str(tmp_path_factory.mktemp("kitchen") / "kitchen.db")
    options = SevenScenesOptions(stride=40, until=400)
    with MapStore.open(db, create=True) as store, LocalExecutor(0) as executor:
        build_map(read_dataset("7scenes", scene, options), store, executor, name="k")
    return db, [scene / "frames" / f"frame-{k:06d}.color.jpg" for k in range(400, 800, 20)]


def test_a_localized_stream_is_followed_where_its_belief_is(kitchen, corridor_db, shared_data):
    db, frames = kitchen
    settings = ["tracking.local_images=2", "tracking.global_every=5"]
    with Map.open(db, "k") as m:
        tracker = m.tracker(settings)
        searched = []
        for k, path in enumerate(frames):
            plan = tracker.plan(timestamp=float(k))
            within = plan.within
            if within is not None:
                # The images with most predicted belief, around where the camera was.
                assert len(within) == 2 and len(set(within.tolist())) == 2
            seen = tracker.observe(path, within=within)
            frame = tracker.fold(seen, plan)
            assert (
                frame.followed
                == seen.followed
                == (seen.evidence is not None and seen.evidence.followed)
            )
            if seen.followed:
                # Verified where expected, at least the floor, and nothing else searched.
                assert within is not None and seen.answer.view.image_id in within.tolist()
                assert seen.answer.details["view_inliers"] >= 12
                assert "matching_ms" not in seen.answer.timings
            searched.append((within is not None, seen.followed))
        assert sum(followed for _, followed in searched) >= 5
        # Every 5th frame, and every frame while not localized, searches the whole map.
        assert all(not planned for k, (planned, _) in enumerate(searched) if k % 5 == 0)
    # The corridor's small frames rarely verify the floor where expected: those are searched
    # over the whole map instead, and the stream stays right.
    with Map.open(corridor_db, "corridor") as m:
        tracker = m.tracker(settings)
        fell_back, right = 0, []
        for k, path in enumerate(query_frames(shared_data)[:40]):
            plan = tracker.plan(timestamp=float(k))
            within = plan.within
            seen = tracker.observe(path, within=within)
            frame = tracker.fold(seen, plan)
            searched = "matching_ms" in seen.answer.timings
            fell_back += within is not None and not seen.followed and searched
            near = frame.view is not None and abs(int(Path(frame.view).stem) - int(path.stem)) <= 2
            right.append(near)
        assert fell_back >= 3 and np.mean(right) >= 0.7


def test_odometry_moves_the_belief_on_a_posed_map_and_is_checked(kitchen, corridor_db, shared_data):
    db, frames = kitchen
    truth = [np.loadtxt(str(f).replace("color.jpg", "pose.txt"))[:3, 3] for f in frames]
    with Map.open(db, "k") as m:
        tracker = m.tracker()
        answers = []
        for k, path in enumerate(frames):
            moved = 0.0 if k == 0 else float(np.linalg.norm(truth[k] - truth[k - 1]))
            answers.append(tracker.update(path, timestamp=float(k), odometry=moved))
        assert sum(a.status == "localized" for a in answers) >= 15
        before = tracker.state.to_json()
        for bad in (float("nan"), -0.1, 11.0):
            with pytest.raises(OptionError, match="odometry"):
                tracker.update(frames[-1], timestamp=30.0, odometry=bad)
        assert tracker.state.to_json() == before
    with Map.open(corridor_db, "corridor") as m, pytest.raises(OptionError, match="poses"):
        m.tracker().update(query_frames(shared_data)[0], odometry=0.5)


def test_a_frame_of_another_building_is_not_localized_on_the_belief_alone(corridor_db, shared_data):
    # The corridor's frames 50-59, then another building's photo: the belief still stands
    # behind the last corridor image (persistence), but the photo shows nothing of it.
    frames = query_frames(shared_data)[50:60]
    other = sorted((shared_data / "distractors").glob("*.jpg"))[0]
    with Map.open(corridor_db, "corridor") as m:
        for settings, expected in (([], "ambiguous"), (["tracking.support_frames=0"], None)):
            tracker = m.tracker(settings)
            answers = [tracker.update(p, timestamp=float(k)) for k, p in enumerate(frames)]
            assert answers[-1].status == "localized"
            photo = tracker.update(other, timestamp=20.0)
            if expected is None:  # the belief's word alone: still localized
                assert photo.status == "localized" and photo.mass >= 0.6
            else:
                assert photo.status == expected and photo.mass >= 0.6


def test_a_stream_at_camera_rate_is_followed_by_projection(shared_data, tmp_path):
    # An ORB + TEBLID map of every 40th of the kitchen's first 400 frames, and 60 frames in
    # a row between two of its images: once posed, frames are matched by projection from the
    # motion model (no two-view model, no RANSAC) and posed as well as the searched frames.
    scene = shared_data / "7scenes-redkitchen"
    db = str(tmp_path / "orb.db")
    options = BuildOptions(features=ExtractorChoice("orb-teblid"))
    with MapStore.open(db, create=True) as store, LocalExecutor(0) as executor:
        dataset = read_dataset("7scenes", scene, SevenScenesOptions(stride=40, until=400))
        build_map(dataset, store, executor, name="k", options=options)
    frames = [scene / "frames" / f"frame-{k:06d}.color.jpg" for k in range(201, 261)]
    truth = [np.loadtxt(str(f).replace("color.jpg", "pose.txt")) for f in frames]
    with Map.open(db, "k") as m:
        tracker = m.tracker()
        answers, seen = [], []
        for k, path in enumerate(frames):
            plan = tracker.plan(timestamp=k / 30.0)
            seen.append(tracker.observe(path, within=plan.within, predicted=plan.predicted))
            answers.append(tracker.fold(seen[-1], plan))
        assert tracker.state.pose is not None and tracker.state.motion is not None
    by = [s.answer.details.get("matched_by") if s.followed else None for s in seen]
    assert by.count("projection") >= 30
    for matched_by, observed in zip(by, seen, strict=True):
        if matched_by == "projection":  # nothing else was searched or verified
            assert {"follow_ms", "matching_ms", "verification_ms"}.isdisjoint(
                observed.answer.timings
            )

    def error(answer, pose) -> float:
        position = np.asarray(answer.camera_pose.camera_to_world)[:3, 3]
        return float(np.linalg.norm(position - pose[:3, 3]))

    posed = [
        (a, t, b) for a, t, b in zip(answers, truth, by, strict=True) if a.camera_pose is not None
    ]
    assert len(posed) >= 55
    by_projection = [error(a, t) for a, t, b in posed if b == "projection"]
    searched = [error(a, t) for a, t, b in posed if b != "projection"]
    assert np.median(by_projection) <= max(0.05, 1.5 * np.median(searched))
    # The trail through the posed frames, smoothed by the tracker: as near the truth (measured
    # 1.27 cm against the raw poses' 1.17), far less jagged (the median change of a frame's
    # step 0.39 cm against 1.06; the true path's 0.47).
    trailed = [(np.array(a.trail), a, t) for a, t, _ in posed if a.trail is not None]
    assert len(trailed) == len(posed)
    trail = np.array([p for p, _, _ in trailed])
    raw = np.array([np.asarray(a.camera_pose.camera_to_world)[:3, 3] for _, a, _ in trailed])
    true = np.array([t[:3, 3] for _, _, t in trailed])

    def jagged(positions: np.ndarray) -> float:
        return float(np.median(np.linalg.norm(np.diff(positions, 2, axis=0), axis=1)))

    trail_error = np.median(np.linalg.norm(trail - true, axis=1))
    raw_error = np.median(np.linalg.norm(raw - true, axis=1))
    assert jagged(trail) < 0.6 * jagged(raw)
    assert trail_error <= raw_error + 0.01


def test_every_localized_frame_of_a_3d_map_has_a_pose_or_says_why(kitchen):
    db, frames = kitchen
    with Map.open(db, "k") as m:
        # The stream starts at the first frame the single-frame path localizes.
        singles = (m.locate(str(p)) for p in frames)
        start, single = next((k, a) for k, a in enumerate(singles) if a.status == "localized")
        frames = frames[start:]
        tracker = m.tracker()
        answers = [tracker.update(p, timestamp=float(k)) for k, p in enumerate(frames)]
        # Its first frame is answered as the single-frame path answers it, not "initializing"
        # (by place only where that answer has no pose, saying why).
        first = answers[0]
        posed = single.camera_pose is not None
        assert (first.status, first.place, first.view) == (
            "localized" if posed else "localized_place_only", single.place, single.view.image,
        )  # fmt: skip
        assert (first.camera_pose is not None) == posed
        assert posed or "no pose" in first.reason
        for answer in answers:
            assert (answer.status == "localized") <= (answer.camera_pose is not None)
            if answer.status == "localized_place_only":
                assert answer.camera_pose is None and answer.reason
        posed = [a.camera_pose is not None for a in answers if a.localized]
        # Measured 15 of 17 on this sparse map (every 40th frame): the other two are frames
        # whose own matches give fewer than pose.min_inliers 2D-3D inliers.
        assert len(posed) >= 0.8 * len(frames) and np.mean(posed) >= 0.85
        # Frames cropped to another aspect have no camera to pose them with: each localized
        # one is reported as localized by place only, and says why.
        tracker.reset()
        cropped = [np.ascontiguousarray(load_image(p)[60:420]) for p in frames[:6]]
        tracked = [tracker.update(rgb, timestamp=float(k)) for k, rgb in enumerate(cropped)]
        placed = [a for a in tracked if a.localized]
        assert placed and all(a.status == "localized_place_only" for a in placed)
        assert all("unknown camera" in a.reason for a in placed)
