"""Map images' rows grouped by vocabulary cell, and searched cell by cell: the layout both the
float matching (:mod:`visloc.matching.places`) and the Hamming matching
(:mod:`visloc.matching.hamming`) search, and the blocks of images both stack."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

#: Unit descriptors are matched as integers: ``rint(SCALE x d)``. A dot product of two such
#: rows is at most about SCALE² < 2²⁴ in magnitude and every partial sum is an integer no
#: larger, so float32 matrix products are exact whatever the summation order BLAS picks for a
#: shape: the same image gives bit-identical distances in any block, any shard. The rounding
#: moves a squared distance by less than 2e-3 (tests/matching/test_places.py).
SCALE = 4000.0


def image_blocks(
    images: Sequence[np.ndarray], block: int
) -> Iterator[tuple[list[int], np.ndarray]]:
    """The non-empty images in consecutive blocks of about ``block`` rows (an image larger
    than a block alone): each block's image positions and where each image's rows start in
    the block's rows stacked."""
    sizes = np.array([len(i) for i in images], np.int64)
    start, k = 0, len(images)
    while start < k:
        stop, columns = start, 0
        while stop < k and (stop == start or columns + sizes[stop] <= block):
            columns += sizes[stop]
            stop += 1
        present = [j for j in range(start, stop) if sizes[j]]
        if present:
            yield present, np.concatenate([[0], np.cumsum(sizes[present])[:-1]])
        start = stop


@dataclass(frozen=True)
class CellRows:
    """One image's quantized descriptors grouped by vocabulary cell: the rows of cell ``c`` are
    ``rows[bounds[c]:bounds[c + 1]]``, and ``rows[i]`` is the image's descriptor ``order[i]``.

    Grouped once when an image enters a cache, so that a query gathers a cell's rows from
    every shortlisted image by slicing instead of sorting the shortlist's rows again."""

    #: The integer rows of :func:`quantize` / :func:`matchable_rows` as int16 (every value is
    #: at most SCALE): half the memory of float32, turned back into float32 cell by cell. A
    #: binary feature's rows are its packed uint8 descriptors (:mod:`visloc.matching.hamming`).
    rows: np.ndarray
    bounds: np.ndarray
    order: np.ndarray

    @property
    def nbytes(self) -> int:
        """What it holds in memory."""
        return self.rows.nbytes + self.bounds.nbytes + self.order.nbytes

    def in_feature_order(self) -> np.ndarray:
        """The unit descriptors (as quantized) in the image's own order (row i = feature i);
        a binary feature's packed rows as they are."""
        if self.rows.dtype == np.uint8:
            packed = np.empty_like(self.rows)
            packed[self.order] = self.rows
            return packed
        restored = np.empty(self.rows.shape, np.float32)
        restored[self.order] = self.rows
        return np.divide(restored, np.float32(SCALE), out=restored)


def group_by_cell(rows: np.ndarray, cells: np.ndarray, n_cells: int) -> CellRows:
    """Quantized descriptor ``rows`` (M, D), or a binary feature's packed uint8 rows, grouped
    by their ``cells`` (M,) in ``0..n_cells-1``; the order within a cell is the features'
    own."""
    cells = np.asarray(cells, np.int64)
    order = np.argsort(cells, kind="stable")
    bounds = np.searchsorted(cells[order], np.arange(n_cells + 1))
    kind = np.uint8 if rows.dtype == np.uint8 else np.int16  # int16: exact up to SCALE
    as_int = np.ascontiguousarray(rows, kind)
    grouped = _row_items(as_int)[order].view(kind).reshape(as_int.shape)
    return CellRows(grouped, bounds.astype(np.int64), order.astype(np.int32))


def _row_items(rows: np.ndarray) -> np.ndarray:
    """A C-contiguous (M, D) array as M opaque items, one per row: fancy indexing copies a
    256-byte item about twice as fast as a row of 128 columns."""
    return rows.view(np.dtype((np.void, rows.shape[1] * rows.itemsize))).reshape(len(rows))


@dataclass(frozen=True)
class CellArena:
    """Shortlisted images' rows laid out for one query: cell by cell, and within a cell level
    by level (each image's first row in the cell, then each image's second row, ...), the
    images in the cell's order (most rows first). The images with more than l rows in cell c
    are then the first ``widths[c, l]`` of that order, so a level is one contiguous block."""

    #: (R, D): every image's rows once.
    rows: np.ndarray
    #: (C, L): how many images have more than l rows in cell c.
    widths: np.ndarray
    #: (C,): the cell's first row.
    cell_start: np.ndarray
    #: (K, C): the images of cell c in its order (column c).
    by_count: np.ndarray


