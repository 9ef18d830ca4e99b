"""Place adjacency from what the images show and when they were taken, for maps whose layout
gives no edges (a folder per place, a CSV): the default's rule that neighbouring places do not
compete, a tracker's moves and the "right or adjacent" score all need them.

- **Order of capture** (on): where image names carry a recording and a frame number
  (``clip_c030_frame_000006``, ``0000123``), consecutive frames of one recording that lie in
  different places join them (the camera walked from one to the other).
- **Visual overlap** (``overlap.visual``, off): each image is verified (mutual matches and a
  two-view model, as a query is) with its most similar image, by the retrieval index's tf-idf
  vectors, in each of the few other places it is most similar to; it votes for the one place
  it clearly overlaps (at least the decision's chance floor of inliers and its place ratio
  over the next), and places with ``min_pairs`` votes are neighbours. It finds a corridor's
  segments exactly, but no threshold tells an overlap from a design repeated on every floor
  (ie-tower's floors verify 100+ inliers between each other, more than the corridor's real
  neighbours), so it is a choice for buildings that do not repeat.

The cost is bounded whatever the map: at most ``places_per_image`` pairs per image and
``max_pairs`` in all are verified; the similarities are computed a block of rows at a time.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from visloc.config import bounded
from visloc.engine import LocalExecutor
from visloc.features.registry import LocalFeature, local_feature
from visloc.geometry.places import trajectory_edges
from visloc.index.inverted_file import InvertedFile
from visloc.matching.verify import verified_feature_matches
from visloc.methods.indexing import IndexInput
from visloc.types import Features

#: Rows of the similarity matrix computed at once (a block x images float32 array).
SIMILARITY_BLOCK = 256
#: A trailing frame number of a name (the recording is the name without it).
FRAME_NUMBER = re.compile(r"\d+(?=\D*$)")


@dataclass(frozen=True)
class OverlapOptions:
    """How a build finds neighbouring places (``--set overlap.field=value``)."""

    #: ``auto``: where the layout and place policy give no edges; ``on``: beside theirs too;
    #: ``off``: never.
    edges: Literal["auto", "on", "off"] = "auto"
    #: Also by visual overlap (off by default: on a building whose floors repeat one design,
    #: ie-tower a folder per level, it joined 68 pairs of look-alike floors, and the vote,
    #: whose neighbours do not compete, fell from 0.901 to 0.266 top-1; docs/results.md §14).
    visual: bool = False
    #: Each image is verified with its most similar image in each of the ``places_per_image``
    #: other places it is most similar to...
    places_per_image: int = bounded(3, 2, 20)
    #: ...at most ``max_pairs`` image pairs in all (the build's cost bound).
    max_pairs: int = bounded(30_000, 1, 10_000_000)
    #: An image votes for the other place it overlaps when its pair there has at least
    #: ``min_inliers`` (the decision's chance floor) and ``place_ratio`` times the next
    #: place's (the decision's own ratio); neighbours have ``min_pairs`` votes.
    min_inliers: int = bounded(12, 1, 100_000)
    place_ratio: float = bounded(2.0, 1.0, 1000.0)
    min_pairs: int = bounded(2, 1, 1000)
    #: Also join the places consecutive frames of one recording pass between.
    capture_order: bool = True


@dataclass(frozen=True)
class PlaceEdges:
    """Edges between places (by their number) with their weights, and how they were found."""

    edges: list[tuple[int, int, float]]
    #: The pairs of places (a < b) the visual overlap joined (the others: capture order).
    by_overlap: frozenset[tuple[int, int]]
    pairs_verified: int

    def counts(self, edges: list[tuple[int, int, float]]) -> dict[str, int]:
        """How some of these edges were found (overlap, else capture order)."""
        overlap = sum((a, b) in self.by_overlap for a, b, _ in edges)
        return {
            "overlap": overlap,
            "capture_order": len(edges) - overlap,
            "pairs_verified": self.pairs_verified,
        }


def index_edges(
    inverted: InvertedFile, source: IndexInput, places: list[str], options: OverlapOptions
) -> PlaceEdges:
    """:func:`place_edges` over an index's images (``places``: the map's place names, whose
    positions number the edges' places)."""
    number = {place: k for k, place in enumerate(places)}
    return place_edges(
        inverted,
        {i.id: number[i.place] for i in source.images},
        {i.id: i.name for i in source.images},
        source.features,
        local_feature(source.settings.extractor),
        options,
    )


