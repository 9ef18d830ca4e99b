"""The tracked trail against the raw poses on a 7-Scenes stream: each gain's median and p90
position error against the recorded poses, and how jagged the path is (the median change of a
frame's step), beside the true path's.

    python scripts/trail_study.py DB MAP [--stride 3] [--offset 1] [--gains 1.0,0.5,0.3]

DB/MAP: a map of the kitchen (e.g. ``visloc map build $VISLOC_DATA/7scenes-redkitchen
--layout 7scenes --stride 8 --focal 525 --name kitchen8``).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

import visloc.api as visloc

DATA = Path(os.environ.get("VISLOC_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def jagged(positions: np.ndarray) -> float:
    """The median length of the change between consecutive steps (metres)."""
    return float(np.median(np.linalg.norm(np.diff(positions, 2, axis=0), axis=1)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("db")
    parser.add_argument("map")
    parser.add_argument("--stride", type=int, default=3)
    parser.add_argument("--offset", type=int, default=1)
    parser.add_argument("--gains", default="1.0,0.5,0.3")
    args = parser.parse_args()
    frames = sorted((DATA / "7scenes-redkitchen" / "frames").glob("frame-*.color.jpg"))
    frames = frames[args.offset :: args.stride]
    truth = np.array([np.loadtxt(str(f).replace(".color.jpg", ".pose.txt"))[:3, 3] for f in frames])
    print("| gain | posed frames | median error | p90 error | jaggedness |")
    print("|---|---|---|---|---|")
    with visloc.Map.open(args.db, args.map) as stored:
        for gain in (float(g) for g in args.gains.split(",")):
            tracker = stored.tracker([f"tracking.trail_gain={gain}"])
            answers = [tracker.update(str(f), timestamp=float(k)) for k, f in enumerate(frames)]
            posed = [k for k, a in enumerate(answers) if a.trail is not None]
            trail = np.array([answers[k].trail for k in posed])
            error = np.linalg.norm(trail - truth[posed], axis=1)
            print(
                f"| {gain} | {len(posed)} | {100 * np.median(error):.2f} cm | "
                f"{100 * np.percentile(error, 90):.2f} cm | {100 * jagged(trail):.2f} cm |"
            )
    print(f"true path's jaggedness: {100 * jagged(truth):.2f} cm")


if __name__ == "__main__":
    main()
