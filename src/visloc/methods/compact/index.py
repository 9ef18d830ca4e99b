"""The compact topological map's index: outlier masks, entropy selection, codebooks.

One artefact (key ``compact-topological``) holds, over every map keypoint (in image order),
whether it survives outlier removal (``outlier_keep``) and entropy selection
(``selected_keep``, a subset); the Ψ category centres, their entropies H(O | f_i) and which
are kept; and the codewords of the selected keypoints, per place, with image references.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from visloc.config import bounded
from visloc.index.codebook import place_codebook, stack_codebooks
from visloc.index.selection import category_entropy, outlier_mask, select_categories
from visloc.index.vocabulary import Quantizer, train_vocabulary
from visloc.io.layouts import Dataset
from visloc.methods.indexing import IndexInput, PlaceLabels, ProgressCallback

KEY = "compact-topological"


@dataclass(frozen=True)
class CompactIndexOptions:
    """How the compact index is built; stored with it."""

    small_cluster: int = bounded(5, 0, 1_000_000)
    n_categories: int = bounded(500, 1, 10_000_000)
    keep_fraction: float = bounded(0.48, 0.0, 1.0)
    #: Categories and entropies are learnt from the first share of each place's images.
    train_share: float = bounded(1.0, 0.0, 1.0)
    features_per_codeword: float = bounded(10.0, 0.001, 1e9)
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types."""
        return dataclasses.asdict(self)


@dataclass
class CompactIndex:
    """The artefact (see the module docstring); rows of the masks follow the map's images."""

    options: dict[str, Any]
    image_ids: np.ndarray
    counts: np.ndarray
    outlier_keep: np.ndarray
    selected_keep: np.ndarray
    centres: np.ndarray
    entropy: np.ndarray
    category_counts: np.ndarray
    kept: np.ndarray
    codewords: np.ndarray
    codeword_places: np.ndarray
    refs_indptr: np.ndarray
    refs_indices: np.ndarray
    refs_data: np.ndarray

    @property
    def place_names(self) -> list[str]:
        """The places the codewords are numbered by."""
        return list(self.options["places"])

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Every array by its field name."""
        return {
            f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "options"
        }

    @classmethod
    def from_arrays(cls, options: dict[str, Any], arrays: dict[str, np.ndarray]) -> CompactIndex:
        """The artefact stored by :meth:`to_arrays`."""
        names = [f.name for f in dataclasses.fields(cls) if f.name != "options"]
        return cls(options, **{name: arrays[name] for name in names})


@dataclass(frozen=True)
class SelectionModel:
    """Feature categories learnt on training keypoints, and which of them are kept."""

    centres: np.ndarray
    entropy: np.ndarray
    counts: np.ndarray
    quantizer: Quantizer

    def keep_mask(self, descriptors: np.ndarray, keep_fraction: float) -> np.ndarray:
        """Which of these keypoints fall in kept categories."""
        kept = select_categories(self.entropy, self.counts, keep_fraction)
        return kept[self.quantizer.assign(descriptors)]


def training_rows(place_of_image: np.ndarray, image_of_row: np.ndarray, share: float) -> np.ndarray:
    """Rows of the first ``share`` of each place's images (images in sequence order)."""
    chosen = np.zeros(len(place_of_image), dtype=bool)
    for place in np.unique(place_of_image):
        members = np.flatnonzero(place_of_image == place)
        chosen[members[: max(1, math.ceil(share * len(members)))]] = True
    return chosen[image_of_row]


def learn_selection(
    descriptors: np.ndarray, places: np.ndarray, n_places: int, n_categories: int, seed: int = 0
) -> SelectionModel:
    """Ψ categories by k-means over training keypoints and their entropies over places."""
    centres = train_vocabulary(descriptors, n_categories, seed=seed)
    quantizer = Quantizer(centres)
    entropy, counts = category_entropy(
        quantizer.assign(descriptors), places, len(centres), n_places
    )
    return SelectionModel(centres, entropy, counts, quantizer)


