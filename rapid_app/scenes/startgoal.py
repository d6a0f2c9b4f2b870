"""Start/goal sampling in free space (spec Algorithm 4, lines 3-4).

Free space is taken with the start/goal clearance: a voxel of edge ``res`` is *safe* when
its centre is at least ``clearance + res * sqrt(3) / 2`` from every shape, so every point
in it is at least ``clearance`` away. Start and goal are drawn from safe voxels of the
same 6-connected component (adjacent safe voxel centres are joined by a segment inside
both voxels, so a path with that clearance exists), at a distance U(d_min, d_max), at a
flight height inside [floor + 1 m, ceiling - 1 m]. Each point is then checked against the
exact signed distance of the primitives.

With a trap, start and goal lie on opposite sides of its barrier and the start is drawn
close to the line through the trap's aim point, so that the trap is met.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from rapid_kernels.types import GridSpec

from ..config import ConfigError, ScenesConfig
from .builder import FLOOR_TOP


def safe_mask(scene, *, clearance: float, res: float = 0.3, device: str = "cpu"):
    """(mask (nx, ny, nz) bool, labels int32, grid) of safe voxels in the flight band."""
    key = ("safe", clearance, res, device)
    if key in scene._cache:
        return scene._cache[key]
    lo, hi = scene.bounds()
    z_lo = FLOOR_TOP + 1.0
    z_hi = min(scene.ceiling_z, scene.H) - 1.0
    grid = GridSpec.covering((lo[0], lo[1], z_lo), (hi[0], hi[1], max(z_hi, z_lo + res)), res)
    margin = clearance + res * math.sqrt(3) / 2
    occ = scene.primitives(device).occupancy(grid, margin=margin).numpy()
    free = occ == 0
    # Stay inside the map: voxels must lie entirely within [-L/2, L/2]^2 and below z_hi.
    c = grid.centres()
    inside = (np.abs(c[..., 0]) <= 0.5 * scene.L - margin) & (np.abs(c[..., 1]) <= 0.5 * scene.L - margin)
    inside &= c[..., 2] <= z_hi - 0.5 * res
    free &= inside
    labels, _ = ndimage.label(free)
    out = (free, labels.astype(np.int32), grid)
    scene._cache[key] = out
    return out


def sample_start_goal(scene, rng: np.random.Generator, cfg: ScenesConfig | None = None, *,
                      device: str = "cpu", tries: int = 4000, res: float = 0.3):
    """(start (3,), goal (3,)) in metres; raises ConfigError when no pair exists."""
    cfg = cfg or ScenesConfig()
    d_lo, d_hi = cfg.start_goal_distance
    clearance = cfg.start_goal_clearance
    free, labels, grid = safe_mask(scene, clearance=clearance, res=res, device=device)
    idx = np.argwhere(free)
    if idx.size == 0:
        raise ConfigError(f"scene {scene.family}/{scene.seed}: no free space with clearance {clearance} m")
    org = np.asarray(grid.origin)
    prims = scene.primitives(device)
    trap = scene.trap
    for attempt in range(tries):
        i = idx[int(rng.integers(idx.shape[0]))]
        start = org + (i + rng.uniform(0.0, 1.0, 3)) * res
        if trap and attempt < tries // 2:
            axis = trap["axis"]
            u_lo = trap["span"][0]
            # Start on the low-u side, a few metres to ~25 m before the barrier, near the aim line.
            if not (u_lo - 25.0 < start[axis] < u_lo - 2.0):
                continue
            if abs(start[1 - axis] - trap["aim"][1 - axis]) > 6.0:
                continue
        dist = rng.uniform(d_lo, d_hi)
        dz = rng.uniform(-0.15, 0.15)
        if trap and attempt < tries // 2:
            aim = np.array([trap["aim"][0], trap["aim"][1], start[2]])
            dvec = aim - start
            dvec[2] = 0.0
            heading = math.atan2(dvec[1], dvec[0]) + rng.uniform(-0.3, 0.3)
        else:
            heading = rng.uniform(0, 2 * math.pi)
        u = np.array([math.cos(heading), math.sin(heading), dz])
        goal = start + dist * u / np.linalg.norm(u)
        gi = np.floor((goal - org) / res).astype(int)
        if (gi < 0).any() or (gi >= np.asarray(grid.shape)).any() or not free[tuple(gi)]:
            continue
        if labels[tuple(gi)] != labels[tuple(i)]:
            continue
        if trap and attempt < tries // 2 and not goal[trap["axis"]] > trap["span"][1] + 2.0:
            continue
        d = prims.distance(np.stack([start, goal]), cutoff=clearance + 1.0)
        if (d >= clearance).all():
            return start, goal
    raise ConfigError(f"scene {scene.family}/{scene.seed}: no start/goal pair {d_lo}-{d_hi} m apart "
                      f"in connected free space after {tries} tries")


def free_camera_poses(scene, n: int, *, seed: int = 0, clearance: float = 0.5, device: str = "cpu"):
    """n camera poses in free space: positions (n, 3) m at centres of safe voxels (see
    ``safe_mask``) and optical-frame quaternions (n, 4) xyzw looking at random headings."""
    from rapid_kernels.shapes import optical_quat_from_yaw

    free, _, grid = safe_mask(scene, clearance=clearance, device=device)
    idx = np.argwhere(free)
    if idx.size == 0:
        raise ConfigError(f"scene {scene.family}/{scene.seed}: no free space with clearance {clearance} m")
    rng = np.random.default_rng(seed)
    pos = np.asarray(grid.origin) + (idx[rng.integers(len(idx), size=n)] + 0.5) * grid.resolution
    return pos, optical_quat_from_yaw(rng.uniform(0, 2 * np.pi, n))
