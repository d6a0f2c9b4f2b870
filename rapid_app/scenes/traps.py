"""Hard traps (spec 4.2.1, Table 4: in >= 10% of maps).

A trap is a barrier across the whole map, from the floor to the ceiling (or the map top),
so every start-goal pair on opposite sides must pass through it:

- ``corridor``: a solid block 12-20 m thick pierced by one straight channel 2.5-3.5 m wide
  (long, feature-poor corridor: perceptual aliasing);
- ``s_curve``: the same block with a narrow channel that turns twice by 90 deg;
- ``cul_de_sac``: a thin wall with one far opening and a dead-end pocket facing the start
  side, centred where the straight line would cross.

Which maps get one is decided by a Weyl sequence of the seed, frac(seed * phi) < share,
so runs of consecutive seeds meet the share closely, not only on average: with the
default share 0.12, every 50 consecutive seeds hold at least 5 trap maps (10 %).
"""

from __future__ import annotations


import numpy as np

from .builder import FLOOR_TOP, WALL, SceneBuilder, box, raster_rects

TRAP_KINDS = ("corridor", "cul_de_sac", "s_curve")
STRIP = 2.0  # m of free strip kept along each face of a trap barrier


_PHI64 = 11400714819323198485  # round(phi * 2^64), odd: exact for every 64-bit seed


def has_trap(seed: int, share: float) -> bool:
    """Low-discrepancy choice: any N consecutive seeds hold about share*N traps.

    frac(seed * phi) in 64-bit fixed point, exact for seeds of any size."""
    return ((int(seed) * _PHI64) % (1 << 64)) / float(1 << 64) < share


