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


# Packed words of byte or uint16 rows (the SGM planar volumes keep 4 disparities per 32-bit
# word, see sgm._Kernels): word i of row r, 4-byte aligned, 0 <= 4 i < the row's bytes.
@wp.func_native("return reinterpret_cast<const uint32_t*>(reinterpret_cast<const char*>(a.data) + "
                "(long long)r * a.strides[0])[i];")
def raw2_u32w(a: wp.array2d(dtype=wp.uint8), r: int, i: int) -> wp.uint32:
    """Unchecked 32-bit word i of row r of a byte array with contiguous rows."""
    ...


@wp.func_native("reinterpret_cast<uint32_t*>(reinterpret_cast<char*>(a.data) + (long long)r * a.strides[0])[i] = v;")
def raw2_store_u32w(a: wp.array2d(dtype=wp.uint8), r: int, i: int, v: wp.uint32):
    """Unchecked: 32-bit word i of row r of a byte array = v."""
    ...


@wp.func_native("reinterpret_cast<uint32_t*>(reinterpret_cast<char*>(a.data) + (long long)r * a.strides[0])[i] = v;")
def raw2_store_u32h(a: wp.array2d(dtype=wp.uint16), r: int, i: int, v: wp.uint32):
    """Unchecked: 32-bit word i (uint16 elements 2 i, 2 i + 1) of row r of a uint16 array = v."""
    ...


@wp.func_native("return reinterpret_cast<const int8_t*>(a.data)[i];")
def raw_i8(a: wp.array(dtype=wp.int8), i: int) -> wp.int8:
    """Unchecked a[i]."""
    ...


@wp.func_native("return reinterpret_cast<const int16_t*>(a.data)[i];")
def raw_i16(a: wp.array(dtype=wp.int16), i: int) -> wp.int16:
    """Unchecked a[i]."""
    ...


# A small integer as float without the quarter-rate I2F conversion: for |v| < 2^22,
# 1.5 * 2^23 + v is exact in float32, whose bits are 0x4B400000 + v.
@wp.func_native("""
union { int i; float f; } u;
u.i = 0x4B400000 + v;
return u.f - 12582912.0f;
""")
def small_int_to_float(v: int) -> float:
    """float(v) for |v| < 2^22."""
    ...


# Bit scans of a 64-bit mask (x != 0): the index of the highest and of the lowest set bit.
@wp.func_native("""
#if defined(__CUDA_ARCH__)
return 63 - __clzll((long long)x);
#else
return 63 - __builtin_clzll((unsigned long long)x);
#endif
""")
def msb64(x: wp.uint64) -> int:
    """Index of the highest set bit of x (x != 0)."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
return __ffsll((long long)x) - 1;
#else
return __builtin_ctzll((unsigned long long)x);
#endif
""")
def lsb64(x: wp.uint64) -> int:
    """Index of the lowest set bit of x (x != 0)."""
    ...


# Byte i of an int32 array seen as bytes (little-endian: byte i lies in word i // 4), for
# per-voxel byte flags that atomics set a word at a time (occupancy's ray flags).
@wp.func_native("return (int)reinterpret_cast<const uint8_t*>(a.data)[i];")
def raw_byte(a: wp.array(dtype=wp.int32), i: int) -> int:
    """Unchecked byte i of a's data."""
    ...


@wp.func_native("reinterpret_cast<uint8_t*>(a.data)[i] = (uint8_t)v;")
def raw_store_byte(a: wp.array(dtype=wp.int32), i: int, v: int):
    """Unchecked: byte i of a's data = v (0-255)."""
    ...


# Two 16-bit lanes of an int (the ESDF window passes' packed pairs of squared distances,
# each lane 0 .. 32767, and so is each lane's sum): min(a + b, c) lane by lane. The add is
# a plain 32-bit add (no lane carries into the next); sm_90 has min.s16x2.
@wp.func_native("""
#if defined(__CUDA_ARCH__) && __CUDA_ARCH__ >= 900
int r = a + b;  // lane-wise: no lane's sum reaches 2^16, so no carry crosses lanes
asm("min.s16x2 %0, %0, %1;" : "+r"(r) : "r"(c));
return r;
#else
int lo = (a & 0xffff) + (b & 0xffff);
int hi = ((a >> 16) & 0xffff) + ((b >> 16) & 0xffff);
int clo = c & 0xffff;
int chi = (c >> 16) & 0xffff;
return (lo < clo ? lo : clo) | ((hi < chi ? hi : chi) << 16);
#endif
""")
def addmin16x2(a: int, b: int, c: int) -> int:
    """Lane-wise min(a + b, c) of two 16-bit lanes (each 0 .. 32767, sums too)."""
    ...
