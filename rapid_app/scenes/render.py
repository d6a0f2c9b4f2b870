"""Top-down picture of a scene: rays cast straight down on the mesh without its ceiling.

Colour is the object's category tint, brightness follows the hit height (low = dark) with
a little relief shading from the height differences; start (green) and goal (red) are
drawn when given, and a trap's barrier outline is labelled.
"""

from __future__ import annotations

import numpy as np

from rapid_kernels.raycast import MeshHandle

from .appearance import CATEGORY_TINT
from .mesh import scene_mesh


def topdown_image(scene, *, pixels: int = 800, device: str = "cpu", start=None, goal=None) -> np.ndarray:
    """BGR uint8 image (pixels, pixels, 3); image up = +y (north), right = +x (east)."""
    import cv2

    mesh = scene_mesh(scene, include_ceiling=False)
    handle = MeshHandle(mesh.vertices, mesh.faces, device=device)
    L, H = scene.L, scene.H
    px = L / pixels
    xs = -0.5 * L + (np.arange(pixels) + 0.5) * px
    ys = 0.5 * L - (np.arange(pixels) + 0.5) * px
    X, Y = np.meshgrid(xs, ys)
    z0 = H + 10.0
    origins = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z0)], 1)
    dirs = np.tile(np.array([0.0, 0.0, -1.0]), (X.size, 1))
    t, face = handle.cast(origins, dirs, max_t=z0 + 1.0)
    z = (z0 - t).reshape(pixels, pixels)
    obj = np.where(face >= 0, mesh.face_obj[np.maximum(face, 0)], -1).reshape(pixels, pixels)
    tints = np.array([CATEGORY_TINT.get(c, (0.6, 0.6, 0.6)) for c in scene.categories] + [(0, 0, 0)])
    rgb = tints[obj]
    shade = 0.45 + 0.55 * np.clip(z / H, 0, 1)
    gy, gx = np.gradient(z)
    relief = np.clip(1.0 - 0.25 * (gx - gy), 0.6, 1.2)
    img = np.clip(rgb * (shade * relief)[..., None], 0, 1)
    bgr = (img[..., ::-1] * 255).astype(np.uint8).copy()

    def to_px(p):
        return int((p[0] + 0.5 * L) / px), int((0.5 * L - p[1]) / px)

    if start is not None and goal is not None:
        cv2.line(bgr, to_px(start), to_px(goal), (255, 255, 255), 1, cv2.LINE_AA)
        cv2.circle(bgr, to_px(start), 7, (0, 200, 0), -1, cv2.LINE_AA)
        cv2.circle(bgr, to_px(goal), 7, (0, 0, 230), -1, cv2.LINE_AA)
    label = f"{scene.family} seed {scene.seed}  {scene.density:.1f} obj/100m2  {L:.0f}x{L:.0f}x{H:.0f} m"
    if scene.trap:
        label += f"  trap: {scene.trap['kind']}"
    cv2.rectangle(bgr, (0, 0), (pixels, 22), (0, 0, 0), -1)
    cv2.putText(bgr, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return bgr
