"""Depth noise and dropout of spec 10.2.2 (the ``analytic`` depth mode), batched.

Per pixel with a return z (m): z' = z + N(0, sigma(z)), sigma = sigma0 + k_d z (eq. 77),
sigma0 raised to ``sigma0_low_light`` when the scene's illuminance is below
``low_light_lux``; the pixel drops out (reads 0) with probability ``p_drop`` (5 %), and
with ``p_specular`` (30 %) more where the hit surface's metallic exceeds
``specular_metallic`` (0.7). Results outside [min_range, max_range] read 0. Random numbers
come from Warp's counter-based generator keyed by (seed, frame, camera, pixel), so a
frame is reproducible and independent of thread order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})


@dataclass(frozen=True)
class NoiseParams:
    sigma0: float = 0.02
    k_d: float = 0.001
    sigma0_low_light: float = 0.05
    low_light_lux: float = 100.0
    p_drop: float = 0.05
    p_specular: float = 0.30
    specular_metallic: float = 0.7
    min_range: float = 0.3
    max_range: float = 10.0


@wp.kernel
def _noise_kernel(
    sigma0: float,
    k_d: float,
    p_drop: float,
    p_specular: float,
    specular_metallic: float,
    min_range: float,
    max_range: float,
    seed: int,
    frame: int,
    npix: int,
    # Data in:
    depth_in: wp.array(dtype=float),
    obj_in: wp.array(dtype=wp.int32),
    metallic_in: wp.array(dtype=float),
    # Out:
    depth_out: wp.array(dtype=float),
):
    t = wp.tid()
    z = depth_in[t]
    if z <= 0.0:
        depth_out[t] = 0.0
        return
    state = wp.rand_init(seed, frame * 1000003 + t)
    zn = z + (sigma0 + k_d * z) * wp.randn(state)
    drop = wp.randf(state) < p_drop
    o = obj_in[t]
    if o >= 0 and metallic_in[o] > specular_metallic:
        if wp.randf(state) < p_specular:
            drop = True
    if drop or zn < min_range or zn > max_range:
        zn = 0.0
    depth_out[t] = zn


def add_depth_noise(depth, obj, metallic, *, params: NoiseParams | None = None, illuminance_lux: float = 1e4,
                    seed: int = 0, frame: int = 0, device: str = "cpu") -> np.ndarray:
    """Noisy depth (same shape as ``depth``), m. obj: hit object id per pixel (-1 none),
    metallic: per-object metallic (O,) from the scene's materials."""
    p = params or NoiseParams()
    d = np.ascontiguousarray(depth, np.float32)
    o = np.ascontiguousarray(obj, np.int32).reshape(d.shape)
    met = np.asarray(metallic, np.float32).reshape(-1)
    if met.size == 0:
        met = np.zeros(1, np.float32)
    sigma0 = p.sigma0_low_light if illuminance_lux < p.low_light_lux else p.sigma0
    out = wp.empty(d.size, dtype=float, device=device)
    wp.launch(_noise_kernel, dim=d.size,
              inputs=[float(sigma0), p.k_d, p.p_drop, p.p_specular, p.specular_metallic, p.min_range, p.max_range,
                      int(seed), int(frame), int(d.shape[-1] * d.shape[-2]) if d.ndim >= 2 else d.size,
                      wp.array(d.reshape(-1), dtype=float, device=device),
                      wp.array(o.reshape(-1), dtype=wp.int32, device=device),
                      wp.array(met, dtype=float, device=device)],
              outputs=[out], device=device)
    return out.numpy().reshape(d.shape)
