"""The depth benchmark's peer (Newton's SensorCamera) renders the same depth as ours.

Scene: a box (rotated about z), a sphere and a cylinder (axis z) seen by 8 cameras at
several headings and heights, with our 72 deg pinhole intrinsics. Both renderers
intersect these shapes analytically in float32, so where both see a surface the z-depths
differ only by float32 rounding of the ray-shape solve at <= 10 m: a few ulps of the hit
distance, more at grazing incidence (measured 4.8e-5 m max). The test allows 2e-4 m, a 4x
margin; a frame, intrinsics or pose mix-up shows as centimetres or more. The hit masks
may differ only on silhouette pixels, where a grazing ray's float32 rounding decides:
at most 0.5 % of the pixels (measured 0).
"""

from types import SimpleNamespace

import numpy as np
import pytest

from rapid_kernels.camera import Intrinsics
from rapid_kernels.depth import DepthRenderer
from rapid_kernels.shapes import optical_quat_from_yaw
from rapid_kernels.types import BOX, CYLINDER, SPHERE

pytest.importorskip("newton")


def _scene():
    return SimpleNamespace(
        prim_kind=np.array([BOX, SPHERE, CYLINDER], np.int32),
        prim_pos=np.array([[4.0, 0.5, 1.0], [3.0, -2.0, 1.5], [-3.5, 1.0, 1.0]]),
        prim_quat=np.array([[0.0, 0.0, np.sin(0.2), np.cos(0.2)], [0, 0, 0, 1.0], [0, 0, 0, 1.0]]),
        prim_params=np.array([[0.8, 1.2, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.7, 1.5, 0.0, 0.0]]),
        prim_obj=np.array([0, 1, 2], np.int32),
    )


def test_newton_sensor_camera_depth_matches_ours(device):
    from rapid_app.bench.cases import DepthLaunch, NewtonDepthPeer

    scene = _scene()
    intr = Intrinsics.from_fov(96, 72, 72.0)
    yaw = np.linspace(-np.pi, np.pi, 8, endpoint=False)
    pos = np.stack([0.3 * np.cos(yaw), 0.3 * np.sin(yaw), 1.0 + 0.2 * np.sin(3 * yaw)], axis=1)
    quat = optical_quat_from_yaw(yaw)
    r = DepthRenderer(scene.prim_kind, scene.prim_pos, scene.prim_quat, scene.prim_params, scene.prim_obj, intr,
                      device=device)
    ours, _ = r.render(pos, quat)
    newton_z = NewtonDepthPeer(scene, intr, pos, quat, device=device, max_range=r.max_range).render().numpy().copy()
    newton_z = np.where((newton_z >= r.min_range) & (newton_z <= r.max_range), newton_z, 0.0)
    both = (ours > 0) & (newton_z > 0)
    assert both.mean() > 0.15  # the shapes fill a good part of the views
    err = np.abs(ours - newton_z)[both]
    print(f"both hit {both.mean():.3f} of pixels; |dz| max {err.max():.2e} m, mask mismatch "
          f"{((ours > 0) != (newton_z > 0)).mean():.4f}")
    assert err.max() < 2e-4
    assert ((ours > 0) != (newton_z > 0)).mean() <= 0.005
    # The benchmark's preallocated launch of our kernel renders what render() does.
    launch = DepthLaunch(r, pos, quat)
    np.testing.assert_array_equal(launch.render().numpy(), ours)
