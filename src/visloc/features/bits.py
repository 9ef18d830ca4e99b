"""Packed binary descriptors compared bit by bit: Hamming distances by popcount (faiss' SIMD
kernels), for the vocabulary tree of bits and for matching alike."""

from __future__ import annotations

import faiss
import numpy as np


def hamming_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) int32 Hamming distances between packed rows ``a`` (N, B) and ``b`` (M, B)."""
    a = np.ascontiguousarray(a, np.uint8)
    b = np.ascontiguousarray(b, np.uint8)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"rows of {a.shape[1]} and {b.shape[1]} bytes cannot be compared")
    out = np.empty((len(a), len(b)), np.int32)
    if len(a) and len(b):
        if a.shape[1] % 8 == 0:
            # faiss' SWIG functions have no stubs.
            faiss.hammings(  # type: ignore[attr-defined]
                faiss.swig_ptr(a), faiss.swig_ptr(b), len(a), len(b), a.shape[1],
                faiss.swig_ptr(out),
            )  # fmt: skip
        else:  # faiss' kernels take whole 64-bit words
            out[:] = np.bitwise_count(a[:, None, :] ^ b[None, :, :]).sum(axis=2, dtype=np.int32)
    return out


def as_words(rows: np.ndarray) -> np.ndarray:
    """Packed rows as 64-bit words where their bytes make whole words (popcounts of 8x fewer
    items, the same sums), else as they are."""
    if rows.shape[1] % 8 != 0:
        return rows
    return np.ascontiguousarray(rows).view(np.uint64)
