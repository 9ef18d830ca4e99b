"""The hierarchical map (Tseng et al.): colour segments pick the Place, then an inverted index
of that Place's visual words picks the image (and so the position).

Place choice (Algorithm 2): the set-to-set dissimilarity between the query's segments Q and a
Place's segments P is ``mean over q in Q of min over p in P of dissimilarity(q, p)`` — each
query segment finds its best counterpart anywhere in the Place. The ``places_considered`` most
similar Places are searched (the paper: 1). With the Place stage off one global vocabulary
ranks every map image.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from visloc.config import bounded
from visloc.errors import IncompatibleMapError
from visloc.features.colour import dissimilarities, segment_signature
from visloc.features.sift import descriptors_for_matching
from visloc.index.vocabulary import Quantizer, WeightedIndex
from visloc.methods.base import FeatureLocalizer, StructureGuardOptions, elapsed_ms
from visloc.methods.hierarchical.index import KEY, HierarchicalIndex
from visloc.methods.indexing import stored_artefact
from visloc.store import MapData
from visloc.types import Camera, Candidate, Localization


@dataclass(frozen=True)
class RetrievalOptions:
    """Image retrieval by visual words."""

    #: "paper": u_k = log(N_i / N_k) (Tseng et al.); "idf": log(n_images / N_k).
    weighting: Literal["paper", "idf"] = "paper"
    #: Search the images of this many most similar Places (the paper: 1).
    places_considered: int = bounded(1, 1, 100_000)
    #: Off: skip the colour-signature Place stage and rank all images with one vocabulary.
    place_stage: bool = True


@dataclass(frozen=True)
class ThresholdDecision:
    """'uncertain' below a score; the top k candidates reported."""

    uncertain_below: float = bounded(0.1, 0.0, 1e9)
    top_k: int = bounded(5, 1, 1000)


@dataclass(frozen=True)
class HierarchicalOptions:
    """Options of the hierarchical method."""

    retrieval: RetrievalOptions = field(default_factory=RetrievalOptions)
    decision: ThresholdDecision = field(default_factory=ThresholdDecision)
    guard: StructureGuardOptions = field(default_factory=StructureGuardOptions)


@dataclass
class _PlaceIndex:
    quantizer: Quantizer
    index: WeightedIndex


class HierarchicalLocalizer(FeatureLocalizer):
    """Place by colour signature, then image by cosine similarity of weighted visual words."""

    options: HierarchicalOptions

    def prepare(self, map_data: MapData) -> None:
        """Load signatures and vocabularies from the map's hierarchical index."""
        self.use_map_settings(map_data)  # first: a map of other features is refused as such
        artefact = stored_artefact(map_data, KEY, HierarchicalIndex, self.name)
        self.segment_options = artefact.segment_options
        self._rootsift = bool(artefact.options.get("rootsift", False))
        self._images = {i.id: i for i in map_data.images}
        self._place_of_image = {i.id: map_data.place_name(i.place_id) for i in map_data.images}
        missing = set(artefact.image_ids.tolist()) - set(self._images)
        if missing:
            raise IncompatibleMapError(
                f"map {map_data.info.name!r}: its hierarchical index names {len(missing)} images "
                "the map no longer has: run 'visloc map index --replace'"
            )
        self.place_names = artefact.place_names
        segment_place = np.repeat(artefact.image_place, artefact.segment_counts)
        # Segments grouped by Place, so each Place's columns are one contiguous block.
        order = np.argsort(segment_place, kind="stable")
        self._place_histograms = artefact.histograms[order]
        counts = np.bincount(segment_place, minlength=len(self.place_names))
        self._place_starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        weighting = self.options.retrieval.weighting
        chosen = artefact.places if self.options.retrieval.place_stage else []
        self._place_indexes = [
            _PlaceIndex(Quantizer(index.words), index.weighted(weighting)) for index in chosen
        ]
        index = artefact.global_index
        self._global = _PlaceIndex(Quantizer(index.words), index.weighted(weighting))

    def place_ranking(self, histograms: np.ndarray) -> np.ndarray:
        """Set-to-set dissimilarity of the query's segments to each Place (lower is closer)."""
        d = dissimilarities(histograms, self._place_histograms)  # (S_q, all place segments)
        best = np.minimum.reduceat(d, self._place_starts, axis=1)  # (S_q, n_places)
        return best.mean(axis=0)

    def locate(self, rgb: np.ndarray, camera: Camera | None = None) -> Localization:
        """Segment and describe the query, choose Places, rank their images by cosine."""
        retrieval, decision = self.options.retrieval, self.options.decision
        features, timings = self.extract(rgb)
        too_few = self.too_few_features(features, timings)
        if too_few is not None:
            return too_few
        started = time.perf_counter()
        signature = segment_signature(rgb, self.segment_options)
        timings["segments_ms"] = elapsed_ms(started)
        started = time.perf_counter()
        details: dict[str, object] = {}
        if retrieval.place_stage:
            ranking = self.place_ranking(signature.histograms)
            chosen = np.argsort(ranking, kind="stable")[: retrieval.places_considered]
            searched = [self._place_indexes[k] for k in chosen]
            details["places"] = [
                {"place": self.place_names[k], "dissimilarity": float(ranking[k])} for k in chosen
            ]
        else:
            searched = [self._global]
        timings["place_ms"] = elapsed_ms(started)
        started = time.perf_counter()
        descriptors = descriptors_for_matching(features.descriptors, self._rootsift)
        ids, sims = [], []
        for entry in searched:
            sims.append(entry.index.cosine(entry.quantizer.assign(descriptors)))
            ids.append(entry.index.image_ids)
        image_ids, similarity = np.concatenate(ids), np.concatenate(sims)
        order = np.argsort(-similarity, kind="stable")[: decision.top_k]
        candidates = [
            Candidate(
                image_id=int(image_ids[k]),
                image=self._images[int(image_ids[k])].name,
                place=self._place_of_image[int(image_ids[k])],
                score=float(similarity[k]),
            )
            for k in order
        ]
        timings["retrieval_ms"] = elapsed_ms(started)
        best = candidates[0]
        return self.answer(
            features,
            candidates,
            view_pose=self._images[best.image_id].pose,
            uncertain_reason=(
                f"insufficient information: best similarity {best.score:.3f} is below "
                f"{decision.uncertain_below:g}"
            ),
            timings=timings,
            details=details,
        )
