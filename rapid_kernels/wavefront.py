"""Incremental truncated ESDF by nearest-site wavefronts (spec 5.4, Algorithm 6).

The fast-marching / wavefront alternative to the windowed exact update of
:mod:`rapid_kernels.localmap`. Every voxel keeps, per sign channel, the nearest *site*
found so far (channel 0: occupied voxels, the distance of free space; channel 1: free
voxels, the depth inside obstacles) as one int32 key::

    key = d2 << 3 nb | (ox + R) << 2 nb | (oy + R) << nb | (oz + R)

with d2 the squared distance in voxels and (ox, oy, oz) the offset to the site, |o| <= R
= ceil(T / res). Keys order by distance first, so ``atomic_min`` keeps the nearest site
of the offers a voxel gets, ties broken by the offset bits (which offers arrive first
within a round can depend on thread order; see the last paragraph). Relative offsets keep a rolled
map's keys valid: keys and previous states are ring buffers (rapid_kernels.indexing), so
a roll moves the map's ring offset and rewrites only the voxels that enter and the keys
within R of a face whose site left. Only sites within the truncation T are kept
(d2 <= (T / res)^2); voxels with none read +-T.

An update works on what changed since the last one (the state diff, bounded per map by a
box kept on the device):

1. raise: voxels whose site stopped being a site (freed / newly occupied) drop their key
   and flag their neighbours (FIESTA's deletion step, done as a data-parallel pass over
   each map's change box grown by R, the only place such voxels can be);
2. lower: new sites and the still-valid neighbours of dropped voxels seed a wavefront;
   each round, every queued voxel offers its site to its 26 neighbours (atomic min), and
   the improved ones form the next round's queue, until no voxel improves;
3. the signed distance is rewritten inside the change box.

Nearest-site propagation on the 26-neighbourhood is the classic fast approximation
(Danielsson / FIESTA / voxblox): it equals the exact transform except in rare
configurations where a voxel's nearest site reaches it through no neighbour that holds
the same site, where it is off by a small fraction of a voxel: on random grids the
tests find none, on real maps ties do it (1 voxel of 3.1 M of a forest map, 0.014 m; a
crop of it is a strict expected failure in tests/test_kernels_wavefront.py).
:class:`rapid_kernels.localmap.IncrementalEsdf` is the exact variant.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from .esdf import _is_occ, check_grid_size
from .indexing import Grid, by_rows, entering, make_grid, ring_flat, ring_row, roll_offsets, row_of, voxel_of, wrap_add
from .localmap import grow_box

wp.set_module_options({"enable_backward": False})

NOSITE = wp.constant(0x7FFFFFFF)


@wp.func
def _flat(b: int, i: int, j: int, k: int, dims: wp.vec3i) -> int:
    """Flat index of voxel (i, j, k) of map b: (B, nx, ny, nz) in C order."""
    return ((b * dims[0] + i) * dims[1] + j) * dims[2] + k


@wp.func
def _inside(i: int, j: int, k: int, dims: wp.vec3i) -> bool:
    return i >= 0 and j >= 0 and k >= 0 and i < dims[0] and j < dims[1] and k < dims[2]


@wp.func
def _push(e: int, stamp: int, qmark: wp.array(dtype=wp.int32), q: wp.array(dtype=wp.int32),
          cnt: wp.array(dtype=wp.int32)):
    # One queue slot per entry and round: the first thread to stamp the entry enqueues it.
    # The plain read first skips the atomic where the entry is stamped already (stamps
    # only grow): neighbouring voxels offer to the same few entries.
    if qmark[e] < stamp:
        old = wp.atomic_max(qmark, e, stamp)
        if old < stamp:
            slot = wp.atomic_add(cnt, 0, 1)
            q[slot] = e


@wp.func
def _is_site(c: int, channel: int, unknown_occupied: int) -> bool:
    o = _is_occ(c, unknown_occupied)
    if channel == 0:
        return o
    return not o


@wp.kernel
def _wf_init(
    g: Grid,
    unknown_occupied: int,
    self_key: int,
    stamp: int,
    # Data in:
    ring_in: wp.array(dtype=wp.vec3i),
    state_in: wp.array(dtype=wp.uint8),
    # Out:
    keys_out: wp.array(dtype=wp.int32),
    prev_out: wp.array(dtype=wp.uint8),
    qmark_out: wp.array(dtype=wp.int32),
    q_out: wp.array(dtype=wp.int32),
    cnt_out: wp.array(dtype=wp.int32),
):
    # Every voxel is its own site in the channel it belongs to; only sites with a
    # neighbour of the other kind start the wavefront (interior sites cannot improve anyone).
    dims = g.dims
    total = g.total
    t = wp.tid()
    v4 = voxel_of(t, g)
    b = v4[0]
    i = v4[1]
    j = v4[2]
    k = v4[3]
    p = ring_flat(b, i, j, k, dims, ring_in[b])
    o = _is_occ(int(state_in[t]), unknown_occupied)
    prev_out[p] = state_in[t]
    border = bool(False)
    for dx in range(-1, 2):
        for dy in range(-1, 2):
            for dz in range(-1, 2):
                a = i + dx
                c = j + dy
                d = k + dz
                if _inside(a, c, d, dims):
                    if _is_occ(int(state_in[_flat(b, a, c, d, dims)]), unknown_occupied) != o:
                        border = True
    if o:
        keys_out[p] = self_key
        keys_out[total + p] = NOSITE
        if border:
            _push(t, stamp, qmark_out, q_out, cnt_out)
    else:
        keys_out[p] = NOSITE
        keys_out[total + p] = self_key
        if border:
            _push(total + t, stamp, qmark_out, q_out, cnt_out)


@wp.kernel
def _wf_diff_box(
    dims: wp.vec3i,
    unknown_occupied: int,
    # Data in:
    ring_in: wp.array(dtype=wp.vec3i),
    new_in: wp.array(dtype=wp.uint8),
    prev_in: wp.array(dtype=wp.uint8),
    # Out: per map [min i, min j, min k, max i, max j, max k] (atomic)
    box_out: wp.array2d(dtype=wp.int32),
):
    # localmap._diff_box with the previous state stored in ring order (a thread a z row).
    b, i, j = wp.tid()
    base = ((b * dims[0] + i) * dims[1] + j) * dims[2]
    off = ring_in[b]
    pbase = ring_row(b, i, j, dims, off)
    kmin = int(1 << 30)
    kmax = int(-1)
    for k in range(dims[2]):
        oa = _is_occ(int(new_in[base + k]), unknown_occupied)
        oc = _is_occ(int(prev_in[pbase + wrap_add(k, off[2], dims[2])]), unknown_occupied)
        if oa != oc:
            kmin = wp.min(kmin, k)
            kmax = k
    if kmax >= 0:
        grow_box(box_out, b, i, j, kmin, kmax)


@wp.kernel
def _wf_boxes(
    dims: wp.vec3i,
    grow: int,
    # Data in:
    box_in: wp.array2d(dtype=wp.int32),
    rolled_in: wp.array(dtype=wp.int32),
    # Out:
    a_lo_out: wp.array(dtype=wp.vec3i),
    a_hi_out: wp.array(dtype=wp.vec3i),
    c_lo_out: wp.array(dtype=wp.vec3i),
    c_hi_out: wp.array(dtype=wp.vec3i),
):
    # A box: where a voxel's state or its site's state can have changed (changes + R).
    # C box: A grown by one (neighbours of dropped voxels), or the whole map after a roll.
    b = wp.tid()
    zero = wp.vec3i(0, 0, 0)
    if box_in[b, 3] < 0:
        a_lo_out[b] = zero
        a_hi_out[b] = zero
    else:
        a_lo_out[b] = wp.vec3i(wp.max(box_in[b, 0] - grow, 0), wp.max(box_in[b, 1] - grow, 0),
                               wp.max(box_in[b, 2] - grow, 0))
        a_hi_out[b] = wp.vec3i(wp.min(box_in[b, 3] + 1 + grow, dims[0]), wp.min(box_in[b, 4] + 1 + grow, dims[1]),
                               wp.min(box_in[b, 5] + 1 + grow, dims[2]))
    if rolled_in[b] != 0:
        c_lo_out[b] = zero
        c_hi_out[b] = dims
    elif box_in[b, 3] < 0:
        c_lo_out[b] = zero
        c_hi_out[b] = zero
    else:
        g = grow + 1
        c_lo_out[b] = wp.vec3i(wp.max(box_in[b, 0] - g, 0), wp.max(box_in[b, 1] - g, 0), wp.max(box_in[b, 2] - g, 0))
        c_hi_out[b] = wp.vec3i(wp.min(box_in[b, 3] + 1 + g, dims[0]), wp.min(box_in[b, 4] + 1 + g, dims[1]),
                               wp.min(box_in[b, 5] + 1 + g, dims[2]))


@wp.func
def _in_box(i: int, j: int, k: int, lo: wp.vec3i, hi: wp.vec3i) -> bool:
    return i >= lo[0] and j >= lo[1] and k >= lo[2] and i < hi[0] and j < hi[1] and k < hi[2]


@wp.func
def _mark_around(b: int, i: int, j: int, k: int, dims: wp.vec3i, u: int, nbmark: wp.array(dtype=wp.int32),
                 cand: wp.array(dtype=wp.int32), ccnt: wp.array(dtype=wp.int32)):
    # Flag the 26-neighbourhood for re-seeding: each voxel enters this update's candidate
    # list once (the first thread to stamp it with u appends it), so the re-seed reads the
    # list instead of scanning every voxel's flag.
    for dx in range(-1, 2):
        for dy in range(-1, 2):
            for dz in range(-1, 2):
                if _inside(i + dx, j + dy, k + dz, dims):
                    e = _flat(b, i + dx, j + dy, k + dz, dims)
                    # plain read first: a dropped region's voxels flag each other's
                    # neighbours, so most of the 27 are flagged already (marks only grow)
                    if nbmark[e] < u:
                        if wp.atomic_max(nbmark, e, u) < u:
                            cand[wp.atomic_add(ccnt, 0, 1)] = e


@wp.func
def _raise_at(t: int, p: int, b: int, i: int, j: int, k: int, dims: wp.vec3i, total: int, unknown_occupied: int,
              R: int, nb: int, self_key: int, u: int, stamp: int,
              state_in: wp.array(dtype=wp.uint8), a_lo_in: wp.array(dtype=wp.vec3i),
              a_hi_in: wp.array(dtype=wp.vec3i), keys_out: wp.array(dtype=wp.int32),
              prev_out: wp.array(dtype=wp.uint8), nbmark_out: wp.array(dtype=wp.int32),
              cand_out: wp.array(dtype=wp.int32), ccnt_out: wp.array(dtype=wp.int32),
              qmark_out: wp.array(dtype=wp.int32), q_out: wp.array(dtype=wp.int32), cnt_out: wp.array(dtype=wp.int32)):
    # Logical voxel t, stored at p.
    if not _in_box(i, j, k, a_lo_in[b], a_hi_in[b]):
        return
    cs = int(state_in[t])
    prev_out[p] = state_in[t]  # outside the box the states are equal already
    mask = (1 << nb) - 1
    for ch in range(2):
        key = keys_out[ch * total + p]
        if _is_site(cs, ch, unknown_occupied):
            if key != self_key:  # a new site: it starts a wave
                keys_out[ch * total + p] = self_key
                _push(ch * total + t, stamp, qmark_out, q_out, cnt_out)
        elif key != NOSITE:
            si = i + ((key >> (2 * nb)) & mask) - R
            sj = j + ((key >> nb) & mask) - R
            sk = k + (key & mask) - R
            if not _is_site(int(state_in[_flat(b, si, sj, sk, dims)]), ch, unknown_occupied):
                keys_out[ch * total + p] = NOSITE
                _mark_around(b, i, j, k, dims, u, nbmark_out, cand_out, ccnt_out)


@wp.kernel
def _wf_raise(
    g: Grid,
    unknown_occupied: int,
    R: int,
    nb: int,
    self_key: int,
    u: int,
    stamp: int,
    rows: int,
    # Data in:
    ring_in: wp.array(dtype=wp.vec3i),
    state_in: wp.array(dtype=wp.uint8),
    a_lo_in: wp.array(dtype=wp.vec3i),
    a_hi_in: wp.array(dtype=wp.vec3i),
    # Out:
    keys_out: wp.array(dtype=wp.int32),
    prev_out: wp.array(dtype=wp.uint8),
    nbmark_out: wp.array(dtype=wp.int32),
    cand_out: wp.array(dtype=wp.int32),
    ccnt_out: wp.array(dtype=wp.int32),
    qmark_out: wp.array(dtype=wp.int32),
    q_out: wp.array(dtype=wp.int32),
    cnt_out: wp.array(dtype=wp.int32),
):
    dims = g.dims
    total = g.total
    tid = wp.tid()
    if rows != 0:
        v = row_of(tid, g)
        off = ring_in[v[0]]
        pbase = ring_row(v[0], v[1], v[2], dims, off)
        for k in range(dims[2]):
            _raise_at(tid * dims[2] + k, pbase + wrap_add(k, off[2], dims[2]), v[0], v[1], v[2], k, dims, total,
                      unknown_occupied, R, nb, self_key, u, stamp, state_in, a_lo_in, a_hi_in, keys_out, prev_out,
                      nbmark_out, cand_out, ccnt_out, qmark_out, q_out, cnt_out)
    else:
        v4 = voxel_of(tid, g)
        _raise_at(tid, ring_flat(v4[0], v4[1], v4[2], v4[3], dims, ring_in[v4[0]]), v4[0], v4[1], v4[2], v4[3], dims,
                  total, unknown_occupied, R, nb, self_key, u, stamp, state_in, a_lo_in, a_hi_in, keys_out, prev_out,
                  nbmark_out, cand_out, ccnt_out, qmark_out, q_out, cnt_out)


@wp.kernel
def _wf_reseed(
    g: Grid,
    stamp: int,
    # Data in:
    ring_in: wp.array(dtype=wp.vec3i),
    c_lo_in: wp.array(dtype=wp.vec3i),
    c_hi_in: wp.array(dtype=wp.vec3i),
    cand_in: wp.array(dtype=wp.int32),
    keys_in: wp.array(dtype=wp.int32),
    # Out:
    qmark_out: wp.array(dtype=wp.int32),
    q_out: wp.array(dtype=wp.int32),
    cnt_out: wp.array(dtype=wp.int32),
):
    # Voxels next to a dropped one (this update's candidate list) offer their (still
    # valid) sites again.
    total = g.total
    t = cand_in[wp.tid()]
    v4 = voxel_of(t, g)
    b = v4[0]
    if not _in_box(v4[1], v4[2], v4[3], c_lo_in[b], c_hi_in[b]):
        return
    p = ring_flat(b, v4[1], v4[2], v4[3], g.dims, ring_in[b])
    for ch in range(2):
        if keys_in[ch * total + p] != NOSITE:
            _push(ch * total + t, stamp, qmark_out, q_out, cnt_out)


@wp.kernel
def _wf_lower(
    g: Grid,
    R: int,
    nb: int,
    cap: int,
    stamp: int,
    # Data in:
    ring_in: wp.array(dtype=wp.vec3i),
    q_in: wp.array(dtype=wp.int32),
    # Out:
    keys_out: wp.array(dtype=wp.int32),
    qmark_out: wp.array(dtype=wp.int32),
    q_out: wp.array(dtype=wp.int32),
    cnt_out: wp.array(dtype=wp.int32),
):
    # Queue entries are logical (channel * total + voxel); keys are stored in ring order.
    dims = g.dims
    total = g.total
    e = q_in[wp.tid()]
    ch = int(0)
    t = e
    if e >= total:
        ch = 1
        t = e - total
    v4 = voxel_of(t, g)
    b = v4[0]
    i = v4[1]
    j = v4[2]
    k = v4[3]
    off = ring_in[b]
    kbase = ch * total
    nx = dims[0]
    ny = dims[1]
    nz = dims[2]
    pi = wrap_add(i, off[0], nx)
    pj = wrap_add(j, off[1], ny)
    pk = wrap_add(k, off[2], nz)
    key = keys_out[kbase + ((b * nx + pi) * ny + pj) * nz + pk]
    if key == NOSITE:
        return
    mask = (1 << nb) - 1
    ox = ((key >> (2 * nb)) & mask) - R
    oy = ((key >> nb) & mask) - R
    oz = (key & mask) - R
    # Neighbours in logical coordinates (a, c, d), stored at (pa, pc, pd) (one wrap an axis,
    # the row bases hoisted); a candidate no better than the neighbour's key skips the
    # atomic (most do: on a GPU that spares the contended atomics).
    for dx in range(-1, 2):
        a = i + dx
        if a >= 0 and a < nx:
            pa = pi + dx
            if pa < 0:
                pa = pa + nx
            elif pa >= nx:
                pa = pa - nx
            px = ox - dx
            for dy in range(-1, 2):
                c = j + dy
                if c >= 0 and c < ny:
                    pc = pj + dy
                    if pc < 0:
                        pc = pc + ny
                    elif pc >= ny:
                        pc = pc - ny
                    py = oy - dy
                    prow = kbase + ((b * nx + pa) * ny + pc) * nz
                    lrow = kbase + ((b * nx + a) * ny + c) * nz
                    for dz in range(-1, 2):
                        d = k + dz
                        if d >= 0 and d < nz:
                            # The same site seen from the neighbour: offset o - dn.
                            pz = oz - dz
                            d2 = px * px + py * py + pz * pz
                            if d2 <= cap:
                                pd = pk + dz
                                if pd < 0:
                                    pd = pd + nz
                                elif pd >= nz:
                                    pd = pd - nz
                                cand = (d2 << (3 * nb)) | ((px + R) << (2 * nb)) | ((py + R) << nb) | (pz + R)
                                if cand < keys_out[prow + pd]:
                                    old = wp.atomic_min(keys_out, prow + pd, cand)
                                    if cand < old:
                                        _push(lrow + d, stamp, qmark_out, q_out, cnt_out)


@wp.func
def _combine_at(t: int, p: int, b: int, i: int, j: int, k: int, total: int, unknown_occupied: int, nb: int,
                resolution: float, truncation: float, state_in: wp.array(dtype=wp.uint8),
                keys_in: wp.array(dtype=wp.int32), c_lo_in: wp.array(dtype=wp.vec3i), c_hi_in: wp.array(dtype=wp.vec3i),
                esdf_out: wp.array(dtype=float)):
    # Logical voxel t, stored at p.
    if not _in_box(i, j, k, c_lo_in[b], c_hi_in[b]):
        return
    d = float(0.0)
    key = int(0)
    if _is_occ(int(state_in[t]), unknown_occupied):
        key = keys_in[total + p]
        d = -truncation
        if key != NOSITE:
            d = -resolution * wp.sqrt(float(key >> (3 * nb)))
    else:
        key = keys_in[p]
        d = truncation
        if key != NOSITE:
            d = resolution * wp.sqrt(float(key >> (3 * nb)))
    esdf_out[t] = wp.clamp(d, -truncation, truncation)


@wp.kernel
def _wf_combine(
    g: Grid,
    unknown_occupied: int,
    nb: int,
    resolution: float,
    truncation: float,
    rows: int,
    # Data in:
    ring_in: wp.array(dtype=wp.vec3i),
    state_in: wp.array(dtype=wp.uint8),
    keys_in: wp.array(dtype=wp.int32),
    c_lo_in: wp.array(dtype=wp.vec3i),
    c_hi_in: wp.array(dtype=wp.vec3i),
    # Out:
    esdf_out: wp.array(dtype=float),
):
    dims = g.dims
    total = g.total
    tid = wp.tid()
    if rows != 0:
        v = row_of(tid, g)
        off = ring_in[v[0]]
        pbase = ring_row(v[0], v[1], v[2], dims, off)
        for k in range(dims[2]):
            _combine_at(tid * dims[2] + k, pbase + wrap_add(k, off[2], dims[2]), v[0], v[1], v[2], k, total,
                        unknown_occupied, nb, resolution, truncation, state_in, keys_in, c_lo_in, c_hi_in, esdf_out)
    else:
        v4 = voxel_of(tid, g)
        _combine_at(tid, ring_flat(v4[0], v4[1], v4[2], v4[3], dims, ring_in[v4[0]]), v4[0], v4[1], v4[2], v4[3],
                    total, unknown_occupied, nb, resolution, truncation, state_in, keys_in, c_lo_in, c_hi_in, esdf_out)


@wp.func
def _ring_roll_at(b: int, i: int, j: int, k: int, enter: bool, edge: bool, dims: wp.vec3i, total: int,
                  unknown_occupied: int, R: int, nb: int, self_key: int, u: int, off: wp.vec3i,
                  keys: wp.array(dtype=wp.int32), prev: wp.array(dtype=wp.uint8), nbmark_out: wp.array(dtype=wp.int32),
                  cand_out: wp.array(dtype=wp.int32), ccnt_out: wp.array(dtype=wp.int32)):
    # Logical voxel (i, j, k) of map b after its ring offset moved: an entering voxel is
    # UNKNOWN; a key whose site left the map is dropped; both flag their neighbourhood
    # for re-seeding (the rules of a copying roll, new[i] = old[i + s]).
    p = ring_flat(b, i, j, k, dims, off)
    lost = bool(False)
    if enter:
        prev[p] = wp.uint8(2)
        lost = True
        for ch in range(2):
            key = NOSITE
            if _is_site(2, ch, unknown_occupied):
                key = self_key
            keys[ch * total + p] = key
    elif edge:
        mask = (1 << nb) - 1
        for ch in range(2):
            key = keys[ch * total + p]
            if key != NOSITE:
                a = i + ((key >> (2 * nb)) & mask) - R
                c = j + ((key >> nb) & mask) - R
                d = k + (key & mask) - R
                if not _inside(a, c, d, dims):
                    keys[ch * total + p] = NOSITE
                    lost = True
    if lost:
        _mark_around(b, i, j, k, dims, u, nbmark_out, cand_out, ccnt_out)


@wp.func
def _near_face(i: int, s: int, n: int, R: int) -> bool:
    # After a roll by s, only voxels within R of the face the content moved towards can
    # have their site (|offset| <= R) outside the map.
    return (s > 0 and i < R) or (s < 0 and i >= n - R)


@wp.kernel
def _wf_ring_roll(
    g: Grid,
    unknown_occupied: int,
    R: int,
    nb: int,
    self_key: int,
    u: int,
    # Model:
    shift_in: wp.array(dtype=wp.vec3i),
    ring_in: wp.array(dtype=wp.vec3i),
    # Data in/out (ring order):
    keys: wp.array(dtype=wp.int32),
    prev: wp.array(dtype=wp.uint8),
    # Out:
    nbmark_out: wp.array(dtype=wp.int32),
    cand_out: wp.array(dtype=wp.int32),
    ccnt_out: wp.array(dtype=wp.int32),
):
    # Thread per logical z row; rows that neither enter nor lie near a face skip to their
    # z ends (only a z roll touches them).
    v = row_of(wp.tid(), g)
    b = v[0]
    s = shift_in[b]
    if s[0] == 0 and s[1] == 0 and s[2] == 0:
        return
    dims = g.dims
    enter_row = entering(v[1], s[0], dims[0]) or entering(v[2], s[1], dims[1])
    edge_row = _near_face(v[1], s[0], dims[0], R) or _near_face(v[2], s[1], dims[1], R)
    if not enter_row and not edge_row and s[2] == 0:
        return
    off = ring_in[b]
    for k in range(dims[2]):
        enter = enter_row or entering(k, s[2], dims[2])
        edge = edge_row or _near_face(k, s[2], dims[2], R)
        if enter or edge:
            _ring_roll_at(b, v[1], v[2], k, enter, edge, dims, g.total, unknown_occupied, R, nb, self_key, u, off,
                          keys, prev, nbmark_out, cand_out, ccnt_out)


class WavefrontEsdf:
    """Truncated signed ESDF of B maps, kept up to date by nearest-site wavefronts.

    shape (nx, ny, nz) voxels, resolution m, truncation T m (> 0; T / res <= 31 voxels,
    so a key fits int32). ``esdf`` is the (B*nx*ny*nz,) float32 field in metres, in
    [-T, T], positive in free space; occupancy codes as in :mod:`rapid_kernels.esdf`
    (unknown counts as free, or as occupied with ``unknown_occupied``).

    ``update(state, shifts=...)`` follows the maps' rolls (the state must already be the
    rolled one) and the occupancy changes since the last update. The keys and previous
    states are ring buffers (:mod:`rapid_kernels.indexing`): a roll moves a map's ring
    offset and touches only the voxels that enter and those within R of a face, instead
    of copying the map; ``state`` and ``esdf`` stay in logical order. The rounds of the
    wavefront read one counter back to the host each (so the update is not yet
    capturable in a CUDA graph); ``last_rounds`` and ``last_window_voxels`` say how much
    work the last update did.
    """

    def __init__(self, shape, resolution: float, truncation: float, *, batch: int = 1, device: str = "cpu",
                 unknown_occupied: bool = False, max_rounds: int | None = None, rows: int | None = None):
        self.shape = tuple(int(s) for s in shape)
        self.batch = int(batch)
        self.res = float(resolution)
        self.trunc = float(truncation)
        if not self.trunc > 0:
            raise ValueError(f"WavefrontEsdf: truncation {truncation!r} must be > 0")
        self.R = int(math.ceil(self.trunc / self.res - 1e-9))
        if self.R > 31:
            raise ValueError(f"WavefrontEsdf: truncation / resolution = {self.trunc / self.res:g} voxels, at most 31 "
                             f"fit the int32 key; reduce truncation or use IncrementalEsdf")
        # keys 8, two queue marks 8, two queues 16, prev 1, esdf 4, neighbour marks 4 bytes a voxel
        check_grid_size(self.shape, self.batch, device=device, bytes_per_voxel=41, index_factor=2)
        self.nb = int(2 * self.R).bit_length()
        self.cap = int(math.floor((self.trunc / self.res) ** 2 + 1e-6))
        self.self_key = (self.R << (2 * self.nb)) | (self.R << self.nb) | self.R
        self.device = device
        self.rows = by_rows(device) if rows is None else int(rows)  # code path only (see indexing.by_rows)
        self.unknown_occupied = bool(unknown_occupied)
        self.V = int(np.prod(self.shape))
        self.total = self.batch * self.V
        self.grid = make_grid(self.shape, self.batch)
        # A wave travels one voxel (Chebyshev) a round and no farther than R; the bound only
        # stops a runaway loop, a converged update needs about R + 2 rounds.
        self.max_rounds = int(max_rounds) if max_rounds else 8 * (self.R + 2)
        n = self.total
        dev = device
        self.keys = wp.empty(2 * n, dtype=wp.int32, device=dev)
        self.prev = wp.zeros(n, dtype=wp.uint8, device=dev)
        self.esdf = wp.empty(n, dtype=float, device=dev)
        self.nbmark = wp.zeros(n, dtype=wp.int32, device=dev)
        self.qmark = wp.zeros(2 * n, dtype=wp.int32, device=dev)
        self.q = (wp.empty(2 * n, dtype=wp.int32, device=dev), wp.empty(2 * n, dtype=wp.int32, device=dev))
        self.cnt = wp.zeros(1, dtype=wp.int32, device=dev)
        self.ccnt = wp.zeros(1, dtype=wp.int32, device=dev)  # re-seed candidates this update (listed in q[1])
        self.box = wp.zeros((self.batch, 6), dtype=wp.int32, device=dev)
        self.rolled = wp.zeros(self.batch, dtype=wp.int32, device=dev)
        self.boxes = tuple(wp.zeros(self.batch, dtype=wp.vec3i, device=dev) for _ in range(4))
        self._full_boxes = (wp.zeros(self.batch, dtype=wp.vec3i, device=dev),
                            wp.array(np.tile(self.shape, (self.batch, 1)).astype(np.int32), dtype=wp.vec3i,
                                     device=dev))
        self._box_init = np.tile(np.array([1 << 30] * 3 + [-1] * 3, np.int32), (self.batch, 1))
        self.ring_offsets = np.zeros((self.batch, 3), np.int32)
        self.ring = wp.zeros(self.batch, dtype=wp.vec3i, device=dev)
        self._shift = wp.zeros(self.batch, dtype=wp.vec3i, device=dev)  # the last roll (no allocation a roll)
        self.stamp = 0
        self.u = 0
        self.initialised = False
        self.last_rounds = 0
        self.last_window_voxels = 0

    @property
    def dims(self):
        return wp.vec3i(*self.shape)

    def _launch_size(self, maps: int) -> int:
        """Threads of a per-voxel kernel over ``maps`` maps (a z row each on the CPU)."""
        return maps * (self.V // self.shape[2] if self.rows else self.V)

    def _check(self, state):
        if state.size != self.total:
            raise ValueError(f"WavefrontEsdf: state holds {state.size} voxels, expected {self.total}")
        if state.dtype != wp.uint8:
            raise ValueError(f"WavefrontEsdf: state must be uint8 codes, got {state.dtype}")

    def _waves(self):
        """Run lower rounds from the queue in q[0] (count in cnt) until nothing improves."""
        dev = self.device
        n = int(self.cnt.numpy()[0])
        rounds = 0
        cur, nxt = self.q
        while n > 0:
            if rounds >= self.max_rounds:
                raise RuntimeError(f"WavefrontEsdf: no convergence after {rounds} rounds ({n} voxels still improving)")
            self.stamp += 1
            self.cnt.zero_()
            wp.launch(_wf_lower, dim=n, inputs=[self.grid, self.R, self.nb, self.cap, self.stamp, self.ring, cur],
                      outputs=[self.keys, self.qmark, nxt, self.cnt], device=dev)
            cur, nxt = nxt, cur
            n = int(self.cnt.numpy()[0])
            rounds += 1
        self.q = (cur, nxt)
        self.last_rounds = rounds

    def reset(self, state):
        """Rebuild the whole field from ``state`` (a full wavefront transform)."""
        self._check(state)
        dev = self.device
        self.stamp += 1
        self.cnt.zero_()
        wp.launch(_wf_init, dim=self.total,
                  inputs=[self.grid, int(self.unknown_occupied), self.self_key, self.stamp, self.ring, state],
                  outputs=[self.keys, self.prev, self.qmark, self.q[0], self.cnt], device=dev)
        self._waves()
        lo, hi = self._full_boxes
        wp.launch(_wf_combine, dim=self._launch_size(self.batch),
                  inputs=[self.grid, int(self.unknown_occupied), self.nb, self.res, self.trunc, self.rows, self.ring,
                          state, self.keys, lo, hi], outputs=[self.esdf], device=dev)
        self.initialised = True
        self.last_window_voxels = self.total
        return self.total

    def _roll(self, shifts):
        """Follow the rolls: move the ring offsets, then reset the entering voxels and drop
        the keys whose site left the map (one launch, a thread a z row)."""
        s = np.asarray(shifts, np.int64).reshape(self.batch, 3)
        moved = np.abs(s).max(axis=1) > 0
        self.rolled.assign(moved.astype(np.int32))
        if not moved.any():
            return 0
        dev = self.device
        self.ring_offsets = roll_offsets(self.ring_offsets, s, self.shape)
        self.ring.assign(self.ring_offsets)
        self._shift.assign(s.astype(np.int32))
        nx, ny, _ = self.shape
        wp.launch(_wf_ring_roll, dim=self.batch * nx * ny,
                  inputs=[self.grid, int(self.unknown_occupied), self.R, self.nb, self.self_key, self.u,
                          self._shift, self.ring],
                  outputs=[self.keys, self.prev, self.nbmark, self.q[1], self.ccnt], device=dev)
        return int(moved.sum())

    def update(self, state, *, shifts=None):
        """Bring ``esdf`` up to date with ``state`` (uint8 codes, B*nx*ny*nz).

        shifts: optional (B, 3) int, the whole-voxel roll of each map since the last
        update (new[i] = old[i + shift], as :func:`rapid_kernels.localmap.shift_maps`).
        Returns the number of voxels inside the rewritten boxes.
        """
        self._check(state)
        if not self.initialised:
            return self.reset(state)
        dev = self.device
        self.u += 1
        self.ccnt.zero_()
        if shifts is not None:
            self._roll(shifts)
        else:
            self.rolled.zero_()
        self.box.assign(self._box_init)
        wp.launch(_wf_diff_box, dim=(self.batch,) + self.shape[:2],
                  inputs=[self.dims, int(self.unknown_occupied), self.ring, state, self.prev], outputs=[self.box],
                  device=dev)
        a_lo, a_hi, c_lo, c_hi = self.boxes
        wp.launch(_wf_boxes, dim=self.batch, inputs=[self.dims, self.R + 1, self.box, self.rolled],
                  outputs=[a_lo, a_hi, c_lo, c_hi], device=dev)
        self.stamp += 1
        self.cnt.zero_()
        wp.launch(_wf_raise, dim=self._launch_size(self.batch),
                  inputs=[self.grid, int(self.unknown_occupied), self.R, self.nb, self.self_key, self.u,
                          self.stamp, self.rows, self.ring, state, a_lo, a_hi],
                  outputs=[self.keys, self.prev, self.nbmark, self.q[1], self.ccnt, self.qmark, self.q[0], self.cnt],
                  device=dev)
        n_cand = int(self.ccnt.numpy()[0])
        if n_cand:
            wp.launch(_wf_reseed, dim=n_cand, inputs=[self.grid, self.stamp, self.ring, c_lo, c_hi, self.q[1], self.keys],
                      outputs=[self.qmark, self.q[0], self.cnt], device=dev)
        self._waves()
        wp.launch(_wf_combine, dim=self._launch_size(self.batch),
                  inputs=[self.grid, int(self.unknown_occupied), self.nb, self.res, self.trunc, self.rows, self.ring,
                          state, self.keys, c_lo, c_hi], outputs=[self.esdf], device=dev)
        lo = c_lo.numpy().astype(np.int64)
        hi = c_hi.numpy().astype(np.int64)
        self.last_window_voxels = int(np.prod(np.maximum(hi - lo, 0), axis=1).sum())
        return self.last_window_voxels
