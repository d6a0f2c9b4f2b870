"""Small image helpers shared by the sensor kernels."""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})

# ---- 3x3 medians on registers ----------------------------------------------------------------
# Edge fattening (rapid_kernels.noise) and SGM's median of the valid disparities (rapid_kernels.sgm) read the
# nine values of a window into registers and select the median with a fixed exchange
# network: gathering them into a dynamically indexed vector and insertion-sorting it put
# the vector in local memory and diverged.
@wp.func
def _cx(a: float, b: float):
    return wp.min(a, b), wp.max(a, b)


@wp.func
def median9(p0: float, p1: float, p2: float, p3: float, p4: float, p5: float, p6: float, p7: float,
            p8: float) -> float:
    """The median of nine values: 19 compare-exchanges (Devillard's opt_med9). Of equal
    values either may come out, which only -0 and +0 tell apart: the callers key zeros."""
    p1, p2 = _cx(p1, p2)
    p4, p5 = _cx(p4, p5)
    p7, p8 = _cx(p7, p8)
    p0, p1 = _cx(p0, p1)
    p3, p4 = _cx(p3, p4)
    p6, p7 = _cx(p6, p7)
    p1, p2 = _cx(p1, p2)
    p4, p5 = _cx(p4, p5)
    p7, p8 = _cx(p7, p8)
    p0, p3 = _cx(p0, p3)
    p5, p8 = _cx(p5, p8)
    p4, p7 = _cx(p4, p7)
    p3, p6 = _cx(p3, p6)
    p1, p4 = _cx(p1, p4)
    p2, p5 = _cx(p2, p5)
    p4, p7 = _cx(p4, p7)
    p4, p2 = _cx(p4, p2)
    p6, p4 = _cx(p6, p4)
    p4, p2 = _cx(p4, p2)
    return p4


@wp.func
def window_value(img: wp.array(dtype=float), base: int, u: int, v: int, width: int, height: int, i: int) -> float:
    """Value i (0..8, row-major) of the 3x3 window around (u, v), edges replicated."""
    return img[base + wp.clamp(v - 1 + i // 3, 0, height - 1) * width + wp.clamp(u - 1 + i % 3, 0, width - 1)]


@wp.func
def unkey(img: wp.array(dtype=float), base: int, u: int, v: int, width: int, height: int, key: float) -> float:
    """A median network's result as the window value it stands for: a key i - 9 < 0 is the
    zero at window index i (its sign is the one the stable sort picked)."""
    if key < 0.0:
        return window_value(img, base, u, v, width, height, int(key) + 9)
    return key


@wp.func
def valid_keys(x: float, inside: bool, i: int, pad: float, n: int):
    """Window value i of the median over valid values (>= 0, inside the image) as the
    networks of the lower and the upper middle see it, then the next pad and count. A
    valid zero is the key i - 9: below every valid value, zeros in scan order, the order
    the stable sort kept. A missing value is the pad, -inf and +inf in turn from -inf (of m
    missing, ceil(m/2) are -inf: the median is the valid one, or the lower middle of an
    even count), swapped for the upper middle (floor(m/2) -inf)."""
    ok = inside and x >= 0.0
    k = wp.where(x == 0.0, float(i - 9), x)
    return wp.where(ok, k, pad), wp.where(ok, k, -pad), wp.where(ok, pad, -pad), wp.where(ok, n + 1, n)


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
    """Pixels > 0 in each image of a Warp stack (N, H, W), counted on the device: the (N,)
    int32 counts and the pixels an image (counts / pixels is the share); with ``mask`` (a
    stack of the same shape), only pixels where the mask is > 0 too count. Nothing comes
    back to the host: a pipelined caller reads the counts later."""
    n = int(images.shape[0])
    per = int(images.size // max(n, 1))
    counts = wp.zeros(n, dtype=wp.int32, device=device)
    if n and per:
        if mask is not None and tuple(mask.shape) != tuple(images.shape):
            raise ValueError(f"positive_counts: mask {tuple(mask.shape)} and images {tuple(images.shape)} differ")
        lanes = min(per, 1024)
        flat = images.reshape((n, per))
        wp.launch(_count_positive, dim=(n, lanes),
                  inputs=[flat, flat if mask is None else mask.reshape((n, per)), int(mask is not None), lanes],
                  outputs=[counts], device=device)
    return counts, per
