"""The hierarchical method's index (Tseng et al.): colour signatures, Places, vocabularies.

One artefact (key ``hierarchical``) holds:

* every map image's colour segments (per-image counts, centroids, expanded histograms);
* the method's Places: Algorithm 1's colour clusters (``cluster_places``) or the map's own
  places, as an image -> Place label;
* per Place, a vocabulary by Lloyd's k-means over its images' SIFT, the word statistics and
  the binary word-presence matrix (the inverted index, as CSR arrays);
* one global vocabulary over all map images, for the method with the Place stage off.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from scipy import sparse

from visloc.features.colour import SegmentOptions, SegmentSignature, segment_signature
from visloc.features.sift import descriptors_for_matching
from visloc.index.vocabulary import (
    InvertedIndex,
    Quantizer,
    VocabularyOptions,
    even_sample,
    train_vocabulary,
    vocabulary_size,
)
from visloc.io.images import load_image
from visloc.io.layouts import Dataset
from visloc.methods.hierarchical.places import ColourClusterOptions, colour_labels, colour_places
from visloc.methods.indexing import IndexImage, IndexInput, PlaceLabels, ProgressCallback

KEY = "hierarchical"
SIGNATURE = "colour_signature"


@dataclass(frozen=True)
class HierarchicalIndexOptions:
    """How the hierarchical index is built; stored with it."""

    segments: SegmentOptions = field(default_factory=SegmentOptions)
    clustering: ColourClusterOptions = field(default_factory=ColourClusterOptions)
    vocabulary: VocabularyOptions = field(default_factory=VocabularyOptions)
    #: Find Places by Algorithm 1; off: the map's own places (folders, poses) are the Places.
    cluster_places: bool = True
    rootsift: bool = False


def index_to_arrays(index: InvertedIndex, prefix: str) -> dict[str, np.ndarray]:
    """An inverted index as raw arrays (CSR of the presence matrix), names under ``prefix``."""
    presence = index.presence.tocsr()
    return {
        f"{prefix}words": index.words,
        f"{prefix}document_frequency": index.document_frequency,
        f"{prefix}n_occurrences": np.array([index.n_occurrences], np.int64),
        f"{prefix}presence_indptr": presence.indptr.astype(np.int64),
        f"{prefix}presence_indices": presence.indices.astype(np.int64),
        f"{prefix}image_ids": index.image_ids,
    }


def index_from_arrays(arrays: dict[str, np.ndarray], prefix: str) -> InvertedIndex:
    """The inverted index stored by :func:`index_to_arrays`."""
    indices = arrays[f"{prefix}presence_indices"]
    image_ids = arrays[f"{prefix}image_ids"]
    words = arrays[f"{prefix}words"]
    presence = sparse.csr_matrix(
        (np.ones(len(indices), np.float32), indices, arrays[f"{prefix}presence_indptr"]),
        shape=(len(image_ids), len(words)),
    )
    return InvertedIndex(
        words,
        arrays[f"{prefix}document_frequency"],
        int(arrays[f"{prefix}n_occurrences"][0]),
        presence,
        image_ids,
    )


@dataclass
class HierarchicalIndex:
    """The artefact: signatures, Places, per-Place and global inverted indexes."""

    options: dict[str, Any]
    #: Place names (``options["places"]``) and, per signature image, its Place number.
    image_ids: np.ndarray
    image_place: np.ndarray
    segment_counts: np.ndarray
    centroids: np.ndarray
    histograms: np.ndarray
    places: list[InvertedIndex]
    global_index: InvertedIndex

    @property
    def place_names(self) -> list[str]:
        """The Places, in order."""
        return list(self.options["places"])

    @property
    def segment_options(self) -> SegmentOptions:
        """The segmentation the signatures were made with (queries must use the same)."""
        return SegmentOptions(**self.options["segments"])

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Everything as named raw arrays."""
        arrays: dict[str, np.ndarray] = {
            "image_ids": self.image_ids.astype(np.int64),
            "image_place": self.image_place.astype(np.int64),
            "segment_counts": self.segment_counts.astype(np.int64),
            "centroids": self.centroids.astype(np.float32),
            "histograms": self.histograms.astype(np.float32),
        }
        for k, index in enumerate(self.places):
            arrays.update(index_to_arrays(index, f"place.{k}."))
        arrays.update(index_to_arrays(self.global_index, "global."))
        return arrays

    @classmethod
    def from_arrays(
        cls, options: dict[str, Any], arrays: dict[str, np.ndarray]
    ) -> HierarchicalIndex:
        """The artefact stored by :meth:`to_arrays`."""
        return cls(
            options,
            arrays["image_ids"],
            arrays["image_place"],
            arrays["segment_counts"],
            arrays["centroids"],
            arrays["histograms"],
            [index_from_arrays(arrays, f"place.{k}.") for k in range(len(options["places"]))],
            index_from_arrays(arrays, "global."),
        )


