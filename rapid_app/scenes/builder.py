"""Scene assembly: primitives, objects, and Poisson-disk placement with 3-D clearance.

Map frame (ENU, metres): x, y in [-L/2, L/2], z in [0, H]. The floor slab fills
z in [0, FLOOR_TOP]; enclosed families add boundary walls and a ceiling slab.

Placement rule (spec 3.4, d_min = 0.5 m): every object carries a set of axis-aligned
bounding "parts" (its primitives sliced along their long axis, each slice boxed). Two
objects are in conflict when any part of one is closer than the clearance to any part of
the other. Since the true surfaces lie inside the parts, a placement that passes keeps at
least the clearance between the real shapes. Poisson-disk sampling is dart throwing
against that rule: uniform candidates, rejected on conflict.
"""

from __future__ import annotations

import math

import numpy as np

from rapid_kernels.shapes import quat_from_axis_angle, quat_mul, quat_to_matrix
from rapid_kernels.types import BOX, CONE, CYLINDER, SPHERE

FLOOR_TOP = 0.2  # m, top of the floor slab
SLAB = 0.2  # m, thickness of floor, ceiling and boundary walls

# Object roles. Only OBSTACLE objects count towards the density of Table 3.
OBSTACLE, FLOOR, CEILING, WALL = 0, 1, 2, 3
ROLE_NAMES = {OBSTACLE: "obstacle", FLOOR: "floor", CEILING: "ceiling", WALL: "wall"}

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)])


def tilt_quat(yaw: float, tilt: float, tilt_dir: float) -> np.ndarray:
    """Yaw about z, then tilt by ``tilt`` (rad) about a horizontal axis at angle tilt_dir."""
    axis = np.array([math.cos(tilt_dir), math.sin(tilt_dir), 0.0])
    return quat_mul(quat_from_axis_angle(axis, tilt), yaw_quat(yaw))


def axis_quat(direction) -> np.ndarray:
    """Quaternion turning local +z onto ``direction`` (shortest arc)."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / max(np.linalg.norm(d), 1e-12)
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, d))
    if c > 1 - 1e-12:
        return IDENTITY.copy()
    if c < -1 + 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    ax = np.cross(z, d)
    return quat_from_axis_angle(ax, math.acos(c))


# ---- primitive constructors: each returns (kind, pos(3), quat(4), params(4)) --------------
def box(c, h, yaw: float = 0.0, q=None):
    return (BOX, np.asarray(c, float), yaw_quat(yaw) if q is None else np.asarray(q, float),
            np.array([h[0], h[1], h[2], 0.0]))


def cyl(c, r, hh, q=None):
    return (CYLINDER, np.asarray(c, float), IDENTITY.copy() if q is None else np.asarray(q, float),
            np.array([r, hh, 0.0, 0.0]))


def sphere(c, r):
    return (SPHERE, np.asarray(c, float), IDENTITY.copy(), np.array([r, 0.0, 0.0, 0.0]))


def cone(c, r0, r1, hh, q=None):
    return (CONE, np.asarray(c, float), IDENTITY.copy() if q is None else np.asarray(q, float),
            np.array([r0, r1, hh, 0.0]))


def seg_cyl(p0, p1, r):
    """Cylinder of radius r between points p0 and p1."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    return cyl(0.5 * (p0 + p1), r, 0.5 * np.linalg.norm(d), axis_quat(d))


