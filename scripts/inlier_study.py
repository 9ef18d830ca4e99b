"""PnP inliers of right and wrong answers: what asift-3d's decision threshold rests on.

Run: python scripts/inlier_study.py DB MAP [--data DIR] [--set asift.max_tilt=0 ...]
Locates 13 second-pass kitchen frames (every 33rd from 402) against MAP, and 12 images of other
buildings (every 12th corridor query, every 20th loop sample); prints each set's inlier counts
(the winning scan's) as JSON.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from visloc.io.images import load_image
from visloc.io.layouts import image_files
from visloc.methods import configure
from visloc.store import MapStore


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("db")
    parser.add_argument("map")
    parser.add_argument("--data", default="../shared/data")
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args()
    data = Path(args.data)
    with MapStore.open(args.db) as store:
        map_data = store.load_map(args.map)
    frames = data / "7scenes-redkitchen" / "frames"
    sets = {
        "kitchen": [frames / f"frame-{i:06d}.color.jpg" for i in range(402, 800, 33)],
        "other_buildings": image_files(data / "corridor" / "query")[::12][:8]
        + image_files(data / "rtabmap-loop" / "samples")[::20][:4],
    }
    localizer = configure("asift-3d", args.overrides).create()
    localizer.prepare(map_data)
    report: dict[str, object] = {"map": args.map, "overrides": args.overrides}
    for name, files in sets.items():
        inliers = [int(localizer.locate(load_image(f)).details.get("inliers", 0)) for f in files]
        report[name] = {"inliers": inliers, "min": min(inliers), "max": max(inliers)}
    localizer.close()
    print(json.dumps(report))


if __name__ == "__main__":
    main()
