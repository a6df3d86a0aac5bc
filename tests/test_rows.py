"""core.rows.unique_rows against np.unique(axis=0), which it replaces where rows are many."""

import numpy as np
import pytest

from lightbake.core.rows import unique_rows


@pytest.mark.parametrize("shape,high", [((5000, 6), 10 ** 6), ((5000, 6), 3), ((4000, 4), 1 << 40), ((1, 3), 5),
                                        ((0, 3), 5), ((7, 1), 2)])
def test_the_same_arrays_as_np_unique_with_axis_0(shape, high):
    """Rows, first occurrences, inverse and counts equal np.unique's, for duplicates (a third
    of the rows repeat another), columns of few or many distinct values (one packed key, or
    several when the counts' product passes 2^62) and negative values."""
    rng = np.random.default_rng(shape[0] + shape[1])
    a = rng.integers(-high, high, shape, dtype=np.int64)
    third = len(a) // 3
    a[:third] = a[third:2 * third]
    expected = np.unique(a, axis=0, return_index=True, return_inverse=True, return_counts=True)
    got = unique_rows(a, return_index=True, return_inverse=True, return_counts=True)
    for e, g in zip(expected, got):
        np.testing.assert_array_equal(np.asarray(e).reshape(g.shape), g)
    np.testing.assert_array_equal(unique_rows(a), expected[0])


def test_anything_but_a_2d_integer_array_is_refused():
    with pytest.raises(ValueError, match="2D integer"):
        unique_rows(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="2D integer"):
        unique_rows(np.zeros(3, np.int64))