def seg_box(p0, p1, w, t, roll: float = 0.0):
    """Beam of width w and thickness t (m) from p0 to p1 (local x along the beam)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    length = np.linalg.norm(d)
    yaw = math.atan2(d[1], d[0])
    pitch = -math.atan2(d[2], math.hypot(d[0], d[1]))
    q = quat_mul(yaw_quat(yaw), quat_mul(quat_from_axis_angle([0, 1, 0], pitch),
                                         quat_from_axis_angle([1, 0, 0], roll)))
    return box(0.5 * (p0 + p1), (0.5 * length, 0.5 * w, 0.5 * t), q=q)


def prim_parts(prims, slice_len: float = 1.0) -> np.ndarray:
    """Bounding parts (K, 6) = (lo xyz, hi xyz) of a list of primitives.

    Long primitives are cut along their longest local axis into slices of at most
    ``max(slice_len, length / 8)`` and each slice is boxed, so a thin tilted beam does not
    claim its whole bounding box.
    """
    out = []
    for kind, c, q, p in prims:
        R = quat_to_matrix(q)
        if kind == SPHERE:
            out.append(np.concatenate([c - p[0], c + p[0]]))
            continue
        if kind == BOX:
            a = int(np.argmax(p[:3]))
            length = 2 * p[a]
            k = max(1, math.ceil(length / max(slice_len, length / 8)))
            hsub = p[:3].copy()
            hsub[a] = p[a] / k
            half = np.abs(R) @ hsub
            for s in range(k):
                off = (-p[a] + (2 * s + 1) * hsub[a]) * R[:, a]
                out.append(np.concatenate([c + off - half, c + off + half]))
            continue
        if kind == CYLINDER:
            r0 = r1 = p[0]
            hh = p[1]
        else:
            r0, r1, hh = p[0], p[1], p[2]
        length = 2 * hh
        k = 1 if length <= 2 * max(r0, r1) else max(1, math.ceil(length / max(slice_len, length / 8)))
        a = R[:, 2]
        disc = np.sqrt(np.clip(1.0 - a * a, 0.0, 1.0))
        for s in range(k):
            z0 = -hh + length * s / k
            z1 = -hh + length * (s + 1) / k
            ra = r0 + (r1 - r0) * (z0 + hh) / length
            rb = r0 + (r1 - r0) * (z1 + hh) / length
            ca, cb = c + z0 * a, c + z1 * a
            lo = np.minimum(ca - ra * disc, cb - rb * disc)
            hi = np.maximum(ca + ra * disc, cb + rb * disc)
            out.append(np.concatenate([lo, hi]))
    return np.asarray(out, dtype=np.float64).reshape(-1, 6)


def parts_gap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean gaps (Ka, Kb) between every part of a (Ka, 6) and of b (Kb, 6)."""
    d = np.maximum(0.0, np.maximum(a[:, None, :3] - b[None, :, 3:], b[None, :, :3] - a[:, None, 3:]))
    return np.sqrt((d * d).sum(-1))