def apply_trap(b: SceneBuilder, kind: str) -> dict:
    """Build a trap of ``kind`` into ``b``; returns its description (for the registry)."""
    rng = b.rng
    h = b.half
    top = b.ceiling_z
    axis = int(rng.integers(2))  # barrier crosses the x axis (0) or the y axis (1)
    u0 = float(rng.uniform(-0.15, 0.15) * b.L)
    cell = 0.25
    info = {"kind": kind, "axis": axis, "u": u0}

    def to_xy(u, v):
        return (u, v) if axis == 0 else (v, u)

    def add_rect(u_lo, v_lo, u_hi, v_hi):
        cu, cv = 0.5 * (u_lo + u_hi), 0.5 * (v_lo + v_hi)
        hu, hv = 0.5 * (u_hi - u_lo), 0.5 * (v_hi - v_lo)
        cx, cy = to_xy(cu, cv)
        hx, hy = to_xy(hu, hv)
        prims = [box((cx, cy, 0.5 * (FLOOR_TOP + top)), (hx, hy, 0.5 * (top - FLOOR_TOP)))]
        b.add("trap_wall", prims, role=WALL)
        b.reserve(prims)

    def keep_free(u_lo, u_hi, v_lo=-h, v_hi=h, count_area=True):
        # Free strips along both faces of the barrier (and the pocket of a cul-de-sac):
        # layout objects there are dropped and fill objects kept out, so the channel mouth
        # is reachable from every part of the map on its side.
        x_lo, y_lo = to_xy(u_lo, v_lo)
        x_hi, y_hi = to_xy(u_hi, v_hi)
        if count_area:
            b.trap_area += (u_hi - u_lo) * (v_hi - v_lo)
        b.reserve_region((x_lo, y_lo), (x_hi, y_hi))

    if kind in ("corridor", "s_curve"):
        thick = float(rng.uniform(0.12, 0.2) * b.L)
        width = float(rng.uniform(2.5, 3.5))
        nu = int(round(thick / cell))
        nv = int(round(b.L / cell))
        uu = u0 - 0.5 * thick + (np.arange(nu) + 0.5) * cell
        vv = -h + (np.arange(nv) + 0.5) * cell
        U, V = np.meshgrid(uu, vv, indexing="ij")
        v1 = float(rng.uniform(-0.3, 0.3) * b.L)
        if kind == "corridor":
            channel = np.abs(V - v1) <= 0.5 * width
            info["path"] = [[u0 - 0.5 * thick, v1], [u0 + 0.5 * thick, v1]]
            keep_free(u0 - 0.5 * thick, u0 + 0.5 * thick, v1 - 0.5 * width, v1 + 0.5 * width, count_area=False)
        else:
            shift = float(rng.uniform(4.0, 7.0)) * (1 if rng.random() < 0.5 else -1)
            if abs(v1 + shift) > 0.4 * b.L:
                shift = -shift
            v2 = v1 + shift
            ua, ub = u0 - thick / 6, u0 + thick / 6
            pts = [(u0 - 0.5 * thick - 1, v1), (ua, v1), (ua, v2), (ub, v2), (ub, v1), (u0 + 0.5 * thick + 1, v1)]
            channel = np.zeros_like(U, bool)
            for (pa, pb) in zip(pts, pts[1:]):
                ulo, uhi = min(pa[0], pb[0]) - 0.5 * width, max(pa[0], pb[0]) + 0.5 * width
                vlo, vhi = min(pa[1], pb[1]) - 0.5 * width, max(pa[1], pb[1]) + 0.5 * width
                channel |= (U >= ulo) & (U <= uhi) & (V >= vlo) & (V <= vhi)
                keep_free(max(ulo, u0 - 0.5 * thick), min(uhi, u0 + 0.5 * thick), vlo, vhi, count_area=False)
            info["path"] = [list(p) for p in pts]
        ub = u0 - 0.5 * thick
        for i0, i1, j0, j1 in raster_rects(~channel):
            add_rect(ub + i0 * cell, -h + j0 * cell, ub + i1 * cell, -h + j1 * cell)
        b.trap_area += thick * b.L
        info.update(thickness=thick, width=width)
        info["entry"] = [u0 - 0.5 * thick, v1]
        info["aim"] = list(to_xy(u0, v1))
        info["span"] = [u0 - 0.5 * thick, u0 + 0.5 * thick]
        keep_free(u0 - 0.5 * thick - STRIP, u0 - 0.5 * thick)
        keep_free(u0 + 0.5 * thick, u0 + 0.5 * thick + STRIP)
    else:
        t = 0.4
        opening = float(rng.uniform(3.0, 4.0))
        side = 1 if rng.random() < 0.5 else -1
        vo = side * float(rng.uniform(0.3, 0.4) * b.L)
        vp = float(rng.uniform(-0.15, 0.15) * b.L)
        depth = float(rng.uniform(6.0, 12.0))
        wp = float(rng.uniform(3.0, 5.0))
        lo_open, hi_open = vo - 0.5 * opening, vo + 0.5 * opening
        b.trap_area += t * b.L
        add_rect(u0 - 0.5 * t, -h, u0 + 0.5 * t, lo_open)
        add_rect(u0 - 0.5 * t, hi_open, u0 + 0.5 * t, h)
        for s in (-1, 1):  # pocket side walls towards the start side (u < u0)
            vw = vp + s * 0.5 * (wp + t)
            add_rect(u0 - 0.5 * t - depth, vw - 0.5 * t, u0 - 0.5 * t, vw + 0.5 * t)
        info.update(opening=[lo_open, hi_open], pocket=[vp - 0.5 * wp, vp + 0.5 * wp], depth=depth)
        info["aim"] = list(to_xy(u0 - 0.5 * depth, vp))
        info["span"] = [u0 - 0.5 * t, u0 + 0.5 * t]
        keep_free(u0 - 0.5 * t - STRIP, u0 + 0.5 * t + STRIP)
        keep_free(u0 - 0.5 * t - depth, u0 - 0.5 * t, vp - 0.5 * wp, vp + 0.5 * wp)
    return info
