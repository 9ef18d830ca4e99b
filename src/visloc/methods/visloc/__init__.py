"""visloc's own default: retrieval, place-level matching, verification, metric pose.

Its stages are modules: ``options`` (every section), ``search`` (the query protocol and the
in-process shard), ``sharding`` (the map split into shards, asked as one), ``voting`` (the
place-level vote), ``neighbourhood`` (how far places' neighbourhoods reach), ``decision`` (the
verdict), ``pose`` (PnP from pooled matches) and ``localizer``, which composes them.
"""

from __future__ import annotations

from visloc.methods.registry import MethodSpec
from visloc.methods.visloc.index import RetrievalIndexer
from visloc.methods.visloc.localizer import VislocLocalizer
from visloc.methods.visloc.options import VislocOptions

METHODS = [
    MethodSpec(
        name="visloc",
        description=(
            "visloc's default: RootSIFT, a vocabulary-tree inverted file picks a shortlist, "
            "each query feature votes for the place whose match is clearly closer than in any "
            "other place, the best place's images are verified geometrically, and where the "
            "map has 3-D points the camera pose comes from their pooled 2D-3D matches. "
            "Answers localized, ambiguous (places named) or not_found. Sub-linear in the map."
        ),
        options=VislocOptions(),
        localizer=VislocLocalizer,
        indexer=RetrievalIndexer(),
        uses=("artefacts:visloc",),
    )
]
