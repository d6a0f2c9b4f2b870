"""The ten scene families (spec 3.2.1, Table 3).

Each builder gets a :class:`SceneBuilder` for its map size and the target number of
counted obstacles (density x area / 100 m^2). It first lays out the family's structure
(rooms, aisles, blocks, tunnels, maze walls, towers), calls ``b.trap_hook()`` right after
its enclosure so a hard trap can claim space before the layout, and then fills up to the
target with Poisson-disk placed objects (``fill``). Sizes below are base dimensions in
metres; ``b.scale()`` draws the per-object factor U(0.7, 1.5) of section 3.4.

Office and warehouse furniture keeps yaw at multiples of 90 deg ("axis-aligned geometry",
Table 3); every other free-standing object draws yaw from U(0, 2 pi).
"""

from __future__ import annotations

import math

import numpy as np

from .builder import (CEILING, FLOOR, FLOOR_TOP, SLAB, WALL, SceneBuilder, box, cone, cyl, parts_gap, prim_parts,
                      raster_rects, seg_box, seg_cyl, sphere, tilt_quat, yaw_quat)

Z0 = FLOOR_TOP


def _rot2(x, y, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return c * x - s * y, s * x + c * y


def fill(b: SceneBuilder, target: int, makers, fallback, *, tries: int = 25, z_max=None, region=None):
    """Poisson-place objects from ``makers`` [(weight, make)] until ``target`` counted objects.

    When a drawn object finds no free spot in ``tries`` darts, one of the smaller
    ``fallback`` objects (a make function or a list of them) is tried; the loop gives up
    after many consecutive failures (the map is full).
    """
    fallbacks = fallback if isinstance(fallback, (list, tuple)) else [fallback]
    # Densities are per open floor area: a trap barrier's footprint holds no obstacles.
    target = b.fill_target(target)
    w = np.array([m[0] for m in makers], dtype=np.float64)
    w /= w.sum()
    misses = 0
    while b.counted() < target and misses < 400:
        make = makers[int(b.rng.choice(len(makers), p=w))][1]
        if b.place(make, tries=tries, z_max=z_max, region=region) >= 0:
            misses = 0
            continue
        small = fallbacks[int(b.rng.integers(len(fallbacks)))]
        if b.place(small, tries=2 * tries, z_max=z_max, region=region) >= 0:
            misses = 0
        else:
            misses += 1


def _yaw90(b):
    return float(b.rng.integers(4)) * 0.5 * math.pi


def _local(prims_local, yaw, z=0.0):
    """Rotate a list of primitives built around the origin by ``yaw`` about z."""
    out = []
    q = yaw_quat(yaw)
    from rapid_kernels.shapes import quat_mul
    for k, c, qq, p in prims_local:
        x, y = _rot2(c[0], c[1], yaw)
        out.append((k, np.array([x, y, c[2] + z]), quat_mul(q, qq), p))
    return out


# ---------------------------------------------------------------- common small objects
def make_crate(b):
    s = b.scale()
    n = int(b.rng.integers(1, 4))
    h = 0.5 * s
    prims = [box((0, 0, Z0 + h * (2 * i + 1)), (h, h * b.rng.uniform(0.8, 1.2), h)) for i in range(n)]
    return "crate", _local(prims, b.yaw()), {}


def make_barrel(b):
    s = b.scale()
    r, hh = 0.3 * s, 0.45 * s
    return "barrel", [cyl((0, 0, Z0 + hh), r, hh)], {"metal": bool(b.rng.random() < 0.5)}


def make_rock(b):
    s = b.scale()
    h = np.array(b.rng.uniform(0.15, 0.4, 3)) * s
    q = tilt_quat(b.yaw(), b.rng.uniform(0, 0.6), b.yaw())
    return "rock", [box((0, 0, Z0 + 0.6 * h[2]), h, q=q)], {}


def make_bush(b):
    s = b.scale()
    prims = []
    for _ in range(int(b.rng.integers(1, 4))):
        r = b.rng.uniform(0.2, 0.45) * s
        prims.append(sphere((b.rng.uniform(-0.3, 0.3) * s, b.rng.uniform(-0.3, 0.3) * s, Z0 + 0.7 * r), r))
    return "bush", prims, {}


def make_log(b, r_range=(0.12, 0.3), l_range=(1.2, 3.0)):
    s = b.scale()
    r = b.rng.uniform(*r_range) * s
    length = b.rng.uniform(*l_range) * s
    yaw = b.yaw()
    d = np.array([math.cos(yaw), math.sin(yaw), b.rng.uniform(-0.05, 0.05)]) * 0.5 * length
    c = np.array([0.0, 0.0, Z0 + r])
    return "log", [seg_cyl(c - d, c + d, r)], {}


def make_tree(b, h_range=(5.0, 9.0), trunk=(0.12, 0.3), canopy=(0.9, 1.8), z_top=None):
    """Trunk (tapered cone) tilted up to the family limit, broadleaf or conifer canopy."""
    s = b.scale()
    top = (b.H if z_top is None else z_top) - 0.3
    h = min(b.rng.uniform(*h_range) * s, top - Z0)
    r0 = b.rng.uniform(*trunk) * s
    tilt, tdir = b.tilt()
    q = tilt_quat(0.0, tilt, tdir)
    from rapid_kernels.shapes import quat_to_matrix
    axis = quat_to_matrix(q)[:, 2]
    base = np.array([0.0, 0.0, Z0 - 0.1])
    prims = [cone(base + axis * 0.5 * h, r0, 0.4 * r0, 0.5 * h, q=q)]
    rc = min(b.rng.uniform(*canopy) * s, 0.3 * h + 0.5)
    if b.rng.random() < 0.35:  # conifer: cone canopy along the upper trunk
        hc = 0.55 * h
        prims.append(cone(base + axis * (h - 0.5 * hc), rc, 0.05, 0.5 * hc, q=q))
    else:
        for _ in range(int(b.rng.integers(1, 4))):
            off = b.rng.uniform(-0.4, 0.4, 3) * rc
            c = base + axis * (h - 0.6 * rc) + off * np.array([1, 1, 0.3])
            prims.append(sphere(c, rc * b.rng.uniform(0.7, 1.0)))
    return "tree", prims, {}


def make_sapling(b):
    s = b.scale()
    h = b.rng.uniform(1.2, 2.8) * s
    tilt, tdir = b.tilt()
    q = tilt_quat(0.0, tilt, tdir)
    from rapid_kernels.shapes import quat_to_matrix
    axis = quat_to_matrix(q)[:, 2]
    base = np.array([0.0, 0.0, Z0 - 0.05])
    r = b.rng.uniform(0.3, 0.6) * s
    return "sapling", [cyl(base + 0.5 * h * axis, 0.04 * s, 0.5 * h, q=q), sphere(base + h * axis, r)], {}


def make_pole(b, category="lamp_post", h_range=(3.5, 6.0)):
    s = b.scale()
    h = min(b.rng.uniform(*h_range) * s, b.H - 0.5)
    r = 0.07 * s
    yaw = b.yaw()
    arm = np.array([math.cos(yaw), math.sin(yaw), 0.0]) * 0.9 * s
    top = np.array([0.0, 0.0, Z0 + h])
    prims = [cyl((0, 0, Z0 + 0.5 * h), r, 0.5 * h), seg_cyl(top, top + arm, 0.04 * s),
             box(top + arm - (0, 0, 0.1), (0.25 * s, 0.12 * s, 0.08 * s), yaw=yaw)]
    return category, prims, {"metal": True}


# ---------------------------------------------------------------- office (easy)
def _bsp(rect, rng, lo, hi, out_rooms, out_splits):
    x0, y0, x1, y1 = rect
    w, h = x1 - x0, y1 - y0
    if max(w, h) <= hi and (max(w, h) <= 1.6 * lo or rng.random() < 0.5):
        out_rooms.append(rect)
        return
    if w >= h:
        x = x0 + w * rng.uniform(0.35, 0.65)
        out_splits.append(((x, y0), (x, y1)))
        _bsp((x0, y0, x, y1), rng, lo, hi, out_rooms, out_splits)
        _bsp((x, y0, x1, y1), rng, lo, hi, out_rooms, out_splits)
    else:
        y = y0 + h * rng.uniform(0.35, 0.65)
        out_splits.append(((x0, y), (x1, y)))
        _bsp((x0, y0, x1, y), rng, lo, hi, out_rooms, out_splits)
        _bsp((x0, y, x1, y1), rng, lo, hi, out_rooms, out_splits)


def _wall_with_doors(b, p0, p1, top, junctions, category="wall", role=WALL, n_doors=None,
                     width=(2.0, 3.0), height=(3.0, 4.5), t=0.2):
    """A straight wall p0-p1 from the floor to ``top`` with door openings (and lintels)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    length = float(np.linalg.norm(p1 - p0))
    u = (p1 - p0) / length
    n = n_doors if n_doors is not None else (1 if length < 14 else 2)
    doors = []
    for _ in range(n):
        for _ in range(30):
            w = b.rng.uniform(*width)
            c = b.rng.uniform(w / 2 + 0.4, length - w / 2 - 0.4) if length > w + 0.8 else None
            if c is None:
                break
            if any(abs(c - j) < w / 2 + 0.6 for j in junctions):
                continue
            if any(abs(c - dc) < (w + dw) / 2 + 1.0 for dc, dw, _ in doors):
                continue
            doors.append((c, w, b.rng.uniform(*height)))
            break
    doors.sort()
    cuts = [0.0]
    for c, w, _ in doors:
        cuts += [c - w / 2, c + w / 2]
    cuts.append(length)
    zc = 0.5 * (Z0 + top)
    yaw = math.atan2(u[1], u[0])
    for a, e in zip(cuts[0::2], cuts[1::2]):
        if e - a > 1e-3:
            m = p0 + u * 0.5 * (a + e)
            b.add(category, [box((m[0], m[1], zc), (0.5 * (e - a), 0.5 * t, 0.5 * (top - Z0)), yaw=yaw)],
                  role=role)
    for c, w, dh in doors:
        m = p0 + u * c
        if top - (Z0 + dh) > 0.05:
            zl = 0.5 * (Z0 + dh + top)
            b.add("lintel", [box((m[0], m[1], zl), (0.5 * w, 0.5 * t, 0.5 * (top - Z0 - dh)), yaw=yaw)],
                  role=role)
    return doors


def make_desk(b):
    s = b.scale()
    w, d, h = 0.7 * s, 0.4 * s, 0.75 * s
    prims = [box((0, 0, Z0 + h), (w, d, 0.025)),
             box((w - 0.03, 0, Z0 + 0.5 * h), (0.02, d, 0.5 * h)),
             box((-w + 0.03, 0, Z0 + 0.5 * h), (0.02, d, 0.5 * h))]
    return "desk", _local(prims, _yaw90(b)), {}


def make_chair(b):
    s = b.scale()
    prims = [box((0, 0, Z0 + 0.45 * s), (0.23 * s, 0.23 * s, 0.03)),
             box((0, -0.22 * s, Z0 + 0.75 * s), (0.22 * s, 0.02, 0.27 * s)),
             cyl((0, 0, Z0 + 0.22 * s), 0.03, 0.22 * s)]
    return "chair", _local(prims, b.yaw()), {}


def make_partition(b):
    s = b.scale()
    h = b.rng.uniform(1.2, 1.8) * s
    w = b.rng.uniform(0.6, 1.0) * s
    return "partition", _local([box((0, 0, Z0 + 0.5 * h), (w, 0.03, 0.5 * h))], _yaw90(b)), {}


def make_cabinet(b):
    s = b.scale()
    h = b.rng.uniform(1.0, 2.0) * s
    return "cabinet", _local([box((0, 0, Z0 + 0.5 * h), (0.45 * s, 0.25 * s, 0.5 * h))], _yaw90(b)), {"metal": True}


def make_plant(b):
    s = b.scale()
    return "plant", [cyl((0, 0, Z0 + 0.2 * s), 0.18 * s, 0.2 * s), sphere((0, 0, Z0 + 0.75 * s), 0.35 * s)], {}


def make_ceiling_lamp(b, ceiling):
    s = b.scale()
    drop = b.rng.uniform(1.0, 3.0)
    zl = ceiling - drop
    return "ceiling_lamp", [cyl((0, 0, 0.5 * (zl + ceiling)), 0.01, 0.5 * drop),
                            box((0, 0, zl), (0.6 * s, 0.15 * s, 0.04))], {"metal": True}


def office(b: SceneBuilder, target: int):
    b.enclose()
    b.trap_hook()
    top = b.ceiling_z
    h = b.half - SLAB
    rooms, splits = [], []
    _bsp((-h, -h, h, h), b.rng, 8.0, 16.0, rooms, splits)
    # T-junction points of later splits on earlier walls, so doors avoid them.
    for i, (p0, p1) in enumerate(splits):
        p0a, p1a = np.array(p0), np.array(p1)
        length = np.linalg.norm(p1a - p0a)
        u = (p1a - p0a) / length
        junc = []
        for q0, q1 in splits[i + 1:]:
            for q in (np.array(q0), np.array(q1)):
                rel = q - p0a
                if abs(rel[0] * u[1] - rel[1] * u[0]) < 1e-6 and -1e-6 <= rel @ u <= length + 1e-6:
                    junc.append(float(rel @ u))
        _wall_with_doors(b, p0a, p1a, top, junc)
    makers = [(3, lambda: make_desk(b)), (4, lambda: make_chair(b)), (2, lambda: make_partition(b)),
              (1, lambda: make_cabinet(b)), (1, lambda: make_plant(b)), (1, lambda: make_ceiling_lamp(b, top))]
    fill(b, target, makers, lambda: make_chair(b), z_max=top)


# ---------------------------------------------------------------- warehouse (easy)
def _shelf_unit(b, x, y, length, depth, height, yaw):
    levels = int(b.rng.integers(3, 6))
    prims = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            prims.append(box((sx * (0.5 * length - 0.04), sy * (0.5 * depth - 0.04), Z0 + 0.5 * height),
                             (0.04, 0.04, 0.5 * height)))
    for i in range(levels):
        z = Z0 + 0.15 + (height - 0.2) * i / (levels - 1)
        prims.append(box((0, 0, z), (0.5 * length, 0.5 * depth, 0.03)))
        if i < levels - 1 and b.rng.random() < 0.8:
            gap = (height - 0.2) / (levels - 1)
            hb = 0.5 * min(gap - 0.15, b.rng.uniform(0.3, 0.9))
            wb = 0.5 * length * b.rng.uniform(0.3, 0.9)
            prims.append(box((b.rng.uniform(-0.5 * length + wb, 0.5 * length - wb), 0, z + 0.03 + hb),
                             (wb, 0.45 * depth, hb)))
    return [(k, c + np.array([x, y, 0.0]), q, p) for k, c, q, p in _local(prims, yaw)]


def make_forklift(b):
    s = b.scale()
    prims = [box((0, 0, Z0 + 0.6 * s), (1.1 * s, 0.6 * s, 0.5 * s)),
             box((1.2 * s, 0, Z0 + 1.2 * s), (0.08, 0.5 * s, 1.2 * s)),
             box((1.6 * s, 0, Z0 + 0.1), (0.4 * s, 0.45 * s, 0.03)),
             box((-0.2 * s, 0, Z0 + 1.9 * s), (0.7 * s, 0.6 * s, 0.04))]
    return "forklift", _local(prims, _yaw90(b)), {"metal": True}


def make_pallet(b):
    s = b.scale()
    h = b.rng.uniform(0.15, 1.2)
    return "pallet", _local([box((0, 0, Z0 + 0.5 * h), (0.6 * s, 0.5 * s, 0.5 * h))], _yaw90(b)), {}


def warehouse(b: SceneBuilder, target: int):
    b.enclose()
    b.trap_hook()
    top = b.ceiling_z
    h = b.half - SLAB
    depth = b.rng.uniform(1.0, 1.3)
    aisle = b.rng.uniform(3.0, 4.5)
    height = min(b.rng.uniform(4.0, 7.0), top - Z0 - 1.5)
    unit = 2.5
    n_blocks = int(b.rng.integers(2, 4))
    cross = b.rng.uniform(4.0, 6.0)
    x_lo, x_hi = -h + 3.0, h - 3.0
    block_len = (x_hi - x_lo - (n_blocks - 1) * cross) / n_blocks
    y = -h + 3.0 + 0.5 * depth
    while y < h - 3.0 - 0.5 * depth:
        double = b.rng.random() < 0.5
        for blk in range(n_blocks):
            bx0 = x_lo + blk * (block_len + cross)
            n_units = int(block_len // unit)
            for i in range(n_units):
                xc = bx0 + (i + 0.5) * unit
                for off in ((0.0, depth) if double else (0.0,)):
                    b.add("shelf", _shelf_unit(b, xc, y + off, unit - 0.02, depth, height, 0.0))
        y += (2 * depth if double else depth) + aisle
    makers = [(4, lambda: make_crate(b)), (1, lambda: make_forklift(b)), (3, lambda: make_pallet(b)),
              (2, lambda: make_barrel(b))]
    fill(b, target, makers, lambda: make_barrel(b), z_max=top)


# ---------------------------------------------------------------- forest (medium)
def forest(b: SceneBuilder, target: int):
    b.trap_hook()
    makers = [(3, lambda: make_tree(b)), (2, lambda: make_sapling(b)), (2, lambda: make_log(b)),
              (3, lambda: make_bush(b)), (1.5, lambda: make_rock(b))]
    fill(b, target, makers, [lambda: make_rock(b), lambda: make_sapling(b), lambda: make_bush(b)])


# ---------------------------------------------------------------- urban (medium)
def _building(b, cx, cy, hx, hy, yaw):
    hgt = b.rng.uniform(4.0, b.H + 2.0)
    glass = b.rng.random() < b.glass_share
    prims = [box((cx, cy, Z0 + 0.5 * hgt), (hx, hy, 0.5 * hgt), yaw=yaw)]
    if hgt > 6 and b.rng.random() < 0.5:  # set-back upper storey
        prims.append(box((cx, cy, Z0 + hgt + 1.0), (0.7 * hx, 0.7 * hy, 1.0), yaw=yaw))
    if b.rng.random() < 0.5:  # awning on a facade
        ox, oy = _rot2(hx + 0.6, 0.0, yaw)
        prims.append(box((cx + ox, cy + oy, Z0 + 2.8), (0.6, 0.8 * hy, 0.05), yaw=yaw))
    return ("glass_facade" if glass else "building"), prims, glass


def make_bench(b):
    s = b.scale()
    prims = [box((0, 0, Z0 + 0.45), (0.8 * s, 0.22, 0.03)), box((0, -0.2, Z0 + 0.75), (0.8 * s, 0.02, 0.2)),
             box((0.7 * s, 0, Z0 + 0.22), (0.03, 0.2, 0.22)), box((-0.7 * s, 0, Z0 + 0.22), (0.03, 0.2, 0.22))]
    return "bench", _local(prims, b.yaw()), {}


def make_car(b):
    s = b.scale()
    prims = [box((0, 0, Z0 + 0.65), (2.1 * s, 0.9, 0.4)), box((-0.2 * s, 0, Z0 + 1.3), (1.1 * s, 0.8, 0.28))]
    return "car", _local(prims, b.yaw()), {"metal": True}


def make_sign(b):
    s = b.scale()
    h = b.rng.uniform(2.0, 3.0)
    yaw = b.yaw()
    return "traffic_sign", _local([cyl((0, 0, Z0 + 0.5 * h), 0.04, 0.5 * h),
                                   box((0, 0, Z0 + h + 0.3 * s), (0.02, 0.35 * s, 0.3 * s))], yaw), {"metal": True}


def make_bin(b):
    s = b.scale()
    return "bin", [cyl((0, 0, Z0 + 0.45 * s), 0.28 * s, 0.45 * s)], {}


def make_shelter(b):
    s = b.scale()
    prims = [box((0, 0, Z0 + 2.4), (1.6 * s, 0.8, 0.05)), box((1.55 * s, 0, Z0 + 1.2), (0.03, 0.75, 1.15)),
             box((0, 0.75, Z0 + 1.2), (1.5 * s, 0.03, 1.15))]
    return "bus_shelter", _local(prims, b.yaw()), {"metal": True}


def urban(b: SceneBuilder, target: int):
    b.trap_hook()
    h = b.half
    count_b = 0
    if b.rng.random() < 0.5:  # grid of blocks and streets
        street = b.rng.uniform(8.0, 12.0)
        block = b.rng.uniform(10.0, 16.0)
        pitch = block + street
        n = int(b.L // pitch) + 1
        start = -h + b.rng.uniform(0, pitch) - pitch
        for i in range(n + 1):
            for j in range(n + 1):
                x0, y0 = start + i * pitch, start + j * pitch
                lots = int(b.rng.integers(1, 4))
                lot = block / lots
                for k in range(lots):
                    # The lot, clipped to the map; slivers under 3 m are left open.
                    ax0, ax1 = max(x0 + k * lot + 0.3, -h + 0.5), min(x0 + (k + 1) * lot - 0.3, h - 0.5)
                    ay0, ay1 = max(y0 + 0.3, -h + 0.5), min(y0 + block - 0.3, h - 0.5)
                    if ax1 - ax0 < 3.0 or ay1 - ay0 < 3.0:
                        continue
                    cx, cy, hx, hy = 0.5 * (ax0 + ax1), 0.5 * (ay0 + ay1), 0.5 * (ax1 - ax0), 0.5 * (ay1 - ay0)
                    cat, prims, glass = _building(b, cx, cy, hx, hy, 0.0)
                    if b.add(cat, prims, metal=glass, check_reserved=True) >= 0:
                        count_b += 1
    else:  # irregular: buildings dart-thrown with any yaw, alleys between
        for _ in range(400):
            if count_b >= 0.08 * target:
                break
            hx, hy = b.rng.uniform(2.5, 6.0), b.rng.uniform(2.5, 6.0)
            yaw = b.yaw()
            cat, prims, glass = _building(b, 0.0, 0.0, hx, hy, yaw)
            if b.place(lambda c=cat, p=prims, g=glass: (c, p, {"metal": g}), tries=30) >= 0:
                count_b += 1
    makers = [(3, lambda: make_pole(b)), (2, lambda: make_sign(b)), (2, lambda: make_bench(b)),
              (2, lambda: make_bin(b)), (2, lambda: make_car(b)), (0.5, lambda: make_shelter(b)),
              (1.5, lambda: make_tree(b, (4.0, 7.0), (0.1, 0.2), (0.8, 1.4)))]
    fill(b, target, makers, [lambda: make_bin(b), lambda: make_sign(b), lambda: make_pole(b), lambda: make_bench(b)])


# ---------------------------------------------------------------- cave (medium)
def _runs_to_boxes(b, solid, x0, y0, cell, z0, z1, category, role):
    """Boxes from z0 to z1 covering the True cells of a 2-D raster (cell m, corner x0, y0)."""
    ids = []
    for i0, i1, j0, j1 in raster_rects(solid):
        cx = x0 + 0.5 * (i0 + i1) * cell
        cy = y0 + 0.5 * (j0 + j1) * cell
        ids.append(b.add(category, [box((cx, cy, 0.5 * (z0 + z1)), (0.5 * (i1 - i0) * cell,
                                                                     0.5 * (j1 - j0) * cell, 0.5 * (z1 - z0)))],
                         role=role))
    return ids


def make_stalagmite(b):
    s = b.scale()
    h = b.rng.uniform(0.6, 2.5) * s
    return "stalagmite", [cone((0, 0, Z0 - 0.05 + 0.5 * h), b.rng.uniform(0.2, 0.5) * s, 0.04, 0.5 * h)], {}


def make_boulder(b):
    s = b.scale()
    if b.rng.random() < 0.5:
        r = b.rng.uniform(0.3, 0.8) * s
        return "boulder", [sphere((0, 0, Z0 + 0.6 * r), r)], {}
    return make_rock(b)


def cave(b: SceneBuilder, target: int):
    b.enclose()
    top = b.ceiling_z
    b.trap_hook()
    cell = 2.0
    n = int((b.L - 2 * SLAB) // cell)
    x0 = -0.5 * n * cell
    carved = np.zeros((n, n), bool)
    goal_frac = b.rng.uniform(0.38, 0.48)
    walkers = [(int(b.rng.integers(2, n - 3)), int(b.rng.integers(2, n - 3)), int(b.rng.integers(4)))
               for _ in range(4)]
    dirs = [(1, 0), (0, 1), (-1, 0), (0, -1)]
    steps = 0
    while carved.mean() < goal_frac and steps < 20000:
        steps += 1
        k = steps % len(walkers)
        i, j, d = walkers[k]
        carved[max(i, 1):min(i + 2, n - 1), max(j, 1):min(j + 2, n - 1)] = True
        if b.rng.random() < 0.25:
            d = (d + (1 if b.rng.random() < 0.5 else 3)) % 4
        ni, nj = i + dirs[d][0], j + dirs[d][1]
        if not (1 <= ni < n - 2 and 1 <= nj < n - 2):
            d = (d + 2) % 4
            ni, nj = i, j
        walkers[k] = (ni, nj, d)
    cc = x0 + (np.arange(n) + 0.5) * cell
    carved |= b.in_reserved_region(cc[:, None], cc[None, :], pad=0.5 * cell + b.clearance)
    _runs_to_boxes(b, ~carved, x0, x0, cell, Z0, top, "rock", WALL)
    # Rough walls: rock bulges on the faces between rock and passage cells.
    for i in range(n):
        for j in range(n):
            if carved[i, j]:
                continue
            for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                ii, jj = i + di, j + dj
                if 0 <= ii < n and 0 <= jj < n and carved[ii, jj] and b.rng.random() < 0.5:
                    cx = x0 + (i + 0.5 + 0.5 * di) * cell
                    cy = x0 + (j + 0.5 + 0.5 * dj) * cell
                    r = b.rng.uniform(0.6, 1.1)
                    b.add("rock_wall", [sphere((cx, cy, b.rng.uniform(Z0 + 1, top - 1)), r)], role=WALL,
                          check_reserved=True)
    # Uneven floor and ceiling inside passages.
    for _ in range(int(carved.sum() * 0.25)):
        idx = np.argwhere(carved)[int(b.rng.integers(carved.sum()))]
        cx, cy = x0 + (idx + b.rng.uniform(0, 1, 2)) * cell
        r = b.rng.uniform(1.0, 2.5)
        b.add("floor_mound", [sphere((cx, cy, Z0 - r + b.rng.uniform(0.15, 0.6)), r)], role=FLOOR, keepout=False)
        cx, cy = x0 + (np.argwhere(carved)[int(b.rng.integers(carved.sum()))] + b.rng.uniform(0, 1, 2)) * cell
        r = b.rng.uniform(1.0, 3.0)
        b.add("ceiling_mound", [sphere((cx, cy, top + r - b.rng.uniform(0.3, 1.5)), r)], role=CEILING,
              keepout=False)
        cx, cy = x0 + (np.argwhere(carved)[int(b.rng.integers(carved.sum()))] + b.rng.uniform(0, 1, 2)) * cell
        hh = b.rng.uniform(0.3, 1.2)
        b.add("stalactite", [cone((cx, cy, top - hh + 0.05), 0.03, b.rng.uniform(0.15, 0.4), hh)], role=CEILING,
              keepout=False)
    def stalactite():
        s = b.scale()
        hh = 0.5 * b.rng.uniform(0.6, 2.0) * s
        return "stalactite", [cone((0, 0, top + 0.05 - hh), 0.04, b.rng.uniform(0.15, 0.4) * s, hh)], {}

    makers = [(4, lambda: make_stalagmite(b)), (3, lambda: make_boulder(b)), (3, stalactite),
              (1, lambda: ("column", [cyl((0, 0, 0.5 * (Z0 + top)), b.rng.uniform(0.3, 0.7), 0.5 * (top - Z0))], {}))]
    fill(b, target, makers, stalactite, z_max=top + 0.1)


# ---------------------------------------------------------------- maze (medium)
def maze(b: SceneBuilder, target: int):
    b.enclose()
    top = b.ceiling_z
    b.trap_hook()
    cell = b.rng.uniform(2.8, 3.4)
    n = int((b.L - 2 * SLAB) // cell)
    x0 = -0.5 * n * cell
    # Perfect maze by iterative depth-first search, then a few walls removed (braiding)
    # so that several homotopy classes exist while dead ends remain.
    h_walls = np.ones((n, n + 1), bool)  # wall below cell (i, j): between (i, j-1) and (i, j)
    v_walls = np.ones((n + 1, n), bool)  # wall left of cell (i, j)
    seen = np.zeros((n, n), bool)
    stack = [(int(b.rng.integers(n)), int(b.rng.integers(n)))]
    seen[stack[0]] = True
    while stack:
        i, j = stack[-1]
        nbrs = [(i + di, j + dj, di, dj) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= i + di < n and 0 <= j + dj < n and not seen[i + di, j + dj]]
        if not nbrs:
            stack.pop()
            continue
        ni, nj, di, dj = nbrs[int(b.rng.integers(len(nbrs)))]
        if di == 1:
            v_walls[i + 1, j] = False
        elif di == -1:
            v_walls[i, j] = False
        elif dj == 1:
            h_walls[i, j + 1] = False
        else:
            h_walls[i, j] = False
        seen[ni, nj] = True
        stack.append((ni, nj))
    braid = 0.08
    h_walls[:, 1:-1] &= b.rng.random((n, n - 1)) > braid
    v_walls[1:-1, :] &= b.rng.random((n - 1, n)) > braid
    zc, hz, t = 0.5 * (Z0 + top), 0.5 * (top - Z0), 0.1
    for i in range(n):
        for j in range(1, n):
            if h_walls[i, j]:
                b.add("maze_wall", [box((x0 + (i + 0.5) * cell, x0 + j * cell, zc), (0.5 * cell - 0.15, t, hz))],
                      check_reserved=True, keepout=True)
    for i in range(1, n):
        for j in range(n):
            if v_walls[i, j]:
                b.add("maze_wall", [box((x0 + i * cell, x0 + (j + 0.5) * cell, zc), (t, 0.5 * cell - 0.15, hz))],
                      check_reserved=True)
    for i in range(1, n):
        for j in range(1, n):
            if b.counted() >= 0.85 * target:
                break
            if h_walls[i - 1, j] or h_walls[i, j] or v_walls[i, j - 1] or v_walls[i, j]:
                b.add("post", [box((x0 + i * cell, x0 + j * cell, zc), (0.15, 0.15, hz))], check_reserved=True)

    def barrier():
        s = b.scale()
        hgt = b.rng.uniform(0.8, 1.5)
        return "partition", _local([box((0, 0, Z0 + 0.5 * hgt), (0.35 * s, 0.04, 0.5 * hgt))], _yaw90(b)), {}

    def hanging():
        s = b.scale()
        d = b.rng.uniform(1.5, 3.0)
        return "hanging_panel", _local([box((0, 0, top - 0.5 * d), (0.35 * s, 0.04, 0.5 * d))], _yaw90(b)), {}

    fill(b, target, [(2, barrier), (1, hanging), (1, lambda: make_barrel(b))], lambda: make_barrel(b), z_max=top)


# ---------------------------------------------------------------- mine / tunnel (hard)
def mine(b: SceneBuilder, target: int):
    ht = b.rng.uniform(4.5, 6.0)
    b.enclose(ceiling_top=Z0 + ht + SLAB)
    top = b.ceiling_z
    b.trap_hook()
    pitch = b.rng.uniform(12.0, 16.0)
    wc = b.rng.uniform(4.0, 5.5)
    n = int((b.L - 2 * SLAB) // pitch)
    x0 = -0.5 * n * pitch
    k_main = min(2, n - 1)
    main_rows = set(b.rng.choice(np.arange(1, n), size=k_main, replace=False).tolist())  # axis-0 lines
    main_cols = set(b.rng.choice(np.arange(1, n), size=k_main, replace=False).tolist())  # axis-1 lines
    pillar_parts = []
    lines = []  # corridor centre lines (axis, coordinate)
    for i in range(n + 1):
        lines.append((0, x0 + i * pitch))
        lines.append((1, x0 + i * pitch))
    for i in range(n):
        for j in range(n):
            # Pillars between corridors; long haulage ways where a pillar pair is merged.
            ps = 0.5 * (pitch - wc)
            cx, cy = x0 + (i + 0.5) * pitch, x0 + (j + 0.5) * pitch
            hx, hy = ps, ps
            if i + 1 < n and (i + 1) not in main_cols and b.rng.random() < 0.3:  # never across rails
                cx += 0.5 * pitch
                hx += 0.5 * pitch
            pillar = [box((cx, cy, 0.5 * (Z0 + top)), (hx, hy, 0.5 * (top - Z0)))]
            if b.add("pillar", pillar) >= 0:
                pillar_parts.append(prim_parts(pillar))
    pillar_parts = np.concatenate(pillar_parts) if pillar_parts else np.zeros((0, 6))

    def in_pillar(prims):
        # Corridor furniture on a line that a merged pillar closes is left out.
        return pillar_parts.size > 0 and bool((parts_gap(prim_parts(prims), pillar_parts) < 0.01).any())

    half_in = b.half - SLAB
    for axis, c in lines:
        line_index = int(round((c - x0) / pitch))
        main = line_index in (main_rows if axis == 0 else main_cols)
        s = -half_in + 1.0
        while s < half_in - 3.0:
            seg = 3.0
            if main:  # rail track: two rails and two sleepers per segment
                pr = []
                for off in (-0.5, 0.5):
                    pr.append(box((s + 0.5 * seg, c + off, Z0 + 0.12), (0.5 * seg, 0.035, 0.035)))
                for k in (0.25, 0.75):
                    pr.append(box((s + k * seg, c, Z0 + 0.04), (0.1, 0.75, 0.04)))
                if axis == 1:
                    pr = [(kk, np.array([cc[1], cc[0], cc[2]]), yaw_quat(0.5 * math.pi), pp) for kk, cc, _, pp in pr]
                b.add("rail", pr, metal=True)
            s += seg
        # Timber support sets across the corridor, every 4-7 m.
        s = -half_in + b.rng.uniform(2, 6)
        while s < half_in - 2:
            p = [box((s, c - 0.5 * wc + 0.6, 0.5 * (Z0 + top)), (0.12, 0.12, 0.5 * (top - Z0))),
                 box((s, c + 0.5 * wc - 0.6, 0.5 * (Z0 + top)), (0.12, 0.12, 0.5 * (top - Z0))),
                 box((s, c, top - 0.15), (0.12, 0.5 * wc - 0.5, 0.12))]
            if axis == 1:
                p = [(kk, np.array([cc[1], cc[0], cc[2]]), yaw_quat(0.5 * math.pi), pp) for kk, cc, _, pp in p]
            if not in_pillar(p):
                b.add("timber_set", p)
            s += b.rng.uniform(4.0, 7.0)
        # Ventilation duct along the corridor roof.
        if b.rng.random() < 0.3:
            r = 0.3
            p0 = np.array([-half_in + 2, c + 0.5 * wc - 1.0, top - 0.7])
            p1 = np.array([half_in - 2, c + 0.5 * wc - 1.0, top - 0.7])
            if axis == 1:
                p0, p1 = p0[[1, 0, 2]], p1[[1, 0, 2]]
            if not in_pillar([seg_cyl(p0, p1, r)]):
                b.add("duct", [seg_cyl(p0, p1, r)])

    def cart():
        s = b.scale()
        return "mine_cart", _local([box((0, 0, Z0 + 0.6), (0.9 * s, 0.5 * s, 0.45))], b.yaw()), {"metal": True}

    def pile():
        s = b.scale()
        pr = [sphere((b.rng.uniform(-0.5, 0.5) * s, b.rng.uniform(-0.5, 0.5) * s, Z0 + 0.1), b.rng.uniform(0.3, 0.7) * s)
              for _ in range(int(b.rng.integers(2, 5)))]
        return "rock_pile", pr, {}

    def cable():
        d = b.rng.uniform(0.5, 2.0)
        return "cable", [cyl((0, 0, top - 0.5 * d), 0.02, 0.5 * d)], {}

    fill(b, target, [(2, cart), (4, pile), (1, lambda: make_barrel(b)), (1, lambda: make_crate(b)), (3, cable)],
         [cable, pile, lambda: make_barrel(b)], z_max=top)


# ---------------------------------------------------------------- industrial plant (hard)
def _scaffold(b, cx, cy, nx, ny, levels, step, yaw):
    sp = 2.0
    poles = [(-0.5 * nx * sp + i * sp, -0.5 * ny * sp + j * sp) for i in range(nx + 1) for j in range(ny + 1)
             if i in (0, nx) or j in (0, ny)]
    zt = Z0 + levels * step
    for px, py in poles:
        x, y = _rot2(px, py, yaw)
        b.add("scaffold_pole", [cyl((cx + x, cy + y, 0.5 * (Z0 + zt)), 0.05, 0.5 * (zt - Z0))], metal=True,
              check_reserved=True)
    for lv in range(1, levels + 1):
        z = Z0 + lv * step
        corners = [(-0.5 * nx * sp, -0.5 * ny * sp), (0.5 * nx * sp, -0.5 * ny * sp),
                   (0.5 * nx * sp, 0.5 * ny * sp), (-0.5 * nx * sp, 0.5 * ny * sp)]
        ring = []
        for (ax, ay), (bx, by) in zip(corners, corners[1:] + corners[:1]):
            a = np.array([*_rot2(ax, ay, yaw), 0]) + (cx, cy, z)
            e = np.array([*_rot2(bx, by, yaw), 0]) + (cx, cy, z)
            ring.append(seg_cyl(a, e, 0.04))
        b.add("scaffold_ledger", ring, metal=True, check_reserved=True)
        frac = b.rng.uniform(0.4, 1.0)
        b.add("platform", [box((cx, cy, z - 0.06), (0.5 * nx * sp * frac, 0.5 * ny * sp, 0.04), yaw=yaw)],
              metal=True, check_reserved=True)


def industrial(b: SceneBuilder, target: int):
    b.trap_hook()
    h = b.half
    for _ in range(int(b.rng.integers(6, 12))):
        levels = int(b.rng.integers(2, 5))
        cx, cy = b.rng.uniform(-h + 8, h - 8, 2)
        _scaffold(b, cx, cy, int(b.rng.integers(2, 5)), int(b.rng.integers(2, 4)), levels, 3.0, _yaw90(b))
    for _ in range(int(b.rng.integers(4, 8))):  # pipe racks
        length = b.rng.uniform(20.0, 45.0)
        yaw = _yaw90(b)
        cx, cy = b.rng.uniform(-h + 0.5 * length, h - 0.5 * length + 1e-3, 2) if length < b.L - 2 else (0.0, 0.0)
        u = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        v = np.array([-u[1], u[0], 0.0])
        zr = b.rng.uniform(4.5, 7.0)
        c = np.array([cx, cy, 0.0])
        nfr = int(length // 6.0) + 1
        for k in range(nfr):
            p = c + u * (-0.5 * length + k * length / (nfr - 1))
            b.add("rack_frame", [seg_cyl(p + v * 2 + (0, 0, Z0), p + v * 2 + (0, 0, zr), 0.12),
                                 seg_cyl(p - v * 2 + (0, 0, Z0), p - v * 2 + (0, 0, zr), 0.12),
                                 seg_box(p - v * 2.1 + (0, 0, zr), p + v * 2.1 + (0, 0, zr), 0.25, 0.25)],
                  metal=True, check_reserved=True)
        npipe = int(b.rng.integers(2, 6))
        for pi in range(npipe):
            r = b.rng.uniform(0.08, 0.35)
            off = -1.6 + 3.2 * (pi + 0.5) / npipe
            for k in range(nfr - 1):
                a = c + u * (-0.5 * length + k * length / (nfr - 1)) + v * off + (0, 0, zr + 0.13 + r)
                e = c + u * (-0.5 * length + (k + 1) * length / (nfr - 1)) + v * off + (0, 0, zr + 0.13 + r)
                b.add("pipe", [seg_cyl(a, e, r)], metal=True, check_reserved=True)
    for _ in range(int(b.rng.integers(4, 9))):  # tanks
        r, hh = b.rng.uniform(2.0, 4.5), 0.5 * b.rng.uniform(5.0, 12.0)
        b.place(lambda r=r, hh=hh: ("tank", [cyl((0, 0, Z0 + hh), r, hh)], {"metal": True}), tries=20)
    for _ in range(int(b.rng.integers(8, 16))):  # container stacks
        n = int(b.rng.integers(1, 4))
        yaw = b.yaw()
        prims = [box((0, 0, Z0 + 1.3 + 2.6 * k), (3.0, 1.2, 1.3), yaw=yaw) for k in range(n)]
        b.place(lambda p=prims: ("container", p, {"metal": True}), tries=20)
    for _ in range(int(b.rng.integers(1, 4))):  # tower cranes
        yaw = b.yaw()
        hm = b.H - 1.5
        jib = b.rng.uniform(12.0, 25.0)
        u = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        prims = [box((0, 0, Z0 + 0.5 * hm), (0.8, 0.8, 0.5 * hm)),
                 seg_box(-0.3 * jib * u + (0, 0, hm), jib * u + (0, 0, hm), 1.0, 1.0),
                 box(tuple(-0.25 * jib * u + (0, 0, hm - 1.0)), (1.0, 1.0, 0.8), yaw=yaw),
                 cyl(tuple(0.7 * jib * u + (0, 0, hm - 3.5)), 0.03, 3.0)]
        b.place(lambda p=prims: ("crane", p, {"metal": True}), tries=30)

    def elevated_pipe():
        r = b.rng.uniform(0.05, 0.25)
        length = b.rng.uniform(1.5, 5.0)
        z = b.rng.uniform(1.5, b.H - 2.0)
        yaw = b.yaw()
        d = np.array([math.cos(yaw), math.sin(yaw), 0.0]) * 0.5 * length
        c = np.array([0.0, 0.0, z])
        return "pipe", [seg_cyl(c - d, c + d, r), cyl((0, 0, 0.5 * (z + b.H)), 0.02, 0.5 * (b.H - z))], {"metal": True}

    def valve():
        s = b.scale()
        return "valve", [cyl((0, 0, Z0 + 0.6 * s), 0.12 * s, 0.6 * s), sphere((0, 0, Z0 + 1.25 * s), 0.25 * s)], \
            {"metal": True}

    def chain():
        z = b.rng.uniform(3.0, b.H - 1.0)
        d = b.rng.uniform(1.0, 3.0)
        return "chain", [cyl((0, 0, z - 0.5 * d), 0.03, 0.5 * d), box((0, 0, z - d - 0.1), (0.15, 0.15, 0.1))], \
            {"metal": True}

    fill(b, target, [(3, elevated_pipe), (2, lambda: make_barrel(b)), (2, lambda: make_crate(b)), (1, valve),
                     (2, chain), (1, lambda: make_pole(b, "light_pole", (4.0, 8.0)))],
         lambda: make_barrel(b))


# ---------------------------------------------------------------- ruins (hard)
def ruins(b: SceneBuilder, target: int):
    b.trap_hook()
    h = b.half
    for _ in range(int(b.rng.integers(6, 13))):  # broken buildings: jagged wall outlines
        cx, cy = b.rng.uniform(-h + 10, h - 10, 2)
        wx, wy = b.rng.uniform(6, 14, 2)
        yaw = b.yaw()
        corners = [(-wx, -wy), (wx, -wy), (wx, wy), (-wx, wy)]
        for (ax, ay), (ex, ey) in zip(corners, corners[1:] + corners[:1]):
            length = math.hypot(ex - ax, ey - ay)
            npcs = int(length // 1.5)
            for k in range(npcs):
                if b.rng.random() < 0.3:
                    continue  # gap: collapsed section
                t0, t1 = k / npcs, (k + 0.9) / npcs
                pa = np.array([ax + (ex - ax) * t0, ay + (ey - ay) * t0])
                pe = np.array([ax + (ex - ax) * t1, ay + (ey - ay) * t1])
                m = 0.5 * (pa + pe)
                x, y = _rot2(m[0], m[1], yaw)
                hz = b.rng.uniform(0.5, 6.0)
                wyaw = yaw + math.atan2(ey - ay, ex - ax)
                b.add("broken_wall", [box((cx + x, cy + y, Z0 + 0.5 * hz), (0.5 * np.linalg.norm(pe - pa), 0.2, 0.5 * hz),
                                          yaw=wyaw)], check_reserved=True)
        if b.rng.random() < 0.6:  # partially collapsed upper floor on columns: a structural void
            zf = b.rng.uniform(3.0, 5.0)
            tilt = b.rng.uniform(0.0, 0.35)
            q = tilt_quat(yaw, tilt, yaw)
            b.add("collapsed_floor", [box((cx, cy, Z0 + zf), (0.5 * wx, 0.5 * wy, 0.12), q=q)], check_reserved=True)
            for sx, sy in ((-1, -1), (1, 1)):
                x, y = _rot2(sx * 0.4 * wx, sy * 0.4 * wy, yaw)
                b.add("column", [cyl((cx + x, cy + y, Z0 + 0.5 * (zf - 0.6)), 0.25, 0.5 * (zf - 0.6))],
                      check_reserved=True)

    def rubble():
        s = b.scale()
        pr = []
        for _ in range(int(b.rng.integers(1, 4))):
            hx = b.rng.uniform(0.1, 0.35, 3) * s
            q = tilt_quat(b.yaw(), b.rng.uniform(0, 1.2), b.yaw())
            pr.append(box((b.rng.uniform(-0.3, 0.3), b.rng.uniform(-0.3, 0.3), Z0 + 0.5 * hx[2]), hx, q=q))
        return "rubble", pr, {}

    def beam():
        s = b.scale()
        length = b.rng.uniform(2.5, 6.0) * s
        ang = b.rng.uniform(0.2, 1.0)
        yaw = b.yaw()
        u = np.array([math.cos(yaw) * math.cos(ang), math.sin(yaw) * math.cos(ang), math.sin(ang)])
        p0 = np.array([0.0, 0.0, Z0 + 0.1])
        return "beam", [seg_box(p0, p0 + u * length, 0.25, 0.25)], {"metal": bool(b.rng.random() < 0.4)}

    def slab():
        s = b.scale()
        q = tilt_quat(b.yaw(), b.rng.uniform(0.1, 0.7), b.yaw())
        hx = b.rng.uniform(0.6, 1.5) * s
        return "slab", [box((0, 0, Z0 + 0.6 * hx), (hx, 0.6 * hx, 0.08), q=q)], {}

    def rebar():
        length = b.rng.uniform(1.0, 3.0)
        tilt, tdir = b.rng.uniform(0, 0.8), b.yaw()
        q = tilt_quat(0.0, tilt, tdir)
        from rapid_kernels.shapes import quat_to_matrix
        a = quat_to_matrix(q)[:, 2]
        return "rebar", [cyl(np.array([0, 0, Z0]) + 0.5 * length * a, 0.02, 0.5 * length, q=q)], {"metal": True}

    def broken_column():
        s = b.scale()
        hgt = b.rng.uniform(1.0, 4.5)
        return "column", [cyl((0, 0, Z0 + 0.5 * hgt), 0.25 * s, 0.5 * hgt)], {}

    def falling_debris():
        # "Falling debris" (Table 3): chunks in the air at any height, frozen per scene.
        s = b.scale()
        hx = b.rng.uniform(0.08, 0.25, 3) * s
        z = b.rng.uniform(1.5, b.H - 1.0)
        return "falling_debris", [box((0, 0, z), hx, q=tilt_quat(b.yaw(), b.rng.uniform(0, 1.5), b.yaw()))], {}

    fill(b, target, [(6, rubble), (2, beam), (2, slab), (2, rebar), (1, broken_column), (2, falling_debris)],
         [falling_debris, rubble, rebar])


# ---------------------------------------------------------------- jungle (hard)
def jungle(b: SceneBuilder, target: int):
    b.trap_hook()

    def giant():
        cat, prims, o = make_tree(b, (11.0, 14.5), (0.35, 0.8), (2.0, 3.5))
        return "giant_tree", prims, o

    def mid_tree():
        return make_tree(b, (5.0, 9.0), (0.12, 0.25), (1.0, 1.8))

    def palm():
        s = b.scale()
        h = b.rng.uniform(4.0, 8.0) * s
        tilt, tdir = b.tilt()
        q = tilt_quat(0.0, tilt, tdir)
        from rapid_kernels.shapes import quat_to_matrix
        a = quat_to_matrix(q)[:, 2]
        crown = np.array([0.0, 0.0, Z0]) + a * h
        pr = [cyl(np.array([0, 0, Z0]) + 0.5 * h * a, 0.15, 0.5 * h, q=q)]
        for k in range(5):
            yaw = k * 2 * math.pi / 5 + b.rng.uniform(-0.3, 0.3)
            tip = crown + np.array([math.cos(yaw) * 2.0 * s, math.sin(yaw) * 2.0 * s, -1.0 * s])
            pr.append(seg_box(crown, tip, 0.5, 0.04))
        return "palm", pr, {}

    def vine():
        z1 = b.rng.uniform(9.0, b.H - 0.5)
        z0 = b.rng.uniform(1.0, 5.0)
        dx, dy = b.rng.uniform(-1.0, 1.0, 2)
        return "vine", [seg_cyl((0, 0, z0), (dx, dy, z1), b.rng.uniform(0.02, 0.06))], {}

    def liana():
        z = b.rng.uniform(3.0, 10.0)
        yaw = b.yaw()
        length = b.rng.uniform(2.0, 5.0)
        d = np.array([math.cos(yaw), math.sin(yaw), b.rng.uniform(-0.6, 0.6)]) * 0.5 * length
        return "liana", [seg_cyl(np.array([0, 0, z]) - d, np.array([0, 0, z]) + d, 0.05)], {}

    def foliage():
        s = b.scale()
        z = b.rng.uniform(2.0, b.H - 1.5)
        pr = [sphere((b.rng.uniform(-0.4, 0.4), b.rng.uniform(-0.4, 0.4), z + b.rng.uniform(-0.3, 0.3)),
                     b.rng.uniform(0.3, 0.7) * s) for _ in range(int(b.rng.integers(1, 3)))]
        return "foliage", pr, {}

    def fern():
        s = b.scale()
        return "fern", [cone((0, 0, Z0 + 0.35 * s), 0.08, 0.6 * s, 0.35 * s)], {}

    makers = [(0.6, giant), (2, mid_tree), (1, palm), (3, vine), (2, liana), (5, foliage), (2.5, fern),
              (1.5, lambda: make_bush(b)), (1, lambda: make_log(b, (0.15, 0.4), (2.0, 6.0)))]
    fill(b, target, makers, foliage)


BUILDERS = {
    "office": office, "warehouse": warehouse, "forest": forest, "urban": urban, "cave": cave,
    "maze": maze, "mine": mine, "industrial": industrial, "ruins": ruins, "jungle": jungle,
}
