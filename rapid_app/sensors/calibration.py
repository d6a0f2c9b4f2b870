"""Noise calibration on a flat wall (spec 10.2.2: 0.5-8 m): measured depth sigma and
dropout per distance, for either depth mode. ``python -m rapid_app.sensors.calibration``
prints the table used in docs/sensors.md."""

from __future__ import annotations

import argparse

import numpy as np

from rapid_kernels.shapes import optical_quat_from_yaw

from ..config import SensorConfig
from ..scenes.generate import Scene


def wall_scene(distance: float) -> Scene:
    """A textured matte wall facing +x at ``distance`` m from a camera at the origin."""
    from types import SimpleNamespace

    return SimpleNamespace(prim_kind=np.array([0]), prim_pos=np.array([[distance + 0.05, 0.0, 1.5]]),
                           prim_quat=np.array([[0, 0, 0, 1.0]]), prim_params=np.array([[0.05, 30.0, 30.0, 0.0]]),
                           prim_obj=np.array([0]),
                           materials={"albedo": np.array([0.6]), "texture_seed": np.array([7]),
                                      "metallic": np.array([0.1])},
                           appearance={"illuminance_lux": 1e4, "fog_density": 0.0})


def sigma_curve(mode: str, distances, *, width: int = 640, height: int = 480, device: str = "cpu"):
    """Rows (z, measured sigma m, eq. 77 sigma m, valid share) at full resolution."""
    from .depth_camera import DepthCamera

    rows = []
    for z in distances:
        cfg = SensorConfig(width=width, height=height, depth_mode=mode)
        cam = DepthCamera(wall_scene(float(z)), 1, cfg, device=device, seed=1)
        d = cam.capture([[0.0, 0.0, 1.5]], optical_quat_from_yaw([0.0]), full_resolution=True)[0]
        inner = d[height // 8: -height // 8, width // 4: -width // 8]  # away from borders and the SGM margin
        valid = inner > 0
        rows.append((float(z), float(inner[valid].std()) if valid.any() else float("nan"),
                     cfg.sigma0 + cfg.k_d * float(z), float(valid.mean())))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--mode", choices=["sgm", "analytic"], default="sgm")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args(argv)
    import rapid_kernels  # noqa: F401

    print("| z (m) | measured sigma (m) | eq. 77 sigma (m) | valid share |")
    print("|---|---|---|---|")
    for z, s, e, v in sigma_curve(args.mode, [0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0], device=args.device):
        print(f"| {z:.1f} | {s:.4f} | {e:.4f} | {v:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
