"""Small image helpers shared by the sensor kernels."""

from __future__ import annotations

import warp as wp

vec9 = wp.types.vector(length=9, dtype=float)


@wp.func
def sort_prefix(vals: vec9, n: int) -> vec9:
    """The first n entries of vals in ascending order (insertion sort; n <= 9)."""
    out = vals
    for i in range(1, n):
        x = out[i]
        j = i - 1
        while j >= 0 and out[j] > x:
            out[j + 1] = out[j]
            j -= 1
        out[j + 1] = x
    return out
