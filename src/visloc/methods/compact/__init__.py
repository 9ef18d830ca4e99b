"""The compact topological map (the COLD-database study)."""

from __future__ import annotations

from visloc.methods.compact.index import CompactIndexer
from visloc.methods.compact.localizer import CompactLocalizer, CompactMethodOptions
from visloc.methods.registry import MethodSpec

METHODS = [
    MethodSpec(
        name="compact-topological",
        description=(
            "Compact topological map (COLD study): k-means outlier removal, entropy-selected "
            "features (48 % kept, Ψ = 500), cosine matching at similarity 60 %; each query "
            "keypoint votes for the place of its match. compact.codebook=true matches "
            "codewords (50 %)."
        ),
        options=CompactMethodOptions(),
        localizer=CompactLocalizer,
        indexer=CompactIndexer(),
        uses=("artefacts:compact-topological",),
        reproduces="Compact topological map (a COLD-database study)",
    )
]
