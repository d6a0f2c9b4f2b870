"""A scene's primitives as static Newton collision shapes (body -1, no mass).

Boxes, cylinders and spheres map one to one (Newton's cylinder axis is local z, like
ours). Capped cones (frustums) have no Newton primitive, so each becomes a convex hull of
its tessellation (inscribed: at most 2 % of the radius inside the exact shape at 16 sides).
"""

from __future__ import annotations

import numpy as np

from rapid_kernels.types import BOX, CONE, CYLINDER, SPHERE


def add_scene_shapes(builder, scene, *, segments: int = 16, cfg=None) -> np.ndarray:
    """Add every primitive of ``scene`` to a ``newton.ModelBuilder`` as a static shape.

    Returns the Newton shape index of each primitive, shape (P,). ``cfg`` is a
    ``ShapeConfig``; its density is forced to 0 so static shapes add no mass.
    """
    import warp as wp

    from . import import_newton

    newton = import_newton()

    from ..scenes.mesh import tessellate

    if cfg is None:
        cfg = newton.ModelBuilder.ShapeConfig(density=0.0)
    else:
        cfg.density = 0.0
    ids = np.empty(scene.prim_kind.shape[0], dtype=np.int64)
    for i, (k, p, q, prm) in enumerate(zip(scene.prim_kind, scene.prim_pos, scene.prim_quat, scene.prim_params)):
        xf = wp.transform(wp.vec3(*p), wp.quat(*q))
        if k == BOX:
            ids[i] = builder.add_shape_box(-1, xform=xf, hx=float(prm[0]), hy=float(prm[1]), hz=float(prm[2]), cfg=cfg)
        elif k == CYLINDER:
            ids[i] = builder.add_shape_cylinder(-1, xform=xf, radius=float(prm[0]), half_height=float(prm[1]), cfg=cfg)
        elif k == SPHERE:
            ids[i] = builder.add_shape_sphere(-1, xform=xf, radius=float(prm[0]), cfg=cfg)
        elif k == CONE:
            local = tessellate([CONE], [[0, 0, 0]], [[0, 0, 0, 1]], [prm], [0], segments=segments)
            mesh = newton.Mesh(local.vertices, local.faces.ravel(), compute_inertia=False)
            ids[i] = builder.add_shape_convex_hull(-1, xform=xf, mesh=mesh, cfg=cfg)
        else:
            raise ValueError(f"primitive {i}: unknown kind {k}")
    return ids
