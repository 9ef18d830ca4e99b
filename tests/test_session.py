"""The one map session every entry point uses (API, CLI locate, service workers), on a real
SQLite map: one prepared localizer per (method, settings), the session's own settings first,
uploads decoded within the method's caps, and the same answer from an array, a file or bytes."""

from __future__ import annotations

import cv2
import pytest

from tests.service.conftest import build_rooms
from tests.synthetic import random_homography, textured_scene, warped_view, write_image
from visloc.errors import ImageError, OptionError
from visloc.session import MapSession


@pytest.fixture(scope="module")
def rooms(tmp_path_factory):
    root = tmp_path_factory.mktemp("session")
    return root, str(build_rooms(root))


def test_one_query_three_ways_and_one_localizer_per_setting(rooms):
    root, db = rooms
    scene = textured_scene(101)
    query = warped_view(scene, random_homography(5, scene.shape[:2]))
    path = write_image(root / "q.png", query)
    with MapSession.open(db) as session:
        answers = [
            session.locate(query),
            session.locate(path),
            session.locate(cv2.imencode(".png", query[:, :, ::-1])[1].tobytes()),
        ]
        assert {a.place for a in answers} == {"room-1"}
        assert len({a.n_features for a in answers}) == 1
        first = session.localizer("visloc")
        assert session.localizer("visloc") is first
        other = session.localizer("visloc", ["decision.min_inliers=13"])
        assert other is not first and other.options.decision.min_inliers == 13
        session.reload()  # the map read again: localizers are made anew
        assert session.localizer("visloc") is not first
        with pytest.raises(OptionError):
            session.locate(query[:, :, 0])  # not RGB


def test_the_session_settings_come_first_and_a_bad_upload_is_an_image_error(rooms):
    _, db = rooms
    data = cv2.imencode(".png", textured_scene(101)[:, :, ::-1])[1].tobytes()
    with MapSession.open(db, settings=["decision.min_inliers=14"]) as session:
        assert session.localizer("visloc").options.decision.min_inliers == 14
        # A query's own settings follow the session's.
        later = session.localizer("visloc", ["decision.min_inliers=15"])
        assert later.options.decision.min_inliers == 15
        assert session.locate(data, name="upload").status == "localized"
    # Uploads are decoded within the map's image caps; a bad one is an ImageError naming it.
    with MapSession.open(db) as session, pytest.raises(ImageError, match="upload"):
        session.locate(data[:100], name="upload")
