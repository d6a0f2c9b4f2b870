"""Moving obstacles (spec 7.3): linear (eq. 47), oscillatory (eq. 48), crossing (eq. 49).

Every obstacle is a sphere or an upright box whose centre is a closed-form function of
time, so sensors, maps and physics evaluate the same motion with no state:

    p(t) = p0 + v t + A sin(w t + phi) d

(linear: A = 0; oscillatory: v = 0; crossing: v points across the drone's path and p0 is
chosen so that p(t_cross) lies on it). :class:`DynamicObstacles` holds the parameters as
arrays; :func:`positions` evaluates them in numpy, ``rapid_kernels`` code can read the
same arrays on the device.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import ScenesConfig

LINEAR, OSCILLATORY, CROSSING = 0, 1, 2
KIND_NAMES = ("linear", "oscillatory", "crossing")
SHAPE_SPHERE, SHAPE_BOX = 0, 1


@dataclass
class DynamicObstacles:
    """K moving obstacles. Arrays: kind (K,), shape (K,), size (K, 3) half extents or
    radius in [0] (m), p0 (K, 3) m, vel (K, 3) m/s, amp (K,) m, omega (K,) rad/s,
    phase (K,) rad, direction (K, 3) unit."""

    kind: np.ndarray
    shape: np.ndarray
    size: np.ndarray
    p0: np.ndarray
    vel: np.ndarray
    amp: np.ndarray
    omega: np.ndarray
    phase: np.ndarray
    direction: np.ndarray

    @property
    def count(self) -> int:
        return int(self.kind.shape[0])

    def positions(self, t) -> np.ndarray:
        """Centres at time(s) t (s): shape (..., K, 3) for t of shape (...)."""
        t = np.asarray(t, dtype=np.float64)[..., None]  # (..., 1)
        osc = np.sin(self.omega * t + self.phase)  # (..., K)
        return self.p0 + self.vel * t[..., None] + (self.amp * osc)[..., None] * self.direction

    def signed_distance(self, points, t: float) -> np.ndarray:
        """Signed distance (m, negative inside) from points (..., 3) world m to the nearest
        obstacle at time t (s): (...,); +inf with no obstacle. Spheres |p - c| - r; boxes
        upright with half extents ``size``."""
        pts = np.asarray(points, np.float64)
        if not self.count:
            return np.full(pts.shape[:-1], np.inf)
        d = pts[..., None, :] - self.positions(t)  # (..., K, 3)
        sphere = np.linalg.norm(d, axis=-1) - self.size[:, 0]
        q = np.abs(d) - self.size
        box = np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)
        return np.where(self.shape == SHAPE_SPHERE, sphere, box).min(axis=-1)

    def to_dict(self) -> dict:
        return {k: getattr(self, k).tolist() for k in self.__dataclass_fields__}


def concatenate(parts) -> DynamicObstacles:
    """One DynamicObstacles holding every obstacle of ``parts``, in order."""
    parts = list(parts)
    if not parts:
        return empty()
    return DynamicObstacles(*(np.concatenate([getattr(p, f) for p in parts]) for f in DynamicObstacles.__dataclass_fields__))


def empty() -> DynamicObstacles:
    z = np.zeros((0,))
    z3 = np.zeros((0, 3))
    return DynamicObstacles(z.astype(np.int32), z.astype(np.int32), z3, z3, z3, z, z, z, z3)


def sample_dynamic_obstacles(cfg: ScenesConfig, rng: np.random.Generator, start, goal, *,
                             L: float, speed: float = 7.0, force: bool | None = None) -> DynamicObstacles:
    """Draw this episode's moving obstacles.

    With probability ``cfg.dynamic_share`` (or when ``force``) the episode gets
    U{dynamic_count} obstacles, each linear, oscillatory or crossing. Crossing obstacles
    meet the straight start-goal line at the time a drone flying at ``speed`` m/s gets
    there. start, goal: (3,) m; L: the map side (m), which bounds the linear obstacles'
    start offsets. Returns an empty set otherwise. Moving obstacles are not kept out of
    static geometry: they may pass through it, and the maps stamp both.
    """
    on = (rng.random() < cfg.dynamic_share) if force is None else force
    if not on:
        return empty()
    start = np.asarray(start, dtype=np.float64)
    goal = np.asarray(goal, dtype=np.float64)
    k = int(rng.integers(cfg.dynamic_count[0], cfg.dynamic_count[1] + 1))
    out = {f: [] for f in ("kind", "shape", "size", "p0", "vel", "amp", "omega", "phase", "direction")}
    seg = goal - start
    dist = float(np.linalg.norm(seg))
    u = seg / max(dist, 1e-9)
    for _ in range(k):
        kind = int(rng.integers(3))
        shape = int(rng.integers(2))
        size = np.array([rng.uniform(0.3, 0.8)] * 3) if shape == SHAPE_SPHERE else rng.uniform(0.25, 0.9, 3)
        heading = rng.uniform(0, 2 * math.pi)
        horiz = np.array([math.cos(heading), math.sin(heading), 0.0])
        s = rng.uniform(0.2, 0.8)
        on_path = start + s * seg
        if kind == LINEAR:
            p0 = on_path + rng.uniform(-0.25, 0.25, 3) * np.array([L, L, 0.0])
            vel = horiz * rng.uniform(*cfg.linear_speed)
            amp, omega, phase, d = 0.0, 0.0, 0.0, np.array([1.0, 0.0, 0.0])
        elif kind == OSCILLATORY:
            p0 = on_path + rng.uniform(-4.0, 4.0, 3) * np.array([1.0, 1.0, 0.0])
            vel = np.zeros(3)
            amp = rng.uniform(*cfg.oscillation_amplitude)
            omega = rng.uniform(*cfg.oscillation_omega)
            phase = rng.uniform(0, 2 * math.pi)
            d = horiz
        else:
            # Across the path, perpendicular in the horizontal plane.
            perp = np.cross(u, [0.0, 0.0, 1.0])
            if np.linalg.norm(perp) < 1e-6:
                perp = horiz
            perp = perp / np.linalg.norm(perp) * (1 if rng.random() < 0.5 else -1)
            vel = perp * rng.uniform(*cfg.linear_speed)
            t_cross = s * dist / max(speed, 1e-6)
            p0 = on_path - vel * t_cross
            amp, omega, phase, d = 0.0, 0.0, 0.0, np.array([1.0, 0.0, 0.0])
        for f, v in zip(out, (kind, shape, size, p0, vel, amp, omega, phase, d)):
            out[f].append(v)
    return DynamicObstacles(
        kind=np.array(out["kind"], np.int32), shape=np.array(out["shape"], np.int32),
        size=np.array(out["size"], float).reshape(k, 3), p0=np.array(out["p0"], float).reshape(k, 3),
        vel=np.array(out["vel"], float).reshape(k, 3), amp=np.array(out["amp"], float),
        omega=np.array(out["omega"], float), phase=np.array(out["phase"], float),
        direction=np.array(out["direction"], float).reshape(k, 3))