def cell_arena(images: Sequence[CellRows]) -> CellArena:
    """:class:`CellArena` of the images (one scatter of each image's rows, no sort of rows)."""
    bounds = np.stack([image.bounds for image in images])  # (K, C + 1)
    counts = np.diff(bounds, axis=1)
    n_images, n_cells = counts.shape
    by_count = np.argsort(-counts, axis=0, kind="stable")
    rank = np.empty_like(by_count)
    np.put_along_axis(rank, by_count, np.arange(n_images)[:, None], axis=0)
    longest = int(counts.max())
    histogram = np.bincount(
        (np.arange(n_cells) * (longest + 2) + counts).ravel(), minlength=n_cells * (longest + 2)
    ).reshape(n_cells, longest + 2)  # (cell, rows an image has in it)
    widths = (n_images - np.cumsum(histogram, axis=1))[:, :longest]
    level_start = np.cumsum(widths, axis=1) - widths
    cell_start = np.concatenate([[0], np.cumsum(widths.sum(axis=1))[:-1]])
    # Each image's rows are already by cell: row i of segment (image, cell) is its level i.
    lengths = counts.ravel()
    level = np.arange(int(lengths.sum())) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    row_cell = np.repeat(np.tile(np.arange(n_cells), n_images), lengths)
    position = (
        cell_start[row_cell] + level_start[row_cell, level] + np.repeat(rank.ravel(), lengths)
    )
    rows = np.empty((len(position), images[0].rows.shape[1]), images[0].rows.dtype)
    items = _row_items(rows)
    image_rows = np.cumsum(bounds[:, -1])
    for image, low, high in zip(images, image_rows - bounds[:, -1], image_rows, strict=True):
        if high > low:
            items[position[low:high]] = _row_items(np.ascontiguousarray(image.rows))
    return CellArena(rows, widths, cell_start, by_count)


def entries_by_cell(
    query_cells: np.ndarray, n_cells: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (query row, cell) entries of ``query_cells`` (N, m) grouped by cell: their order,
    each entry's query row, and each cell's first entry (cells past ``n_cells`` are left out:
    the map has no rows there)."""
    flat_cells = np.asarray(query_cells, np.int64).ravel()
    by_cell = np.argsort(flat_cells, kind="stable")
    entry_rows = by_cell // query_cells.shape[1]
    q_bounds = np.searchsorted(flat_cells[by_cell], np.arange(n_cells + 1))
    return by_cell, entry_rows, q_bounds


#: At most this many bytes of (query row, cell) tables at once: a longer query (or more cells
#: per row, a longer shortlist) is searched in blocks of rows over the same arena.
CELL_TABLE_BYTES = 64 * 2**20


def search_cells(
    q: np.ndarray,
    query_cells: np.ndarray,
    arena: CellArena,
    k: int,
    score: Callable[[np.ndarray, np.ndarray], np.ndarray],
    better: np.ufunc,
    best_of_cells: Callable[[np.ndarray], np.ndarray],
) -> np.ndarray:
    """(N, K): :func:`best_in_cells` reduced over each row's m cells by ``best_of_cells``,
    in blocks of query rows whose tables stay within :data:`CELL_TABLE_BYTES`."""
    n, k_cells = len(q), max(query_cells.shape[1], 1)
    # Two 4-byte tables of (rows x m, K) per block: the one filled by cell and its reordering.
    rows_per_pass = max(1, CELL_TABLE_BYTES // (8 * k_cells * max(k, 1)))
    blocks = [
        best_of_cells(
            best_in_cells(
                q[start : start + rows_per_pass],
                query_cells[start : start + rows_per_pass],
                arena,
                k,
                score,
                better,
            )
        )
        for start in range(0, n, rows_per_pass)
    ]
    return np.concatenate(blocks) if blocks else np.full((0, k), -1, np.float32)


def best_in_cells(
    q: np.ndarray,
    query_cells: np.ndarray,
    arena: CellArena,
    k: int,
    score: Callable[[np.ndarray, np.ndarray], np.ndarray],
    better: np.ufunc,
) -> np.ndarray:
    """(N, m, K): each query row's best ``score`` (``better``: ``np.maximum`` of products,
    ``np.minimum`` of distances) with each image's rows in each of its m cells, -1 where the
    image has no row there. ``score(cell_rows, query_rows)`` gives one cell's (R, E) table;
    an image's best row in the cell is a running ``better`` over the cell's levels."""
    n, m = len(q), query_cells.shape[1]
    by_cell, entry_rows, q_bounds = entries_by_cell(query_cells, len(arena.widths))
    searched = (np.diff(q_bounds) > 0) & (arena.widths[:, 0] > 0)
    found: np.ndarray | None = None
    sizes = arena.widths.sum(axis=1).tolist()
    for cell in np.flatnonzero(searched).tolist():
        low, high = q_bounds[cell], q_bounds[cell + 1]
        widths = arena.widths[cell]
        start = arena.cell_start[cell]
        scores = score(arena.rows[start : start + sizes[cell]], q[entry_rows[low:high]])
        if found is None:
            found = np.full((n * m, k), -1, scores.dtype)
        present = int(widths[0])
        nearest, at = scores[:present], present
        for width in widths[1:].tolist():
            if width == 0:
                break
            better(nearest[:width], scores[at : at + width], out=nearest[:width])
            at += width
        found[low:high, arena.by_count[:present, cell]] = nearest.T
    if found is None:
        return np.full((n, m, k), -1, np.float32)
    per_entry = np.empty_like(found)
    per_entry[by_cell] = found
    return per_entry.reshape(n, m, k)
