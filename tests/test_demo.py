"""The demo's per-query rows: the status in words, failures first, thumbnails embedded."""

import cv2
import numpy as np

from tests.synthetic import textured_scene, write_image
from visloc.demo import _answers_section, in_words
from visloc.eval.queries import QueryOutcome, QueryReport
from visloc.eval.report import Thumbnail, write_report
from visloc.io.layouts import Query
from visloc.store.records import MapData, StoredImage, StoredPlace
from visloc.types import MapInfo


def _outcome(name, status, place):
    return QueryOutcome(name, status, 1.0, [], place, "m.png" if place else None, 10.0)


def test_answers_in_words():
    assert in_words(_outcome("q", "localized", "floor3"), "floor3") == "localized in floor3: right"
    assert in_words(_outcome("q", "localized", "floor4"), "floor3") == (
        "localized in floor4: WRONG (truth: floor3)"
    )
    assert in_words(_outcome("q", "not_found", None), "floor3") == (
        "not found: nothing in this map agrees with the image (truth: floor3)"
    )
    assert in_words(_outcome("q", "ambiguous", "floor3"), None).startswith("ambiguous: two or")
    named = _outcome("q", "ambiguous", "floor3")
    named.reason = "ambiguous between floor3 (5.0), floor9 (4.1)"
    said = in_words(named, "floor3")
    assert said == "ambiguous between floor3 (5.0), floor9 (4.1) (truth: floor3)"


def test_failures_come_first_with_thumbnails(tmp_path):
    image = write_image(tmp_path / "m.png", textured_scene(1))
    queries = [Query(n, str(image), truth_place="a") for n in ("q1", "q2", "q3")]
    outcomes = [
        _outcome("q1", "localized", "a"),
        _outcome("q2", "ambiguous", "a"),
        _outcome("q3", "localized", "b"),
    ]
    map_data = MapData(
        MapInfo(1, "m", "folders", 1, 0, 1, 100, {}, "", {}),
        [StoredPlace(1, "a", "", {})],
        [],
        [StoredImage(1, 1, "m.png", str(image), 0, 320, 240, 100, None, None)],
    )
    section = _answers_section("answers", QueryReport("visloc", outcomes), queries, map_data)
    rows = section.tables[0][1]
    assert [r["image"] for r in rows] == ["q2", "q3", "q1"]
    assert "2 of 3 queries" in section.text
    assert isinstance(rows[0]["query"], Thumbnail) and rows[0]["matched view"] is not None
    small = cv2.imdecode(np.frombuffer(rows[0]["query"].jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert small.shape == (90, 120, 3)  # 320x240 at most 120 px a side
    page = write_report(tmp_path / "r", "t", [section], {}).read_text()
    assert page.count('<img class="thumb" src="data:image/jpeg;base64,') == 6
    assert Thumbnail.of(tmp_path / "missing.png") is None


def test_the_streams_table_reads_maps_without_places_or_poses(tmp_path):
    from io import StringIO

    from rich.console import Console

    from visloc.demo import _stream_summary, _streams_section

    corridor = QueryReport(
        "visloc-track",
        [],
        {"recall_at_1": 0.919, "localized_share": 0.829, "median_latency_ms": 35.2},
    )
    figure = tmp_path / "trail.png"
    figure.write_bytes(b"png")
    streams = [("corridor", [corridor], figure)]
    out = StringIO()
    _stream_summary(Console(file=out, width=200), streams)
    printed = out.getvalue()
    assert "corridor" in printed and "0.919" in printed and "35" in printed
    section = _streams_section(streams)
    row = section.tables[0][1][0]
    assert row["recall_at_1"] == 0.919 and row["pose_share"] is None
    assert section.figures == [figure]
