"""FLANN k-d trees against brute force for one image pair, on real 7-Scenes SIFT descriptors.

Run: python bench/matching.py   (prints a Markdown table for docs/benchmarks.md)

Per pair, as `locate` does it: the map image's tree is built at prepare time and the query's
tree once per query, so neither build is counted; brute force computes one distance matrix
and reads both directions from it.
"""

from __future__ import annotations

from common import data_root, machine, median_ms
from visloc.features.options import SiftOptions
from visloc.features.sift import extract_sift
from visloc.io.images import load_image, to_gray
from visloc.matching.nn import KdTreeIndex, match_counts
from visloc.matching.options import MatchOptions

SIZES = (100, 250, 500, 1000, 1500, 2000)


def main() -> None:
    frames = data_root() / "7scenes-redkitchen" / "frames"
    sift = SiftOptions(n_features=max(SIZES), contrast_threshold=0.02)
    a_all = extract_sift(to_gray(load_image(frames / "frame-000100.color.jpg")), sift)
    b_all = extract_sift(to_gray(load_image(frames / "frame-000104.color.jpg")), sift)
    print(f"machine: {machine()}\n")
    print(
        "| features per image | distance evaluations | brute ms | FLANN ms | FLANN/brute "
        "| forward matches brute | forward matches FLANN |"
    )
    print("|---|---|---|---|---|---|---|")
    brute, flann = MatchOptions(matcher="brute"), MatchOptions(matcher="flann")
    for n in SIZES:
        a = a_all.descriptors[:n].astype("float32")
        b = b_all.descriptors[:n].astype("float32")
        ta, tb = KdTreeIndex(a, flann), KdTreeIndex(b, flann)
        brute_ms = median_ms(lambda a=a, b=b: match_counts(a, b, brute), 15)
        flann_ms = median_ms(lambda a=a, b=b, ta=ta, tb=tb: match_counts(a, b, flann, ta, tb), 15)
        nb = match_counts(a, b, brute).forward
        nf = match_counts(a, b, flann, ta, tb).forward
        print(
            f"| {len(a)} | {len(a) * len(b):,} | {brute_ms:.2f} | {flann_ms:.2f} | "
            f"{flann_ms / brute_ms:.2f} | {nb} | {nf} |"
        )


if __name__ == "__main__":
    main()
