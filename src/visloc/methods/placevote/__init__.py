"""visloc's own default (registered as ``visloc``): retrieval, then *place votes* — each query
feature votes for the place whose match is clearly closer than in any other — verification,
metric pose. The package is named for that step.

Its stages are modules: ``options`` (every section), ``search`` (the query protocol and the
in-process shard), ``sharding`` (the map split into shards, asked as one), ``voting`` (the
place-level vote), ``neighbourhood`` (how far places' neighbourhoods reach), ``decision`` (the
verdict), ``pose`` (PnP from pooled matches), ``prepared`` (what a prepared map holds) and
``localizer``, which composes them.
"""

from __future__ import annotations

from visloc.methods.placevote.index import RetrievalIndexer
from visloc.methods.placevote.localizer import VislocLocalizer
from visloc.methods.placevote.options import VislocOptions
from visloc.methods.registry import MethodSpec

METHODS = [
    MethodSpec(
        name="visloc",
        description=(
            "visloc's default: on the map's local features (RootSIFT, or ORB+TEBLID), a "
            "vocabulary-tree inverted file picks a shortlist, "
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
