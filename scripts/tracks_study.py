"""A map's COLMAP export as COLMAP sees it: points, mean track length and reprojection error,
how the track lengths spread, and what pycolmap's bundle adjustment makes of it.

    python scripts/tracks_study.py DB MAP OUT [--set tracks.field=value ...]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from visloc.actions.maps import export


def main() -> None:
    import pycolmap

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("db")
    parser.add_argument("map")
    parser.add_argument("out", type=Path)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args()
    started = time.perf_counter()
    done = export(args.db, args.map, args.out, None, overrides=args.overrides).data
    seconds = time.perf_counter() - started
    model = pycolmap.Reconstruction(str(args.out))
    lengths = np.array([p.track.length() for p in model.points3D.values()])
    before = np.array([p.error for p in model.points3D.values()])
    print(
        f"{done['images']} images, {done['view_pairs']} view pairs, {len(lengths)} points, "
        f"mean track length {model.compute_mean_track_length():.2f}, mean error "
        f"{model.compute_mean_reprojection_error():.2f} px, median {np.median(before):.2f} px; "
        f"exported in {seconds:.1f} s"
    )
    print("track lengths 2..11+:", np.bincount(np.minimum(lengths, 11))[2:].tolist())
    pycolmap.logging.minloglevel = 2
    started = time.perf_counter()
    pycolmap.bundle_adjustment(model, pycolmap.BundleAdjustmentOptions())
    after = np.array([p.error for p in model.points3D.values()])
    print(
        f"bundle adjustment: {time.perf_counter() - started:.1f} s, median point error "
        f"{np.median(after):.2f} px, {int((after > 4).sum())} points past 4 px"
    )


if __name__ == "__main__":
    main()
