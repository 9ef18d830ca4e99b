"""The compact topological map (COLD study): query keypoints vote for the places of their
cosine matches among the map's selected keypoints, or among its codewords.

A match counts when its similarity passes the threshold (60 % for keypoints, 50 % for
codewords, read as angles: visloc.matching.cosine). Each matching query keypoint gives one vote
to its match's place; the place with most votes wins. For retrieval the same votes rank the
map's images: a keypoint match votes for its image, a codeword match shares its vote among the
images its members came from.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy import sparse

from visloc.config import bounded
from visloc.matching.cosine import CosineIndex, similarity_to_cosine
from visloc.methods.base import FeatureLocalizer, StructureGuardOptions
from visloc.methods.compact.index import KEY, CompactIndex
from visloc.methods.hierarchical.localizer import ThresholdDecision
from visloc.methods.indexing import stored_artefact
from visloc.store import MapData
from visloc.types import Camera, Candidate, Features, Localization


@dataclass(frozen=True)
class CompactOptions:
    """Matching and voting of the compact topological map."""

    #: Map features matched: "plain" (all), "outliers" (after outlier removal), "selected".
    stage: Literal["plain", "outliers", "selected"] = "selected"
    #: Match codewords instead of keypoints.
    codebook: bool = False
    #: Similarities as the paper states them (see visloc.matching.cosine for the cosine).
    keypoint_similarity: float = bounded(0.6, 0.0, 1.0)
    codeword_similarity: float = bounded(0.5, 0.0, 1.0)


@dataclass(frozen=True)
class CompactMethodOptions:
    """Options of the compact topological method."""

    compact: CompactOptions = field(default_factory=CompactOptions)
    decision: ThresholdDecision = field(default_factory=lambda: ThresholdDecision(8.0))
    guard: StructureGuardOptions = field(default_factory=StructureGuardOptions)


@dataclass(frozen=True)
class Votes:
    """One query's votes: per place (map place order) and per map image (map image order)."""

    places: np.ndarray
    images: np.ndarray
    matched: int
    match_ms: float


class CompactLocalizer(FeatureLocalizer):
    """Vote places by cosine matches to the compact map's keypoints or codewords."""

    options: CompactMethodOptions

    def prepare(self, map_data: MapData) -> None:
        """Index the chosen map features (plain, outlier-free, selected) or the codewords."""
        self.use_map_settings(map_data)  # first: a map of other features is refused as such
        options = self.options.compact
        artefact = None
        if options.stage != "plain" or options.codebook:
            artefact = stored_artefact(map_data, KEY, CompactIndex, self.name)
        self.place_names = [p.name for p in map_data.places]
        place_index = {p.id: k for k, p in enumerate(map_data.places)}
        self.images = map_data.images
        self._image_place = np.array([place_index[i.place_id] for i in self.images])
        position = {i.id: k for k, i in enumerate(self.images)}
        if options.codebook:
            assert artefact is not None
            remap = np.array([self.place_names.index(n) for n in artefact.place_names])
            columns = np.array([position[int(i)] for i in artefact.image_ids])
            refs = sparse.csr_matrix(
                (artefact.refs_data, artefact.refs_indices, artefact.refs_indptr),
                shape=(len(artefact.codewords), len(artefact.image_ids)),
            )
            # Each codeword's vote is shared among its images by member count.
            shares = sparse.diags(1.0 / np.maximum(np.asarray(refs.sum(axis=1)).ravel(), 1.0))
            self._row_images = (shares @ refs).tocsr()[:, np.argsort(columns)]
            self._row_place = remap[artefact.codeword_places]
            self._index = CosineIndex(artefact.codewords)
            self._threshold = similarity_to_cosine(options.codeword_similarity)
            self.n_map_features = len(artefact.codewords)
            return
        descriptors = [map_data.features[i.id].descriptors for i in self.images]
        row_image = np.repeat(np.arange(len(self.images)), [len(d) for d in descriptors])
        keep = np.ones(len(row_image), dtype=bool)
        if artefact is not None:
            flags = artefact.outlier_keep if options.stage == "outliers" else artefact.selected_keep
            per_image = dict(
                zip(
                    artefact.image_ids.tolist(),
                    np.split(flags > 0, np.cumsum(artefact.counts)[:-1]),
                    strict=True,
                )
            )
            keep = np.concatenate([per_image[i.id] for i in self.images])
        stacked = np.concatenate(descriptors)[keep]
        self._row_image = row_image[keep]
        self._row_images = None
        self._row_place = self._image_place[self._row_image]
        self._index = CosineIndex(stacked.astype(np.float32))
        self._threshold = similarity_to_cosine(options.keypoint_similarity)
        self.n_map_features = len(stacked)

    def vote(self, features: Features) -> Votes:
        """Place and image votes of a query's features."""
        started = time.perf_counter()
        cosine, rows = self._index.best(features.descriptors.astype(np.float32))
        rows = rows[cosine >= self._threshold]
        places = np.bincount(self._row_place[rows], minlength=len(self.place_names))
        if self._row_images is None:
            images = np.bincount(self._row_image[rows], minlength=len(self.images))
        else:
            images = np.asarray(self._row_images[rows].sum(axis=0)).ravel()
        return Votes(
            places.astype(np.float64),
            images.astype(np.float64),
            len(rows),
            (time.perf_counter() - started) * 1000.0,
        )

    def locate(self, rgb: np.ndarray, camera: Camera | None = None) -> Localization:
        """Extract the query's features and vote."""
        features, timings = self.extract(rgb)
        too_few = self.too_few_features(features, timings)
        if too_few is not None:
            return too_few
        votes = self.vote(features)
        timings["matching_ms"] = round(votes.match_ms, 3)
        winner = int(np.argmax(votes.places))
        # Images of the winning place first (by votes), then the rest.
        order = np.lexsort((-votes.images, self._image_place != winner))
        candidates = [
            Candidate(
                image_id=self.images[k].id,
                image=self.images[k].name,
                place=self.place_names[self._image_place[k]],
                score=float(votes.images[k]),
            )
            for k in order[: self.options.decision.top_k]
        ]
        score = float(votes.places[winner])
        return self.answer(
            features,
            candidates,
            view_pose=self.images[order[0]].pose,
            score=score,
            place=self.place_names[winner],
            uncertain_reason=(
                f"{score:g} votes, fewer than {self.options.decision.uncertain_below:g}"
            ),
            timings=timings,
            details={
                "votes": {self.place_names[k]: int(v) for k, v in enumerate(votes.places) if v > 0},
                "matched_keypoints": votes.matched,
            },
        )
