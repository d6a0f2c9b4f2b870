"""Exact Euclidean signed distance fields of voxel occupancy (Felzenszwalb-Huttenlocher).

Signed distance, metres, at voxel centres: for a free voxel the distance to the nearest
occupied voxel centre, for an occupied voxel minus the distance to the nearest free voxel
centre; this equals ``res * (edt(free) - edt(occupied))`` with scipy's
``distance_transform_edt``. Grids are batched: arrays of shape (B, nx, ny, nz), C order.

Occupancy codes: 0 free, 1 occupied, 2 unknown. Unknown voxels count as free
(optimistic) or as occupied (pessimistic), chosen per call. A map with no occupied voxel
reads ``+far`` everywhere, one with no free voxel ``-far`` (``far`` defaults to the grid
diagonal); ``truncation`` clamps the result to [-truncation, truncation].

Algorithm: the squared distance is separable. Pass 1 runs along z with two sweeps per
line (distance to the nearest site on the line; the GPU's scan method scans per voxel by
default); passes 2 and 3 (y, x) take the lower
envelope of parabolas per line, one thread per line, in O(n) (the CPU's method), or
("scan", the GPU's) a thread per voxel scans outwards along the line until the squared
offset exceeds its best value. Both sign channels (distance to occupied, distance to
free) are carried together; the scan method packs them into one signed float per voxel. All squared distances
are integers below 2^24, so float32 holds them exactly; breakpoints use float64.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
import warp as wp

from .raw import addmin16x2, lsb64, msb64, raw_f32, raw_i8, raw_i16, raw_u8, small_int_to_float

wp.set_module_options({"enable_backward": False})

FREE, OCCUPIED, UNKNOWN = 0, 1, 2
_NONE = 1.0e30  # "no site on this line" (never used in arithmetic)


@wp.func
def _is_occ(c: int, unknown_occupied: int) -> bool:
    return c == 1 or (c == 2 and unknown_occupied != 0)


@wp.kernel
def _scan_first_axis(
    # Data in (flat, contiguous):
    occ_in: wp.array(dtype=wp.uint8),
    unknown_occupied: int,
    n: int,
    reach_cap: int,
    # Out: signed squared distance to the nearest voxel of the other kind (see _scan_pass)
    g_out: wp.array(dtype=float),
):
    # One thread per voxel (line, k): scan outwards along z for the nearest voxel of the
    # other kind (the nearest of the same kind is the voxel itself, distance 0), at most
    # reach_cap voxels: with a truncated field nothing farther than sqrt(cap) matters
    # (it reads "none", and both are clamped to the cap by the next pass).
    # Neighbouring threads read neighbouring bytes, which the GPU coalesces; lines are
    # short (nz <= a few 100). Branch-free steps: out-of-line offsets read the voxel
    # itself (never "other"), so every load is valid and no lane diverges on the ends.
    line, k = wp.tid()
    base = line * n
    t = base + k
    me = _is_occ(int(raw_u8(occ_in, t)), unknown_occupied)
    best = _NONE
    reach = wp.min(wp.max(k, n - 1 - k), reach_cap)
    for d in range(1, reach + 1):
        lo = k - d
        hi = k + d
        olo = _is_occ(int(raw_u8(occ_in, wp.where(lo >= 0, base + lo, t))), unknown_occupied)
        ohi = _is_occ(int(raw_u8(occ_in, wp.where(hi < n, base + hi, t))), unknown_occupied)
        if olo != me or ohi != me:
            best = float(d * d)
            break
    if me:
        g_out[t] = -best
    else:
        g_out[t] = best


@wp.kernel
def _sweep_first_axis_g(
    # Data in (flat, contiguous):
    occ_in: wp.array(dtype=wp.uint8),
    unknown_occupied: int,
    n: int,
    # Out: signed squared distance to the nearest voxel of the other kind (see _scan_pass)
    g_out: wp.array(dtype=float),
):
    # One thread per z line, O(n): a forward sweep writes the squared distance to the
    # nearest voxel of the other kind below, a backward sweep lowers it with the nearest
    # above (the same values as _scan_first_axis, which does O(n) work per voxel).
    line = wp.tid()
    base = line * n
    last_o = int(-1)
    last_f = int(-1)
    for k in range(n):
        o = _is_occ(int(raw_u8(occ_in, base + k)), unknown_occupied)
        if o:
            last_o = k
        else:
            last_f = k
        other = last_o
        if o:
            other = last_f
        g = _NONE
        if other >= 0:
            g = float((k - other) * (k - other))
        if o:
            g = -g
        g_out[base + k] = g
    last_o = int(-1)
    last_f = int(-1)
    for kk in range(n):
        k = n - 1 - kk
        o = _is_occ(int(raw_u8(occ_in, base + k)), unknown_occupied)
        if o:
            last_o = k
        else:
            last_f = k
        other = last_o
        if o:
            other = last_f
        if other >= 0:
            d2 = float((other - k) * (other - k))
            g = g_out[base + k]
            if o:
                g_out[base + k] = -wp.min(-g, d2)
            else:
                g_out[base + k] = wp.min(g, d2)


@wp.func
def _envelope(f_in: wp.array(dtype=float), sign: float, d_out: wp.array(dtype=float), v: wp.array(dtype=wp.int32),
              z: wp.array(dtype=wp.float64), base: int, stride: int, n: int, line: int, nlines: int):
    # Lower envelope of parabolas f[q] + (x - q)^2 over the finite entries of one line,
    # f = max(sign * f_in, 0): sign +1 on a channel (>= 0), or +-1 on the signed first-pass
    # field g (see _scan_pass), whose + part is the distance to occupied and - part to free.
    # Scratch entry k of this line lives at k * nlines + line, so that neighbouring threads
    # (neighbouring lines) touch neighbouring addresses: coalesced on the GPU.
    k = int(-1)
    for q in range(n):
        fq = wp.max(sign * f_in[base + q * stride], 0.0)
        if fq >= 1.0e29:
            continue
        if k < 0:
            k = 0
            v[line] = q
            z[line] = wp.float64(-1.0e30)
            z[nlines + line] = wp.float64(1.0e30)
            continue
        fqq = wp.float64(fq) + wp.float64(q * q)
        vk = int(v[k * nlines + line])
        s = (fqq - (wp.float64(wp.max(sign * f_in[base + vk * stride], 0.0)) + wp.float64(vk * vk))) / wp.float64(2 * (q - vk))
        while s <= z[k * nlines + line]:
            k -= 1
            vk = int(v[k * nlines + line])
            s = (fqq - (wp.float64(wp.max(sign * f_in[base + vk * stride], 0.0)) + wp.float64(vk * vk))) / wp.float64(2 * (q - vk))
        k += 1
        v[k * nlines + line] = q
        z[k * nlines + line] = s
        z[(k + 1) * nlines + line] = wp.float64(1.0e30)
    if k < 0:
        for q in range(n):
            d_out[base + q * stride] = _NONE
        return
    j = int(0)
    for q in range(n):
        while z[(j + 1) * nlines + line] < wp.float64(q):
            j += 1
        vj = int(v[j * nlines + line])
        d_out[base + q * stride] = float((q - vj) * (q - vj)) + wp.max(sign * f_in[base + vj * stride], 0.0)


@wp.kernel
def _envelope_pass(
    # Data in:
    f_occ_in: wp.array(dtype=float),
    f_free_in: wp.array(dtype=float),
    sign_occ: float,
    sign_free: float,
    n: int,
    stride: int,
    inner: int,
    inner_stride: int,
    outer_stride: int,
    nlines: int,
    # Scratch:
    v_tmp: wp.array(dtype=wp.int32),
    z_tmp: wp.array(dtype=wp.float64),
    # Out:
    d_occ_out: wp.array(dtype=float),
    d_free_out: wp.array(dtype=float),
):
    # Thread -> one line along the pass axis: base = outer * outer_stride + inner * inner_stride.
    line = wp.tid()
    o = line // inner
    i = line - o * inner
    base = o * outer_stride + i * inner_stride
    _envelope(f_occ_in, sign_occ, d_occ_out, v_tmp, z_tmp, base, stride, n, line, nlines)
    _envelope(f_free_in, sign_free, d_free_out, v_tmp, z_tmp, base, stride, n, line, nlines)


@wp.func
def _signed(o: bool, d_occ: float, d_free: float, resolution: float, far: float, truncation: float) -> float:
    d = float(0.0)
    if o:
        d = -far
        if d_free < 1.0e29:
            d = -resolution * wp.sqrt(d_free)
    else:
        d = far
        if d_occ < 1.0e29:
            d = resolution * wp.sqrt(d_occ)
    if truncation > 0.0:
        d = wp.clamp(d, -truncation, truncation)
    return d


@wp.func
def _store_pass(t: int, me: bool, best: float, final: int, resolution: float, far: float, truncation: float,
                g_out: wp.array(dtype=float)):
    # A y or x pass's result for voxel t: the signed squared distance (its kind's sign),
    # or, in the final pass, the signed distance in metres.
    if final != 0:
        if me:
            g_out[t] = _signed(True, 0.0, best, resolution, far, truncation)
        else:
            g_out[t] = _signed(False, best, 0.0, resolution, far, truncation)
    elif me:
        g_out[t] = -best
    else:
        g_out[t] = best


@wp.kernel
def _scan_pass(
    # Data in (flat, contiguous): g = +(squared distance to the nearest occupied) at free
    # voxels, -(squared distance to the nearest free) at occupied ones: one float carries
    # both channels, since a voxel's distance to its own kind is 0 (the sign is the kind:
    # |g| >= 1).
    g_in: wp.array(dtype=float),
    n: int,
    inner: int,
    cap: float,
    final: int,
    resolution: float,
    far: float,
    truncation: float,
    # Out: g after this pass, or (final) the signed distance in metres
    g_out: wp.array(dtype=float),
):
    # Thread (outer, q, i) of a launch (outer, n, inner): voxel q of the line (outer, i)
    # along the pass axis, whose voxels lie ``inner`` apart (no index division).
    # g(q) = min_q' h(q') + (q - q')^2, h(q') = |g(q')| where q' is of q's kind and 0 where
    # it is of the other, scanning outwards until (q - q')^2 reaches the best value so far
    # (exact: farther q' cannot do better). Values are capped at ``cap``; min(cap, .)
    # commutes with this min-plus step, so a capped input gives the exactly capped output
    # and bounds the scan. Branch-free steps with unchecked loads: an offset outside the
    # line reads the voxel itself, whose contribution |g| + d^2 >= best changes nothing.
    o, q, i = wp.tid()
    base = o * n * inner + i
    t = base + q * inner
    f = raw_f32(g_in, t)
    me = f < 0.0
    best = wp.min(wp.abs(f), cap)
    reach = wp.max(q, n - 1 - q)
    d = int(1)
    while d <= reach:
        dd = float(d * d)
        if dd >= best:
            break
        lo = q - d
        hi = q + d
        glo = raw_f32(g_in, wp.where(lo >= 0, base + lo * inner, t))
        ghi = raw_f32(g_in, wp.where(hi < n, base + hi * inner, t))
        hlo = wp.where((glo < 0.0) == me, wp.abs(glo), 0.0)
        hhi = wp.where((ghi < 0.0) == me, wp.abs(ghi), 0.0)
        best = wp.min(best, wp.min(hlo, hhi) + dd)
        d += 1
    _store_pass(t, me, best, final, resolution, far, truncation, g_out)


QB = 4  # default voxels a thread of the window pass


@functools.lru_cache(maxsize=None)
def window_pass(qb: int = QB):
    """The window pass kernel for ``qb`` voxels a thread (a compile-time constant: the
    per-voxel accumulators live in registers)."""
    vec = wp.types.vector(length=qb, dtype=float)

    def window_pass(
        # Data in: g as _scan_pass reads it
        g_in: wp.array(dtype=float),
        n: int,
        inner: int,
        reach: int,
        cap: float,
        final: int,
        resolution: float,
        far: float,
        truncation: float,
        # Out: as _scan_pass
        g_out: wp.array(dtype=float),
    ):
        # _scan_pass for a truncated field, qb voxels q0 .. q0 + qb - 1 of a line a thread:
        # every candidate q' within reach = floor(sqrt(cap)) of any of them is loaded once
        # and offered to all qb (farther ones give more than the cap, which clamps
        # everything), so a voxel costs (qb + 2 reach) / qb loads instead of up to 2 reach.
        # No early exit: with small reach (the local maps' 10) and mostly saturated free
        # space the scan runs to reach anyway. Same values as _scan_pass (the same min
        # over the same candidates).
        o, qi, i = wp.tid()
        base = o * n * inner + i
        q0 = qi * wp.static(qb)
        best = vec()
        me = vec()  # 1: the voxel is of the negative kind
        for j in range(wp.static(qb)):
            best[j] = cap
            if q0 + j < n:
                f = raw_f32(g_in, base + (q0 + j) * inner)
                if f < 0.0:
                    me[j] = 1.0
                best[j] = wp.min(wp.abs(f), cap)
        lo = wp.max(q0 - reach, 0)
        hi = wp.min(q0 + wp.static(qb) - 1 + reach, n - 1)
        for c in range(lo, hi + 1):
            g = raw_f32(g_in, base + c * inner)
            neg = g < 0.0
            a = wp.abs(g)
            for j in range(wp.static(qb)):
                d = float(c - q0 - j)
                h = wp.where(neg == (me[j] > 0.5), a, 0.0)
                best[j] = wp.min(best[j], h + d * d)
        for j in range(wp.static(qb)):
            q = q0 + j
            if q < n:
                _store_pass(base + q * inner, me[j] > 0.5, best[j], final, resolution, far, truncation, g_out)

    window_pass.__name__ = window_pass.__qualname__ = f"esdf_window_pass_{qb}"
    return wp.kernel(enable_backward=False, module="unique")(window_pass)


# Compact storage of the signed squared distances g between the passes of a truncated
# field: every |g| is an integer clamped to the integer cap of cap_reach, so int8 holds
# them for cap <= 127 (the local maps: 101) and int16 for cap <= 32767; a quarter (a half)
# of float32's bytes (see ExactEsdf, ``compact``).
_GTYPES = {"f32": float, "i16": wp.int16, "i8": wp.int8}


def compact_store(cap: float) -> str:
    """The narrowest of "i8", "i16", "f32" that holds +-cap exactly."""
    return "i8" if cap <= 127 else "i16" if cap <= 32767 else "f32"


@wp.func
def _ldg(a: wp.array(dtype=float), i: int) -> float:
    return raw_f32(a, i)


@wp.func
def _ldg(a: wp.array(dtype=wp.int16), i: int) -> float:  # noqa: F811  (an overload)
    return small_int_to_float(int(raw_i16(a, i)))


@wp.func
def _ldg(a: wp.array(dtype=wp.int8), i: int) -> float:  # noqa: F811  (an overload)
    return small_int_to_float(int(raw_i8(a, i)))


@wp.func
def _ldi(a: wp.array(dtype=wp.int16), i: int) -> int:
    return int(raw_i16(a, i))


@wp.func
def _ldi(a: wp.array(dtype=wp.int8), i: int) -> int:  # noqa: F811  (an overload)
    return int(raw_i8(a, i))


@wp.func
def _stg(a: wp.array(dtype=float), i: int, v: float):
    a[i] = v


@wp.func
def _stg(a: wp.array(dtype=wp.int16), i: int, v: float):  # noqa: F811  (an overload)
    a[i] = wp.int16(int(v))


@wp.func
def _stg(a: wp.array(dtype=wp.int8), i: int, v: float):  # noqa: F811  (an overload)
    a[i] = wp.int8(int(v))


@functools.lru_cache(maxsize=None)
def first_window(qb: int = 8):
    """The z pass of a truncated field, ``qb`` voxels of a line a thread (compile-time):
    each voxel within reach of any of them is read once (a site of the other kind beyond
    a voxel's reach gives more than the cap, as "none" does). Line length and reach are
    run-time values (one module for every shape: the "loop" passes and the mask pass's
    fall-back), g of any storage. Values are clamped to the cap (a compact type has no
    room for "none"; the next pass clamps to the cap anyway, so the output is the same)."""
    vec = wp.types.vector(length=qb, dtype=float)

    def first_window(occ_in: wp.array(dtype=wp.uint8), unknown_occupied: int, n: int, reach: int, cap: float,
                     g_out: wp.array(dtype=Any)):
        line, qi = wp.tid()
        base = line * n
        q0 = qi * wp.static(qb)
        best = vec()
        me = vec()
        for j in range(wp.static(qb)):
            best[j] = cap
            if q0 + j < n:
                if _is_occ(int(raw_u8(occ_in, base + q0 + j)), unknown_occupied):
                    me[j] = 1.0
        lo = wp.max(q0 - reach, 0)
        hi = wp.min(q0 + wp.static(qb) - 1 + reach, n - 1)
        for c in range(lo, hi + 1):
            o = _is_occ(int(raw_u8(occ_in, base + c)), unknown_occupied)
            for j in range(wp.static(qb)):
                if o != (me[j] > 0.5):
                    d = float(c - q0 - j)
                    best[j] = wp.min(best[j], d * d)
        for j in range(wp.static(qb)):
            if q0 + j < n:
                if me[j] > 0.5:
                    _stg(g_out, base + q0 + j, -best[j])
                else:
                    _stg(g_out, base + q0 + j, best[j])

    first_window.__name__ = first_window.__qualname__ = f"esdf_first_window_{qb}"
    return wp.kernel(enable_backward=False, module="unique")(first_window)


@functools.lru_cache(maxsize=None)
def first_mask(qb: int, n: int, reach: int):
    """The z pass of a truncated field from bit masks: thread (line, qi) of a 1D launch
    reads the voxels of its window [q0 - reach, q0 + qb - 1 + reach] (at most 64, clipped
    to the line) into a 64-bit occupancy mask, then finds each of its qb voxels' nearest
    voxel of the other kind by two bit scans (first_window compares every voxel of the
    window with each of the qb). A site beyond the window is beyond reach: the cap."""
    assert qb + 2 * reach <= 64
    nq = -(-n // qb)

    def first_mask(occ_in: wp.array(dtype=wp.uint8), unknown_occupied: int, cap: float, g_out: wp.array(dtype=Any)):
        t = wp.tid()
        line = t // wp.static(nq)
        q0 = (t - line * wp.static(nq)) * wp.static(qb)
        base = line * wp.static(n)
        lo = wp.max(q0 - wp.static(reach), 0)
        hi = wp.min(q0 + wp.static(qb - 1 + reach), wp.static(n - 1))
        one = wp.uint64(1)
        mask = wp.uint64(0)
        for c in range(lo, hi + 1):
            if _is_occ(int(raw_u8(occ_in, base + c)), unknown_occupied):
                mask = mask | (one << wp.uint64(c - lo))
        width = hi - lo + 1
        win = ~wp.uint64(0)
        if width < 64:
            win = (one << wp.uint64(width)) - one
        for j in range(wp.static(qb)):
            q = q0 + j
            if q < wp.static(n):
                r = q - lo
                bit = one << wp.uint64(r)
                me = (mask & bit) != wp.uint64(0)
                other = mask
                if me:
                    other = (~mask) & win
                best = cap
                below = other & (bit - one)
                if below != wp.uint64(0):
                    d = float(r - msb64(below))
                    best = wp.min(best, d * d)
                if r < 63:
                    above = other >> wp.uint64(r + 1)
                    if above != wp.uint64(0):
                        d = float(lsb64(above) + 1)
                        best = wp.min(best, d * d)
                if me:
                    _stg(g_out, base + q, -best)
                else:
                    _stg(g_out, base + q, best)

    first_mask.__name__ = first_mask.__qualname__ = f"esdf_first_mask_{qb}_{n}_{reach}"
    return wp.kernel(enable_backward=False, module="unique")(first_mask)


@functools.lru_cache(maxsize=None)
def _window_acc(qb: int):
    """Helpers of window_pass_c for qb voxels a thread: offer candidate value g at offset
    ``off`` from the thread's first voxel to all qb (inlined; a constant ``off`` at the
    call site makes every squared offset a constant)."""
    vec = wp.types.vector(length=qb, dtype=float)

    def acc_free(best: vec, g: float, off: int):
        # All qb voxels free: a candidate offers max(g, 0) (its own distance if free, 0 if occupied).
        b = vec(best)
        h = wp.max(g, 0.0)
        for j in range(wp.static(qb)):
            d = float(off - j)
            b[j] = wp.min(b[j], h + d * d)
        return b

    def acc_mixed(best: vec, me: vec, g: float, off: int):
        b = vec(best)
        hp = wp.max(g, 0.0)
        hn = wp.max(-g, 0.0)
        for j in range(wp.static(qb)):
            d = float(off - j)
            b[j] = wp.min(b[j], wp.where(me[j] > 0.5, hn, hp) + d * d)
        return b

    for f in (acc_free, acc_mixed):
        f.__name__ = f.__qualname__ = f"esdf_{f.__name__}_{qb}"
    return vec, wp.func(acc_free), wp.func(acc_mixed)


@functools.lru_cache(maxsize=None)
def _pair_acc(qh: int):
    """window_pass_c's packed helper for 2 qh voxels a thread: offer candidate g (an
    integer) at offset ``off`` from the thread's first voxel to its qh pairs (lanes
    voxel 2 m and 2 m + 1, squared offsets as constants where ``off`` is one)."""
    ivec = wp.types.vector(length=qh, dtype=int)

    def acc_pairs(pk: ivec, g: int, off: int):
        p = ivec(pk)
        hh = wp.max(g, 0) * 65537  # max(g, 0) in both lanes
        for m in range(wp.static(qh)):
            d0 = off - 2 * m
            d1 = d0 - 1
            p[m] = addmin16x2(hh, d0 * d0 | ((d1 * d1) << 16), p[m])
        return p

    acc_pairs.__name__ = acc_pairs.__qualname__ = f"esdf_acc_pairs_{qh}"
    return ivec, wp.func(acc_pairs)


@functools.lru_cache(maxsize=None)
def window_pass_c(qb: int, reach: int, n: int, inner: int, packed: bool = False):
    """The window pass for lines of ``n`` voxels ``inner`` apart, with the reach, the
    shape and the offsets compile-time constants, a 1D launch of outer * ceil(n / qb) *
    inner threads (thread (o, qi, i): voxels qi * qb .. + qb - 1 of line (o, i)), for any
    g storage (float or compact). Warp's multi-dimensional launches unravel the thread
    index with 64-bit divisions; here the divisors are constants.

    ``packed`` (compact g, even qb, cap + (reach + qb - 1)^2 < 2^15): a thread whose voxels
    are all free (most) keeps its squared distances as integer pairs, two 16-bit lanes an
    int, and offers each candidate to two voxels at once with one lane-wise add and min
    (addmin16x2: an add and a min.s16x2 on sm_90) instead of a float add and min each:
    ncu put the float pass at 85 % of the SM's issue rate. Same integers, same output."""
    vec, acc_free, acc_mixed = _window_acc(qb)
    nq = -(-n // qb)
    assert not packed or qb % 2 == 0
    qh = max(qb // 2, 1)
    ivec, acc_pairs = _pair_acc(qh)

    def window_pass_c(
        # Data in: g as _scan_pass reads it (float or compact)
        g_in: wp.array(dtype=Any),
        cap: float,
        final: int,
        resolution: float,
        far: float,
        truncation: float,
        # Out: g after this pass (not final), or the signed distance in metres (final)
        g_out: wp.array(dtype=Any),
        m_out: wp.array(dtype=float),
    ):
        # window_pass's candidates and min, for a fixed reach, unrolled. A thread whose
        # window lies inside the line loads at constant offsets from its first voxel; one
        # at an end reads the end voxel for offsets outside the line, itself a candidate
        # at a smaller offset, so the larger offset adds a value no smaller than one
        # already offered. Threads whose voxels are all free (most) skip the kind select.
        t = wp.tid()
        i = t % wp.static(inner)
        r = t // wp.static(inner)
        qi = r % wp.static(nq)
        o = r // wp.static(nq)
        base = o * wp.static(n * inner) + i
        q0 = qi * wp.static(qb)
        p0 = base + q0 * wp.static(inner)
        best = vec()
        me = vec()
        occ = int(0)
        for j in range(wp.static(qb)):
            f = _ldg(g_in, base + wp.min(q0 + j, wp.static(n - 1)) * wp.static(inner))
            if f < 0.0:
                me[j] = 1.0
                occ = 1
            best[j] = wp.min(wp.abs(f), cap)
        inside = q0 >= wp.static(reach) and q0 <= wp.static(n - qb - reach)
        if wp.static(packed):
            if occ == 0:
                pk = ivec()
                for m in range(wp.static(qh)):
                    pk[m] = int(best[2 * m]) | (int(best[2 * m + 1]) << 16)
                if inside:
                    for off in range(wp.static(-reach), wp.static(qb + reach)):
                        pk = acc_pairs(pk, _ldi(g_in, p0 + off * wp.static(inner)), off)
                else:
                    for off in range(wp.static(-reach), wp.static(qb + reach)):
                        c = wp.clamp(q0 + off, 0, wp.static(n - 1))
                        pk = acc_pairs(pk, _ldi(g_in, base + c * wp.static(inner)), off)
                for m in range(wp.static(qh)):
                    best[2 * m] = small_int_to_float(pk[m] & 65535)
                    best[2 * m + 1] = small_int_to_float(pk[m] >> 16)
            else:
                for off in range(wp.static(-reach), wp.static(qb + reach)):
                    c = wp.clamp(q0 + off, 0, wp.static(n - 1))
                    best = acc_mixed(best, me, _ldg(g_in, base + c * wp.static(inner)), off)
        elif inside:
            if occ == 0:
                for off in range(wp.static(-reach), wp.static(qb + reach)):
                    best = acc_free(best, _ldg(g_in, p0 + off * wp.static(inner)), off)
            else:
                for off in range(wp.static(-reach), wp.static(qb + reach)):
                    best = acc_mixed(best, me, _ldg(g_in, p0 + off * wp.static(inner)), off)
        else:
            if occ == 0:
                for off in range(wp.static(-reach), wp.static(qb + reach)):
                    c = wp.clamp(q0 + off, 0, wp.static(n - 1))
                    best = acc_free(best, _ldg(g_in, base + c * wp.static(inner)), off)
            else:
                for off in range(wp.static(-reach), wp.static(qb + reach)):
                    c = wp.clamp(q0 + off, 0, wp.static(n - 1))
                    best = acc_mixed(best, me, _ldg(g_in, base + c * wp.static(inner)), off)
        for j in range(wp.static(qb)):
            q = q0 + j
            if q < wp.static(n):
                tt = p0 + j * wp.static(inner)
                if final != 0:
                    if me[j] > 0.5:
                        m_out[tt] = _signed(True, 0.0, best[j], resolution, far, truncation)
                    else:
                        m_out[tt] = _signed(False, best[j], 0.0, resolution, far, truncation)
                elif me[j] > 0.5:
                    _stg(g_out, tt, -best[j])
                else:
                    _stg(g_out, tt, best[j])

    window_pass_c.__name__ = window_pass_c.__qualname__ = (f"esdf_window_pass_c_{qb}_{reach}_{n}_{inner}"
                                                           f"{'_p' if packed else ''}")
    return wp.kernel(enable_backward=False, module="unique",
                     module_options={"max_unroll": 2 * reach + qb + 1})(window_pass_c)


@wp.kernel
def _combine(
    # Data in:
    occ_in: wp.array(dtype=wp.uint8),
    d_occ_in: wp.array(dtype=float),
    d_free_in: wp.array(dtype=float),
    unknown_occupied: int,
    resolution: float,
    far: float,
    truncation: float,
    # Out:
    esdf_out: wp.array(dtype=float),
):
    t = wp.tid()
    o = _is_occ(int(occ_in[t]), unknown_occupied)
    esdf_out[t] = _signed(o, d_occ_in[t], d_free_in[t], resolution, far, truncation)


def free_memory(device: str = "cpu") -> int | None:
    """Bytes a new allocation on ``device`` can take: the CUDA device's free memory, or on
    the CPU the host's available memory and free swap (/proc/meminfo MemAvailable + SwapFree;
    else free pages from sysconf). None where it cannot be told (no check then)."""
    import os

    if str(device).startswith("cuda"):
        d = wp.get_device(device)
        return int(d.free_memory) if hasattr(d, "free_memory") else None
    try:
        # MemAvailable + SwapFree: what the host can give before an allocation fails (a
        # grid that only fits with swap is slow, not impossible).
        have = {}
        with open("/proc/meminfo") as f:
            for line in f:
                key = line.split(":")[0]
                if key in ("MemAvailable", "SwapFree"):
                    have[key] = int(line.split()[1]) * 1024  # kB
        if "MemAvailable" in have:
            return have["MemAvailable"] + have.get("SwapFree", 0)
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def check_grid_size(shape, batch: int = 1, *, device: str = "cpu", bytes_per_voxel: int = 40,
                    index_factor: int = 1):
    """Refuse grids that overflow int32 indexing or the device's memory (host memory on
    the CPU, see :func:`free_memory`), naming the dimension to reduce.

    Indices: up to index_factor x the voxel count must fit int32 (2: the wavefront's two
    key channels, entries channel * total + voxel), and so must the exact ESDF's envelope
    scratch, which holds n + 1 entries a line of the y or x pass (entry k of line l at
    k * lines + l, up to total + lines - 1 with lines = B * nz * nx or B * nz * ny)."""
    nx, ny, nz = (int(s) for s in shape)
    total = int(batch) * nx * ny * nz
    names = {"batch": int(batch), "nx": nx, "ny": ny, "nz": nz}
    biggest = max(names, key=names.get)
    limit = 2**31 - 1
    if int(index_factor) * total >= limit:
        raise ValueError(f"grid {batch}x{nx}x{ny}x{nz} has {total} voxels, more than int32 indexing allows "
                         f"({'2^31 - 1' if index_factor == 1 else f'(2^31 - 1) / {index_factor}'}); reduce {biggest} "
                         f"(now {names[biggest]})")
    scratch = total + int(batch) * nz * max(nx, ny)
    if scratch >= limit:
        raise ValueError(f"grid {batch}x{nx}x{ny}x{nz} has {total} voxels and its ESDF envelope scratch {scratch} "
                         f"entries (a line of the y or x pass holds n + 1), more than int32 indexing allows "
                         f"(2^31 - 1); reduce {biggest} (now {names[biggest]})")
    free = free_memory(device)
    need = total * int(bytes_per_voxel)
    if free is not None and need > free:
        what = "free on it" if str(device).startswith("cuda") else "available on the host"
        raise ValueError(f"grid {batch}x{nx}x{ny}x{nz} needs about {_bytes(need)} on {device}, more than the "
                         f"{_bytes(free)} {what}; reduce {biggest} (now {names[biggest]})")


def _bytes(n: int) -> str:
    return f"{n / 2**30:.1f} GiB" if n >= 2**30 else f"{n / 2**20:.1f} MiB"


def cap_reach(truncation, resolution: float, longest: int):
    """(cap, reach) of a field truncated at ``truncation`` m: squared distances (voxel^2)
    are integers, and every one above (T / res)^2 reads T after the clamp, so the passes
    may clamp g at cap, the least integer above (T / res)^2 (raised where float32 would
    see res * sqrt(cap) < T: the clamp must read T), and look no farther than reach =
    floor(sqrt(cap)) voxels ((reach + 1)^2 > cap). T = 2 m at 0.2 m: cap 101, reach 10.
    Untruncated: no cap, the longest line."""
    if not truncation:
        return _NONE, int(longest)
    k2 = (float(truncation) / float(resolution)) ** 2
    cap = math.floor(k2) + 1.0
    # (the kernels clamp res * sqrt(g) in float32: a cap just above k2 can round below T)
    res32, t32 = np.float32(resolution), np.float32(truncation)
    while res32 * np.sqrt(np.float32(cap)) < t32:
        cap += 1.0
    return cap, int(math.floor(math.sqrt(cap)))


class ExactEsdf:
    """Exact signed distance for a batch of B grids of shape (nx, ny, nz) on one device.

    Owns its scratch buffers (allocated once). ``compute(occ)`` takes a uint8 array of
    shape (B, nx, ny, nz) (wp.array or numpy) and returns the float32 ESDF (B, nx, ny, nz)
    in metres, as a wp.array on the device (``out`` reused when given).
    """

    def __init__(self, shape, resolution: float, *, batch: int = 1, device: str = "cpu", method: str = "auto",
                 first_axis: str = "mask", window: int = 32, window_qb: int = QB, window_qb_z: int = 8,
                 passes: str = "compact", window_packed: bool = True):
        self.shape = tuple(int(s) for s in shape)
        self.batch = int(batch)
        self.resolution = float(resolution)
        self.device = device
        check_grid_size(self.shape, self.batch, device=device)
        nx, ny, nz = self.shape
        total = self.batch * nx * ny * nz
        self.total = total
        # Envelope scratch: the y pass has B*nx*nz lines of ny (+1) entries, the x pass
        # B*ny*nz lines of nx (+1); size for the larger of the two, not the product of maxima.
        scratch = max(self.batch * nx * nz * (ny + 1), self.batch * ny * nz * (nx + 1))
        self.far = self.resolution * math.sqrt(nx * nx + ny * ny + nz * nz)
        # "scan": per-voxel passes (many threads, work bounded by the distance or the
        # truncation: the GPU's choice); "envelope": per-line O(n) passes (one CPU thread).
        if method not in ("auto", "scan", "envelope"):
            raise ValueError(f"ExactEsdf: method {method!r}; use auto, scan or envelope")
        self.method = ("scan" if str(device).startswith("cuda") else "envelope") if method == "auto" else method
        # The scan method's first (z) pass: "scan" (a thread per voxel scanning outwards,
        # O(n) a voxel, at most sqrt(cap) voxels for a truncated field), "sweep" (a thread
        # per line, two sweeps, O(n) a line) or "window" (the default: a truncated field's
        # z lines window_qb_z voxels a thread, each voxel within reach read once; an
        # untruncated one sweeps); same values. Then the y and x passes: a truncated field
        # whose reach floor(sqrt(cap)) is at most ``window`` voxels takes the window passes
        # (window_qb voxels a thread, each candidate loaded once), others _scan_pass.
        # Defaults measured on an H200 (docs/benchmarks.md, 2026-12-21; all variants
        # bitwise equal): 1024 local maps 100x100x30 at T = 2 m 15.16 -> 8.84 ms, a 500 x
        # 500 x 100 map at T = 4 m 2.12 -> 1.22 ms; qb 8 / 16 were slower. Untruncated
        # (sweep, scan passes): 0.268 ms at 250x250x50 on an H200 (2026-12-17).
        # "mask" (the default): a truncated field's z window of window_qb_z voxels as a bit
        # mask, two bit scans a voxel (windows of up to 64 voxels: qb_z + 2 reach <= 64;
        # wider ones take "window"). H200, 1024 local maps (2026-12-21): the whole
        # transform 6.65 ms with "window", 5.56 with "mask".
        if first_axis not in ("scan", "sweep", "window", "mask"):
            raise ValueError(f"ExactEsdf: first_axis {first_axis!r}; use scan, sweep, window or mask")
        self.first_axis = first_axis
        self.window = int(window)  # 0: never the window passes
        self.window_qb = int(window_qb)
        self.window_qb_z = int(window_qb_z)
        # The passes of a truncated field: "loop" (first_window, window_pass: float g, the
        # shape and reach run-time values, so one module serves every shape: the
        # incremental update's windows of many sizes take it), "unrolled" (window_pass_c:
        # float g, shape and reach compile-time constants, a module each) or "compact"
        # (those on int8 / int16 g, see compact_store); the same output. The compile-time
        # kernels cost a JIT compile per grid shape (seconds), paid once per shape and
        # cached on disk.
        if passes not in ("loop", "unrolled", "compact"):
            raise ValueError(f"ExactEsdf: passes {passes!r}; use loop, unrolled or compact")
        self.passes = passes
        # compact g: window_pass_c's all-free threads on 16-bit integer pairs (False: floats; A/B)
        self.window_packed = bool(window_packed)
        if self.method == "scan":
            self._gbuf: dict = {}  # g storage ("f32", "i16", "i8") -> the two pass buffers, made on first use
        else:
            self._a = [wp.empty(total, dtype=float, device=device) for _ in range(2)]
            self._b = [wp.empty(total, dtype=float, device=device) for _ in range(2)]
            self._v = wp.empty(scratch, dtype=wp.int32, device=device)
            self._z = wp.empty(scratch, dtype=wp.float64, device=device)

    def compute(self, occ, *, unknown_occupied: bool = False, truncation: float | None = None, far=None, out=None):
        nx, ny, nz = self.shape
        B = self.batch
        if isinstance(occ, np.ndarray):
            if occ.dtype != np.uint8:
                raise ValueError(f"ExactEsdf: occupancy must be uint8 codes, got {occ.dtype}")
            occ = wp.array(np.ascontiguousarray(occ).reshape(-1), dtype=wp.uint8, device=self.device)
        flat = occ.reshape((self.total,)) if occ.ndim != 1 else occ
        if flat.shape[0] != self.total:
            raise ValueError(f"ExactEsdf: occupancy has {flat.shape[0]} voxels, expected {B}x{nx}x{ny}x{nz}")
        dev = self.device
        if truncation is not None and truncation <= 0:
            raise ValueError(f"ExactEsdf: truncation {truncation!r} must be > 0 (or None)")
        if truncation and far is not None and far < truncation:
            # Both methods then agree: voxels with no site and voxels farther than T read +-T.
            raise ValueError(f"ExactEsdf: far {far!r} must be >= truncation {truncation!r}")
        if self.method == "scan":
            cap, reach = self._cap_reach(truncation)
            g0, _ = self._buffers(self._store(truncation, reach, cap))
            fa = self.first_axis
            if fa == "sweep" or (fa in ("window", "mask") and not truncation):
                # (an untruncated line has no window)
                wp.launch(_sweep_first_axis_g, dim=B * nx * ny, inputs=[flat, int(unknown_occupied), nz],
                          outputs=[g0], device=dev)
            elif fa == "mask" and self.passes != "loop" and self.window_qb_z + 2 * min(nz, reach) <= 64:
                qz = self.window_qb_z
                wp.launch(first_mask(qz, nz, min(nz, reach)), dim=B * nx * ny * -(-nz // qz),
                          inputs=[flat, int(unknown_occupied), cap], outputs=[g0], device=dev)
            elif fa in ("window", "mask"):
                qz = self.window_qb_z
                wp.launch(first_window(qz), dim=(B * nx * ny, -(-nz // qz)),
                          inputs=[flat, int(unknown_occupied), nz, min(nz, reach), cap], outputs=[g0], device=dev)
            elif fa == "scan":
                wp.launch(_scan_first_axis, dim=(B * nx * ny, nz),
                          inputs=[flat, int(unknown_occupied), nz, min(nz, reach)], outputs=[g0], device=dev)
            return self.finish(truncation, far=far, out=out)
        a_o, a_f = self._a
        b_o, b_f = self._b
        # first pass: the signed field g (the scan method's) into a_o, read by the y pass
        # as two channels, max(g, 0) and max(-g, 0)
        wp.launch(_sweep_first_axis_g, dim=B * nx * ny, inputs=[flat, int(unknown_occupied), nz], outputs=[a_o],
                  device=dev)
        # y pass: lines (b, x, z), stride nz; outer = (b, x) with stride ny*nz, inner = z.
        wp.launch(_envelope_pass, dim=B * nx * nz,
                  inputs=[a_o, a_o, 1.0, -1.0, ny, nz, nz, 1, ny * nz, B * nx * nz, self._v, self._z],
                  outputs=[b_o, b_f], device=dev)
        # x pass: lines (b, y, z), stride ny*nz; outer = b with stride nx*ny*nz, inner = (y, z).
        wp.launch(_envelope_pass, dim=B * ny * nz,
                  inputs=[b_o, b_f, 1.0, 1.0, nx, ny * nz, ny * nz, 1, nx * ny * nz, B * ny * nz, self._v, self._z],
                  outputs=[a_o, a_f], device=dev)
        return self._finish(flat, a_o, a_f, unknown_occupied, truncation, far, out)

    def _cap_reach(self, truncation):
        return cap_reach(truncation, self.resolution, max(self.shape))

    def _windowed(self, truncation, reach) -> bool:
        return bool(truncation) and reach <= self.window

    def _store(self, truncation, reach, cap) -> str:
        # (the scan and sweep z passes write float g)
        compact = self.passes == "compact" and self.first_axis in ("window", "mask")
        return compact_store(cap) if compact and self._windowed(truncation, reach) else "f32"

    def _buffers(self, store: str):
        if store not in self._gbuf:
            self._gbuf[store] = tuple(wp.empty(self.total, dtype=_GTYPES[store], device=self.device)
                                      for _ in range(2))
        return self._gbuf[store]

    def finish(self, truncation=None, *, far=None, out=None):
        """The y and x passes (scan method) on the z pass's g; returns the ESDF (B, nx, ny,
        nz), metres."""
        nx, ny, nz = self.shape
        B = self.batch
        dev = self.device
        cap, reach = self._cap_reach(truncation)
        g0, g1 = self._buffers(self._store(truncation, reach, cap))
        out = wp.empty(self.total, dtype=float, device=dev) if out is None else out
        out_flat = out.reshape((self.total,)) if out.ndim != 1 else out
        far = float(self.far if far is None else far)
        tail = [self.resolution, far, float(truncation or 0.0)]
        qb = self.window_qb
        if self._windowed(truncation, reach) and self.passes == "loop":
            k = window_pass(qb)
            wp.launch(k, dim=(B * nx, -(-ny // qb), nz), inputs=[g0, ny, nz, reach, cap, 0] + tail, outputs=[g1],
                      device=dev)
            wp.launch(k, dim=(B, -(-nx // qb), ny * nz), inputs=[g1, nx, ny * nz, reach, cap, 1] + tail,
                      outputs=[out_flat], device=dev)
        elif self._windowed(truncation, reach):
            # (16-bit lanes: every candidate cap + the largest squared offset fits)
            pk = (self.window_packed and self._store(truncation, reach, cap) != "f32" and qb % 2 == 0
                  and cap + (reach + qb - 1) ** 2 < 2**15)
            wp.launch(window_pass_c(qb, reach, ny, nz, pk), dim=B * nx * -(-ny // qb) * nz,
                      inputs=[g0, cap, 0] + tail, outputs=[g1, out_flat], device=dev)
            wp.launch(window_pass_c(qb, reach, nx, ny * nz, pk), dim=B * -(-nx // qb) * ny * nz,
                      inputs=[g1, cap, 1] + tail, outputs=[g1, out_flat], device=dev)
        else:
            wp.launch(_scan_pass, dim=(B * nx, ny, nz), inputs=[g0, ny, nz, cap, 0] + tail, outputs=[g1], device=dev)
            # The x pass writes the signed metres directly (no separate combine pass).
            wp.launch(_scan_pass, dim=(B, nx, ny * nz), inputs=[g1, nx, ny * nz, cap, 1] + tail,
                      outputs=[out_flat], device=dev)
        return out_flat.reshape((B, nx, ny, nz))

    def _finish(self, flat, a_o, a_f, unknown_occupied, truncation, far, out):
        nx, ny, nz = self.shape
        B = self.batch
        dev = self.device
        if out is None:
            out = wp.empty(self.total, dtype=float, device=dev)
        out_flat = out.reshape((self.total,)) if out.ndim != 1 else out
        far = float(self.far if far is None else far)
        wp.launch(_combine, dim=self.total,
                  inputs=[flat, a_o, a_f, int(unknown_occupied), self.resolution, far, float(truncation or 0.0)],
                  outputs=[out_flat], device=dev)
        return out_flat.reshape((B, nx, ny, nz))


def esdf_reference(occ: np.ndarray, resolution: float, *, unknown_occupied: bool = False) -> np.ndarray:
    """scipy reference: res * (edt(free) - edt(occupied)) for one grid (nx, ny, nz)."""
    from scipy import ndimage

    o = (occ == OCCUPIED) | ((occ == UNKNOWN) & unknown_occupied)
    d_out = ndimage.distance_transform_edt(~o)  # free voxels: distance to nearest occupied
    d_in = ndimage.distance_transform_edt(o)  # occupied voxels: distance to nearest free
    return (resolution * np.where(o, -d_in, d_out)).astype(np.float32)
