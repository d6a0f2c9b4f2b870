"""Small image helpers shared by the sensor kernels."""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})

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


@wp.kernel
def _count_positive(values: wp.array2d(dtype=float), mask: wp.array2d(dtype=float), masked: int, lanes: int,
                    counts: wp.array(dtype=wp.int32)):
    # Thread (c, i) counts pixels i, i + lanes, ... of image c (neighbouring threads read
    # neighbouring pixels) and adds its count once: an atomic per positive pixel on one
    # counter per image serialised 307 k atomics a VGA image (5.2 ms for 64 on an H100).
    c, i = wp.tid()
    per = values.shape[1]
    k = int(0)
    pix = i
    while pix < per:
        if values[c, pix] > 0.0 and (masked == 0 or mask[c, pix] > 0.0):
            k += 1
        pix += lanes
    if k > 0:
        wp.atomic_add(counts, c, k)


def positive_counts(images: wp.array, device: str, *, mask: wp.array | None = None) -> tuple[wp.array, int]:
    """``positive_share`` left on the device: the (N,) int32 counts and the pixels an image
    (no host round trip: a pipelined caller reads them later)."""
    n = int(images.shape[0])
    per = int(images.size // max(n, 1))
    counts = wp.zeros(n, dtype=wp.int32, device=device)
    if n and per:
        if mask is not None and tuple(mask.shape) != tuple(images.shape):
            raise ValueError(f"positive_share: mask {tuple(mask.shape)} and images {tuple(images.shape)} differ")
        lanes = min(per, 1024)
        flat = images.reshape((n, per))
        wp.launch(_count_positive, dim=(n, lanes),
                  inputs=[flat, flat if mask is None else mask.reshape((n, per)), int(mask is not None), lanes],
                  outputs=[counts], device=device)
    return counts, per


def positive_share(images: wp.array, device: str, *, mask: wp.array | None = None):
    """Share (N,) float64 of pixels > 0 in each image of a Warp stack (N, H, W), counted
    on the device (only N integers come back); with ``mask`` (a stack of the same shape),
    only pixels where the mask is > 0 too count."""
    counts, per = positive_counts(images, device, mask=mask)
    return counts.numpy().astype(np.float64) / max(per, 1)
