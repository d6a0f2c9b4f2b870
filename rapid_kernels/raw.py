"""Unchecked element access for contiguous 1D Warp arrays, for hot kernel loops.

Warp's ``a[i]`` wraps negative indices and multiplies by the array's runtime stride on
every access (about 15 instructions a 3D load on sm_90); these native helpers read and
write ``a.data[i]`` directly. The caller guarantees a contiguous 1D array (a flat
``reshape`` of a contiguous one) and 0 <= i < len. Used by the SGM path passes and the
ESDF scans; their reference tests cover them on every device.
"""

from __future__ import annotations

import warp as wp


@wp.func_native("return reinterpret_cast<const uint8_t*>(a.data)[i];")
def raw_u8(a: wp.array(dtype=wp.uint8), i: int) -> wp.uint8:
    """Unchecked a[i]."""
    ...


@wp.func_native("return reinterpret_cast<const uint32_t*>(a.data)[i];")
def raw_u32(a: wp.array(dtype=wp.uint32), i: int) -> wp.uint32:
    """Unchecked a[i]."""
    ...


@wp.func_native("return reinterpret_cast<const float*>(a.data)[i];")
def raw_f32(a: wp.array(dtype=float), i: int) -> float:
    """Unchecked a[i]."""
    ...


# Row-based twins for 2D arrays whose whole size passes 2^31 elements (a chunk of SGM path
# volumes): the row offset is 64-bit (rows * the row stride in bytes), the index within a
# row a 32-bit int. The caller guarantees contiguous rows and 0 <= i < row length.
@wp.func_native("return reinterpret_cast<const uint8_t*>(reinterpret_cast<const char*>(a.data) + "
                "(long long)r * a.strides[0])[i];")
def raw2_u8(a: wp.array2d(dtype=wp.uint8), r: int, i: int) -> wp.uint8:
    """Unchecked a[r, i] of a 2D array with contiguous rows."""
    ...


@wp.func_native("reinterpret_cast<uint8_t*>(reinterpret_cast<char*>(a.data) + (long long)r * a.strides[0])[i] = v;")
def raw2_store_u8(a: wp.array2d(dtype=wp.uint8), r: int, i: int, v: wp.uint8):
    """Unchecked a[r, i] = v."""
    ...


@wp.func_native("reinterpret_cast<uint16_t*>(reinterpret_cast<char*>(a.data) + (long long)r * a.strides[0])[i] = v;")
def raw2_store_u16(a: wp.array2d(dtype=wp.uint16), r: int, i: int, v: wp.uint16):
    """Unchecked a[r, i] = v."""
    ...


# Warp-lane shuffles within segments of w lanes (CUDA only: the CPU runs a thread at a
# time, so there is nothing to exchange; kernels using these are CUDA specialisations,
# see sgm._Kernels.aggregate_otf with split > 1). The mask is this lane's own segment of
# w lanes (w a power of two below 32; Warp launches 1D blocks, so the lane is threadIdx.x
# mod 32): every lane of a segment runs the same shuffle, a launch's last warp may be
# partial but its segments are whole, and __activemask() would not promise that lanes
# split by an earlier branch have reconverged.
@wp.func_native("""
#if defined(__CUDA_ARCH__)
return __shfl_up_sync(((1u << w) - 1u) << ((threadIdx.x & 31u) & ~(unsigned(w) - 1u)), v, 1, w);
#else
return v;
#endif
""")
def shfl_up1(v: int, w: int) -> int:
    """v of the lane one below in its w-lane segment (its own v on the segment's first lane)."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
return __shfl_down_sync(((1u << w) - 1u) << ((threadIdx.x & 31u) & ~(unsigned(w) - 1u)), v, 1, w);
#else
return v;
#endif
""")
def shfl_down1(v: int, w: int) -> int:
    """v of the lane one above in its w-lane segment (its own v on the segment's last lane)."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
return __shfl_xor_sync(((1u << w) - 1u) << ((threadIdx.x & 31u) & ~(unsigned(w) - 1u)), v, m, w);
#else
return v;
#endif
""")
def shfl_xor(v: int, m: int, w: int) -> int:
    """v of lane (this lane ^ m) in its w-lane segment."""
    ...
