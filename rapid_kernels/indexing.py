"""Flat-index decomposition for batched voxel grids without run-time integer division.

A per-voxel kernel over B maps of (nx, ny, nz) voxels recovers (map, i, j, k) from its
flat index. Divisions by sizes known only at run time compile to a ~20-instruction
sequence each on the GPU (four or more a voxel), which made the local maps' dense passes
instruction-bound. :class:`Grid` carries each divisor's magic multiplier, computed on the
host, so a quotient is one 64-bit multiply and a shift (Granlund and Montgomery's
round-up method, exact for every dividend below 2^31; grids are refused past int32
indexing by ``esdf.check_grid_size``).
"""

from __future__ import annotations

import os

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})

_N = 31  # dividends are non-negative int32


def by_rows(device) -> int:
    """1 on the CPU: the per-voxel kernels of the local maps (localmap.py, wavefront.py,
    occupancy.py) then run a thread per z row (one index decomposition and ring lookup a
    row; the same flat order, so the same results), 0 on CUDA, where a thread per voxel
    keeps a warp's accesses contiguous. ``RAPID_LOCALMAP_ROWS`` (0 or 1), where set,
    overrides it for A/B timing."""
    env = os.environ.get("RAPID_LOCALMAP_ROWS", "")
    if env in ("0", "1"):
        return int(env)
    return int(not str(device).startswith("cuda"))


@wp.struct
class Grid:
    """B maps of dims (nx, ny, nz) voxels, flat in C order (B, nx, ny, nz)."""

    dims: wp.vec3i
    V: int  # voxels a map
    total: int  # B * V
    # (multiplier, shift) pairs: n // d == (n * m) >> s for 0 <= n < 2^31.
    m_v: wp.uint64
    s_v: wp.uint64
    m_yz: wp.uint64
    s_yz: wp.uint64
    m_z: wp.uint64
    s_z: wp.uint64
    m_xy: wp.uint64
    s_xy: wp.uint64
    m_y: wp.uint64
    s_y: wp.uint64


def magic(d: int) -> tuple[int, int]:
    """(m, s) with n // d == (n * m) >> s for every 0 <= n < 2^31 (d >= 1, m < 2^33)."""
    d = int(d)
    if d < 1:
        raise ValueError(f"magic: divisor {d} must be >= 1")
    lg = (d - 1).bit_length()  # ceil(log2 d)
    return (1 << (_N + lg)) // d + 1, _N + lg


def make_grid(shape, batch: int) -> Grid:
    """The :class:`Grid` of ``batch`` maps of ``shape`` (nx, ny, nz) voxels."""
    nx, ny, nz = (int(v) for v in shape)
    g = Grid()
    g.dims = wp.vec3i(nx, ny, nz)
    g.V = nx * ny * nz
    g.total = int(batch) * g.V
    for name, d in (("v", g.V), ("yz", ny * nz), ("z", nz), ("xy", nx * ny), ("y", ny)):
        m, s = magic(d)
        setattr(g, "m_" + name, wp.uint64(m))
        setattr(g, "s_" + name, wp.uint64(s))
    return g


@wp.func
def udiv(n: int, m: wp.uint64, s: wp.uint64) -> int:
    """n // d for 0 <= n < 2^31, with (m, s) = magic(d)."""
    return int((wp.uint64(n) * m) >> s)


@wp.func
def voxel_of(t: int, g: Grid) -> wp.vec4i:
    """(map, i, j, k) of flat voxel index t."""
    b = udiv(t, g.m_v, g.s_v)
    r = t - b * g.V
    i = udiv(r, g.m_yz, g.s_yz)
    r2 = r - i * (g.dims[1] * g.dims[2])
    j = udiv(r2, g.m_z, g.s_z)
    return wp.vec4i(b, i, j, r2 - j * g.dims[2])


@wp.func
def row_of(r: int, g: Grid) -> wp.vec3i:
    """(map, i, j) of z row r (row r holds flat indices r * nz .. r * nz + nz - 1)."""
    b = udiv(r, g.m_xy, g.s_xy)
    q = r - b * (g.dims[0] * g.dims[1])
    i = udiv(q, g.m_y, g.s_y)
    return wp.vec3i(b, i, q - i * g.dims[1])


# Ring-buffer maps. A rolling map stores logical voxel (i, j, k) at physical
# ((i + oi) mod nx, (j + oj) mod ny, (k + ok) mod nz) with its ring offset (oi, oj, ok),
# each in [0, n): a roll by s (new[i] = old[i + s]) moves the offset by s and resets only
# the voxels that enter, instead of copying the whole map.


@wp.func
def wrap_add(i: int, o: int, n: int) -> int:
    """(i + o) mod n for 0 <= i, o < n."""
    p = i + o
    if p >= n:
        p = p - n
    return p


@wp.func
def ring_flat(b: int, i: int, j: int, k: int, dims: wp.vec3i, off: wp.vec3i) -> int:
    """Physical flat index of logical voxel (i, j, k) (each in [0, n)) of map b."""
    return ((b * dims[0] + wrap_add(i, off[0], dims[0])) * dims[1] + wrap_add(j, off[1], dims[1])) * dims[2] + \
        wrap_add(k, off[2], dims[2])


@wp.func
def ring_row(b: int, i: int, j: int, dims: wp.vec3i, off: wp.vec3i) -> int:
    """Physical flat index of logical (i, j, 0) with the z wrap left out: logical (i, j, k)
    is at ``ring_row(...) + wrap_add(k, off[2], nz)``."""
    return ((b * dims[0] + wrap_add(i, off[0], dims[0])) * dims[1] + wrap_add(j, off[1], dims[1])) * dims[2]


@wp.func
def entering(i: int, s: int, n: int) -> bool:
    """After a roll by s along an axis of n voxels (new[i] = old[i + s]), logical voxel i
    holds nothing of the old map."""
    return (s > 0 and i >= n - s) or (s < 0 and i < -s)


def roll_offsets(ring, shifts, shape):
    """New ring offsets (B, 3) int32 after rolls ``shifts`` (B, 3): (ring + s) mod n."""
    return np.mod(np.asarray(ring, np.int64) + np.asarray(shifts, np.int64), np.asarray(shape, np.int64)).astype(
        np.int32)
