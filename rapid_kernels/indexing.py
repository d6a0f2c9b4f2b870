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

import warp as wp

wp.set_module_options({"enable_backward": False})

_N = 31  # dividends are non-negative int32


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
