"""The command line the query-set studies share: a map in a database and a query set in a
layout (imported by ``retrieval_study.py`` and ``decision_study.py``, run from this folder)."""

from __future__ import annotations

import argparse
from pathlib import Path

from visloc.actions.evaluate import query_options
from visloc.eval.queries import load_queries
from visloc.io.layouts import Query
from visloc.store import MapData


def study_parser() -> argparse.ArgumentParser:
    """DB MAP LAYOUT QUERIES and the layout options of a query set."""
    parser = argparse.ArgumentParser()
    parser.add_argument("db")
    parser.add_argument("map")
    parser.add_argument("layout")
    parser.add_argument("queries", type=Path)
    parser.add_argument("--truth", type=Path)
    parser.add_argument("--stride", type=int)
    parser.add_argument("--offset", type=int)
    parser.add_argument("--index")
    parser.add_argument("--place-column")
    parser.add_argument("--every", type=int, default=1, help="Keep every N-th query.")
    return parser


def study_queries(args: argparse.Namespace, map_data: MapData) -> list[Query]:
    """The parsed query set for the map, every ``--every``-th query."""
    options = query_options(
        args.layout,
        {
            "stride": args.stride,
            "offset": args.offset,
            "index": args.index,
            "place_column": args.place_column,
        },
    )
    return load_queries(args.layout, args.queries, options, args.truth, map_data)[:: args.every]
