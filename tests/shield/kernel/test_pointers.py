"""The kernel's arrays without reference counts (shield/kernel/pointers.py)."""

import numpy as np

from shield.kernel.pointers import unowned


def test_unowned_views_share_the_owners_memory() -> None:
    """`unowned` (the kernel's arrays without reference counts) is the same memory, shape and strides: a write
    through it, or through a view of it, lands in the owner (here a column of a 2-D array: strided)."""
    import numba as nb

    @nb.njit
    def touch(owner):  # type: ignore[no-untyped-def]
        bare = unowned(owner[:, 1])
        bare[2] = 7.0
        bare[1:][0] += 1.0
        return bare.shape[0], bare.strides[0], bare.sum()

    owner = np.arange(12.0).reshape(4, 3)
    size, stride, total = touch(owner)
    assert (size, stride) == (4, 24)
    np.testing.assert_array_equal(owner[:, 1], [1.0, 5.0, 7.0, 10.0])  # 4 + 1 and 7 written through the view
    assert total == 23.0
    np.testing.assert_array_equal(owner[:, [0, 2]], np.arange(12.0).reshape(4, 3)[:, [0, 2]])  # the rest intact