def raster_rects(solid: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Rectangles (i0, i1, j0, j1), half-open, covering the True cells of a 2-D raster:
    runs along j, each merged with the same run in the following rows."""
    nx, ny = solid.shape
    rows = []
    for i in range(nx):
        row = []
        j = 0
        while j < ny:
            if solid[i, j]:
                k = j
                while k < ny and solid[i, k]:
                    k += 1
                row.append((j, k))
                j = k
            else:
                j += 1
        rows.append(set(row))
    open_: dict[tuple[int, int], int] = {}
    rects = []
    for i in range(nx + 1):
        cur = rows[i] if i < nx else set()
        for r in list(open_):
            if r not in cur:
                rects.append((open_.pop(r), i, r[0], r[1]))
        for r in sorted(cur):
            if r not in open_:
                open_[r] = i
    return sorted(rects)


class PartGrid:
    """2-D hash of placed parts for clearance queries (cells of ``cell`` m)."""

    def __init__(self, clearance: float, cell: float = 2.0):
        self.clearance = clearance
        self.cell = cell
        self.cells: dict[tuple[int, int], list[int]] = {}
        self.parts = np.zeros((1024, 6))
        self.n = 0

    def _keys(self, part, grow: float):
        c = self.cell
        x0, x1 = math.floor((part[0] - grow) / c), math.floor((part[3] + grow) / c)
        y0, y1 = math.floor((part[1] - grow) / c), math.floor((part[4] + grow) / c)
        return [(i, j) for i in range(x0, x1 + 1) for j in range(y0, y1 + 1)]

    def conflicts(self, parts: np.ndarray, lo=None, hi=None, gap: float | None = None) -> bool:
        """True when any of ``parts`` (K, 6) is closer than ``gap`` (default: the
        clearance) to a stored part. lo, hi: the parts' xy bounds when the caller has them."""
        if lo is None:
            lo = parts[:, :3].min(0)
            hi = parts[:, 3:].max(0)
        c = self.cell
        g = self.clearance if gap is None else gap
        idx: list[int] = []
        get = self.cells.get
        for i in range(math.floor((lo[0] - g) / c), math.floor((hi[0] + g) / c) + 1):
            for j in range(math.floor((lo[1] - g) / c), math.floor((hi[1] + g) / c) + 1):
                lst = get((i, j))
                if lst:
                    idx.extend(lst)
        if not idx:
            return False
        # Duplicates in idx are harmless for an any-test; squared gaps avoid the sqrt.
        other = self.parts[idx]
        d = np.maximum(0.0, np.maximum(parts[:, None, :3] - other[None, :, 3:], other[None, :, :3] - parts[:, None, 3:]))
        return bool(((d * d).sum(-1) < g * g).any())

    def first_free(self, parts: np.ndarray, plo, phi, xs, ys, chunk: int = 8) -> int:
        """Index of the first offset (xs[i], ys[i]) at which ``parts`` (K, 6), moved by it,
        has no conflict (``conflicts`` at the clearance), or -1. plo, phi: the parts' xy
        bounds. Candidates are tested ``chunk`` at a time in one set of array operations
        (a call per dart was ~100 us of numpy overhead, most of a dense scene's build); the
        arithmetic is conflicts' own, so the answer is the same as trying them in order."""
        c = self.cell
        g = self.clearance
        get = self.cells.get
        for c0 in range(0, len(xs), chunk):
            idx: list[int] = []
            owner: list[int] = []
            cand = range(c0, min(c0 + chunk, len(xs)))
            for j, ci in enumerate(cand):
                x, y = xs[ci], ys[ci]
                lo0, lo1, hi0, hi1 = plo[0] + x, plo[1] + y, phi[0] + x, phi[1] + y
                n0 = len(idx)
                for i in range(math.floor((lo0 - g) / c), math.floor((hi0 + g) / c) + 1):
                    for jj in range(math.floor((lo1 - g) / c), math.floor((hi1 + g) / c) + 1):
                        lst = get((i, jj))
                        if lst:
                            idx.extend(lst)
                owner.extend([j] * (len(idx) - n0))
            n = len(cand)
            hit = np.zeros(n, bool)
            if idx:
                off = np.zeros((n, 6))
                off[:, 0] = off[:, 3] = xs[c0:c0 + n]
                off[:, 1] = off[:, 4] = ys[c0:c0 + n]
                shifted = parts[None] + off[:, None, :]            # (n, K, 6), as conflicts' parts + [x, y, 0, x, y, 0]
                own = np.asarray(owner)
                mine = shifted[own]                                 # (T, K, 6)
                other = self.parts[idx]                             # (T, 6)
                d = np.maximum(0.0, np.maximum(mine[:, :, :3] - other[:, None, 3:], other[:, None, :3] - mine[:, :, 3:]))
                close = ((d * d).sum(-1) < g * g).any(axis=1)       # (T,)
                hit[own[close]] = True
            free = np.flatnonzero(~hit)
            if free.size:
                return c0 + int(free[0])
        return -1

    def insert(self, parts: np.ndarray, owner: int):
        k = parts.shape[0]
        if self.n + k > self.parts.shape[0]:
            grown = np.zeros((max(2 * self.parts.shape[0], self.n + k), 6))
            grown[: self.n] = self.parts[: self.n]
            self.parts = grown
        self.parts[self.n:self.n + k] = parts
        for i, part in enumerate(parts):
            for key in self._keys(part, 0.0):
                self.cells.setdefault(key, []).append(self.n + i)
        self.n += k


class SceneBuilder:
    """Collects the objects of one scene.

    L, H: map side and height (m). clearance: minimum gap (m) between placed objects.
    """

    def __init__(self, rng: np.random.Generator, L: float, H: float, clearance: float,
                 scale_range=(0.7, 1.5), tilt_max_deg: float = 15.0):
        self.rng = rng
        self.glass_share = 0.1  # urban buildings with a glass facade (scenes.glass_building_share)
        self.L = float(L)
        self.H = float(H)
        self.half = 0.5 * self.L
        self.clearance = float(clearance)
        self.scale_range = tuple(scale_range)
        self.tilt_max = math.radians(tilt_max_deg)
        self.prims: list = []
        self.prim_obj: list[int] = []
        self.objects: list[dict] = []
        self.grid = PartGrid(self.clearance)
        self.reserved: list[np.ndarray] = []  # parts of traps: layout objects avoid them
        self.free_regions: list[np.ndarray] = []  # boxes kept free around traps
        self.ceiling_z = self.H  # underside of the ceiling (H when open to the sky)
        self.enclosed = False
        self._counted = 0
        self.trap_area = 0.0  # m^2 of floor taken by a trap barrier and its free strips
        self.rho = None  # target density (obstacles per 100 m^2), set by the generator
        self.rho_bounds = None  # the family's [min, max] density when rho was drawn from it
        self.trap_hook = lambda: None  # set by the generator; families call it after enclosing

    # ---- random helpers -----------------------------------------------------------------
    def scale(self) -> float:
        return float(self.rng.uniform(*self.scale_range))

    def yaw(self) -> float:
        return float(self.rng.uniform(0.0, 2.0 * math.pi))

    def tilt(self) -> tuple[float, float]:
        return float(self.rng.uniform(0.0, self.tilt_max)), float(self.rng.uniform(0.0, 2 * math.pi))

    # ---- adding objects -------------------------------------------------------------------
    def add(self, category: str, prims, *, role: int = OBSTACLE, poisson: bool = False,
            keepout: bool = True, metal: bool = False, check_reserved: bool | None = None) -> int:
        """Add an object made of ``prims``; returns its id, or -1 when it hits a trap.

        By default obstacles and walls (but not the boundary and the trap itself) are
        dropped when they come closer than the clearance to a trap's reserved space."""
        if check_reserved is None:
            check_reserved = role in (OBSTACLE, WALL) and category not in ("trap_wall", "boundary")
        parts = None
        if keepout or check_reserved:
            parts = prim_parts(prims)
        if check_reserved and self.reserved:
            res = np.concatenate(self.reserved)
            if (parts_gap(parts, res) < self.clearance).any():
                return -1
        oid = len(self.objects)
        self._counted += role == OBSTACLE
        self.objects.append(dict(category=category, role=role, poisson=poisson, metal=metal,
                                 parts=parts if parts is not None else prim_parts(prims)))
        for p in prims:
            self.prims.append(p)
            self.prim_obj.append(oid)
        if keepout:
            self.grid.insert(parts, oid)
        return oid

    def overlaps(self, prims, gap: float = 0.01) -> bool:
        """True when ``prims`` come within ``gap`` of any object already kept out."""
        return self.grid.conflicts(prim_parts(prims), gap=gap)

    def reserve(self, prims):
        """Keep layout objects away from these primitives (trap walls)."""
        self.reserved.append(prim_parts(prims))

    def reserve_region(self, lo_xy, hi_xy):
        """Keep the full-height box over [lo_xy, hi_xy] free of layout and fill objects."""
        part = np.array([[lo_xy[0], lo_xy[1], 0.0, hi_xy[0], hi_xy[1], self.H]])
        self.reserved.append(part)
        self.grid.insert(part, -1)
        self.free_regions.append(part[0])

    def in_reserved_region(self, x, y, pad: float = 0.0) -> np.ndarray:
        """Boolean mask of points (x, y) within ``pad`` of a reserved region."""
        x, y = np.asarray(x), np.asarray(y)
        out = np.zeros(np.broadcast(x, y).shape, bool)
        for r in self.free_regions:
            out |= (x >= r[0] - pad) & (x <= r[3] + pad) & (y >= r[1] - pad) & (y <= r[4] + pad)
        return out

    def place(self, make, *, region=None, tries: int = 40, z_max: float | None = None, **kw) -> int:
        """Poisson dart throwing: ``make()`` -> (category, prims at x = y = 0, options).

        A new candidate position (uniform in ``region`` = (x0, y0, x1, y1), default the map)
        is tried up to ``tries`` times; returns the object id or -1.
        """
        category, prims, opts = make()
        parts = prim_parts(prims)
        x0, y0, x1, y1 = region if region is not None else (-self.half, -self.half, self.half, self.half)
        z_top = self.H if z_max is None else z_max
        # Horizontal footprint relative to the object's origin: keep it inside the map.
        plo, phi = parts[:, :3].min(0), parts[:, 3:].max(0)
        if phi[2] > z_top + 1e-9:
            return -1
        lo_x, hi_x = max(x0, -self.half - plo[0]), min(x1, self.half - phi[0])
        lo_y, hi_y = max(y0, -self.half - plo[1]), min(y1, self.half - phi[1])
        if lo_x >= hi_x or lo_y >= hi_y:
            return -1
        # The darts of all tries at once, tested a chunk at a time (PartGrid.first_free);
        # the generator then stands where one dart at a time would leave it: Generator.uniform
        # is low + (high - low) * next_double, so these are the same numbers, and after a
        # hit at try k only its 2 (k + 1) draws are kept (same scenes, same hashes).
        state = self.rng.bit_generator.state
        u = self.rng.random(2 * tries)
        xs = lo_x + (hi_x - lo_x) * u[0::2]
        ys = lo_y + (hi_y - lo_y) * u[1::2]
        k = self.grid.first_free(parts, plo, phi, xs, ys)
        if k < 0:
            return -1
        self.rng.bit_generator.state = state
        self.rng.random(2 * (k + 1))
        x, y = float(xs[k]), float(ys[k])
        moved = [(kk, c + np.array([x, y, 0.0]), q, p) for kk, c, q, p in prims]
        return self.add(category, moved, poisson=True, **{**kw, **opts})

    # ---- structure helpers ------------------------------------------------------------
    def floor(self):
        h = self.half
        self.add("floor", [box((0, 0, 0.5 * FLOOR_TOP), (h, h, 0.5 * FLOOR_TOP))], role=FLOOR, keepout=False)

    def enclose(self, ceiling_top: float | None = None):
        """Boundary walls (inside the map edge) and a ceiling slab [top - SLAB, top].

        Sets ``ceiling_z`` to the slab's underside; above a low ceiling the map is solid."""
        h, H = self.half, self.H
        top = H if ceiling_top is None else ceiling_top
        self.ceiling_z = top - SLAB
        self.enclosed = True
        t = 0.5 * SLAB
        zc = 0.5 * top
        walls = [box((h - t, 0, zc), (t, h, zc)), box((-h + t, 0, zc), (t, h, zc)),
                 box((0, h - t, zc), (h, t, zc)), box((0, -h + t, zc), (h, t, zc))]
        for w in walls:
            self.add("boundary", [w], role=WALL)
        self.add("ceiling", [box((0, 0, top - t), (h, h, t))], role=CEILING, keepout=False)
        if top < H:
            # Solid rock (or roof) above a low ceiling, up to the map top.
            self.add("ceiling", [box((0, 0, 0.5 * (top + H)), (h, h, 0.5 * (H - top)))],
                     role=CEILING, keepout=False)

    def open_fraction(self) -> float:
        """Share of the map floor outside trap barriers: densities are per open area."""
        return max(0.0, 1.0 - self.trap_area / (self.L * self.L))

    def fill_target(self, nominal: int) -> int:
        """Obstacle count for ``rho`` per 100 m^2 of open floor, kept inside ``rho_bounds``
        (the family's range) despite rounding; ``nominal`` is used when rho is unset."""
        if self.rho is None:
            return int(round(nominal * self.open_fraction()))
        area = self.L * self.L * self.open_fraction() / 100.0
        n = int(round(self.rho * area))
        if self.rho_bounds is not None:
            lo, hi = self.rho_bounds
            n = min(max(n, math.ceil(lo * area - 1e-9)), math.floor(hi * area + 1e-9))
        return n

    def counted(self) -> int:
        """Number of objects that count towards the density (role OBSTACLE)."""
        return self._counted

    def arrays(self):
        """(kind, pos, quat, params, obj) numpy arrays of all primitives."""
        n = len(self.prims)
        kind = np.array([p[0] for p in self.prims], dtype=np.int32).reshape(n)
        pos = np.array([p[1] for p in self.prims], dtype=np.float64).reshape(n, 3)
        quat = np.array([p[2] for p in self.prims], dtype=np.float64).reshape(n, 4)
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        params = np.array([p[3] for p in self.prims], dtype=np.float64).reshape(n, 4)
        obj = np.array(self.prim_obj, dtype=np.int32).reshape(n)
        return kind, pos, quat, params, obj
