"""Pinhole camera model: the one source of truth for intrinsics (DESIGN.md).

The spec's numbers conflict (f = 320 px with a 72 x 50 deg FOV at 640 x 480). We derive
fx = fy from the horizontal FOV: f = (W / 2) / tan(HFOV / 2) = 440.4 px at 640 px and 72
deg, which makes the vertical FOV 2 atan((H / 2) / f) = 57.2 deg at 480 px (not 50). The
same f serves rendering and disparity-to-depth (z = f b / d).

Optical frame: x right, y down, z forward. Pixel (u, v) has its centre at (u + 0.5,
v + 0.5); the ray through it is ((u + 0.5 - cx) / fx, (v + 0.5 - cy) / fy, 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels for an image of width x height."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @staticmethod
    def from_fov(width: int, height: int, hfov_deg: float) -> "Intrinsics":
        """Square pixels, principal point at the image centre, fx = fy from the HFOV."""
        if width < 1 or height < 1 or not 0.0 < hfov_deg < 180.0:
            raise ValueError(f"Intrinsics.from_fov: bad size {width}x{height} or hfov {hfov_deg}")
        f = 0.5 * width / math.tan(math.radians(hfov_deg) / 2.0)
        return Intrinsics(f, f, 0.5 * width, 0.5 * height, int(width), int(height))

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(0.5 * self.height / self.fy))

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(0.5 * self.width / self.fx))

    def rays(self) -> np.ndarray:
        """Unnormalised optical-frame rays (H, W, 3) with z = 1 through pixel centres."""
        u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        return np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], axis=-1)
