"""The HTML report as a person reads it: wide tables turned, lists in words."""

from __future__ import annotations

from visloc.eval.report import Section, write_report


def test_a_wide_table_of_few_runs_is_turned_and_lists_read_as_words(tmp_path):
    metrics = [
        {"method": "visloc", **{f"metric_{k}": k / 10 for k in range(12)}},
        {"method": "thesis-sift", **{f"metric_{k}": k / 100 for k in range(12)}},
    ]
    skipped = [{"image": f"bad-{k}.jpg", "reason": "truncated"} for k in range(7)]
    builds = [
        {"map": "rooms", "skipped": skipped, "focal_px_range": [518.2, 518.2]},
        {"map": "hall", "skipped": [], "focal_px_range": [480.0, 525.5]},
    ]
    page = write_report(
        tmp_path, "t", [Section("s", tables=[("metrics", metrics), ("builds", builds)])], {}
    ).read_text()
    # One row per metric, the runs as columns.
    assert "<th>method</th><th>visloc</th><th>thesis-sift</th>" in page
    assert "<td>metric_11</td><td>1.1</td><td>0.11</td>" in page
    assert "7: bad-0.jpg truncated; bad-1.jpg truncated" in page and "and 2 more" in page
    assert "{'image'" not in page and "<td>none</td>" in page
    # A pair of numbers reads as the numbers, not as a list of 2.
    assert "<td>518.2, 518.2</td>" in page and "<td>480, 525.5</td>" in page
    assert page.count('class="wide"') == 2
