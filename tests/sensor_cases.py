"""Shared geometry of the moving-obstacle and rolling-shutter sensor tests.

Camera convention used here: yaw 0, so the optical frame's x (right) is world -y, y (down)
is world -z and z (forward) is world +x.
"""

from types import SimpleNamespace

import numpy as np

from rapid_kernels.types import BOX

CAM_Z = 1.5  # camera height (m)


def edge_scene(z_near: float, z_far: float):
    """Primitive arrays (kind, pos, quat, params, obj) of a near wall whose face is the
    plane x = z_near covering the left half of the view (optical x < 0, world y > 0) in
    front of a far wall at x = z_far covering everything: a vertical depth edge at optical
    x = 0, objects 0 (near) and 1 (far)."""
    kind = [BOX, BOX]
    # The near wall is thin (1 cm) so that its side face, which a camera moved to world
    # y < 0 sees, spans under a pixel.
    pos = [[z_near + 0.005, 10.0, CAM_Z], [z_far + 0.05, 0.0, CAM_Z]]
    quat = [[0, 0, 0, 1.0]] * 2
    params = [[0.005, 10.0, 20.0, 0], [0.05, 30.0, 30.0, 0]]
    return kind, pos, quat, params, [0, 1]


def edge_scene_object(z_near: float, z_far: float):
    """``edge_scene`` as a scene object for DepthCamera (materials, appearance)."""
    kind, pos, quat, params, obj = edge_scene(z_near, z_far)
    return SimpleNamespace(
        prim_kind=np.array(kind, np.int32), prim_pos=np.array(pos), prim_quat=np.array(quat),
        prim_params=np.array(params), prim_obj=np.array(obj, np.int32),
        materials=dict(albedo=np.array([0.7, 0.5]), texture_seed=np.array([1234, 4321]),
                       roughness=np.array([0.7, 0.7]), metallic=np.array([0.0, 0.0])),
        appearance=dict(illuminance_lux=1e4, fog_density=0.0, rain_intensity=0.0))


def near_columns(intr, z_near: float, cam_x) -> np.ndarray:
    """Analytic count of pixels per row that see the near wall of ``edge_scene`` from an
    eye at optical x offset cam_x (m; per row, (H,)): pixel u does when
    cam_x + (u + 0.5 - cx) / fx * z_near < 0."""
    n = np.ceil(intr.cx - 0.5 - intr.fx * np.asarray(cam_x, np.float64) / z_near)
    return np.clip(n, 0, intr.width).astype(int)


def sphere_depth(intr, eye, centre, radius: float) -> np.ndarray:
    """float64 z-depth (H, W) m of a sphere seen from a yaw-0 camera at world ``eye`` (0 = miss)."""
    r = intr.rays()[..., [2, 0, 1]] * np.array([1.0, -1.0, -1.0])  # world rays with optical z = 1
    oc = np.asarray(eye, np.float64) - np.asarray(centre, np.float64)
    a = np.sum(r * r, -1)
    b = np.sum(r * oc, -1)
    c = oc @ oc - radius * radius
    disc = b * b - a * c
    z = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    return np.where((disc > 0) & (z > 0), z, 0.0)
