"""Build-side of the hierarchical map (Tseng et al.): colour signatures, Places, vocabularies.

Artefacts written (method ``hierarchical``):

* ``signatures``: every map image's colour segments (image ids, per-image counts, centroids,
  expanded histograms), with the segmentation options;
* ``place:<name>``: per Place, a vocabulary by Lloyd's k-means over its images' SIFT, the word
  statistics and the binary word-presence matrix (the inverted index, as CSR arrays);
* ``global``: one vocabulary over all map images, for the method with the Place stage off.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import sparse

from visloc.config import ColourClusterOptions, SegmentOptions, VocabularyOptions
from visloc.features.colour import SegmentSignature, segment_signature
from visloc.features.sift import descriptors_for_matching
from visloc.geometry.places import trajectory_edges
from visloc.index.vocabulary import InvertedIndex, Quantizer, train_vocabulary, vocabulary_size
from visloc.io.datasets import Dataset, PlaceSpec

METHOD = "hierarchical"
SIGNATURES = "signatures"
GLOBAL = "global"


def place_artefact(place: str) -> str:
    """Artefact name of a Place's vocabulary."""
    return f"place:{place}"


@dataclass(frozen=True)
class HierarchicalBuildOptions:
    """How a hierarchical map is built; stored with its artefacts."""

    segments: SegmentOptions = field(default_factory=SegmentOptions)
    clustering: ColourClusterOptions = field(default_factory=ColourClusterOptions)
    vocabulary: VocabularyOptions = field(default_factory=VocabularyOptions)
    #: Find Places by Algorithm 1; off: keep the dataset's own places (folders, poses).
    cluster_places: bool = True
    rootsift: bool = False

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types."""
        return dataclasses.asdict(self)


def signatures_to_arrays(
    image_ids: list[int], signatures: list[SegmentSignature]
) -> dict[str, np.ndarray]:
    """Concatenate per-image signatures into the stored arrays."""
    return {
        "image_ids": np.asarray(image_ids, np.int64),
        "counts": np.array([len(s.centroids) for s in signatures], np.int64),
        "centroids": np.concatenate([s.centroids for s in signatures]).astype(np.float32),
        "histograms": np.concatenate([s.histograms for s in signatures]).astype(np.float32),
    }


def index_to_arrays(index: InvertedIndex) -> dict[str, np.ndarray]:
    """An inverted index as raw arrays (CSR of the presence matrix)."""
    presence = index.presence.tocsr()
    return {
        "words": index.words,
        "document_frequency": index.document_frequency,
        "n_occurrences": np.array([index.n_occurrences], np.int64),
        "presence_indptr": presence.indptr.astype(np.int64),
        "presence_indices": presence.indices.astype(np.int64),
        "image_ids": index.image_ids,
    }


def index_from_arrays(arrays: dict[str, np.ndarray]) -> InvertedIndex:
    """The inverted index stored by :func:`index_to_arrays`."""
    indices = arrays["presence_indices"]
    presence = sparse.csr_matrix(
        (np.ones(len(indices), np.float32), indices, arrays["presence_indptr"]),
        shape=(len(arrays["image_ids"]), len(arrays["words"])),
    )
    return InvertedIndex(
        arrays["words"],
        arrays["document_frequency"],
        int(arrays["n_occurrences"][0]),
        presence,
        arrays["image_ids"],
    )


def build_index(
    descriptor_sets: list[np.ndarray],
    image_ids: list[int],
    max_words: int,
    options: VocabularyOptions,
) -> InvertedIndex:
    """Train a vocabulary on the images' descriptors and index the images with it."""
    stacked = np.concatenate(descriptor_sets)
    n_words = vocabulary_size(len(stacked), options.features_per_word, options.min_words, max_words)
    words = train_vocabulary(stacked, n_words, options.seed, options.iterations)
    quantizer = Quantizer(words)
    return InvertedIndex.build(
        words, [quantizer.assign(d) for d in descriptor_sets], np.asarray(image_ids)
    )


class HierarchicalMapBuilder:
    """Hooks that build_map calls: per-image signatures, regrouping into Places, artefacts."""

    method = METHOD

    def __init__(self, options: HierarchicalBuildOptions | None = None) -> None:
        self.options = options or HierarchicalBuildOptions()

    def per_image(self, rgb: np.ndarray) -> SegmentSignature:
        """The colour-segment signature, computed during feature extraction."""
        return segment_signature(rgb, self.options.segments)

    def regroup(self, dataset: Dataset, signatures: list[SegmentSignature]) -> Dataset:
        """The dataset with Places from Algorithm 1 (in image order), or as it was."""
        if not self.options.cluster_places:
            return dataset
        from visloc.mapping.colour_places import cluster_sequence

        labels = cluster_sequence(signatures, self.options.clustering)
        names = [f"place-{k:03d}" for k in range(int(labels.max()) + 1)] if len(labels) else []
        places = [
            PlaceSpec(
                name,
                description=f"colour cluster {k}",
                attributes={"images": int((labels == k).sum())},
            )
            for k, name in enumerate(names)
        ]
        images = [
            dataclasses.replace(r, place=names[label])
            for r, label in zip(dataset.images, labels, strict=True)
        ]
        edges = [(names[a], names[b], float(n)) for a, b, n in trajectory_edges(labels)]
        return Dataset(dataset.root, dataset.layout, images, places, edges)

    def artefacts(
        self,
        image_ids: list[int],
        places: list[str],
        descriptors: list[np.ndarray],
        signatures: list[SegmentSignature],
        progress: Callable[[int, int], None] | None = None,
    ) -> list[tuple[str, dict[str, Any], dict[str, np.ndarray]]]:
        """(name, options, arrays) of every artefact, from the written images."""
        options = self.options
        matchable = [descriptors_for_matching(d, options.rootsift) for d in descriptors]
        out = [
            (
                SIGNATURES,
                {"segments": dataclasses.asdict(options.segments)},
                signatures_to_arrays(image_ids, signatures),
            )
        ]
        place_names = sorted(set(places), key=places.index)
        vocab_options = dataclasses.asdict(options.vocabulary) | {"rootsift": options.rootsift}
        for step, place in enumerate(place_names, start=1):
            members = [i for i, p in enumerate(places) if p == place]
            index = build_index(
                [matchable[i] for i in members],
                [image_ids[i] for i in members],
                options.vocabulary.max_words,
                options.vocabulary,
            )
            out.append((place_artefact(place), vocab_options, index_to_arrays(index)))
            if progress is not None:
                progress(step, len(place_names) + 1)
        index = build_index(
            matchable, image_ids, options.vocabulary.global_max_words, options.vocabulary
        )
        out.append((GLOBAL, vocab_options, index_to_arrays(index)))
        if progress is not None:
            progress(len(place_names) + 1, len(place_names) + 1)
        return out
