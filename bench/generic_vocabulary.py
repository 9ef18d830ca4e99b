"""The design that could bring an ORB + TEBLID build to its extraction's rate: a vocabulary
trained once on other images and reused by every map (as ORB-SLAM ships DBoW2's), instead of
one trained per map. Measured, not built into the product: a tree of bits is trained on the
ORB features of the 6,000 distractor photos (none of them of ie-tower), then the ie-tower
gallery is built twice, once training its own tree (today) and once with the distractors'
(the training step replaced), and the 504 ie-tower queries are located on both maps.

    cd bench && python generic_vocabulary.py

Prints the build seconds and rate against the extraction-only rate, and recall@1 / level /
localized / confident-wrong of each map. Maps go to a temporary folder.
"""

from __future__ import annotations

import csv
import tempfile
import time
from pathlib import Path

import numpy as np

import visloc.api as visloc
import visloc.methods.placevote.index as placevote_index
from common import data_root, machine
from visloc.engine import LocalExecutor
from visloc.index.binary_tree import BinaryVocabularyTree, train_binary_tree
from visloc.io.layouts import read_dataset
from visloc.io.layouts.csv_index import CsvOptions
from visloc.mapping.build import BuildOptions, ExtractorChoice, build_map, extract_dataset
from visloc.methods.placevote.index import RetrievalIndexOptions
from visloc.store import MapStore

ORB = BuildOptions(features=ExtractorChoice("orb-teblid"))


def _index(scratch: Path, rows: list[tuple[str, str]], name: str) -> Path:
    path = scratch / name
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["image", "place"])
        writer.writerows(rows)
    return path


def generic_tree(scratch: Path) -> BinaryVocabularyTree:
    """A tree of bits from the distractors' ORB features, as the per-map training samples."""
    photos = sorted((data_root() / "distractors").glob("*.jpg"))
    index = _index(scratch, [(str(p), "elsewhere") for p in photos], "distractors.csv")
    dataset = read_dataset("csv", scratch, CsvOptions(index=index.name))
    with LocalExecutor(0) as executor:
        kept, _ = extract_dataset(dataset, ORB.feature_settings, executor, skip_bad_images=True)
    options = RetrievalIndexOptions()
    rng = np.random.default_rng(options.seed)
    per_image = max(1, options.training_sample // len(kept))
    sample = []
    for image in kept:
        rows = image.features.descriptors
        sample.append(rows[rng.permutation(len(rows))[:per_image]])
    total = sum(len(image.features) for image in kept)
    branching = placevote_index.tree_branching(
        total, options.features_per_word, options.max_branching
    )
    return train_binary_tree(np.concatenate(sample), branching, sample=options.training_sample)


def build(dataset, db: Path, tree: BinaryVocabularyTree | None) -> float:
    """Build seconds, training the map's own tree, or taking ``tree`` instead."""
    trained = placevote_index.train_binary_tree
    if tree is not None:
        placevote_index.train_binary_tree = lambda *args, **kwargs: tree
    try:
        started = time.perf_counter()
        with MapStore.open(str(db), create=True) as store, LocalExecutor(0) as executor:
            build_map(dataset, store, executor, name="ie", options=ORB)
        return time.perf_counter() - started
    finally:
        placevote_index.train_binary_tree = trained


def accuracy(db: Path) -> dict[str, float]:
    root = data_root() / "ie-tower"
    with (root / "metadata.csv").open() as handle:
        queries = [r for r in csv.DictReader(handle) if r["split"] == "query"]
    right = localized = wrong = 0
    with visloc.Map.open(str(db), "ie") as stored:
        for row in queries:
            answer = stored.locate(str(root / row["image"]))
            top = answer.candidates[0].place if answer.candidates else None
            right += top == row["floor"]
            localized += answer.status == "localized"
            wrong += answer.status == "localized" and answer.place != row["floor"]
    n = len(queries)
    return {"top-1": right / n, "localized": localized / n, "confident wrong": wrong / n}


def main() -> None:
    root = data_root() / "ie-tower"
    print(f"machine: {machine()}\n")
    with tempfile.TemporaryDirectory() as folder:
        scratch = Path(folder)
        started = time.perf_counter()
        tree = generic_tree(scratch)
        print(f"the distractors' tree: {tree.n_words} words, {time.perf_counter() - started:.0f} s")
        with (root / "metadata.csv").open() as handle:
            gallery = [r for r in csv.DictReader(handle) if r["split"] == "gallery"]
        rows = [(str(root / r["image"]), r["floor"]) for r in gallery]
        dataset = read_dataset(
            "csv", scratch, CsvOptions(index=_index(scratch, rows, "ie.csv").name)
        )
        with LocalExecutor(0) as executor:
            started = time.perf_counter()
            extract_dataset(dataset, ORB.feature_settings, executor)
            extraction = time.perf_counter() - started
        print(
            "| vocabulary | images | extraction only s | build s | build rate / extraction rate "
            "| top-1 level | localized | confident wrong |"
        )
        print("|" + " --- |" * 8)
        for label, chosen in (("the map's own", None), ("the distractors'", tree)):
            db = scratch / f"{label[:8].strip()}.db"
            seconds = build(dataset, db, chosen)
            found = accuracy(db)
            print(
                f"| {label} | {len(rows)} | {extraction:.1f} | {seconds:.1f} "
                f"| {extraction / seconds:.2f} | {found['top-1']:.3f} | {found['localized']:.3f} "
                f"| {found['confident wrong']:.3f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
