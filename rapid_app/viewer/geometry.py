"""What the viewer draws, as plain numpy (no viser): coloured scene meshes, ESDF slices
as images, surface voxels, planned waypoints in the world, camera poses.

Frames: world ENU (z up, metres); body FLU; camera optical (x right, y down, z forward).
Quaternions ``[w, x, y, z]`` (the dataset's and viser's order) unless a name says xyzw.
Grids are indexed ``[ix, iy, iz]`` with voxel centres at ``origin + (index + 0.5) * res``.
"""

from __future__ import annotations

import math

import numpy as np

# Body FLU -> camera optical (x right = -y_body, y down = -z_body, z forward = x_body); the
# same matrix as rapid_app.pipeline.loop._R_BODY_OPT, copied so that the viewer does not
# import the pipeline (and Warp's kernels with it) just for a constant.
R_BODY_OPT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
CAMERA_OFFSET_BODY = np.array([0.1, 0.0, 0.0])  # m, forward camera ahead of the body origin (loop.camera_pose)

# One colour per homotopy class (1-based ids; class 0 would be "unknown").
CLASS_COLOURS = np.array([(230, 25, 75), (60, 180, 75), (0, 130, 200), (245, 130, 48), (145, 30, 180),
                          (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212), (0, 128, 128)],
                         dtype=np.uint8)


def class_colour(homotopy_id: int) -> tuple[int, int, int]:
    return tuple(int(c) for c in CLASS_COLOURS[(int(homotopy_id) - 1) % len(CLASS_COLOURS)])


