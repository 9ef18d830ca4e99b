"""Calibration of the default's decision: precision and confident share of one query set at
each (decision.place_ratio, decision.min_inliers), and the share of other buildings' images
(``distractors/``) that would be answered confidently.

Run: python scripts/decision_study.py DB MAP LAYOUT QUERIES [--truth CSV] [--stride N]
[--offset N] [--index FILE --place-column COL] [--every N] [--distractors N] [--set K=V ...]
[--plot PNG]; prints a markdown table and writes the precision/recall curves (one per place
ratio, over the inlier floor) to PNG.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from rich.progress import Progress
from study_args import study_parser, study_queries

from visloc.cli.common import data_root
from visloc.eval.decision import RELAXED, sweep
from visloc.eval.plots import pr_plot
from visloc.eval.queries import run_queries
from visloc.io.layouts import Query, image_files
from visloc.methods import configure
from visloc.store import MapStore

PLACE_RATIOS = (1.0, 1.25, 1.5, 2.0, 3.0, 4.0)
MIN_INLIERS = (0, 8, 12, 16, 20, 30, 50)


def main() -> None:
    parser = study_parser()
    parser.add_argument("--data", type=Path, default=data_root(), help="Default $VISLOC_DATA.")
    parser.add_argument("--distractors", type=int, default=100, help="How many, evenly spaced.")
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--plot", type=Path)
    args = parser.parse_args()
    others = image_files(args.data / "distractors")
    step = max(1, len(others) // max(1, args.distractors))
    strangers = [Query(p.name, p) for p in others[::step][: args.distractors]]
    # The map's features are read on demand, so the store stays open while locating.
    with MapStore.open(args.db) as store, Progress() as progress:
        map_data = store.load_map(args.map, features="lazy")
        queries = study_queries(args, map_data)
        localizer = configure("visloc", [*RELAXED, *args.overrides]).create()
        localizer.prepare(map_data)
        runs = {}
        for name, chosen in (("queries", queries), ("distractors", strangers)):
            task = progress.add_task(name, total=len(chosen))

            def advance(done: int, _total: int, task=task) -> None:
                progress.update(task, completed=done)

            runs[name] = run_queries(localizer, map_data, chosen, advance)
    rows = sweep(
        runs["queries"].outcomes,
        PLACE_RATIOS,
        MIN_INLIERS,
        distractors=runs["distractors"].outcomes,
    )
    print(f"map {args.map}: {len(queries)} queries, {len(strangers)} distractors")
    # The chance level the inlier floor must clear (what images of other buildings verify),
    # beside what the map's own queries verify.
    for name, run in runs.items():
        best = np.array([o.evidence.get("evidence_inliers", 0.0) for o in run.outcomes])
        if len(best):
            print(
                f"{name}' best verified image, inliers: median {np.median(best):.0f}, "
                f"99th percentile {np.percentile(best, 99):.0f}, max {best.max():.0f}"
            )
    print(
        "| place_ratio | min_inliers | localized | precision | confident and wrong | "
        "distractors confident |"
    )
    print("|---|---|---|---|---|---|")
    for r in rows:
        precision = "–" if r["precision"] is None else f"{r['precision']:.3f}"
        print(
            f"| {r['place_ratio']:g} | {r['min_inliers']} | {r['localized_share']:.3f} | "
            f"{precision} | {r['confident_wrong_share']:.3f} | "
            f"{r['distractors_confident_share']:.3f} |"
        )
    if args.plot:
        curves = {
            f"place_ratio {ratio:g}": (
                [r["recall"] for r in rows if r["place_ratio"] == ratio],
                [r["precision"] or 1.0 for r in rows if r["place_ratio"] == ratio],
            )
            for ratio in PLACE_RATIOS
        }
        pr_plot(curves, args.plot, title="Precision / recall as decision.min_inliers moves")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
