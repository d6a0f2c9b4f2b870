"""Triangle mesh of a scene for Warp ray casting (vertices, faces, per-face ids).

Each primitive is tessellated from a unit template: boxes exactly (12 triangles),
cylinders and cones with ``segments`` sides, spheres as a UV sphere. Curved shapes are
inscribed polygons, so the mesh lies inside the exact primitive by at most
r * (1 - cos(pi / segments)) (2 % of the radius at 16 segments).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rapid_kernels.shapes import quat_to_matrix
from rapid_kernels.types import BOX, CONE, CYLINDER, SPHERE


@dataclass
class TriMesh:
    """vertices (V, 3) float32 m, faces (F, 3) int32, face_prim / face_obj / face_material (F,) int32."""

    vertices: np.ndarray
    faces: np.ndarray
    face_prim: np.ndarray
    face_obj: np.ndarray
    face_material: np.ndarray


def _box_template():
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], dtype=np.int64)
    return v, f


def _cyl_template(n):
    a = 2 * np.pi * np.arange(n) / n
    ring = np.stack([np.cos(a), np.sin(a)], 1)
    v = np.concatenate([np.c_[ring, -np.ones(n)], np.c_[ring, np.ones(n)], [[0, 0, -1], [0, 0, 1]]])
    f = []
    for i in range(n):
        j = (i + 1) % n
        f += [[i, j, n + j], [i, n + j, n + i], [2 * n, j, i], [2 * n + 1, n + i, n + j]]
    return v, np.array(f, dtype=np.int64)


def _sphere_template(n_lon, n_lat):
    v = [[0, 0, -1]]
    for k in range(1, n_lat):
        th = np.pi * k / n_lat - 0.5 * np.pi
        for i in range(n_lon):
            ph = 2 * np.pi * i / n_lon
            v.append([np.cos(th) * np.cos(ph), np.cos(th) * np.sin(ph), np.sin(th)])
    v.append([0, 0, 1])
    v = np.array(v, dtype=np.float64)
    top = len(v) - 1
    f = []
    for i in range(n_lon):
        j = (i + 1) % n_lon
        f.append([0, 1 + j, 1 + i])
        f.append([top, 1 + (n_lat - 2) * n_lon + i, 1 + (n_lat - 2) * n_lon + j])
    for k in range(n_lat - 2):
        for i in range(n_lon):
            j = (i + 1) % n_lon
            a, b_ = 1 + k * n_lon + i, 1 + k * n_lon + j
            c, d = a + n_lon, b_ + n_lon
            f += [[a, b_, d], [a, d, c]]
    return v, np.array(f, dtype=np.int64)


def tessellate(kind, pos, quat, params, obj, *, segments: int = 16, material=None) -> TriMesh:
    """Mesh of primitives (see rapid_kernels.types for the parameter layout)."""
    kind = np.asarray(kind)
    pos = np.asarray(pos, dtype=np.float64)
    params = np.asarray(params, dtype=np.float64)
    obj = np.asarray(obj)
    material = obj if material is None else np.asarray(material)
    R = quat_to_matrix(quat)
    templates = {BOX: _box_template(), CYLINDER: _cyl_template(segments), CONE: _cyl_template(segments),
                 SPHERE: _sphere_template(segments, max(4, segments // 2))}
    verts, faces, fprim = [], [], []
    base = 0
    order = []
    for k in (BOX, CYLINDER, CONE, SPHERE):
        idx = np.nonzero(kind == k)[0]
        if idx.size == 0:
            continue
        tv, tf = templates[k]
        p = params[idx]
        local = np.broadcast_to(tv, (idx.size,) + tv.shape).copy()
        if k == BOX:
            local *= p[:, None, :3]
        elif k == SPHERE:
            local *= p[:, None, 0:1]
        elif k == CYLINDER:
            local[:, :, :2] *= p[:, None, 0:1]
            local[:, :, 2] *= p[:, None, 1]
        else:
            r = np.where(tv[None, :, 2] < 0, p[:, None, 0], p[:, None, 1])
            local[:, :, :2] *= r[:, :, None]
            local[:, :, 2] *= p[:, None, 2]
        world = np.einsum("nij,nvj->nvi", R[idx], local) + pos[idx, None, :]
        nv = tv.shape[0]
        verts.append(world.reshape(-1, 3))
        faces.append((tf[None] + (base + nv * np.arange(idx.size))[:, None, None]).reshape(-1, 3))
        fprim.append(np.repeat(idx, tf.shape[0]))
        base += nv * idx.size
        order.append(idx)
    if not verts:
        z = np.zeros((0,), np.int32)
        return TriMesh(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), z, z, z)
    fp = np.concatenate(fprim).astype(np.int32)
    return TriMesh(np.concatenate(verts).astype(np.float32), np.concatenate(faces).astype(np.int32), fp,
                   obj[fp].astype(np.int32), material[fp].astype(np.int32))


def scene_mesh(scene, *, include_ceiling: bool = True, segments: int = 16) -> TriMesh:
    """Mesh of a :class:`Scene`; ``include_ceiling=False`` drops ceiling-role objects
    (for the top-down picture). face_material indexes ``scene.materials`` (one per object)."""
    keep = np.ones(scene.prim_kind.shape[0], bool)
    if not include_ceiling:
        keep = scene.roles[scene.prim_obj] != 2
    return tessellate(scene.prim_kind[keep], scene.prim_pos[keep], scene.prim_quat[keep], scene.prim_params[keep],
                      scene.prim_obj[keep], segments=segments)