def wants_edges(options: OverlapOptions, has_edges: bool) -> bool:
    """Whether a map's edges are found by overlap and capture order (the ``edges`` choice)."""
    return options.edges == "on" or (options.edges == "auto" and not has_edges)


def recording_key(name: str) -> tuple[str, int] | None:
    """A name's recording (the name with its trailing frame number as ``#``) and that frame
    number; None where the file name carries no number."""
    stem = Path(name).name
    found = list(FRAME_NUMBER.finditer(stem))
    if not found:
        return None
    last = found[-1]
    return stem[: last.start()] + "#" + stem[last.end() :], int(last.group())


def capture_order_edges(names: list[str], labels: np.ndarray) -> list[tuple[int, int, int]]:
    """(a, b, count) for the places consecutive frames of one recording pass between
    (frames in the order of their numbers; names without one, and recordings whose numbers
    repeat, as where every folder numbers its own images from 1, take no part)."""
    keyed = [(recording_key(n), k) for k, n in enumerate(names)]
    frames = sorted((key, k) for key, k in keyed if key is not None)
    steps: list[tuple[int, int, int]] = []
    for _, grouped in itertools.groupby(frames, key=lambda item: item[0][0]):
        run = list(grouped)
        numbers = [key[1] for key, _ in run]
        if len(set(numbers)) < len(numbers):
            continue  # each place numbers its own images: no order across them
        steps += trajectory_edges(np.asarray(labels)[[k for _, k in run]])
    counts: dict[tuple[int, int], int] = {}
    for a, b, n in steps:
        counts[(a, b)] = counts.get((a, b), 0) + n
    return [(a, b, n) for (a, b), n in sorted(counts.items())]


def candidate_pairs(
    inverted: InvertedFile, row_place: np.ndarray, places: int
) -> tuple[np.ndarray, np.ndarray]:
    """For each row of the index, its most similar image in each of the ``places`` other
    places it is most similar to: (R, places) rows of those images and their similarity (-1
    where there are fewer other places)."""
    vectors = inverted.unit_vectors()
    n = vectors.shape[0]
    by_place = np.argsort(row_place, kind="stable")
    present, starts = np.unique(row_place[by_place], return_index=True)
    k = max(0, min(places, len(present) - 1))
    chosen = np.full((n, k), -1, np.int64)
    similarity = np.full((n, k), -1.0, np.float32)
    if k == 0:
        return chosen, similarity
    for start in range(0, n, SIMILARITY_BLOCK):
        rows = np.arange(start, min(start + SIMILARITY_BLOCK, n))
        block = (vectors[rows] @ vectors.T).toarray().astype(np.float32)
        block[row_place[rows][:, None] == row_place[None, :]] = -1.0
        # Each place's best image for each row: the place's maximum, then its first column.
        per_place = np.maximum.reduceat(block[:, by_place], starts, axis=1)
        top = np.argsort(-per_place, axis=1, kind="stable")[:, :k]
        best = np.take_along_axis(per_place, top, axis=1)
        for j in range(k):  # k is a handful: each pass is one vectorised (rows, images) test
            place = present[top[:, j : j + 1]]
            hit = (row_place[None, :] == place) & (block >= best[:, j : j + 1])
            chosen[rows, j] = np.where(best[:, j] > 0, np.argmax(hit, axis=1), -1)
        similarity[rows] = np.where(best > 0, best, -1.0)
    return chosen, similarity


