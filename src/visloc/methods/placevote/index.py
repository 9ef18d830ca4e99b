"""The default method's image index: a vocabulary tree of the map's unit rows (RootSIFT, or a
binary descriptor's ±1 bits) and an inverted
file of every map image's words (tf-idf), with the word of every map feature kept so that
images can be added and removed without retraining the vocabulary."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from visloc.config import bounded
from visloc.features.registry import UnitRows, local_feature
from visloc.index.binary_tree import WordTree, stored_tree, train_binary_tree, tree_rows
from visloc.index.inverted_file import InvertedFile
from visloc.index.vocabulary import training_rows
from visloc.index.vocabulary_tree import train_tree, tree_branching
from visloc.io.layouts import Dataset
from visloc.methods.indexing import IndexInput, PlaceLabels, ProgressCallback

KEY = "visloc"


@dataclass(frozen=True)
class RetrievalIndexOptions:
    """How the vocabulary is sized and trained; stored with the index."""

    #: About one leaf word per this many map features (a 256-branching tree: up to 65,536).
    features_per_word: float = bounded(8.0, 0.1, 1e6)
    max_branching: int = bounded(256, 2, 1024)
    #: The vocabulary is trained on at most this many features, sampled evenly over images.
    training_sample: int = bounded(300_000, 1000, 10_000_000)
    seed: int = 0
    #: A binary feature's words are bit vectors (k-majority on its packed bits, found by
    #: Hamming distance: :mod:`visloc.index.binary_tree`); off: k-means on its unit rows.
    binary_words: bool = True


@dataclass
class RetrievalIndex:
    """The artefact: the vocabulary tree, the inverted file, and each map feature's word."""

    options: dict[str, Any]
    tree: WordTree
    inverted: InvertedFile
    #: image id -> the word of each of its features (in the stored feature order).
    feature_words: dict[int, np.ndarray]

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Raw arrays: the tree, the inverted file, the concatenated feature words."""
        ids = self.inverted.image_ids
        words = [self.feature_words[int(i)] for i in ids]
        return {
            **self.tree.to_arrays("tree."),
            **self.inverted.to_arrays("inverted."),
            "feature_words": np.concatenate(words or [np.zeros(0, np.int32)]).astype(np.int32),
            "feature_word_counts": np.array([len(w) for w in words], np.int64),
        }

    @classmethod
    def from_arrays(cls, options: dict[str, Any], arrays: dict[str, np.ndarray]) -> RetrievalIndex:
        """The artefact stored by :meth:`to_arrays`."""
        inverted = InvertedFile.from_arrays(arrays, "inverted.")
        parts = np.split(arrays["feature_words"], np.cumsum(arrays["feature_word_counts"])[:-1])
        return cls(
            options,
            stored_tree(arrays, "tree."),
            inverted,
            {int(i): w for i, w in zip(inverted.image_ids, parts, strict=True)},
        )

    def add_images(
        self, image_ids: list[int], descriptors: list[np.ndarray], unit_rows: UnitRows
    ) -> None:
        """Index more images with the trained vocabulary (no retraining)."""
        each = (tree_rows(self.tree, d, unit_rows) for d in descriptors)
        words = [w.astype(np.int32) for w in self.tree.assign_each(each)]
        self.inverted.add(words, np.asarray(image_ids, np.int64))
        self.feature_words.update(dict(zip(image_ids, words, strict=True)))

    def remove_images(self, image_ids: list[int]) -> None:
        """Drop images from the index."""
        self.inverted.remove(np.asarray(image_ids, np.int64))
        for image_id in image_ids:
            self.feature_words.pop(int(image_id), None)


class RetrievalIndexer:
    """Trains the vocabulary tree on a sample of the map's RootSIFT and indexes every image."""

    key = KEY
    options = RetrievalIndexOptions()
    artefact: ClassVar[type] = RetrievalIndex

    def per_image(self, options: RetrievalIndexOptions) -> dict[str, Callable[[np.ndarray], Any]]:
        """Nothing beyond the features."""
        return {}

    def places(
        self, dataset: Dataset, extras: list[dict[str, Any]], options: RetrievalIndexOptions
    ) -> PlaceLabels | None:
        """The build's place policy decides."""
        return None

    def update(
        self, artefact: RetrievalIndex, added: IndexInput | None, removed: list[int]
    ) -> RetrievalIndex:
        """Images added with the trained vocabulary (no retraining), and removed."""
        if removed:
            artefact.remove_images(removed)
        if added is not None and added.images:
            ids = [i.id for i in added.images]
            unit_rows = local_feature(added.settings.extractor).unit_rows
            artefact.add_images(ids, [added.features(i).descriptors for i in ids], unit_rows)
        return artefact

    def build(
        self,
        source: IndexInput,
        options: RetrievalIndexOptions,
        progress: ProgressCallback | None = None,
    ) -> RetrievalIndex:
        """Sample, train, then assign every image's features (two passes over the images)."""
        ids = [i.id for i in source.images]
        feature = local_feature(source.settings.extractor)
        bits = feature.binary and options.binary_words
        rng = np.random.default_rng(options.seed)
        per_image = max(1, math.ceil(options.training_sample / max(len(ids), 1)))
        sample, total = [], 0
        for image_id in ids:
            descriptors = source.features(image_id).descriptors
            total += len(descriptors)
            kept = descriptors[training_rows(len(descriptors), per_image, rng)]
            sample.append(kept if bits else feature.unit_rows(kept, 1.0))
        branching = tree_branching(total, options.features_per_word, options.max_branching)
        train = train_binary_tree if bits else train_tree
        tree: WordTree = train(
            np.concatenate(sample), branching, sample=options.training_sample, seed=options.seed
        )
        index = RetrievalIndex(
            dataclasses.asdict(options) | {"branching": branching},
            tree,
            InvertedFile.build([], np.zeros(0, np.int64), tree.n_words),
            {},
        )
        words = []
        each = (
            tree_rows(tree, source.features(image_id).descriptors, feature.unit_rows)
            for image_id in ids
        )
        for done, image_words in enumerate(tree.assign_each(each), start=1):
            words.append(image_words.astype(np.int32))
            if progress is not None:
                progress(done, len(ids))
        index.inverted = InvertedFile.build(words, np.asarray(ids, np.int64), tree.n_words)
        index.feature_words = dict(zip(ids, words, strict=True))
        return index
