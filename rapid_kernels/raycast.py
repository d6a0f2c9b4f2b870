"""Ray casting against a triangle mesh (Warp BVH), with a brute-force numpy reference.

Frames: rays are given in the mesh's (world) frame, metres. A miss reads t = max_t and
face = -1.
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def raycast_kernel(
    # Model:
    mesh: wp.uint64,
    max_t: float,
    # Data in:
    origins_in: wp.array(dtype=wp.vec3),
    dirs_in: wp.array(dtype=wp.vec3),
    # Out:
    t_out: wp.array(dtype=float),
    face_out: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    q = wp.mesh_query_ray(mesh, origins_in[i], wp.normalize(dirs_in[i]), max_t)
    if q.result:
        t_out[i] = q.t
        face_out[i] = q.face
    else:
        t_out[i] = max_t
        face_out[i] = -1


class MeshHandle:
    """A triangle mesh resident on a device. vertices (V, 3) m, faces (F, 3) int."""

    def __init__(self, vertices, faces, *, device: str = "cpu"):
        v = np.ascontiguousarray(vertices, dtype=np.float32).reshape(-1, 3)
        f = np.ascontiguousarray(faces, dtype=np.int32).reshape(-1)
        if f.size == 0:
            raise ValueError("MeshHandle: the mesh has no faces")
        if f.min() < 0 or f.max() >= v.shape[0]:
            raise ValueError("MeshHandle: face index out of range")
        self.device = device
        self.points = wp.array(v, dtype=wp.vec3, device=device)
        self.indices = wp.array(f, dtype=wp.int32, device=device)
        self.mesh = wp.Mesh(points=self.points, indices=self.indices)

    def cast(self, origins, dirs, *, max_t: float = 1e6):
        """Nearest hit along each ray: returns (t (M,) float32 m, face (M,) int32)."""
        o = np.ascontiguousarray(origins, dtype=np.float32).reshape(-1, 3)
        d = np.ascontiguousarray(dirs, dtype=np.float32).reshape(-1, 3)
        if o.shape != d.shape:
            raise ValueError(f"cast: origins {o.shape} and dirs {d.shape} differ")
        m = o.shape[0]
        t = wp.empty(m, dtype=float, device=self.device)
        face = wp.empty(m, dtype=wp.int32, device=self.device)
        wp.launch(raycast_kernel, dim=m, inputs=[self.mesh.id, float(max_t), wp.array(o, dtype=wp.vec3, device=self.device),
                                                wp.array(d, dtype=wp.vec3, device=self.device)],
                  outputs=[t, face], device=self.device)
        return t.numpy(), face.numpy()


def raycast_reference(vertices, faces, origins, dirs, max_t: float = 1e6):
    """Brute-force Moller-Trumbore over all triangles (float64); for small meshes."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = b - a, c - a
    p = np.cross(d[:, None, :], e2[None])
    det = np.einsum("mfk,fk->mf", p, e1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o[:, None, :] - a[None]
    u = np.einsum("mfk,mfk->mf", s, p) * inv
    q = np.cross(s, e1[None])
    v = np.einsum("mk,mfk->mf", d, q) * inv
    t = np.einsum("mfk,fk->mf", q, e2) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= max_t)
    t = np.where(hit, t, np.inf)
    face = np.argmin(t, axis=1)
    tmin = t[np.arange(t.shape[0]), face]
    miss = ~np.isfinite(tmin)
    return np.where(miss, max_t, tmin), np.where(miss, -1, face)