def quat_wxyz_to_matrix(q) -> np.ndarray:
    """(..., 4) [w, x, y, z] -> (..., 3, 3) rotation (body to world)."""
    q = np.asarray(q, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_to_quat_wxyz(R) -> np.ndarray:
    """(3, 3) rotation -> [w, x, y, z] with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-12))
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.array(q)
    return q if q[0] >= 0 else -q


def yaw_of(q_wxyz) -> np.ndarray:
    """Yaw (rad, about world z) of [w, x, y, z] attitudes (..., 4)."""
    q = np.asarray(q_wxyz, np.float64)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def waypoints_to_world(waypoints, position, q_wxyz, num_valid=None) -> np.ndarray:
    """Planned waypoints of one step, heading frame -> world.

    waypoints (N, 3) m in the heading frame at that step (origin at the drone's estimated
    position, x along its yaw, z up: rapid_app.planning.actions.heading_frame);
    position (3,) m world (odom/position); q_wxyz (4,) estimated attitude (odom/quaternion).
    Returns (n, 3) m world, the first ``num_valid`` waypoints (all when None)."""
    w = np.asarray(waypoints, np.float64)
    if num_valid is not None:
        w = w[: int(num_valid)]
    psi = float(yaw_of(q_wxyz))
    c, s = math.cos(psi), math.sin(psi)
    x = c * w[:, 0] - s * w[:, 1]
    y = s * w[:, 0] + c * w[:, 1]
    return np.stack([x, y, w[:, 2]], 1) + np.asarray(position, np.float64)


def camera_pose(position, q_wxyz):
    """Optical-frame pose of the forward depth camera: (position (3,) m world, [w, x, y, z]).
    viser's frustums use the same optical convention (x right, y down, z forward)."""
    R = quat_wxyz_to_matrix(q_wxyz)
    return np.asarray(position, np.float64) + R @ CAMERA_OFFSET_BODY, matrix_to_quat_wxyz(R @ R_BODY_OPT)


def vertical_fov(hfov_deg: float, width: int, height: int) -> float:
    """Vertical FOV (rad) of the camera whose f follows from the horizontal FOV (DESIGN.md:
    fx = fy = (W / 2) / tan(hfov / 2)); the 64x64 depth frame resamples the same cone."""
    f = 0.5 * width / math.tan(math.radians(hfov_deg) / 2)
    return 2.0 * math.atan(0.5 * height / f)


def colormap(values, lo: float, hi: float, *, invalid=None) -> np.ndarray:
    """uint8 RGB (..., 3) of ``values`` through the turbo colour map over [lo, hi]; where
    ``invalid`` is True the pixel is dark grey. (turbo: blue near, red far.)"""
    import cv2

    v = np.asarray(values, np.float64)
    u = np.clip((v - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
    u8 = np.nan_to_num(u * 255.0).astype(np.uint8)
    rgb = cv2.applyColorMap(u8.reshape(-1, 1), cv2.COLORMAP_TURBO)[:, 0, ::-1].reshape(v.shape + (3,))
    if invalid is not None:
        rgb = rgb.copy()
        rgb[np.asarray(invalid, bool)] = (40, 40, 40)
    return np.ascontiguousarray(rgb)


def esdf_image(field_xy, *, d_max: float) -> np.ndarray:
    """RGB image (ny, nx, 3) of a distance slice ``field_xy`` (nx, ny) m indexed [ix, iy].

    Free space is coloured by distance over [0, d_max] (turbo); inside obstacles
    (distance <= 0) black. Row r is iy = r and column c is ix = c: viser draws an image
    in its local x-right / y-down plane, so with identity rotation row 0 lies at the grid's
    lowest y and column 0 at its lowest x, which is the grid itself seen from above."""
    f = np.asarray(field_xy, np.float64).T
    rgb = colormap(f, 0.0, d_max)
    rgb[~(f > 0)] = (0, 0, 0)
    return rgb


def depth_image(depth, *, max_range: float = 10.0, upscale: int = 3) -> np.ndarray:
    """RGB image of a depth frame (H, W) m (0 = no return, drawn dark grey), turbo over
    [0, max_range], upscaled by whole pixels so a 64x64 frame stays crisp in the GUI."""
    d = np.asarray(depth, np.float64)
    rgb = colormap(d, 0.0, max_range, invalid=~(d > 0))
    if upscale > 1:
        rgb = np.repeat(np.repeat(rgb, upscale, 0), upscale, 1)
    return np.ascontiguousarray(rgb)


def surface_voxels(esdf, origin, resolution: float, *, max_points: int = 200_000):
    """Centres (P, 3) m of the occupied voxels next to free space (ESDF in (-res, 0]),
    the zero-level shell of the obstacles; interior voxels are left out because nothing
    sees them. Subsampled evenly to at most ``max_points`` (a browser with a GPU draws that
    smoothly). Returns (points (P, 3) float32, z (P,) for colouring)."""
    e = np.asarray(esdf)
    idx = np.argwhere((e <= 0.0) & (e > -resolution - 1e-6))
    if len(idx) > max_points:
        idx = idx[:: int(math.ceil(len(idx) / max_points))]
    pts = np.asarray(origin, np.float64) + (idx + 0.5) * resolution
    return pts.astype(np.float32), pts[:, 2]


def local_map_origin(position, *, shape=(100, 100, 30), resolution: float = 0.2) -> np.ndarray:
    """World position (3,) m of the lower corner of the rolling local map centred on
    ``position`` (LocalMapFleet._centred_origin). The fleet rolls only when the drone is more
    than a voxel off centre, so the logged BEV may sit up to one voxel (0.2 m) from here."""
    half = 0.5 * np.asarray(shape, np.float64) * resolution
    return np.round((np.asarray(position, np.float64) - half) / resolution) * resolution


def scene_mesh_coloured(scene, *, include_ceiling: bool, segments: int = 8):
    """Scene triangles with one RGB colour per vertex (its object's category tint scaled
    by the object's albedo, so two crates differ). Returns (vertices (V, 3) float32 m,
    faces (F, 3) int32, colours (V, 3) uint8), or None when nothing is left.

    The tessellation gives every primitive its own vertices, so a per-vertex colour is
    exactly a per-object colour with no blending at shared corners. ``segments`` sides per
    curved shape: 8 (not the ray caster's 16) keeps a forest near 60k triangles instead of
    180k, which a browser without a GPU (software WebGL) can still draw."""
    from ..scenes.mesh import scene_mesh

    mesh = scene_mesh(scene, include_ceiling=True, segments=segments)
    keep = np.ones(len(mesh.faces), bool)
    if not include_ceiling:
        keep = scene.roles[mesh.face_obj] != 2
    faces = mesh.faces[keep]
    if len(faces) == 0:
        return None
    tint = np.asarray(scene.materials["tint"], np.float64)
    albedo = np.asarray(scene.materials["albedo"], np.float64)
    # Albedo U(0.1, 0.9) would make some objects nearly black; map it to a 0.6-1.1 gain.
    obj_rgb = np.clip(tint * (0.6 + 0.6 * (albedo[:, None] - 0.1) / 0.8), 0, 1)
    v_obj = np.zeros(len(mesh.vertices), np.int64)
    v_obj[mesh.faces.ravel()] = np.repeat(mesh.face_obj, 3)
    used = np.unique(faces)
    remap = np.full(len(mesh.vertices), -1, np.int64)
    remap[used] = np.arange(len(used))
    colours = (obj_rgb[v_obj[used]] * 255).astype(np.uint8)
    return mesh.vertices[used].astype(np.float32), remap[faces].astype(np.int32), colours


def global_plan_points(plan, step: float = 0.05):
    """(M, 3) world points of an episode's ``global_plan`` (B-spline ctrl + dt, see
    docs/dataset-format.md) every ``step`` s, or None where the episode has none."""
    if not plan or not plan.get("ctrl"):
        return None
    from rapid_kernels import bspline as bs

    ctrl = np.asarray(plan["ctrl"], np.float64)
    dt = float(plan["dt"])
    T = (len(ctrl) - 3) * dt
    t = np.linspace(0.0, T, max(2, int(T / step) + 1))
    return bs.evaluate_reference(ctrl, t, dt)[0][0]
