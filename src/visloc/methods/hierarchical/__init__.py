"""The hierarchical map (Tseng et al.), with and without its colour Place stage."""

from __future__ import annotations

from visloc.methods.hierarchical.index import HierarchicalIndexer
from visloc.methods.hierarchical.localizer import (
    HierarchicalLocalizer,
    HierarchicalOptions,
    RetrievalOptions,
)
from visloc.methods.registry import MethodSpec

INDEXER = HierarchicalIndexer()

METHODS = [
    MethodSpec(
        name="hierarchical",
        description=(
            "Hierarchical map (Tseng et al.): colour-segment signatures pick the Place, then "
            "cosine similarity of weighted visual words in that Place's inverted index picks "
            "the image; 'uncertain' (insufficient information) below 0.1."
        ),
        options=HierarchicalOptions(),
        localizer=HierarchicalLocalizer,
        indexer=INDEXER,
        uses=("artefacts:hierarchical",),
        reproduces="Hierarchical map (Tseng et al.)",
    ),
    MethodSpec(
        name="hierarchical-global",
        description=(
            "The hierarchical method with its Place stage off: one global vocabulary ranks "
            "every map image."
        ),
        options=HierarchicalOptions(retrieval=RetrievalOptions(place_stage=False)),
        localizer=HierarchicalLocalizer,
        indexer=INDEXER,
        uses=("artefacts:hierarchical",),
        reproduces="Hierarchical map (Tseng et al.), Place stage off",
    ),
]
