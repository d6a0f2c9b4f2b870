"""Random local maps for the local-replanning tests and benchmarks: a drone at the map
centre flying straight at ``speed`` m/s, and a vertical pillar across that line."""

import numpy as np


def pillar_maps(B: int, rng: np.random.Generator, *, shape=(64, 64, 20), res: float = 0.2, speed: float = 3.5,
                radius=(0.3, 0.6), ahead=(3.0, 4.0), lateral: float = 0.3, dt: float = 0.1, n_ref: int = 40):
    """(occ (B, nx, ny, nz) uint8, origins (B, 3), pos (B, 3), vel (B, 3), ref (B, n_ref, 3),
    pillars (B, 4) = centre x, y, radius, distance ahead). The reference is the straight
    line at constant velocity through the drone (a B-spline: control points on the line)."""
    nx, ny, nz = shape
    extent = np.array(shape) * res
    origins = rng.uniform(-20, 20, (B, 3)).round(1)
    origins[:, 2] = 0.0
    pos = origins + extent / 2
    yaw = rng.uniform(-np.pi, np.pi, B)
    u = np.stack([np.cos(yaw), np.sin(yaw), np.zeros(B)], 1)
    vel = u * speed
    k = np.arange(n_ref) - 1.0
    ref = pos[:, None] + vel[:, None] * (k[None, :, None] * dt)
    r = rng.uniform(*radius, B)
    a = rng.uniform(*ahead, B)
    lat = rng.uniform(-lateral, lateral, B)
    perp = np.stack([-u[:, 1], u[:, 0], np.zeros(B)], 1)
    c = pos + u * a[:, None] + perp * lat[:, None]
    ix = (np.arange(nx) + 0.5) * res
    iy = (np.arange(ny) + 0.5) * res
    occ = np.zeros((B, nx, ny, nz), np.uint8)
    for b in range(B):
        X = origins[b, 0] + ix[:, None]
        Y = origins[b, 1] + iy[None, :]
        inside = (X - c[b, 0]) ** 2 + (Y - c[b, 1]) ** 2 <= r[b] ** 2
        occ[b][inside] = 1
    return occ, origins, pos, vel, ref, np.stack([c[:, 0], c[:, 1], r, a], 1)


def esdf_of(occ, res: float = 0.2, truncation: float = 2.0, device: str = "cpu"):
    """Truncated ESDF (B * nx * ny * nz,) wp.array of occupancy codes (B, nx, ny, nz)."""
    from rapid_kernels.esdf import ExactEsdf

    B = occ.shape[0]
    e = ExactEsdf(occ.shape[1:], res, batch=B, device=device)
    return e.compute(occ, truncation=truncation, far=truncation).reshape((occ.size,))
