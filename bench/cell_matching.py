"""The default's place matching on real shortlists: each query feature's nearest row in each of
the ~100 shortlisted images, searched within the feature's vocabulary cells
(``nearest_in_images_by_cells``, the default) and over every row (``nearest_in_images``,
``voting.cells=0``), timed on the very calls a building-scale map's queries make.

    cd bench && python cell_matching.py [--db DB] [--index CSV] [--every N] [--rounds R]

The queries of the CSV layout (every N-th) are located once through the Python API, capturing
the inputs and output of each cell search; then both searches run on the captured inputs,
alternating, R rounds; and ``group_by_cell`` (what a cache miss does after RootSIFT) on the
shortlisted images' rows in their feature order. The script uses only functions that exist
since 2026-12-15, so the same command on an older checkout times that code on the same calls.

Last, the arithmetic floor of a query: the matrix products alone — the cell search's, one per
searched cell with the shapes it uses, and verification's, the query against every row of the
first ``--verified`` shortlisted images (the default verifies 3-4) — with nothing around them.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import visloc.api as visloc
import visloc.methods.placevote.search as search
from common import machine, resident_mib
from visloc.io.layouts import get_reader
from visloc.io.layouts.csv_index import CsvOptions
from visloc.matching.cells import group_by_cell
from visloc.matching.places import nearest_in_images, quantize

SCALE_DIR = Path(__file__).resolve().parents[1] / "out" / "bench" / "scale"


def capture(db: Path, index: Path, every: int) -> list[tuple]:
    """(query, query_cells, images, output) of every cell search the queries make."""
    queries = get_reader("csv").queries(index.parent, CsvOptions(index=index.name), None)
    captured = []
    searched = search.nearest_in_images_by_cells

    def spy(query, query_cells, images):
        found = searched(query, query_cells, images)
        captured.append((query, query_cells, list(images), found))
        return found

    search.nearest_in_images_by_cells = spy
    try:
        with visloc.Map.open(str(db)) as m:
            for q in queries[::every]:
                m.locate(q.path)
    finally:
        search.nearest_in_images_by_cells = searched
    return captured


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", type=Path, default=SCALE_DIR / "map-10k.db")
    parser.add_argument("--index", type=Path, default=SCALE_DIR / "map-10k.csv")
    parser.add_argument("--every", type=int, default=25)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--verified", type=int, default=4, help="Images verification matches.")
    args = parser.parse_args()
    if not args.db.is_file() or not args.index.is_file():
        raise SystemExit(f"{args.db} or {args.index} is missing: run building_scale.py first")
    calls = capture(args.db, args.index, args.every)
    if not calls:
        raise SystemExit("no query reached the place matching")
    print(f"machine: {machine()}")
    rows = [len(c[0]) for c in calls]
    map_rows = [sum(len(i.rows) for i in c[2]) for c in calls]
    print(
        f"{len(calls)} calls; query rows median {np.median(rows):.0f}, shortlisted map rows "
        f"median {np.median(map_rows):.0f}, {calls[0][1].shape[1]} cells per query row"
    )
    print("| round | within cells ms | every row ms | ratio |")
    print("|---|---|---|---|")
    cells_ms, full_ms = [], []
    for round_number in range(1, args.rounds + 1):
        spent_cells = spent_full = 0.0
        for query, query_cells, images, found in calls:
            started = time.perf_counter()
            again = search.nearest_in_images_by_cells(query, query_cells, images)
            spent_cells += time.perf_counter() - started
            if not np.array_equal(again, found):
                raise SystemExit("the cell search gave another answer on a captured call")
            started = time.perf_counter()
            nearest_in_images(query, [image.rows.astype(np.float32) for image in images])
            spent_full += time.perf_counter() - started
        cells_ms.append(spent_cells / len(calls) * 1000)
        full_ms.append(spent_full / len(calls) * 1000)
        print(
            f"| {round_number} | {cells_ms[-1]:.1f} | {full_ms[-1]:.1f} | "
            f"{cells_ms[-1] / full_ms[-1]:.2f} |",
            flush=True,
        )
    grouping_ms = []
    images = {id(i): i for c in calls for i in c[2]}.values()
    ungrouped = []
    for image in images:
        n_cells = len(image.bounds) - 1
        rows = np.empty(image.rows.shape, np.float32)
        rows[image.order] = image.rows
        cells = np.empty(len(image.order), np.int64)
        cells[image.order] = np.repeat(np.arange(n_cells), np.diff(image.bounds))
        ungrouped.append((rows, cells, n_cells, image))
    for _ in range(args.rounds):
        started = time.perf_counter()
        for rows, cells, n_cells, _image in ungrouped:
            group_by_cell(rows, cells, n_cells)
        grouping_ms.append((time.perf_counter() - started) / len(ungrouped) * 1000)
    for rows, cells, n_cells, image in ungrouped[:50]:
        again = group_by_cell(rows, cells, n_cells)
        if not np.array_equal(again.rows, image.rows):
            raise SystemExit("group_by_cell gave other rows")
    print(
        f"group_by_cell: {np.median(grouping_ms):.3f} ms per image (median of {args.rounds} "
        f"rounds over {len(ungrouped)} images)"
    )
    cell_products_ms, verification_ms, gflop = arithmetic_floor(calls, args.rounds, args.verified)
    print(
        f"products alone per call: within cells {cell_products_ms:.1f} ms ({gflop:.2f} GFLOP, "
        f"{gflop / cell_products_ms * 1000:.0f} GFLOP/s), verification against "
        f"{args.verified} images {verification_ms:.1f} ms (medians of {args.rounds} rounds)"
    )
    rss = resident_mib()
    print(
        f"median per call: within cells {np.median(cells_ms):.1f} ms, every row "
        f"{np.median(full_ms):.1f} ms; RSS {rss:.0f} MiB (the captured calls held in memory)"
    )


def arithmetic_floor(calls: list[tuple], rounds: int, verified: int) -> tuple[float, float, float]:
    """Per call: ms of the cell search's matrix products alone (one per searched cell, the
    shapes the search uses), ms of verification's products (the query against every row of
    ``verified`` images), and the cell products' GFLOP; medians over ``rounds``."""
    prepared = []
    for query, query_cells, images, _found in calls:
        quantized, per_row = quantize(query), query_cells.shape[1]
        by_cell = np.argsort(query_cells.ravel(), kind="stable")
        entries = np.bincount(query_cells.ravel(), minlength=len(images[0].bounds) - 1)
        starts = np.cumsum(entries) - entries
        blocks = []
        for cell in np.flatnonzero(entries).tolist():
            rows = np.concatenate(
                [i.rows[i.bounds[cell] : i.bounds[cell + 1]] for i in images]
            ).astype(np.float32)
            if len(rows):
                chosen = by_cell[starts[cell] : starts[cell] + entries[cell]] // per_row
                blocks.append((rows, np.ascontiguousarray(quantized[chosen].T)))
        whole = [i.rows.astype(np.float32) for i in images[:verified]]
        prepared.append((blocks, quantized, whole))
    gflop = float(
        np.median([sum(2 * r.size * e.shape[1] for r, e in b) / 1e9 for b, _q, _w in prepared])
    )
    cell_ms, verification_ms = [], []
    for _ in range(rounds):
        spent_cells = spent_verification = 0.0
        for blocks, quantized, whole in prepared:
            started = time.perf_counter()
            for rows, entries_t in blocks:
                rows @ entries_t
            spent_cells += time.perf_counter() - started
            started = time.perf_counter()
            for rows in whole:
                quantized @ rows.T
            spent_verification += time.perf_counter() - started
        cell_ms.append(spent_cells / len(prepared) * 1000)
        verification_ms.append(spent_verification / len(prepared) * 1000)
    return float(np.median(cell_ms)), float(np.median(verification_ms)), gflop


if __name__ == "__main__":
    main()