def build_index(
    descriptor_sets: list[np.ndarray],
    image_ids: list[int],
    max_words: int,
    options: VocabularyOptions,
) -> InvertedIndex:
    """Train a vocabulary on (a sample of) the images' descriptors and index the images."""
    n_features = sum(len(d) for d in descriptor_sets)
    n_words = vocabulary_size(n_features, options.features_per_word, options.min_words, max_words)
    rng = np.random.default_rng(options.seed)
    training = even_sample(descriptor_sets, options.training_sample, rng)
    words = train_vocabulary(training, n_words, options.seed, options.iterations)
    quantizer = Quantizer(words)
    return InvertedIndex.build(
        words, [quantizer.assign(d) for d in descriptor_sets], np.asarray(image_ids)
    )


class HierarchicalIndexer:
    """Colour signatures beside the features, Algorithm 1 Places, per-Place vocabularies."""

    key = KEY
    options = HierarchicalIndexOptions()
    artefact: ClassVar[type] = HierarchicalIndex

    def per_image(
        self, options: HierarchicalIndexOptions
    ) -> dict[str, Callable[[np.ndarray], Any]]:
        """The colour-segment signature, computed during feature extraction."""
        return {SIGNATURE: lambda rgb: segment_signature(rgb, options.segments)}

    def places(
        self, dataset: Dataset, extras: list[dict[str, Any]], options: HierarchicalIndexOptions
    ) -> PlaceLabels | None:
        """Places from Algorithm 1 for a new map, or None to keep the build's places."""
        if not options.cluster_places:
            return None
        return colour_places([e[SIGNATURE] for e in extras], options.clustering)

    def build(
        self,
        source: IndexInput,
        options: HierarchicalIndexOptions,
        progress: ProgressCallback | None = None,
    ) -> HierarchicalIndex:
        """The artefact of a map (signatures computed from the files where the build did not)."""

        def from_file(image: IndexImage) -> SegmentSignature:
            return segment_signature(load_image(image.path), options.segments)

        signatures = source.extra(SIGNATURE, from_file, progress)
        image_ids = [i.id for i in source.images]
        if options.cluster_places:
            labels = colour_labels(signatures, options.clustering)
            names = [f"place-{k:03d}" for k in range(int(labels.max()) + 1)]
        else:
            map_places = [i.place for i in source.images]
            names = sorted(set(map_places), key=map_places.index)
            labels = np.array([names.index(p) for p in map_places])
        matchable = [
            descriptors_for_matching(source.features(i).descriptors, options.rootsift)
            for i in image_ids
        ]
        vocabulary = options.vocabulary
        per_place = []
        for k in range(len(names)):
            members = np.flatnonzero(labels == k)
            per_place.append(
                build_index(
                    [matchable[i] for i in members],
                    [image_ids[i] for i in members],
                    vocabulary.max_words,
                    vocabulary,
                )
            )
            if progress is not None:
                progress(k + 1, len(names) + 1)
        global_index = build_index(matchable, image_ids, vocabulary.global_max_words, vocabulary)
        if progress is not None:
            progress(len(names) + 1, len(names) + 1)
        return HierarchicalIndex(
            options=dataclasses.asdict(options) | {"places": names},
            image_ids=np.asarray(image_ids, np.int64),
            image_place=np.asarray(labels, np.int64),
            segment_counts=np.array([len(s.centroids) for s in signatures], np.int64),
            centroids=np.concatenate([s.centroids for s in signatures]).astype(np.float32),
            histograms=np.concatenate([s.histograms for s in signatures]).astype(np.float32),
            places=per_place,
            global_index=global_index,
        )