def pair_inliers(
    pairs: list[tuple[int, int]],
    features: Callable[[int], Features],
    feature: LocalFeature,
    ratio_squared: float,
    workers: int = 0,
) -> np.ndarray:
    """Verified inliers of each image pair (map image ids), on local threads."""

    def one(pair: tuple[int, int]) -> int:
        _, _, inliers = verified_feature_matches(
            features(pair[0]), features(pair[1]), feature, ratio_squared
        )
        return int(inliers.sum())

    with LocalExecutor(workers) as executor:
        return np.array(list(executor.map(one, pairs)), np.int64)


def overlap_votes(
    row_place: np.ndarray, chosen: np.ndarray, inliers: np.ndarray, options: OverlapOptions
) -> dict[tuple[int, int], int]:
    """Each image's vote for the pair of its place and the one other place it clearly
    overlaps: the candidate with most inliers, at least ``min_inliers`` and ``place_ratio``
    times the next candidate place's (a look-alike, the same design on every floor, matches
    several places about as well and votes for none)."""
    order = np.argsort(-inliers, axis=1, kind="stable")
    ranked = np.take_along_axis(inliers, order, axis=1)
    best = ranked[:, 0]
    second = ranked[:, 1] if ranked.shape[1] > 1 else np.zeros(len(ranked), np.int64)
    clear = (best >= options.min_inliers) & (second * options.place_ratio <= best)
    rows = np.flatnonzero(clear)
    other = row_place[chosen[rows, order[rows, 0]]]
    pairs = np.sort(np.stack([row_place[rows], other], axis=1), axis=1)
    votes: dict[tuple[int, int], int] = {}
    for a, b in pairs.tolist():
        votes[(a, b)] = votes.get((a, b), 0) + 1
    return votes


def visual_edges(
    inverted: InvertedFile,
    place_of: Mapping[int, int],
    features: Callable[[int], Features],
    feature: LocalFeature,
    options: OverlapOptions,
    ratio_squared: float,
) -> tuple[dict[tuple[int, int], float], int]:
    """The pairs of places (a < b) visual overlap joins, with their votes, and how many image
    pairs were verified (the module docstring)."""
    ids = inverted.image_ids
    row_place = np.array([place_of[int(i)] for i in ids], np.int64)
    chosen, _ = candidate_pairs(inverted, row_place, options.places_per_image)
    # The cost bound: the first images' candidates only (their candidates may be any image).
    chosen = chosen[: options.max_pairs // max(chosen.shape[1], 1)]
    # Each candidate pair once (a, b and b, a are one pair), verified once.
    rows = np.broadcast_to(np.arange(len(chosen))[:, None], chosen.shape)
    real = chosen >= 0
    pairs = np.sort(np.stack([rows[real], chosen[real]], axis=1), axis=1)
    unique, which = np.unique(pairs, axis=0, return_inverse=True)
    verified = pair_inliers(
        [(int(ids[a]), int(ids[b])) for a, b in unique], features, feature, ratio_squared
    )
    inliers = np.zeros(chosen.shape, np.int64)
    inliers[real] = verified[which.ravel()]
    votes = overlap_votes(row_place, chosen, inliers, options)
    return {pair: float(n) for pair, n in votes.items() if n >= options.min_pairs}, len(unique)


def place_edges(
    inverted: InvertedFile,
    place_of: Mapping[int, int],
    names: Mapping[int, str],
    features: Callable[[int], Features],
    feature: LocalFeature,
    options: OverlapOptions,
    ratio_squared: float = 0.64,
) -> PlaceEdges:
    """The places' edges (the module docstring): by visual overlap over the index's images
    (``place_of``: image id -> place number) and by the order of capture of their ``names``."""
    weights, verified = (
        visual_edges(inverted, place_of, features, feature, options, ratio_squared)
        if options.visual
        else ({}, 0)
    )
    by_overlap = frozenset(weights)
    if options.capture_order:
        ordered = list(names)
        labels = np.array([place_of[i] for i in ordered], np.int64)
        for a, b, n in capture_order_edges([names[i] for i in ordered], labels):
            weights[(a, b)] = weights.get((a, b), 0.0) + float(n)
    edges = [(a, b, w) for (a, b), w in sorted(weights.items())]
    return PlaceEdges(edges, by_overlap, verified)
