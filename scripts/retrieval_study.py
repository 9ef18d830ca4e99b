"""Retrieval recall@k (1, 5, 10, 20, 50) of the default's image index against exhaustive
matching, on one map and query set.

Run: python scripts/retrieval_study.py DB MAP LAYOUT QUERIES [--truth CSV] [--stride N]
[--offset N] [--index FILE --place-column COL] [--every N]; prints JSON.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from visloc.actions.evaluate import query_options
from visloc.eval.queries import load_queries
from visloc.eval.retrieval import retrieval_recall
from visloc.store import MapStore


def main() -> None:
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
    args = parser.parse_args()
    options = query_options(
        args.layout,
        {
            "stride": args.stride,
            "offset": args.offset,
            "index": args.index,
            "place_column": args.place_column,
        },
    )
    with MapStore.open(args.db) as store:
        map_data = store.load_map(args.map)
    queries = load_queries(args.layout, args.queries, options, args.truth, map_data)[:: args.every]
    recall = retrieval_recall(map_data, queries)
    print(json.dumps({"map": args.map, "queries": len(queries), **recall}, indent=1))


if __name__ == "__main__":
    main()