class CompactIndexer:
    """Outlier removal, entropy selection and codebooks over the map's own places."""

    key = KEY
    options = CompactIndexOptions()
    artefact: ClassVar[type] = CompactIndex

    def per_image(self, options: CompactIndexOptions) -> dict[str, Callable[[np.ndarray], Any]]:
        """Nothing beyond the SIFT features."""
        return {}

    def places(
        self, dataset: Dataset, extras: list[dict[str, Any]], options: CompactIndexOptions
    ) -> PlaceLabels | None:
        """The map's own places are the classes."""
        return None

    def build(
        self,
        source: IndexInput,
        options: CompactIndexOptions,
        progress: ProgressCallback | None = None,
    ) -> CompactIndex:
        """Masks, categories and codebook of the map's images."""
        rows = MapRows.of(
            [i.place for i in source.images],
            [source.features(i.id).descriptors for i in source.images],
        )
        outlier_keep = remove_outliers(rows, options, progress)
        model = learn_selection(
            *rows.training(outlier_keep, options.train_share),
            len(rows.names),
            options.n_categories,
            options.seed,
        )
        return compact_index(rows, [i.id for i in source.images], outlier_keep, model, options)


@dataclass(frozen=True)
class MapRows:
    """All map keypoints as rows, with the image and place each belongs to."""

    names: list[str]  # places, in first-seen order
    place_of_image: np.ndarray
    counts: np.ndarray  # keypoints per image
    image_of_row: np.ndarray
    place_of_row: np.ndarray
    descriptors: np.ndarray  # float32

    @classmethod
    def of(cls, places: list[str], descriptors: list[np.ndarray]) -> MapRows:
        """Rows of images given their places and descriptors (in image order)."""
        names = sorted(set(places), key=places.index)
        place_of_image = np.array([names.index(p) for p in places])
        counts = np.array([len(d) for d in descriptors])
        image_of_row = np.repeat(np.arange(len(descriptors)), counts)
        return cls(
            names,
            place_of_image,
            counts,
            image_of_row,
            place_of_image[image_of_row],
            np.concatenate(descriptors).astype(np.float32),
        )

    def training(self, keep: np.ndarray, share: float) -> tuple[np.ndarray, np.ndarray]:
        """Descriptors and places of the kept rows of each place's first ``share`` images."""
        chosen = keep & training_rows(self.place_of_image, self.image_of_row, share)
        return self.descriptors[chosen], self.place_of_row[chosen]


def remove_outliers(
    rows: MapRows, options: CompactIndexOptions, progress: Callable[[int, int], None] | None = None
) -> np.ndarray:
    """Keep-mask over all rows: k-means outlier removal place by place."""
    keep = np.zeros(len(rows.descriptors), dtype=bool)
    for p in range(len(rows.names)):
        members = np.flatnonzero(rows.place_of_row == p)
        n_images = int((rows.place_of_image == p).sum())
        keep[members] = outlier_mask(
            rows.descriptors[members], n_images, options.small_cluster, options.seed
        )
        if progress is not None:
            progress(p + 1, len(rows.names))
    return keep


def compact_index(
    rows: MapRows,
    image_ids: list[int],
    outlier_keep: np.ndarray,
    model: SelectionModel,
    options: CompactIndexOptions,
) -> CompactIndex:
    """The artefact for a selection model and keep fraction (codebook included)."""
    selected_keep = outlier_keep & model.keep_mask(rows.descriptors, options.keep_fraction)
    parts = []
    for p in range(len(rows.names)):
        members = np.flatnonzero((rows.place_of_row == p) & selected_keep)
        if len(members) == 0:  # every keypoint of the place was dropped: keep its codewords
            members = np.flatnonzero((rows.place_of_row == p) & outlier_keep)
        parts.append(
            place_codebook(
                rows.descriptors[members],
                rows.image_of_row[members],
                len(image_ids),
                options.features_per_codeword,
                options.seed,
            )
        )
    codebook = stack_codebooks(parts)
    refs = codebook.references.tocsr()
    return CompactIndex(
        options=options.to_dict() | {"places": rows.names},
        image_ids=np.asarray(image_ids, np.int64),
        counts=rows.counts.astype(np.int64),
        outlier_keep=outlier_keep.astype(np.uint8),
        selected_keep=selected_keep.astype(np.uint8),
        centres=model.centres,
        entropy=model.entropy.astype(np.float32),
        category_counts=model.counts,
        kept=select_categories(model.entropy, model.counts, options.keep_fraction).astype(np.uint8),
        codewords=codebook.codewords,
        codeword_places=codebook.places.astype(np.int64),
        refs_indptr=refs.indptr.astype(np.int64),
        refs_indices=refs.indices.astype(np.int64),
        refs_data=refs.data.astype(np.float32),
    )
