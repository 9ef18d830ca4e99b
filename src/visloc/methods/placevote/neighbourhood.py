"""How far a place's neighbourhood reaches in the map's graph (``voting.hops = -1``): chosen
from how alike the map's images look by their distance in the graph, once per map when the
localizer is prepared."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from visloc.matching.places import place_distances, reach_steps

#: The most hops ``voting.hops = -1`` picks.
MAX_AUTO_HOPS = 5
#: Image pairs compared at each distance (and far apart) to pick it: a fixed sample, so the
#: choice costs the same on any map.
HOP_SAMPLES = 500


def auto_hops(
    row_place: np.ndarray,
    edges: list[tuple[int, int]],
    n_places: int,
    likeness: Likeness | None = None,
    *,
    factor: float = 2.5,
) -> int:
    """The neighbourhood radius for ``voting.hops = -1``; ``row_place[r]`` is the place of
    indexed image r.

    With the map's :class:`Likeness`, the largest h ≤ :data:`MAX_AUTO_HOPS` such that images
    1..h hops apart still look alike (:meth:`Likeness.radius`): a dense corridor's images
    share words for several frames, a sparse loop's only with the next one. At least 1 where
    the map has edges. Without it (too few image pairs far apart to compare with): the
    smallest radius whose neighbourhood holds about 5 images.
    """
    if not edges:
        return 0
    if likeness is not None:
        return likeness.radius(factor)
    sizes = np.bincount(row_place, minlength=n_places)
    covered = 0
    for covered, reach in enumerate(
        itertools.islice(reach_steps(n_places, edges), MAX_AUTO_HOPS), start=1
    ):
        if np.median(reach @ sizes) >= 5:
            return covered
    return covered  # MAX_AUTO_HOPS, or fewer where the reach hit its cap


@dataclass(frozen=True)
class Likeness:
    """How alike a map's images look by their distance in the place graph."""

    #: Median retrieval similarity of image pairs in the same part of the graph further
    #: apart than any distance measured (:data:`MAX_AUTO_HOPS` hops on all but dense graphs)...
    far: float
    #: ...and of pairs exactly 1, 2, ... hops apart.
    by_hops: list[float]

    def radius(self, factor: float) -> int:
        """The most hops h at which images 1..h apart have at least ``factor`` times the far
        pairs' similarity (at least 1)."""
        radius = 1
        for hops, alike in enumerate(self.by_hops, start=1):
            if alike <= 0 or alike < factor * self.far:
                break
            radius = hops
        return radius


def neighbour_likeness(
    row_place: np.ndarray,
    edges: list[tuple[int, int]],
    n_places: int,
    similarity: Callable[[np.ndarray, np.ndarray], np.ndarray],
    *,
    seed: int = 0,
) -> Likeness | None:
    """:class:`Likeness` from :data:`HOP_SAMPLES` random image pairs at each distance and
    as many far apart; None where too few image pairs lie far apart."""
    from scipy import sparse
    from scipy.sparse.csgraph import connected_components

    levels = place_distances(n_places, edges, MAX_AUTO_HOPS)
    if not levels or len(row_place) < 2:
        return None
    rng = np.random.default_rng(seed)
    a, b = np.asarray(edges, np.int64).T
    graph = sparse.coo_matrix((np.ones(len(a)), (a, b)), shape=(n_places, n_places))
    _, component = connected_components(graph, directed=False)
    near = np.concatenate([lo * n_places + hi for lo, hi in levels])
    # Far pairs: a random image of a linked part of the graph and another of the same part
    # (a map can be mostly places without edges, which say nothing about distance).
    row_component = component[row_place]
    linked = np.flatnonzero(np.bincount(component[np.unique(row_place)])[row_component] > 1)
    if len(linked) < 2:
        return None
    by_component = linked[np.argsort(row_component[linked], kind="stable")]
    sizes = np.bincount(row_component[by_component], minlength=component.max() + 1)
    offsets = np.cumsum(sizes) - sizes
    first = by_component[rng.integers(0, len(by_component), 20 * HOP_SAMPLES)]
    part = row_component[first]
    second = by_component[offsets[part] + rng.integers(0, sizes[part])]
    pa, pb = row_place[first], row_place[second]
    far = (pa != pb) & ~np.isin(np.minimum(pa, pb) * n_places + np.maximum(pa, pb), near)
    if far.sum() < HOP_SAMPLES // 5:
        return None
    far_alike = float(np.median(similarity(first[far][:HOP_SAMPLES], second[far][:HOP_SAMPLES])))
    order = np.argsort(row_place, kind="stable")
    counts = np.bincount(row_place, minlength=n_places)
    starts = np.cumsum(counts) - counts
    by_hops = []
    for lo, hi in levels:
        held = (counts[lo] > 0) & (counts[hi] > 0)
        lo, hi = lo[held], hi[held]
        if len(lo) == 0:
            break
        chosen = rng.choice(len(lo), min(HOP_SAMPLES, len(lo)), replace=False)
        # One random image of each place of a chosen pair.
        at_a = order[starts[lo[chosen]] + rng.integers(0, counts[lo[chosen]])]
        at_b = order[starts[hi[chosen]] + rng.integers(0, counts[hi[chosen]])]
        by_hops.append(float(np.median(similarity(at_a, at_b))))
    return Likeness(far_alike, by_hops)
