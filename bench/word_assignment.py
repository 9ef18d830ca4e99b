"""Assigning a map's features to the vocabulary tree's words: one image at a time (the build
before 2026-12-17) against batches of about 65,536 descriptors (``VocabularyTree.assign_each``),
alternating in one run on the same stored map, with the words compared.

    cd bench && python word_assignment.py DB [--map NAME] [--images N] [--rounds R]

DB is a map built with the default index (e.g. ../out/bench/scale/map-1k.db from
building_scale.py).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from common import machine, resident_mib
from visloc.features.sift import rootsift
from visloc.methods.indexing import stored_artefact
from visloc.methods.placevote.index import KEY, RetrievalIndex
from visloc.store import MapStore


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("db")
    parser.add_argument("--map", default=None)
    parser.add_argument("--images", type=int, default=400)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    with MapStore.open(args.db) as store:
        map_data = store.load_map(args.map)
    tree = stored_artefact(map_data, KEY, RetrievalIndex, "visloc").tree
    ids = [i.id for i in map_data.images][: args.images]
    sets = [rootsift(map_data.features[i].descriptors) for i in ids]
    rows = sum(len(s) for s in sets)
    print(f"machine: {machine()}")
    print(f"{len(sets)} images, {rows:,} features, {tree.n_words:,} words")
    print("| round | one image at a time s | batched s | ratio |")
    print("|---|---|---|---|")
    ratios = []
    for round_number in range(1, args.rounds + 1):
        started = time.perf_counter()
        single = [tree.assign(s) for s in sets]
        single_s = time.perf_counter() - started
        started = time.perf_counter()
        batched = list(tree.assign_each(sets))
        batched_s = time.perf_counter() - started
        ratios.append(single_s / batched_s)
        print(f"| {round_number} | {single_s:.2f} | {batched_s:.2f} | {ratios[-1]:.2f} |")
    differ = int(sum((a != b).sum() for a, b in zip(single, batched, strict=True)))
    rss = resident_mib()
    print(
        f"median ratio {np.median(ratios):.2f}; words differing: {differ} of {rows:,}; "
        f"RSS {rss:.0f} MiB"
    )


if __name__ == "__main__":
    main()
