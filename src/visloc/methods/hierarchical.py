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

from visloc.config import MethodConfig, SegmentOptions
from visloc.errors import IncompatibleMapError
from visloc.features import extract_features
from visloc.features.colour import dissimilarities, segment_signature
from visloc.features.sift import descriptors_for_matching
from visloc.index.vocabulary import Quantizer, WeightedIndex
from visloc.mapping.build import FeatureSettings
from visloc.mapping.hierarchical import (
    GLOBAL,
    METHOD,
    SIGNATURES,
    index_from_arrays,
    place_artefact,
)
from visloc.store import MapData
from visloc.types import Camera, Candidate, Localization


@dataclass
class _PlaceIndex:
    quantizer: Quantizer
    index: WeightedIndex


class HierarchicalLocalizer:
    """Place by colour signature, then image by cosine similarity of weighted visual words."""

    def __init__(self, config: MethodConfig) -> None:
        self.config = config
        self.settings: FeatureSettings | None = None

    def prepare(self, map_data: MapData) -> None:
        """Load signatures and vocabularies from the map's hierarchical artefacts."""
        stored = map_data.artefacts.get((METHOD, SIGNATURES))
        if stored is None:
            raise IncompatibleMapError(
                f"map {map_data.info.name!r} has no hierarchical index: build it with "
                "'visloc map build ... --method hierarchical'"
            )
        self.settings = FeatureSettings.from_dict(map_data.info.feature_options)
        options, arrays = stored
        self.segment_options = SegmentOptions(**options["segments"])
        self._place_name_by_id = {p.id: p.name for p in map_data.places}
        place_of_image = {i.id: map_data.place_name(i.place_id) for i in map_data.images}
        self._images = {i.id: i for i in map_data.images}
        weighting = self.config.retrieval.weighting
        names = [place_of_image[int(i)] for i in arrays["image_ids"]]
        segment_place = np.repeat(names, arrays["counts"])
        self.place_names = sorted(set(names), key=names.index)
        order = np.argsort([self.place_names.index(p) for p in segment_place], kind="stable")
        self._place_histograms = arrays["histograms"][order]
        counts = np.bincount(
            [self.place_names.index(p) for p in segment_place], minlength=len(self.place_names)
        )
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

    def close(self) -> None:
        """Nothing to release."""

    def place_ranking(self, histograms: np.ndarray) -> np.ndarray:
        """Set-to-set dissimilarity of the query's segments to each Place (lower is closer)."""
        d = dissimilarities(histograms, self._place_histograms)  # (S_q, all place segments)
        best = np.minimum.reduceat(d, self._place_starts, axis=1)  # (S_q, n_places)
        return best.mean(axis=0)

    def locate(self, rgb: np.ndarray, camera: Camera | None = None) -> Localization:
        """Segment and describe the query, choose Places, rank their images by cosine."""
        if self.settings is None:
            raise RuntimeError("prepare() the localizer with a map first")
        retrieval, decision = self.config.retrieval, self.config.decision
        started = time.perf_counter()
        features = extract_features(rgb, self.settings.image, self.settings.sift)
        extracted = time.perf_counter()
        if len(features) < self.settings.sift.min_features:
            return Localization(
                status="insufficient_features",
                method=self.config.name,
                n_features=len(features),
                reason=f"{len(features)} features, fewer than {self.settings.sift.min_features}",
                timings={"features_ms": _ms(started, extracted)},
            )
        signature = segment_signature(rgb, self.segment_options)
        segmented = time.perf_counter()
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
        placed = time.perf_counter()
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
        finished = time.perf_counter()
        best = candidates[0]
        confident = best.score >= decision.uncertain_below
        pose = self._images[best.image_id].pose
        return Localization(
            status="localized" if confident else "uncertain",
            method=self.config.name,
            n_features=len(features),
            place=best.place,
            image=best.image,
            image_id=best.image_id,
            score=best.score,
            candidates=candidates,
            position=None if pose is None else [float(v) for v in pose[:3, 3]],
            reason=None
            if confident
            else (
                f"insufficient information: best similarity {best.score:.3f} is below "
                f"{decision.uncertain_below:g}"
            ),
            timings={
                "features_ms": _ms(started, extracted),
                "segments_ms": _ms(extracted, segmented),
                "place_ms": _ms(segmented, placed),
                "retrieval_ms": _ms(placed, finished),
            },
            details=details,
        )

    def _place_of(self, image_id: int) -> str:
        return self._place_name_by_id[self._images[image_id].place_id]


def _ms(start: float, end: float) -> float:
    return round((end - start) * 1000.0, 3)
