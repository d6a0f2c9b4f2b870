"""Semi-global matching (spec 3.5.2): census cost, 8-path aggregation, winner-take-all,
subpixel refinement, left-right check, 3x3 median, disparity -> depth. Batched over N
rectified pairs (grey images, float 0-255, shape (N, H, W)).

Cost: Hamming distance of 5x5 census signatures (24 bits), C(p, d) between left pixel p
and right pixel p - d. Aggregation along each of the 8 directions r:
L_r(p, d) = C(p, d) + min(L_r(p-r, d), L_r(p-r, d+-1) + P1, min_k L_r(p-r, k) + P2)
- min_k L_r(p-r, k), summed into S. One launch per direction, a thread per path (line
of pixels along r), so every pixel is visited once per launch. P1 = 8*3*5^2 and
P2 = 32*3*5^2 are OpenCV's SAD-scaled penalties from the spec; with census costs (0-24)
they are rescaled by ``penalty_scale`` (default 24 / (3*5^2*255) in the spirit of
keeping P2/P1 = 4), see ``SgmParams``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .imageops import sort_prefix, vec9

wp.set_module_options({"enable_backward": False})

INVALID = -1.0


@dataclass(frozen=True)
class SgmParams:
    num_disp: int = 64
    p1: float = 8 * 3 * 5**2
    p2: float = 32 * 3 * 5**2
    # Census costs are 0-24 where OpenCV's block SAD is 0-(3*5^2*255): rescale the
    # penalties by the ratio of the cost ranges so that they weigh the same.
    penalty_scale: float = 24.0 / (3 * 5**2 * 255.0) * 25.0
    lr_max_diff: float = 1.0
    uniqueness: float = 0.0


@wp.kernel
def _census(img: wp.array(dtype=float), width: int, height: int, out: wp.array(dtype=wp.uint32)):
    c, pix = wp.tid()
    v = pix // width
    u = pix - v * width
    base = c * width * height
    centre = img[base + pix]
    sig = wp.uint32(0)
    bit = int(0)
    for dv in range(-2, 3):
        for du in range(-2, 3):
            if du == 0 and dv == 0:
                continue
            vv = wp.clamp(v + dv, 0, height - 1)
            uu = wp.clamp(u + du, 0, width - 1)
            if img[base + vv * width + uu] < centre:
                sig = sig | (wp.uint32(1) << wp.uint32(bit))
            bit += 1
    out[base + pix] = sig


@wp.func
def _popcount(x: wp.uint32) -> int:
    n = int(0)
    y = x
    while y != wp.uint32(0):
        y = y & (y - wp.uint32(1))
        n += 1
    return n


@wp.kernel
def _cost(cl: wp.array(dtype=wp.uint32), cr: wp.array(dtype=wp.uint32), width: int, height: int, nd: int,
          cost: wp.array(dtype=float)):
    c, pix, d = wp.tid()
    v = pix // width
    u = pix - v * width
    base = c * width * height
    ur = u - d
    x = float(24.0)  # no match possible: the worst census cost
    if ur >= 0:
        x = float(_popcount(cl[base + pix] ^ cr[base + v * width + ur]))
    cost[(base + pix) * nd + d] = x


@wp.kernel
def _aggregate(
    cost: wp.array(dtype=float),
    width: int,
    height: int,
    nd: int,
    du: int,
    dv: int,
    p1: float,
    p2: float,
    lr: wp.array(dtype=float),
    total: wp.array(dtype=float),
):
    # Thread -> pixel s; only pixels whose predecessor along (du, dv) lies outside the
    # image start a path (each pixel then lies on exactly one path per direction).
    c, s = wp.tid()
    v0 = s // width
    u0 = s - v0 * width
    pu0 = u0 - du
    pv0 = v0 - dv
    if pu0 >= 0 and pu0 < width and pv0 >= 0 and pv0 < height:
        return
    base = c * width * height
    u = u0
    v = v0
    prev_min = float(0.0)
    first = int(1)
    pu = int(0)
    pv = int(0)
    while u >= 0 and u < width and v >= 0 and v < height:
        pix = base + v * width + u
        cur_min = float(1.0e30)
        for d in range(nd):
            x = cost[pix * nd + d]
            if first == 0:
                q = (base + pv * width + pu) * nd
                best = lr[q + d]
                if d > 0:
                    best = wp.min(best, lr[q + d - 1] + p1)
                if d < nd - 1:
                    best = wp.min(best, lr[q + d + 1] + p1)
                best = wp.min(best, prev_min + p2)
                x = x + best - prev_min
            lr[pix * nd + d] = x
            total[pix * nd + d] = total[pix * nd + d] + x
            cur_min = wp.min(cur_min, x)
        prev_min = cur_min
        first = 0
        pu = u
        pv = v
        u += du
        v += dv


@wp.kernel
def _wta(total: wp.array(dtype=float), width: int, height: int, nd: int, uniqueness: float,
         disp_l: wp.array(dtype=float), disp_r: wp.array(dtype=float)):
    c, pix = wp.tid()
    base = c * width * height
    v = pix // width
    u = pix - v * width
    t = (base + pix) * nd
    bd = int(0)
    bc = total[t]
    for d in range(1, nd):
        if total[t + d] < bc:
            bc = total[t + d]
            bd = d
    ok = bool(True)
    if uniqueness > 0.0:
        for d in range(nd):
            if wp.abs(d - bd) > 1 and total[t + d] * (1.0 - uniqueness) < bc:
                ok = False
    out = float(INVALID)
    if ok and bd < u + 1:
        out = float(bd)
        if bd > 0 and bd < nd - 1:  # parabola through the three costs around the minimum
            a = total[t + bd - 1]
            b = total[t + bd + 1]
            den = a - 2.0 * bc + b
            if den > 0.0:
                out = float(bd) + 0.5 * (a - b) / den
    disp_l[base + pix] = out
    # Right-image disparity from the same volume: q = u matches left pixel q + d.
    rb = int(-1)
    rc = float(1.0e30)
    for d in range(nd):
        ul = u + d
        if ul < width:
            x = total[(base + v * width + ul) * nd + d]
            if x < rc:
                rc = x
                rb = d
    disp_r[base + pix] = float(rb)


@wp.kernel
def _lr_check(disp_l: wp.array(dtype=float), disp_r: wp.array(dtype=float), width: int, height: int,
              max_diff: float, out: wp.array(dtype=float)):
    c, pix = wp.tid()
    base = c * width * height
    v = pix // width
    u = pix - v * width
    d = disp_l[base + pix]
    res = float(INVALID)
    if d >= 0.0:
        ur = u - int(wp.round(d))
        if ur >= 0 and wp.abs(disp_r[base + v * width + ur] - d) <= max_diff:
            res = d
    out[base + pix] = res


class Sgm:
    """SGM for N rectified pairs of shape (H, W); buffers allocated once."""

    def __init__(self, n: int, height: int, width: int, *, params: SgmParams | None = None, device: str = "cpu"):
        self.n, self.h, self.w = int(n), int(height), int(width)
        self.p = params or SgmParams()
        self.device = device
        npx = self.n * self.h * self.w
        nd = self.p.num_disp
        self.cl = wp.empty(npx, dtype=wp.uint32, device=device)
        self.cr = wp.empty(npx, dtype=wp.uint32, device=device)
        self.cost = wp.empty(npx * nd, dtype=float, device=device)
        self.lr = wp.empty(npx * nd, dtype=float, device=device)
        self.total = wp.empty(npx * nd, dtype=float, device=device)
        self.dl = wp.empty(npx, dtype=float, device=device)
        self.dr = wp.empty(npx, dtype=float, device=device)
        self.out = wp.empty(npx, dtype=float, device=device)

    def disparity(self, left, right) -> np.ndarray:
        """Disparity (N, H, W) px of the left image, -1 where invalid (LR check failed)."""
        dev = self.device
        h, w, nd = self.h, self.w, self.p.num_disp
        L = wp.array(np.ascontiguousarray(left, np.float32).reshape(-1), dtype=float, device=dev)
        R = wp.array(np.ascontiguousarray(right, np.float32).reshape(-1), dtype=float, device=dev)
        wp.launch(_census, dim=(self.n, h * w), inputs=[L, w, h], outputs=[self.cl], device=dev)
        wp.launch(_census, dim=(self.n, h * w), inputs=[R, w, h], outputs=[self.cr], device=dev)
        wp.launch(_cost, dim=(self.n, h * w, nd), inputs=[self.cl, self.cr, w, h, nd], outputs=[self.cost], device=dev)
        self.total.zero_()
        p1 = self.p.p1 * self.p.penalty_scale
        p2 = self.p.p2 * self.p.penalty_scale
        for du, dv in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1)):
            wp.launch(_aggregate, dim=(self.n, h * w), inputs=[self.cost, w, h, nd, du, dv, p1, p2, self.lr],
                      outputs=[self.total], device=dev)
        wp.launch(_wta, dim=(self.n, h * w), inputs=[self.total, w, h, nd, self.p.uniqueness],
                  outputs=[self.dl, self.dr], device=dev)
        wp.launch(_lr_check, dim=(self.n, h * w), inputs=[self.dl, self.dr, w, h, self.p.lr_max_diff],
                  outputs=[self.out], device=dev)
        return self.out.numpy().reshape(self.n, h, w)


@wp.kernel
def _to_depth(disp: wp.array(dtype=float), width: int, height: int, fb: float, zmin: float, zmax: float,
              depth_out: wp.array(dtype=float)):
    # 3x3 median over the valid disparities of the window (needs 5 of 9; else the pixel
    # keeps its own value), then z = f b / (d + 1e-6), clipped to [zmin, zmax] (else 0).
    c, pix = wp.tid()
    v = pix // width
    u = pix - v * width
    base = c * width * height
    vals = vec9()
    n = int(0)
    for dv in range(-1, 2):
        for du in range(-1, 2):
            vv = v + dv
            uu = u + du
            if vv >= 0 and vv < height and uu >= 0 and uu < width:
                x = disp[base + vv * width + uu]
                if x >= 0.0:
                    vals[n] = x
                    n += 1
    d = disp[base + pix]
    if d >= 0.0 and n >= 5:
        vals = sort_prefix(vals, n)
        if n % 2 == 1:
            d = vals[n // 2]
        else:
            d = 0.5 * (vals[n // 2 - 1] + vals[n // 2])
    z = float(0.0)
    if d > 0.0:
        z = fb / (d + 1.0e-6)
        if z < zmin or z > zmax:
            z = 0.0
    depth_out[base + pix] = z


@wp.kernel
def _downsample(src: wp.array(dtype=float), w: int, h: int, ow: int, oh: int, out: wp.array(dtype=float)):
    # Bilinear sample at each output pixel centre, weights renormalised over valid (> 0)
    # inputs so that holes do not pull depth towards 0.
    c, pix = wp.tid()
    y = pix // ow
    x = pix - y * ow
    sx = (float(x) + 0.5) * float(w) / float(ow) - 0.5
    sy = (float(y) + 0.5) * float(h) / float(oh) - 0.5
    x0 = int(wp.floor(sx))
    y0 = int(wp.floor(sy))
    tx = sx - float(x0)
    ty = sy - float(y0)
    acc = float(0.0)
    wsum = float(0.0)
    for j in range(2):
        for i in range(2):
            xx = wp.clamp(x0 + i, 0, w - 1)
            yy = wp.clamp(y0 + j, 0, h - 1)
            wgt = (tx if i == 1 else 1.0 - tx) * (ty if j == 1 else 1.0 - ty)
            z = src[c * w * h + yy * w + xx]
            if z > 0.0:
                acc += wgt * z
                wsum += wgt
    r = float(0.0)
    if wsum > 1.0e-6:
        r = acc / wsum
    out[c * ow * oh + pix] = r


def disparity_to_depth(disp, fx: float, baseline: float, *, min_range: float = 0.3, max_range: float = 10.0,
                       out_size: int | None = 64, device: str = "cpu") -> np.ndarray:
    """Spec 3.5.2 steps 4-6: 3x3 median, z = f b / (d + eps), clip, bilinear downsample.

    disp (N, H, W) px (< 0 invalid). Returns depth (N, out, out) m (or (N, H, W) when
    out_size is None); invalid pixels read 0."""
    d = np.ascontiguousarray(disp, np.float32)
    n, h, w = d.shape
    src = wp.array(d.reshape(-1), dtype=float, device=device)
    z = wp.empty_like(src)
    wp.launch(_to_depth, dim=(n, h * w), inputs=[src, w, h, float(fx * baseline), float(min_range), float(max_range)],
              outputs=[z], device=device)
    if out_size is None:
        return z.numpy().reshape(n, h, w)
    out = wp.empty(n * out_size * out_size, dtype=float, device=device)
    wp.launch(_downsample, dim=(n, out_size * out_size), inputs=[z, w, h, out_size, out_size], outputs=[out],
              device=device)
    return out.numpy().reshape(n, out_size, out_size)


def downsample_depth(depth, out_size: int = 64, *, device: str = "cpu") -> np.ndarray:
    """Hole-aware bilinear downsample of depth (N, H, W) m to (N, out, out)."""
    d = np.ascontiguousarray(depth, np.float32)
    n, h, w = d.shape
    out = wp.empty(n * out_size * out_size, dtype=float, device=device)
    wp.launch(_downsample, dim=(n, out_size * out_size),
              inputs=[wp.array(d.reshape(-1), dtype=float, device=device), w, h, out_size, out_size], outputs=[out],
              device=device)
    return out.numpy().reshape(n, out_size, out_size)
