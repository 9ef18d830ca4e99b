"""The direct index of the tree of bits, level by level: how many of the true matches a query
feature's place-level search keeps when it compares only the map features under the same
node(s) of the vocabulary tree, and what the search costs. On the ORB + TEBLID maps of
``binary_matching.py`` (the corridor's first pass, the kitchen's stride-10 map), every
corridor query and every 10th kitchen frame of 405-795, each query's real shortlist.

Levels: every row of each shortlisted image (no index; ``voting.cells=0``), the top level with
the query feature's m nearest top nodes (``voting.cells=m``: the map features are grouped by
top node, :class:`visloc.matching.cells.CellRows`), and the leaf level (the same word). A true
match is a (query feature, shortlisted image) pair whose nearest map feature over every row is
closer than ORB-SLAM's TH_HIGH (100 of 256 bits), and a close one under its TH_LOW (50 bits):
kept when the indexed search finds it as near (for the leaf level: when that map feature has
the query feature's word; its search is not built, since it keeps too few).

    cd bench && python direct_index.py

Prints a Markdown table (docs/benchmarks.md).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import visloc.api as visloc
from binary_matching import DB, build_maps
from common import data_root, machine
from visloc.features.bits import hamming_distances
from visloc.io.images import load_image
from visloc.matching.guided import GUIDED_MAX_SQDIST

CELLS = (1, 2, 4, 8, 16, 32)
#: ORB-SLAM's TH_LOW, 50 of 256 bits, on the unit rows' scale: a close match.
CLOSE_SQDIST = 4.0 * 50 / 256


def _queries() -> dict[str, list[Path]]:
    data = data_root()
    kitchen = data / "7scenes-redkitchen" / "frames"
    return {
        "corridor": sorted((data / "corridor" / "query").glob("*.jpg")),
        "kitchen": [kitchen / f"frame-{k:06d}.color.jpg" for k in range(405, 800, 10)],
    }


def _timed(call, *args, rounds: int = 3) -> tuple[np.ndarray, float]:
    best, result = np.inf, None
    for _ in range(rounds):
        started = time.perf_counter()
        result = call(*args)
        best = min(best, (time.perf_counter() - started) * 1e3)
    return result, best


def measure(name: str, frames: list[Path]) -> dict[str, tuple[float, float]]:
    """Per level: the share of true matches kept and the median ms of one place-level search."""
    kept: dict[str, list[float]] = {}
    times: dict[str, list[float]] = {}
    with visloc.Map.open(str(DB), name) as stored:
        localizer = stored.localizer()
        prepared, tree = localizer.prepared, localizer.prepared.tree
        for path in frames:
            rgb = load_image(path)
            features, _ = localizer.extract(rgb)
            query = features.subset(localizer.options.query.max_features).descriptors
            ids, _, _ = localizer.retrieve(query, localizer._shortlist_size())
            everything, ms = _timed(prepared.search.nearest, query, ids, None)
            times.setdefault("every row", []).append(ms)
            true = everything < GUIDED_MAX_SQDIST
            close = everything < CLOSE_SQDIST
            kept.setdefault("every row", []).append(1.0)
            kept.setdefault("every row, close", []).append(1.0)
            for m in CELLS:
                cells = tree.top_cells(query, m)
                found, ms = _timed(prepared.search.nearest, query, ids, cells)
                times.setdefault(f"top, m={m}", []).append(ms)
                hit = found <= everything
                kept.setdefault(f"top, m={m}", []).append(float(np.mean(hit[true])))
                kept.setdefault(f"top, m={m}, close", []).append(float(np.mean(hit[close])))
            # The leaf level: does the nearest map feature share the query feature's word?
            query_words = tree.assign(query)
            stored_features = stored.data.features_of([int(i) for i in ids])
            same, same_close = [], []
            for k, image_id in enumerate(ids):
                rows = stored_features[int(image_id)].descriptors
                if len(rows) == 0:
                    continue
                nearest = hamming_distances(query, rows).argmin(axis=1)
                words = tree.assign(rows[nearest])
                same.append((words == query_words)[true[:, k]])
                same_close.append((words == query_words)[close[:, k]])
            kept.setdefault("leaf", []).append(float(np.mean(np.concatenate(same))))
            kept.setdefault("leaf, close", []).append(float(np.mean(np.concatenate(same_close))))
    return {
        level: (
            float(np.mean(kept[level])),
            float(np.mean(kept[f"{level}, close"])),
            float(np.median(times.get(level, [np.nan]))),
        )
        for level in kept
        if not level.endswith(", close")
    }


def main() -> None:
    build_maps(DB, "--set", "features.extractor=orb-teblid")
    print(f"machine: {machine()}")
    print(
        "| set | level | matches under 100 bits kept | under 50 bits kept "
        "| place matching ms (median query) |"
    )
    print("| --- | --- | --- | --- | --- |")
    for name, frames in _queries().items():
        for level, (share, close, ms) in measure(name, frames).items():
            shown = "— (not built)" if np.isnan(ms) else f"{ms:.1f}"
            print(f"| {name} | {level} | {share:.3f} | {close:.3f} | {shown} |")


if __name__ == "__main__":
    main()
