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
    # The two tables, then the glossary of the metrics they show (focal_px_range here).
    assert page.count('class="wide"') == 3
    assert "<td>focal_px_range</td><td>smallest and largest such focal length</td>" in page


def test_every_metric_a_run_reports_is_explained_in_the_glossary_and_the_readme():
    from pathlib import Path

    import numpy as np

    from visloc.eval.glossary import GLOSSARY, explain
    from visloc.eval.queries import QueryOutcome, summarise

    pose = np.eye(4)
    outcomes = [
        QueryOutcome("a", "localized", 3.0, [True], "p", "v", 5.0, 0.1, 2.0, True, 0.01, 0.5,
                     pose=pose, focal_px=500.0, right_or_adjacent=True),
        QueryOutcome("b", "ambiguous", 1.0, [False], None, None, 7.0, right_or_adjacent=False),
    ]  # fmt: skip
    metrics, _ = summarise(outcomes)
    assert [m for m in metrics if explain(m) is None] == []
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    section = readme.split("### Metrics (`visloc eval`)")[1].split("\n### ")[0]
    assert [k for k in GLOSSARY if f"`{k}`" not in section] == []
