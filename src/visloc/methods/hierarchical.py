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
from dataclasses import dataclass

import numpy as np

from visloc.config import SegmentOptions
from visloc.errors import IncompatibleMapError
from visloc.features.colour import dissimilarities, segment_signature
from visloc.features.sift import descriptors_for_matching
from visloc.index.vocabulary import Quantizer, WeightedIndex
from visloc.mapping.hierarchical import (
    GLOBAL,
    METHOD,
    SIGNATURES,
    index_from_arrays,
    place_artefact,
)
from visloc.methods.base import FeatureLocalizer, elapsed_ms
from visloc.store import MapData
from visloc.types import Camera, Candidate, Localization


@dataclass
class _PlaceIndex:
    quantizer: Quantizer
    index: WeightedIndex


class HierarchicalLocalizer(FeatureLocalizer):
    """Place by colour signature, then image by cosine similarity of weighted visual words."""

    def prepare(self, map_data: MapData) -> None:
        """Load signatures and vocabularies from the map's hierarchical artefacts."""
        stored = map_data.artefacts.get((METHOD, SIGNATURES))
        if stored is None:
            raise IncompatibleMapError(
                f"map {map_data.info.name!r} has no hierarchical index: build it with "
                "'visloc map build ... --method hierarchical'"
            )
        self.use_map_settings(map_data)
        options, arrays = stored
        self.segment_options = SegmentOptions(**options["segments"])
        self._place_name_by_id = {p.id: p.name for p in map_data.places}
        place_of_image = {i.id: map_data.place_name(i.place_id) for i in map_data.images}
        self._images = {i.id: i for i in map_data.images}
        weighting = self.config.retrieval.weighting
        names = [place_of_image[int(i)] for i in arrays["image_ids"]]
        self.place_names = sorted(set(names), key=names.index)
        number = {name: k for k, name in enumerate(self.place_names)}
        segment_place = np.repeat([number[n] for n in names], arrays["counts"])
        # Segments grouped by Place, so each Place's columns are one contiguous block.
        order = np.argsort(segment_place, kind="stable")
        self._place_histograms = arrays["histograms"][order]
        counts = np.bincount(segment_place, minlength=len(self.place_names))
        self._place_starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        self._indexes: dict[str, _PlaceIndex] = {}
        wanted = self.place_names if self.config.retrieval.place_stage else []
        for key in [place_artefact(p) for p in wanted] + [GLOBAL]:
            found = map_data.artefacts.get((METHOD, key))
            if found is None:
                raise IncompatibleMapError(f"map {map_data.info.name!r} lacks artefact {key!r}")
            vocab_options, vocab_arrays = found
            self._rootsift = bool(vocab_options.get("rootsift", False))
            index = index_from_arrays(vocab_arrays)
            self._indexes[key] = _PlaceIndex(Quantizer(index.words), index.weighted(weighting))

    def place_ranking(self, histograms: np.ndarray) -> np.ndarray:
        """Set-to-set dissimilarity of the query's segments to each Place (lower is closer)."""
        d = dissimilarities(histograms, self._place_histograms)  # (S_q, all place segments)
        best = np.minimum.reduceat(d, self._place_starts, axis=1)  # (S_q, n_places)
        return best.mean(axis=0)

    def locate(self, rgb: np.ndarray, camera: Camera | None = None) -> Localization:
        """Segment and describe the query, choose Places, rank their images by cosine."""
        retrieval, decision = self.config.retrieval, self.config.decision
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
            keys = [place_artefact(self.place_names[k]) for k in chosen]
            details["places"] = [
                {"place": self.place_names[k], "dissimilarity": float(ranking[k])} for k in chosen
            ]
        else:
            keys = [GLOBAL]
        timings["place_ms"] = elapsed_ms(started)
        started = time.perf_counter()
        descriptors = descriptors_for_matching(features.descriptors, self._rootsift)
        ids, sims = [], []
        for key in keys:
            entry = self._indexes[key]
            sims.append(entry.index.cosine(entry.quantizer.assign(descriptors)))
            ids.append(entry.index.image_ids)
        image_ids, similarity = np.concatenate(ids), np.concatenate(sims)
        order = np.argsort(-similarity, kind="stable")[: decision.top_k]
        candidates = [
            Candidate(
                score=float(similarity[k]),
                image_id=int(image_ids[k]),
                image=self._images[int(image_ids[k])].name,
                place=self._place_of(int(image_ids[k])),
            )
            for k in order
        ]
        timings["retrieval_ms"] = elapsed_ms(started)
        best = candidates[0]
        return self.answer(
            features,
            candidates,
            pose=self._images[best.image_id].pose,
            uncertain_reason=(
                f"insufficient information: best similarity {best.score:.3f} is below "
                f"{decision.uncertain_below:g}"
            ),
            timings=timings,
            details=details,
        )

    def _place_of(self, image_id: int) -> str:
        return self._place_name_by_id[self._images[image_id].place_id]
