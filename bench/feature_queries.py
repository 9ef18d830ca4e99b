"""Query cost of one query set on maps of different local features (a SIFT map and an
ORB+TEBLID map of the same images, say), interleaved query by query in one process so that the
machine's drift falls on every map alike.

    cd bench && python feature_queries.py DB MAP [MAP ...] --layout csv --queries DIR \\
        [--place-column floor] [--truth CSV] [--every 4]

Per map: its feature, queries, the median features kept, median extraction ms, median query ms
and its ratio to the first map's, median query ms over its own extraction; then resident memory.
"""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

import numpy as np

from common import machine, resident_mib
from visloc.actions.evaluate import query_options
from visloc.eval.queries import load_queries
from visloc.io.images import load_image
from visloc.session import MapSession


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("db")
    parser.add_argument("maps", nargs="+")
    parser.add_argument("--layout", default="sequence")
    parser.add_argument("--queries", type=Path, required=True)
    parser.add_argument("--truth", type=Path)
    parser.add_argument("--place-column")
    parser.add_argument("--stride", type=int)
    parser.add_argument("--offset", type=int)
    parser.add_argument("--every", type=int, default=1, help="Every N-th query.")
    args = parser.parse_args()
    flags = {"place_column": args.place_column, "stride": args.stride, "offset": args.offset}
    options = query_options(args.layout, flags)
    with contextlib.ExitStack() as stack:
        sessions = [stack.enter_context(MapSession(args.db, name)) for name in args.maps]
        localizers = [session.localizer() for session in sessions]
        first = sessions[0].data
        queries = load_queries(args.layout, args.queries, options, args.truth, first)
        queries = queries[:: args.every]
        rows = {name: {"total": [], "features": [], "count": []} for name in args.maps}
        for query in queries:
            rgb = load_image(query.path)
            for name, localizer in zip(args.maps, localizers, strict=True):
                answer = localizer.locate(rgb)
                timings = answer.timings
                rows[name]["total"].append(sum(timings.values()))
                rows[name]["features"].append(timings.get("features_ms", 0.0))
                rows[name]["count"].append(answer.n_features)
        print(f"machine: {machine()}")
        print(f"{len(queries)} queries of {args.queries}, interleaved")
        columns = "features | extraction ms | query ms | over the first | over its extraction"
        print(f"| map | feature | {columns} |")
        print("|---|---|---|---|---|---|---|")
        base = float(np.median(rows[args.maps[0]]["total"]))
        for name, session in zip(args.maps, sessions, strict=True):
            row = rows[name]
            total, extraction = float(np.median(row["total"])), float(np.median(row["features"]))
            feature = session.data.info.feature_options.get("extractor", "sift")
            print(
                f"| {name} | {feature} | {np.median(row['count']):.0f} | {extraction:.1f} | "
                f"{total:.1f} | {total / base:.2f}x | {total / extraction:.2f}x |"
            )
    print(f"resident memory: {resident_mib():.0f} MiB")


if __name__ == "__main__":
    main()
