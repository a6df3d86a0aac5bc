"""Unique rows of an integer array, as np.unique(a, axis=0) gives them, several times faster.

np.unique with axis=0 sorts the rows as one structured value each, 1.8 s for the 490,000 edges of
a 164,000-triangle scene (stages.seams); a lexicographic sort of the columns (np.lexsort, stable)
gives the same order, the same first occurrences and the same inverse, in a tenth of that."""

from __future__ import annotations

import numpy as np


def unique_rows(a: np.ndarray, return_index: bool = False, return_inverse: bool = False,
                return_counts: bool = False):
    """np.unique(a, axis=0, ...) for a 2D integer array a (n, k): the distinct rows in
    lexicographic order (column 0 first), and as asked each one's first row in a (index), each
    row's distinct row (inverse, (n,) int64) and each distinct row's count, in np.unique's order
    of outputs. A single array when nothing else is asked."""
    a = np.asarray(a)
    if a.ndim != 2 or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"unique_rows: a 2D integer array, not {a.dtype} of shape {a.shape}")
    n = len(a)
    keys = _packed(a)
    order = (np.lexsort(keys[::-1]) if len(keys) > 1 else np.argsort(keys[0], kind="stable")) if n else \
        np.zeros(0, np.int64)  # stable: equal rows keep their order
    rows = a[order]
    new = np.ones(n, bool)
    if n > 1:
        new[1:] = np.any([k[order][1:] != k[order][:-1] for k in keys], axis=0)
    starts = np.flatnonzero(new)
    out = [rows[starts]]
    if return_index:
        out.append(order[starts])
    if return_inverse:
        inverse = np.empty(n, np.int64)
        inverse[order] = np.cumsum(new) - 1
        out.append(inverse)
    if return_counts:
        out.append(np.diff(np.r_[starts, n]))
    return out[0] if len(out) == 1 else tuple(out)


def _packed(a: np.ndarray) -> list:
    """The columns of a (n, k) as few int64 keys with the same lexicographic order: each column's
    rank among its distinct values, the ranks of neighbouring columns combined in mixed radix
    while the product of their counts stays under 2^62 (one key for most meshes' rows)."""
    keys, key, span = [], None, 1
    for column in a.T:
        values, rank = np.unique(column, return_inverse=True)
        rank, m = rank.reshape(-1).astype(np.int64), max(len(values), 1)
        if key is None:
            key, span = rank, m
        elif span * m < 1 << 62:
            key, span = key * m + rank, span * m
        else:
            keys.append(key)
            key, span = rank, m
    keys.append(key if key is not None else np.zeros(len(a), np.int64))
    return keys
