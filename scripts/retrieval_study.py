"""Retrieval recall@k (1, 5, 10, 20, 50) of the default's image index against exhaustive
matching, on one map and query set.

Run: python scripts/retrieval_study.py DB MAP LAYOUT QUERIES [--truth CSV] [--stride N]
[--offset N] [--index FILE --place-column COL] [--every N]; prints JSON.
"""

from __future__ import annotations

import json

from study_args import study_parser, study_queries

from visloc.eval.retrieval import retrieval_recall
from visloc.store import MapStore


def main() -> None:
    args = study_parser().parse_args()
    with MapStore.open(args.db) as store:
        map_data = store.load_map(args.map)
    queries = study_queries(args, map_data)
    recall = retrieval_recall(map_data, queries)
    print(json.dumps({"map": args.map, "queries": len(queries), **recall}, indent=1))


if __name__ == "__main__":
    main()
