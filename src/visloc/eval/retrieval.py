"""How good is the shortlist? Retrieval recall@k of the default's image index against the
ranking of exhaustive matching (every map image matched), on the same queries and truth."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from visloc.eval.queries import is_correct
from visloc.io.images import load_image
from visloc.io.layouts import Query
from visloc.methods import Localizer
from visloc.session import MapSession
from visloc.store import MapData
from visloc.types import Candidate

#: The k of recall@k.
KS = (1, 5, 10, 20, 50)


def retrieval_recall(
    map_data: MapData,
    queries: list[Query],
    exhaustive: str = "visloc-exhaustive",
    ks: tuple[int, ...] = KS,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, dict[str, float]]:
    """Share of queries with a correct map image among the first k of (a) the image index's
    ranking (tf-idf over the vocabulary tree) and (b) ``exhaustive``'s candidates."""
    depth = max(ks)
    with MapSession.over(map_data) as session:
        index = session.localizer("visloc")
        matcher = session.localizer(exhaustive, [f"decision.top_k={depth}"])
        return _recall(index, matcher, map_data, queries, exhaustive, ks, progress)


def _recall(
    index: Any,
    matcher: Localizer[Any],
    map_data: MapData,
    queries: list[Query],
    exhaustive: str,
    ks: tuple[int, ...],
    progress: Callable[[int, int], None] | None,
) -> dict[str, dict[str, float]]:
    """The recall of an index (the default's localizer) and a matcher on the queries."""
    depth = max(ks)
    poses = {i.name: i.pose for i in map_data.images}
    names = {i.id: i.name for i in map_data.images}
    place_names = {p.id: p.name for p in map_data.places}
    place_of = {i.id: place_names[i.place_id] for i in map_data.images}
    hits: dict[str, list[np.ndarray]] = {"retrieval": [], exhaustive: []}
    for done, query in enumerate(queries, 1):
        rgb = load_image(query.path)
        features, _ = index.extract(rgb)
        features = features.subset(index.options.query.max_features)
        ids, similarity, _ = index.retrieve(
            index.feature.unit_rows(features.descriptors, 1.0), depth
        )
        ranked = [
            Candidate(int(i), names[int(i)], place_of[int(i)], float(s))
            for i, s in zip(ids.tolist(), similarity.tolist(), strict=True)
        ]
        answer = matcher.locate(rgb)
        for name, candidates in (("retrieval", ranked), (exhaustive, answer.candidates)):
            correct = np.array([is_correct(query, c, poses) for c in candidates], bool)
            hits[name].append(np.array([correct[:k].any() for k in ks]))
        if progress is not None:
            progress(done, len(queries))
    return {
        name: {f"recall_at_{k}": float(np.mean([h[j] for h in rows])) for j, k in enumerate(ks)}
        for name, rows in hits.items()
    }
