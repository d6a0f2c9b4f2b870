"""Semi-global matching (spec 3.5.2): census cost, 8-path aggregation, winner-take-all,
subpixel refinement, left-right check, 3x3 median, disparity -> depth. Batched over N
rectified pairs (grey images, 0-255, shape (N, H, W)).

Cost: Hamming distance of 32-bit census signatures, C(p, d) in 0..32 between left pixel p
and right pixel p - d (32 where p - d leaves the image). A signature is 8 bits of the raw
3x3 neighbourhood (neighbour < centre) and 24 bits of a 9x9 window sampled every other
pixel (a 5x5 grid at offsets -4, -2, 0, 2, 4) on the image's 3x3 box sums: the camera's
shot + read noise (1-10 grey levels) exceeds the rendered textures' neighbour-to-neighbour
contrast (median under 1 grey level), so a plain 5x5 census of the raw image is mostly
noise (VGA, forest / warehouse at their own light: 4.1 / 17.8 % bad pixels against
OpenCV's 0.8 / 8.1 %); the box sums cut the noise 3x and the wider grid sees larger
differences, while the raw 3x3 bits keep depth edges sharp (docs/sensors.md has the
variants measured). Optionally (``SgmParams.cost = "ad_census"``) the cost adds an
absolute difference of quantised 3x3 box sums, min(|q_L(p) - q_R(p - d)|, 16) with
q = floor(box / 27) clamped to 0..255 (``ad_level``: one float32 division a pixel, in a
launch of its own, ``_ad_q_words``; integers from there on), C in 0..48: fewer bad pixels
than the census alone on most test rows (docs/sensors.md). q is stored 4 a 32-bit word,
the word of pixel u holding q(u), q(u - 1), q(u - 2), q(u - 3), so that the right eye's
word at u - d gives disparities d..d+3 of left pixel u in one load. Its kernels are
separate (cost_adq, aggregate_otf_adq: they also take the q words), so the census' are
unchanged. Aggregation along each of the 8 directions r:
L_r(p, d) = C(p, d) + min(L_r(p-r, d), L_r(p-r, d+-1) + P1, min_k L_r(p-r, k) + P2)
- min_k L_r(p-r, k), and S(p, d) = sum_r L_r(p, d). P1 = 8*3*5^2 and P2 = 32*3*5^2 are
OpenCV's SAD-scaled penalties from the spec; census costs get them rescaled by
``penalty_scale`` and rounded to integers (25 and 100 by default, P2/P1 = 4), see
``SgmParams``.

Everything after the census (and ad_census' quantised box sums) is integer, so every
stage is exact and deterministic, and small: C and L_r are uint8 (0 <= L_r <= max C + P2
<= 255, max C = 32, 48 with ad_census: the subtraction of the previous minimum bounds
it), S is uint16 (<= 8 * 255). The box sums are float sums of 9 pixels in a fixed order
(no division: the census compares are scale-free), which the reference rounds
identically, as it does ad_census' one correctly rounded division a pixel. Work per pair
at W x H, D disparities: W H D cost cells, 8 W H D path updates (a thread walks a path
line with the previous pixel's D costs in registers: no cross-thread traffic), and the
bytes are W H D (cost, written once, read 8x) + 8 W H D (one uint8 volume per
direction, written once, no read-modify-write) + 2 W H D (S, uint16) -- see
docs/benchmarks.md.
Pipeline: 3x3 box sums and census (both eyes, a launch each; ad_census: then their q
words, a launch) -> cost -> 8 path launches ->
WTA + subpixel (writes S) -> LR check with the right-image WTA computed on the fly from S
(OpenCV's rule: a pixel passes if the right disparity at u - floor(d) or at u - ceil(d)
agrees). The 3x3 median is ``median_disparity`` (disparities) or part of
``disparity_to_depth``.

Choices that change speed only (results bitwise equal, all tested; defaults per device):
- volume layout: ``pixel`` (pair, pixel, d), the CPU's, or ``planar`` (pair, d, pixel),
  CUDA's, where a warp's lanes walk neighbouring lines and so touch consecutive bytes;
  there the horizontal passes walk the transposed image (their cost / census input and
  their two path volumes pass through transposes);
- the cost: a stored volume (the CPU's) or computed on the fly from the census in each
  path step (CUDA's: no cost volume to write and read 8 times);
- the per-disparity loops unrolled (CUDA: the path vector stays in registers) or rolled
  (the CPU: 2x faster there).
H100 timings of each: docs/benchmarks.md.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

import numpy as np
import warp as wp

from .arrays import images, is_device, result
from .imageops import median9, unkey, valid_keys
from .raw import raw2_store_u8, raw2_store_u16, raw2_store_u32h, raw2_store_u32w, raw2_u8, raw2_u32w, raw_f32, raw_u32

wp.set_module_options({"enable_backward": False})


@wp.func_native("return reinterpret_cast<const uint16_t*>(reinterpret_cast<const char*>(a.data) + "
                "(long long)r * a.strides[0])[i];")
def raw2_u16(a: wp.array2d(dtype=wp.uint16), r: int, i: int) -> wp.uint16:
    """Unchecked a[r, i] of a 2D uint16 array with contiguous rows (the raw2_* of .raw)."""
    ...

# ad_census' packed q words (see _Kernels._aggregate_otf_adq): bytewise |a - b| (CUDA: one
# VABSDIFF4 on sm_90) and byte i zero-extended (CUDA: one PRMT), portable code on the CPU.
@wp.func_native("""
#if defined(__CUDA_ARCH__)
return __vabsdiffu4(a, b);
#else
uint32_t r = 0;
for (int k = 0; k < 32; k += 8) {
    const int32_t x = static_cast<int32_t>((a >> k) & 0xFFu) - static_cast<int32_t>((b >> k) & 0xFFu);
    r |= static_cast<uint32_t>(x < 0 ? -x : x) << k;
}
return r;
#endif
""")
def absdiff_u8x4(a: wp.uint32, b: wp.uint32) -> wp.uint32:
    """|a_k - b_k| of the 4 unsigned bytes k of a and b, byte k of the result."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
return __byte_perm(w, 0u, 0x4440u + (uint32_t)i);
#else
return (w >> (8 * i)) & 0xFFu;
#endif
""")
def byte_u32(w: wp.uint32, i: int) -> wp.uint32:
    """Byte i (0-3) of w, zero-extended."""
    ...


INVALID = -1.0
CENSUS_MAX = 32  # bits in a census signature: 8 (raw 3x3) + 24 (9x9 grid of every other pixel, box sums)
# (du, dv) of the census bits: 0-7 compare the raw image, 8-31 the 3x3 box sums.
CENSUS_RAW = tuple((du, dv) for dv in range(-1, 2) for du in range(-1, 2) if (du, dv) != (0, 0))
CENSUS_BOX = tuple((du, dv) for dv in range(-4, 5, 2) for du in range(-4, 5, 2) if (du, dv) != (0, 0))
assert len(CENSUS_RAW) + len(CENSUS_BOX) == CENSUS_MAX
# (du, dv) of the 8 aggregation directions; the index is the path volume's slot.
DIRECTIONS = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1))
# The planar layout's transposed horizontal volume holds slots 0-1 (Sgm.paths_t).
assert [s for s, (du, dv) in enumerate(DIRECTIONS) if dv == 0] == [0, 1]
# Matching costs (SgmParams.cost).
COSTS = ("census", "ad_census")
# ad_census' quantised box sums q (ad_level) are clamped to 0..AD_LEVEL_MAX: a byte each.
AD_LEVEL_MAX = 255


@dataclass(frozen=True)
class SgmParams:
    num_disp: int = 64  # disparities 0 .. num_disp - 1 (0-63 by default)
    p1: float = 8 * 3 * 5**2
    p2: float = 32 * 3 * 5**2
    # OpenCV's penalties are in units of its block cost, a sum of 3 * 5^2 absolute
    # differences (0-255 each): P1 = 8 grey levels per pixel and channel. Rescaling by the
    # ratio of whole cost ranges, CENSUS_MAX / (3 * 5^2 * 255), would make P1 about one
    # census bit, i.e. next to no smoothing: a mismatched block's SAD sits far below its
    # range's top, while a mismatched census flips about half its bits. So the ratio is
    # taken per pixel instead of per block (x 5^2): P1 = 600 * 32 / 765 = 25.1 -> 25,
    # P2 = 100.4 -> 100 (P2/P1 = 4, the spec's). Measured (640x480, 3 pairs each, image
    # noise at the scenes' light; bad pixels, noisy forest / warehouse): x1, x4, x10 of the
    # range ratio give 10.4 / 29.8, 3.0 / 14.1, 1.0 / 8.0 % against 0.74 / 6.9 % here;
    # x0.75 of this (19, 75) gives 0.76 / 6.7 % but loses 1.4 / 0.6 points at 50 lux, x1.5
    # gives 0.78 / 7.8 % (docs/sensors.md).
    penalty_scale: float = CENSUS_MAX / (3 * 5**2 * 255.0) * 5**2
    lr_max_diff: float = 1.0
    uniqueness: float = 0.0
    # The matching cost (COSTS): "census", the Hamming distance above (0-32), or
    # "ad_census", that plus an absolute-difference term on quantised 3x3 box sums,
    # min(|q_L(u, v) - q_R(u - d, v)|, ad_cap), q = floor(box / ad_unit) clamped to
    # 0..AD_LEVEL_MAX (ad_level; 0-16 by default: ad_unit = 27 is 3 grey levels of the
    # window mean per level, so 0-255 images give q in 0..85); where u - d leaves the
    # image the cost is CENSUS_MAX for both. Measured on the CPU (docs/sensors.md): fewer
    # bad pixels than the census on most small-image rows.
    cost: str = "census"
    ad_unit: float = 27.0
    ad_cap: int = 16

    def __post_init__(self):
        if self.cost not in COSTS:
            raise ValueError(f"SgmParams.cost={self.cost!r}: expected one of {COSTS}")
        if not (np.isfinite(self.ad_unit) and self.ad_unit > 0):
            raise ValueError(f"SgmParams.ad_unit={self.ad_unit!r}: must be a finite number > 0")
        if isinstance(self.ad_cap, bool) or not isinstance(self.ad_cap, (int, np.integer)) or self.ad_cap < 0:
            raise ValueError(f"SgmParams.ad_cap={self.ad_cap!r}: must be an integer >= 0")

    def max_cost(self) -> int:
        """The largest matching cost C(p, d): CENSUS_MAX, plus ad_cap for ad_census."""
        return CENSUS_MAX + (int(self.ad_cap) if self.cost == "ad_census" else 0)

    def ad_term(self) -> tuple[float, int] | None:
        """(ad_unit, ad_cap) for ad_census, None for the census alone (the kernels'
        compile-time selection, see _kernels)."""
        return (float(self.ad_unit), int(self.ad_cap)) if self.cost == "ad_census" else None

    def int_penalties(self) -> tuple[int, int]:
        """(P1, P2) in census-cost units, rounded to integers (default 25, 100)."""
        p1 = int(round(self.p1 * self.penalty_scale))
        p2 = int(round(self.p2 * self.penalty_scale))
        cmax = self.max_cost()
        if not 0 <= p1 <= p2 or cmax + p2 > 255:
            raise ValueError(f"SgmParams: scaled penalties P1={p1}, P2={p2} must satisfy 0 <= P1 <= P2 <= "
                             f"{255 - cmax} (path costs are uint8: the largest cost, {cmax} for "
                             f"cost={self.cost!r}, plus P2 must be <= 255)")
        if not 1 <= self.num_disp <= 256:
            raise ValueError(f"SgmParams.num_disp={self.num_disp}: allowed 1-256")
        return p1, p2


@wp.func
def _box_at(img: wp.array(dtype=float), base: int, u: int, v: int, width: int, height: int) -> float:
    # Sum (not mean: the census compares are scale-free, and a sum of 9 floats in this
    # fixed order is reproduced bit for bit by the reference) of the 3x3 window, edges
    # replicated. img: the chunk's images flat (pair, v, u), base the pair's first pixel.
    s = float(0.0)
    for dv in range(-1, 2):
        row = base + wp.clamp(v + dv, 0, height - 1) * width
        for du in range(-1, 2):
            s += raw_f32(img, row + wp.clamp(u + du, 0, width - 1))
    return s


@wp.kernel
def _box3(
    # Data in: the chunk's images, flat (pair, v, u)
    left_in: wp.array(dtype=float),
    right_in: wp.array(dtype=float),
    width: int,
    height: int,
    # Out: their 3x3 box sums, same layout
    bl_out: wp.array(dtype=float),
    br_out: wp.array(dtype=float),
):
    # Both eyes in one launch (eye = 0 left, 1 right). Flat unchecked loads (raw_f32): a
    # 3D index costs more than the add it feeds.
    eye, c, pix = wp.tid()
    v = pix // width
    u = pix - v * width
    base = c * width * height
    if eye == 0:
        bl_out[base + pix] = _box_at(left_in, base, u, v, width, height)
    else:
        br_out[base + pix] = _box_at(right_in, base, u, v, width, height)


@wp.func
def _census_at(img: wp.array(dtype=float), box: wp.array(dtype=float), base: int, u: int, v: int, width: int,
               height: int) -> wp.uint32:
    # Bit order as CENSUS_RAW then CENSUS_BOX; a bit is set where the sample is below the
    # centre's (raw pixel, or box sum); samples outside the image replicate the edge.
    centre = raw_f32(img, base + v * width + u)
    sig = wp.uint32(0)
    bit = int(0)
    for dv in range(-1, 2):
        row = base + wp.clamp(v + dv, 0, height - 1) * width
        for du in range(-1, 2):
            if du == 0 and dv == 0:
                continue
            if raw_f32(img, row + wp.clamp(u + du, 0, width - 1)) < centre:
                sig = sig | (wp.uint32(1) << wp.uint32(bit))
            bit += 1
    centre = raw_f32(box, base + v * width + u)
    for j in range(5):
        row = base + wp.clamp(v + 2 * j - 4, 0, height - 1) * width
        for i in range(5):
            if i == 2 and j == 2:
                continue
            if raw_f32(box, row + wp.clamp(u + 2 * i - 4, 0, width - 1)) < centre:
                sig = sig | (wp.uint32(1) << wp.uint32(bit))
            bit += 1
    return sig


@wp.kernel
def _census(
    # Data in: the chunk's images and their 3x3 box sums (_box3), flat (pair, v, u)
    left_in: wp.array(dtype=float),
    right_in: wp.array(dtype=float),
    bl_in: wp.array(dtype=float),
    br_in: wp.array(dtype=float),
    width: int,
    height: int,
    # Out:
    cl_out: wp.array3d(dtype=wp.uint32),
    cr_out: wp.array3d(dtype=wp.uint32),
):
    # Both eyes in one launch (eye = 0 left, 1 right); border pixels replicate the edge.
    eye, c, pix = wp.tid()
    v = pix // width
    u = pix - v * width
    base = c * width * height
    if eye == 0:
        cl_out[c, v, u] = _census_at(left_in, bl_in, base, u, v, width, height)
    else:
        cr_out[c, v, u] = _census_at(right_in, br_in, base, u, v, width, height)


@wp.func
def ad_level(box: float, unit: float) -> wp.uint32:
    """ad_census' quantised box sum: floor(box / unit) (a correctly rounded float32
    division, truncated: sgm_reference's), clamped to 0..AD_LEVEL_MAX (0 for NaN). The
    images are 0-255 nominally but may leave that range (image noise is not clipped)."""
    t = box / unit
    q = wp.uint32(0)
    if t >= 0.0:
        q = wp.uint32(wp.min(t, float(AD_LEVEL_MAX)))
    return q


@wp.func
def _ad_word(box: wp.array(dtype=float), i: int, u: int, unit: float) -> wp.uint32:
    # q of pixels u, u - 1, u - 2, u - 3 of a row in bytes 0-3 (0 where u - k < 0); box
    # flat (pair, v, u), i the index of pixel u.
    w = wp.uint32(0)
    for k in range(4):
        if u - k >= 0:
            w = w | (ad_level(raw_f32(box, i - k), unit) << wp.uint32(8 * k))
    return w


@wp.kernel(enable_backward=False, module="unique")
def _ad_q_words(
    # Data in: the 3x3 box sums (_box3), flat (pair, v, u)
    bl_in: wp.array(dtype=float),
    br_in: wp.array(dtype=float),
    width: int,
    unit: float,
    # Out: the q words (_ad_word), same layout
    ql_out: wp.array(dtype=wp.uint32),
    qr_out: wp.array(dtype=wp.uint32),
):
    # ad_census only (its own module: the census-only modules stay as they were). Both
    # eyes in one launch (eye = 0 left, 1 right); 4 divisions a pixel (its own q and its
    # 3 left neighbours'), none in the cost or path kernels. The left eye's words are
    # read for byte 0 only; both are made alike so that one transpose serves both.
    eye, i = wp.tid()
    u = i - (i // width) * width
    if eye == 0:
        ql_out[i] = _ad_word(bl_in, i, u, unit)
    else:
        qr_out[i] = _ad_word(br_in, i, u, unit)


def num_lines(du: int, dv: int, width: int, height: int) -> int:
    """Path lines of direction (du, dv) in a W x H image (each pixel lies on exactly one)."""
    if dv == 0:
        return height
    if du == 0:
        return width
    return width + height - 1


LAYOUTS = ("pixel", "planar")


def default_layout(device: str) -> str:
    """Volume layout per device: ``planar`` (disparity planes, pixels contiguous, 4
    disparities a 32-bit word) on CUDA, where a warp's 32 lanes walk 32 neighbouring
    lines and so read and write 32 consecutive words; ``pixel`` (a pixel's D costs
    contiguous) on the CPU, where one thread walks a line and wants its D bytes in one
    cache line."""
    return "planar" if str(device).startswith("cuda") else "pixel"


def num_words(nd: int) -> int:
    """32-bit words a pixel's nd disparities take in the planar layout (4 a word)."""
    return (int(nd) + 3) // 4


TILE = 32  # transpose tile (words per side)
TILE_ROW = TILE + 1  # a shared tile row, padded (see _transpose_planes)


@wp.kernel(enable_backward=False)
def _transpose_planes(src: wp.array4d(dtype=wp.uint32), group_src: int, group_dst: int,
                      dst: wp.array4d(dtype=wp.uint32)):
    # Word plane (p, w) of src (R x C words, a word = 4 disparities of one pixel) -> plane
    # (p', w) of dst (C x R), p' = (p // gs) * gd + p % gs (so the two horizontal slots of
    # a pair land in slots 0-1 of its 8), through a shared tile: coalesced reads and writes
    # on both sides.
    pw, i, j = wp.tid()
    nw = src.shape[1]
    p = pw // nw
    w = pw - p * nw
    q = (p // group_src) * group_dst + p - (p // group_src) * group_src
    # One padding column (TILE + 1 words a row): the transposed read walks a column of the
    # shared tile, which without it hits one bank 32 times. Stored straight from the
    # transposed view (no second shared tile).
    t = wp.tile_load(src[p, w], shape=(TILE, TILE_ROW), offset=(i * TILE, j * TILE), storage="shared")
    tv = wp.tile_view(t, offset=(0, 0), shape=(TILE, TILE))
    wp.tile_store(dst[q, w], wp.tile_transpose(tv), offset=(j * TILE, i * TILE))


def _words(a: wp.array, shape: tuple) -> wp.array:
    """A uint32 view of the contiguous byte array a (planar volumes: 4 disparities a word)."""
    assert a.is_contiguous and a.dtype == wp.uint8 and 4 * int(np.prod(shape)) == a.size
    return wp.array(ptr=a.ptr, dtype=wp.uint32, shape=shape, device=a.device)


def _transpose(src: wp.array, group_src: int, dst: wp.array, group_dst: int, device: str):
    """src (P, W, R, C) uint32 -> dst (P', W, C, R); see _transpose_planes."""
    p, nw, rows, cols = src.shape
    wp.launch_tiled(_transpose_planes, dim=(p * nw, (rows + TILE - 1) // TILE, (cols + TILE - 1) // TILE),
                    inputs=[src, group_src, group_dst], outputs=[dst], block_dim=128, device=device)


@wp.func
def _walk_step(t: int, a: int, lanes: int, steps: int, da: int, db: int):
    """Step t of a path thread in the walk frame (see _Kernels.aggregate): (a, b, keep),
    keep 0 where a line starts (t = 0, or a wrapped: its predecessor lies outside)."""
    b = t
    if db < 0:
        b = steps - 1 - t
    keep = int(1)
    if t == 0:
        keep = 0
    else:
        a += da
        if a == lanes:  # wrapped: a new line starts here
            a = 0
            keep = 0
        elif a < 0:
            a = lanes - 1
            keep = 0
    return a, b, keep


@wp.func
def _path_thread(t: int, lanes: int, dirs: wp.array(dtype=wp.vec3i)):
    """(lane, da, db, slot) of path thread t of a launch (pair, group * lanes + lane)."""
    g = t / lanes
    r = dirs[g]
    return t - g * lanes, r[0], r[1], r[2]


class _Kernels:
    """The stages specialised to nd disparities (a compile-time constant: the loops over
    disparities unroll, so per-disparity values live in registers, not local memory) and
    to the volume layout: ``pixel`` volumes are (pair, pixel, d), ``planar`` ones
    (pair, d // 4, pixel, d % 4): planes of 32-bit words, a word the 4 disparities
    4w..4w+3 of one pixel (the last word's spare bytes, where nd % 4 != 0, unused). In
    both the volume of a pair is viewed as (pair, R, C) with ``at`` giving the index."""

    def __init__(self, nd: int, layout: str, unroll: bool, ad: tuple[float, int] | None = None):
        # ad: None (the census cost) or SgmParams.ad_term()'s (unit, cap) of ad_census:
        # the census kernels are the same code as without it, and ad_census gets its own
        # cost and on-the-fly path kernels (cost_adq, aggregate_otf_adq), which also take
        # the two eyes' q words (_ad_q_words, which divides by the unit: the cap is these
        # kernels' compile-time constant, the unit only names them).
        self.nd, self.layout, self.unroll, self.ad = nd, layout, unroll, ad
        vec_nd = wp.types.vector(length=nd, dtype=wp.int32)
        nw = num_words(nd)
        vec_nw = wp.types.vector(length=nw, dtype=wp.uint32)
        planar = layout == "planar"
        self._vec_nd, self._planar = vec_nd, planar

        @wp.func
        def at(c: int, d: int, pix: int) -> wp.vec3i:
            # index of cell (pixel pix, disparity d) of pair c in a (pair, R, C) volume:
            # planar (pair, nw, H * W * 4), pixel (pair, H * W, nd)
            if wp.static(planar):
                return wp.vec3i(c, d >> 2, pix * 4 + (d & 3))
            return wp.vec3i(c, pix, d)

        def cost(
            # Data in:
            cl_in: wp.array3d(dtype=wp.uint32),
            cr_in: wp.array3d(dtype=wp.uint32),
            # Out:
            cost_out: wp.array3d(dtype=wp.uint8),
        ):
            # Thread per (pair, pixel): the left signature once, nd right signatures of
            # the same row, nd bytes out.
            c, pix = wp.tid()
            width = cl_in.shape[2]
            v = pix // width
            u = pix - v * width
            sl = cl_in[c, v, u]
            for d in range(wp.static(nd)):
                x = int(CENSUS_MAX)  # no match possible: the worst census cost
                if u - d >= 0:
                    x = wp.bit_count(sl ^ cr_in[c, v, u - d])
                i = at(c, d, pix)
                cost_out[i[0], i[1], i[2]] = wp.uint8(x)

        self._ad_cost = None
        # kernel name suffix of ad_census' kernels: the AD term's constants (adq: the
        # integer term on quantised box sums)
        self._ad_name = "" if ad is None else re.sub(r"\W", "_", f"_adq_{float(ad[0])!r}_{int(ad[1])}")
        if ad is not None:
            ad_cap = int(ad[1])

            @wp.func
            def ad_cost(ql: int, qr: int) -> int:
                # ad_census' AD term of two q levels (ad_level): min(|q_L - q_R|, cap)
                return wp.min(wp.abs(ql - qr), wp.static(ad_cap))

            self._ad_cost = ad_cost

        def cost_adq(
            # Data in: census signatures, and the q words (_ad_q_words), (pair, v, u) each
            cl_in: wp.array3d(dtype=wp.uint32),
            cr_in: wp.array3d(dtype=wp.uint32),
            ql_in: wp.array3d(dtype=wp.uint32),
            qr_in: wp.array3d(dtype=wp.uint32),
            # Out:
            cost_out: wp.array3d(dtype=wp.uint8),
        ):
            # As cost, plus the AD term where u - d lies inside the image (the CPU's path:
            # each pixel's own q, byte 0 of its word).
            c, pix = wp.tid()
            width = cl_in.shape[2]
            v = pix // width
            u = pix - v * width
            sl = cl_in[c, v, u]
            ql = int(ql_in[c, v, u] & wp.uint32(0xFF))
            for d in range(wp.static(nd)):
                x = int(CENSUS_MAX)  # no match possible: the census' worst (no AD term)
                if u - d >= 0:
                    qr = int(qr_in[c, v, u - d] & wp.uint32(0xFF))
                    x = wp.bit_count(sl ^ cr_in[c, v, u - d]) + ad_cost(ql, qr)
                i = at(c, d, pix)
                cost_out[i[0], i[1], i[2]] = wp.uint8(x)

        def aggregate(
            # Data in:
            cost_in: wp.array3d(dtype=wp.uint8),
            lanes: int,
            steps: int,
            stride_a: int,
            stride_b: int,
            dirs_in: wp.array(dtype=wp.vec3i),
            p1: int,
            p2: int,
            # Out:
            paths_out: wp.array4d(dtype=wp.uint8),
        ):
            # Walk frame: lane a in [0, lanes), step b in [0, steps), memory pixel
            # a * stride_a + b * stride_b. Each step moves b by db (+-1) and a by da (0 or
            # +-1, wrapping): a thread whose a wraps has left its line and starts the next
            # one (its predecessor would lie outside the image), so `lanes` threads of equal
            # length cover every line, and at each step neighbouring threads sit on
            # neighbouring pixels. L_r of the previous pixel stays in registers (prev).
            # One launch walks every direction of a group sharing the frame (dirs_in:
            # (da, db, slot) each; thread g * lanes + a walks lane a of direction g).
            c, t0 = wp.tid()
            a, da, db, slot = _path_thread(t0, lanes, dirs_in)
            prev = vec_nd()
            prev_min = int(0)
            for t in range(steps):
                a, b, keep = _walk_step(t, a, lanes, steps, da, db)
                pix = a * stride_a + b * stride_b
                jump = prev_min + p2
                cur_min = int(1 << 30)
                left = int(0)  # prev[d - 1] before this step overwrote it
                for d in range(wp.static(nd)):
                    here = prev[d]
                    best = wp.min(here, jump)
                    if d > 0:
                        best = wp.min(best, left + p1)
                    if d < nd - 1:
                        best = wp.min(best, prev[d + 1] + p1)
                    i = at(c, d, pix)
                    x = int(cost_in[i[0], i[1], i[2]]) + keep * (best - prev_min)
                    left = here
                    prev[d] = x
                    cur_min = wp.min(cur_min, x)
                    paths_out[c, slot, i[1], i[2]] = wp.uint8(x)
                prev_min = cur_min

        def wta(
            # Data in: the 8 path volumes, (pair * 8, volume bytes) of the layout, rows contiguous
            paths_in: wp.array2d(dtype=wp.uint8),
            width: int,
            hw: int,
            uniqueness: float,
            # Out: S (pair, volume cells) of the layout
            total_out: wp.array2d(dtype=wp.uint16),
            disp_out: wp.array3d(dtype=float),
        ):
            # Thread per (pair, pixel): S = sum of the 8 path volumes (written for the LR
            # check), winner-take-all (first minimum), uniqueness, parabola subpixel. The
            # neighbours a = S(bd - 1), b = S(bd + 1) are tracked during the sweep. Flat
            # unchecked indices stepped per disparity (see aggregate_otf).
            c, pix = wp.tid()
            u = pix - (pix // width) * width
            tot = vec_nd()
            if wp.static(planar):
                # A word a load; bytes 0, 2 and 1, 3 summed in two 16-bit lanes of lo and
                # hi (8 x 255 < 2^16: no carry between lanes), unpacked once after the 8 slots.
                lo = vec_nw()
                hi = vec_nw()
                for r in range(8):
                    wi = pix
                    for k in range(wp.static(nw)):
                        x = raw2_u32w(paths_in, c * 8 + r, wi)
                        lo[k] = lo[k] + (x & wp.uint32(0x00FF00FF))
                        hi[k] = hi[k] + ((x >> wp.uint32(8)) & wp.uint32(0x00FF00FF))
                        wi += hw
                wi = 2 * pix
                for k in range(wp.static(nw)):  # S as (s0 | s1 << 16, s2 | s3 << 16) words
                    raw2_store_u32h(total_out, c, wi, (lo[k] & wp.uint32(0xFFFF)) | (hi[k] << wp.uint32(16)))
                    raw2_store_u32h(total_out, c, wi + 1, (lo[k] >> wp.uint32(16)) | (hi[k] & wp.uint32(0xFFFF0000)))
                    wi += 2 * hw
                for d in range(wp.static(nd)):
                    kw = d >> 2
                    y = wp.where((d & 1) == 0, lo[kw], hi[kw])
                    tot[d] = int((y >> wp.uint32(8 * (d & 2))) & wp.uint32(0xFFFF))
            else:
                i0 = pix * nd
                for r in range(8):  # slot by slot
                    i = i0
                    for d in range(wp.static(nd)):
                        tot[d] = tot[d] + int(raw2_u8(paths_in, c * 8 + r, i))
                        i += 1
                i = i0
                for d in range(wp.static(nd)):
                    raw2_store_u16(total_out, c, i, wp.uint16(tot[d]))
                    i += 1
            bd = int(0)
            bc = int(1 << 30)
            a = int(0)
            b = int(0)
            last = int(0)
            for d in range(wp.static(nd)):
                s = tot[d]
                if d > 0 and bd == d - 1:
                    b = s
                if s < bc:
                    bc = s
                    bd = d
                    a = last
                last = s
            ok = bool(True)
            if uniqueness > 0.0:
                for d in range(wp.static(nd)):
                    if wp.abs(d - bd) > 1 and float(tot[d]) * (1.0 - uniqueness) < float(bc):
                        ok = False
            out = float(INVALID)
            if ok and bd < u + 1:
                out = float(bd)
                if bd > 0 and bd < nd - 1:  # parabola through the three costs around the minimum
                    den = a - 2 * bc + b
                    if den > 0:
                        out = float(bd) + 0.5 * float(a - b) / float(den)
            disp_out[c, pix // width, u] = out

        @wp.func
        def right_wta(total_in: wp.array2d(dtype=wp.uint16), c: int, pix: int, n: int, hw: int) -> int:
            # The right image's disparity at pixel pix (row-major in its pair): argmin over
            # k < n of S(pix + k, k) (right pixel q matches left pixel q + k; n = the k that
            # stay in the row), first minimum. Flat unchecked loads (raw2_u16) stepped per
            # k: the 3D index cost more than the compare it feeds.
            rb = int(-1)
            rc = int(1 << 30)
            i = pix * nd  # pixel layout: cell (pix + k, k) is i + k * (nd + 1)
            if wp.static(planar):
                i = pix * 4  # planar: word plane k // 4 (4 * hw cells), cell (pix + k) * 4 + k % 4
            for k in range(wp.static(nd)):
                if k < n:
                    x = int(raw2_u16(total_in, c, i))
                    if x < rc:
                        rc = x
                        rb = k
                if wp.static(planar):
                    i += 5
                    if (k & 3) == 3:
                        i += 4 * hw - 4
                else:
                    i += nd + 1
            return rb

        def lr_check(
            # Data in: S (pair, volume cells) of the layout, rows contiguous
            total_in: wp.array2d(dtype=wp.uint16),
            disp_in: wp.array3d(dtype=float),
            max_diff: float,
            hw: int,
            # Out:
            disp_out: wp.array3d(dtype=float),
        ):
            # OpenCV's rule (StereoSGBM, disp12MaxDiff): d passes if the right disparity at
            # q = u - floor(d) or at u - ceil(d) is within max_diff of it (checking only the
            # rounded q rejected correct subpixel matches: up to 2.9 points more bad pixels
            # on noisy VGA pairs, docs/sensors.md). The right disparity is computed here from
            # S for the q each left pixel needs, the rounded one first and the other only
            # where that fails, instead of a right-disparity image and a pass.
            c, v, u = wp.tid()
            width = disp_in.shape[2]
            d = disp_in[c, v, u]
            res = float(INVALID)
            if d >= 0.0:
                near = int(wp.round(d))
                for t in range(2):
                    k = near
                    if t == 1:  # the other of floor(d), ceil(d) (none where d is whole)
                        k = int(wp.floor(d)) + int(wp.ceil(d)) - near
                    q = u - k
                    if res < 0.0 and (t == 0 or k != near) and q >= 0:
                        if wp.abs(float(right_wta(total_in, c, v * width + q, width - q, hw)) - d) <= max_diff:
                            res = d
            disp_out[c, v, u] = res

        self.cost = self._make(cost, "cost") if ad is None else self._make(cost_adq, "cost" + self._ad_name)
        self.aggregate = self._make(aggregate, "aggregate")
        self.wta = self._make(wta, "wta")
        # The LR check keeps its loop: unrolled it ran 6.6x slower on an H100 (0.25 vs 0.038
        # ms a pair; it carries no per-disparity registers, only 64 data-dependent loads).
        self.lr_check = self._make(lr_check, "lr_check", may_unroll=False)
        self._otf = {}

    def _make(self, f, name, may_unroll=True):
        unrolled = self.unroll and may_unroll
        f.__name__ = f.__qualname__ = f"sgm_{name}_{self.nd}_{self.layout}{'_unrolled' if unrolled else ''}"
        # unroll (CUDA): the per-disparity loops must unroll (Warp's default limit is 16
        # iterations), or prev / tot, indexed by a runtime d, live in local memory. On
        # the CPU the rolled loops run 2x faster (the L1-resident vector beats 64-way
        # unrolled code).
        opts = {"max_unroll": 1024} if unrolled else {}
        return wp.kernel(enable_backward=False, module="unique", module_options=opts)(f)

    def aggregate_otf(self, dstep: int = 0):
        """The path pass with costs from the census on the fly, for a walk frame whose
        census index steps by ``dstep`` per disparity (1: image columns run along the
        lanes; H: the transposed frame of the horizontal passes), a compile-time constant
        so that the nd right-census loads of a step are one base address and immediate
        offsets; 0 passes it at run time (the CPU's rolled loops gain nothing from it)."""
        if dstep not in self._otf:
            if self.ad is None:
                self._otf[dstep] = self._make(self._aggregate_otf(int(dstep)), f"aggregate_otf_s{dstep}")
            else:  # ad_census: its own kernel (it also reads the q words)
                f = self._aggregate_otf_adq(int(dstep))
                self._otf[dstep] = self._make(f, f"aggregate_otf{self._ad_name}_s{dstep}")
        return self._otf[dstep]

    def _aggregate_otf(self, dstep_static: int):
        nd, planar, vec_nd = self.nd, self._planar, self._vec_nd

        def aggregate_otf(
            # Data in: census signatures in the walk frame, flat (pair, b, a), contiguous;
            # the right one with nd * max(H, W) readable words in front of it (see Sgm)
            cl_in: wp.array(dtype=wp.uint32),
            cr_in: wp.array(dtype=wp.uint32),
            lanes: int,
            steps: int,
            stride_a: int,
            stride_b: int,
            dirs_in: wp.array(dtype=wp.vec3i),
            oa: int,
            ob: int,
            nslots: int,
            p1: int,
            p2: int,
            # Out: (pair * nslots, volume bytes) of the layout, rows contiguous
            paths_out: wp.array2d(dtype=wp.uint8),
        ):
            # As aggregate, with C(p, d) computed from the census instead of read from a
            # cost volume: the right pixel p - d lies d back along a (oa = 1: image columns
            # run along a) or along b (ob = 1: the transposed frame of the horizontal
            # passes). Neighbouring lanes read neighbouring signatures (L1-resident rows).
            # The step is written for few instructions a disparity (the path passes are
            # issue-bound on a GPU): flat unchecked loads and stores (raw_*), the right
            # census padded in front so its loads need no bounds select (the cost takes
            # CENSUS_MAX where u < d), L_r(p - r, k) + P1 computed once per k and reused
            # by d = k - 1 and k + 1, no per-disparity line-start term (jump below), and in
            # the planar layout 4 disparities packed into one 32-bit store.
            c, t0 = wp.tid()
            a, da, db, slot = _path_thread(t0, lanes, dirs_in)
            hw = lanes * steps
            cbase = c * hw
            orow = c * nslots + slot  # this thread's volume (a row: 64-bit offset, see raw2_*)
            dstep = oa + ob * lanes  # census index step per disparity
            if wp.static(dstep_static > 0):
                dstep = wp.static(dstep_static)
            prev = vec_nd()
            prev_min = int(0)
            for t in range(steps):
                a, b, keep = _walk_step(t, a, lanes, steps, da, db)
                pix = a * stride_a + b * stride_b
                u = a * oa + b * ob
                ci = cbase + b * lanes + a
                sl = raw_u32(cl_in, ci)
                # Where a line starts (keep = 0) jump = prev_min makes best = prev_min for
                # every d (every prev[d] >= prev_min, the old line's minimum), so L_r = C.
                jump = prev_min + keep * p2
                cur_min = int(1 << 30)
                ua = int(0)  # L_r(p - r, d - 1) + P1 (old values: prev[d - 1] is overwritten)
                ub = prev[0] + p1  # L_r(p - r, d) + P1
                word = wp.uint32(0)
                wi = pix  # planar: word index (d // 4) * H * W + pix, stepped a plane per word
                oi = pix * nd  # pixel: byte index
                for j in range(wp.static(nd)):
                    here = prev[j]
                    best = wp.min(here, jump)
                    if j > 0:
                        best = wp.min(best, ua)
                    uc = int(0)
                    if j < nd - 1:
                        uc = prev[wp.min(j + 1, nd - 1)] + p1
                        best = wp.min(best, uc)
                    r = raw_u32(cr_in, ci - j * dstep)  # a valid address for every j (front padding)
                    cd = wp.where(u >= j, wp.bit_count(sl ^ r), int(CENSUS_MAX))
                    x = cd + best - prev_min
                    prev[j] = x
                    cur_min = wp.min(cur_min, x)
                    ua = ub
                    ub = uc
                    if wp.static(planar):
                        q = j & 3
                        if q == 0:
                            word = wp.uint32(x)
                        else:
                            word = word | (wp.uint32(x) << wp.uint32(8 * q))
                        if q == 3 or j == nd - 1:
                            raw2_store_u32w(paths_out, orow, wi, word)
                            wi += hw
                    else:
                        raw2_store_u8(paths_out, orow, oi, wp.uint8(x))
                        oi += 1
                prev_min = cur_min

        return aggregate_otf

    def _aggregate_otf_adq(self, dstep_static: int):
        # aggregate_otf with ad_census' cost: the same step, plus the integer AD term from
        # the q words (_ad_q_words) in the walk frame (flat (pair, b, a) as the census; the
        # right one padded in front as the right census). The right eye's word at pixel
        # p - d holds q_R(p - d - i) in byte i, so one load and one bytewise |q_L - q_R|
        # (absdiff_u8x4 against q_L in all 4 bytes) at d = 0, 4, 8, ... serve disparities
        # d..d+3, leaving a byte extract, the cap (min) and an add a disparity (sm_90: 3.6
        # instructions a disparity over the census step's 16, by the SASS of the unrolled
        # kernel). The rolled loop (the CPU's) reads byte 0 of the word at p - d instead,
        # q_R(p - d) itself: its loop is latency-bound, and the word's reuse (a branch, or a
        # recomputed address) cost it more than the load (CPU, VGA: 0.7-1.1 s against 0.31 s
        # a pair). A copy rather than a static branch of aggregate_otf: its kernel arguments
        # differ, and the census kernel stays the code it was.
        nd, planar, vec_nd, ad_cost = self.nd, self._planar, self._vec_nd, self._ad_cost
        ad_cap = int(self.ad[1])
        unrolled = bool(self.unroll)  # as _make compiles it

        def aggregate_otf_adq(
            # Data in: census signatures and q words in the walk frame, flat (pair, b, a),
            # contiguous; the right ones with nd * max(H, W) readable words in front
            cl_in: wp.array(dtype=wp.uint32),
            cr_in: wp.array(dtype=wp.uint32),
            ql_in: wp.array(dtype=wp.uint32),
            qr_in: wp.array(dtype=wp.uint32),
            lanes: int,
            steps: int,
            stride_a: int,
            stride_b: int,
            dirs_in: wp.array(dtype=wp.vec3i),
            oa: int,
            ob: int,
            nslots: int,
            p1: int,
            p2: int,
            # Out: (pair * nslots, volume bytes) of the layout, rows contiguous
            paths_out: wp.array2d(dtype=wp.uint8),
        ):
            c, t0 = wp.tid()
            a, da, db, slot = _path_thread(t0, lanes, dirs_in)
            hw = lanes * steps
            cbase = c * hw
            orow = c * nslots + slot
            dstep = oa + ob * lanes
            if wp.static(dstep_static > 0):
                dstep = wp.static(dstep_static)
            prev = vec_nd()
            prev_min = int(0)
            for t in range(steps):
                a, b, keep = _walk_step(t, a, lanes, steps, da, db)
                pix = a * stride_a + b * stride_b
                u = a * oa + b * ob
                ci = cbase + b * lanes + a
                sl = raw_u32(cl_in, ci)
                ql = int(raw_u32(ql_in, ci) & wp.uint32(0xFF))  # this pixel's own q: byte 0 of its word
                ql4 = wp.uint32(ql) * wp.uint32(0x01010101)  # and in all 4 bytes
                jump = prev_min + keep * p2
                cur_min = int(1 << 30)
                ua = int(0)
                ub = prev[0] + p1
                word = wp.uint32(0)
                qd = wp.uint32(0)  # |q_L - q_R| of disparities (j & ~3)..(j | 3), a byte each
                wi = pix
                oi = pix * nd
                for j in range(wp.static(nd)):
                    here = prev[j]
                    best = wp.min(here, jump)
                    if j > 0:
                        best = wp.min(best, ua)
                    uc = int(0)
                    if j < nd - 1:
                        uc = prev[wp.min(j + 1, nd - 1)] + p1
                        best = wp.min(best, uc)
                    r = raw_u32(cr_in, ci - j * dstep)  # valid addresses for every j (front padding)
                    if wp.static(unrolled):  # the right q word at p - j: disparities j..j+3
                        if (j & 3) == 0:
                            qd = absdiff_u8x4(ql4, raw_u32(qr_in, ci - j * dstep))
                        ad = wp.min(int(byte_u32(qd, j & 3)), wp.static(ad_cap))
                    else:  # rolled (the CPU's): q_R(p - j) alone, byte 0 of its word (see above)
                        ad = ad_cost(ql, int(raw_u32(qr_in, ci - j * dstep) & wp.uint32(0xFF)))
                    cd = wp.where(u >= j, wp.bit_count(sl ^ r) + ad, int(CENSUS_MAX))
                    x = cd + best - prev_min
                    prev[j] = x
                    cur_min = wp.min(cur_min, x)
                    ua = ub
                    ub = uc
                    if wp.static(planar):
                        q = j & 3
                        if q == 0:
                            word = wp.uint32(x)
                        else:
                            word = word | (wp.uint32(x) << wp.uint32(8 * q))
                        if q == 3 or j == nd - 1:
                            raw2_store_u32w(paths_out, orow, wi, word)
                            wi += hw
                    else:
                        raw2_store_u8(paths_out, orow, oi, wp.uint8(x))
                        oi += 1
                prev_min = cur_min

        return aggregate_otf_adq


@functools.lru_cache(maxsize=None)
def _kernels(nd: int, layout: str, unroll: bool, ad: tuple[float, int] | None = None) -> _Kernels:
    return _Kernels(nd, layout, unroll, ad)

def _bytes_per_pair(h: int, w: int, nd: int, layout: str, cost_volume: bool = True, ad: bool = False) -> int:
    # cost (uint8) + 8 path volumes (uint8) + S (uint16) per pixel and disparity (planar:
    # nd rounded up to whole words); planar adds the transposed cost and the two transposed
    # horizontal path volumes; without a cost volume both costs go and two transposed
    # census images come (and with ad_census two transposed q word images); the right
    # census' front padding is nd * max(H, W) words. Per pixel: census and box sums of both
    # eyes (4 x 4 bytes; ad_census: + both eyes' q words, 2 x 4), images in, WTA and out (4 x 4).
    if layout == "planar":
        nd = 4 * num_words(nd)
    cost = (2 if layout == "planar" else 1) if cost_volume else 0
    per_cell = cost + 8 + 2 + (2 if layout == "planar" else 0)
    per_pixel = 4 * 4 + 4 * 4 + (8 if ad else 0) + (0 if cost_volume else (16 if ad else 8))
    return h * w * nd * per_cell + h * w * per_pixel


class Sgm:
    """SGM for N rectified pairs of shape (H, W); every buffer allocated once.

    Pairs are processed in chunks of ``chunk`` pairs (default: as many as fit in
    ``max_bytes`` of volumes (default a quarter of a CUDA card, 12 GB on the CPU), 11-14
    bytes per pixel and disparity, see ``_bytes_per_pair``), so that
    N = 512 VGA pairs need not hold 512 cost volumes at once. ``disparity_device``
    allocates nothing and launches only (graph-capturable for a fixed N); ``disparity``
    wraps it for host arrays. ``layout`` (``pixel`` or ``planar``, default per device,
    see ``default_layout``) changes memory order only: the results are bitwise equal.
    ``volumes()`` gives the cost, path and S volumes in the reference's order.
    """

    def __init__(self, n: int, height: int, width: int, *, params: SgmParams | None = None, device: str = "cpu",
                 chunk: int | None = None, max_bytes: int | None = None, layout: str | None = None,
                 cost_volume: bool | None = None, unroll: bool | None = None):
        self.n, self.h, self.w = int(n), int(height), int(width)
        self.p = params or SgmParams()
        self.p1, self.p2 = self.p.int_penalties()
        self.device = device
        self.layout = layout or default_layout(device)
        if self.layout not in LAYOUTS:
            raise ValueError(f"Sgm: layout={self.layout!r}: expected one of {LAYOUTS}")
        nd = self.p.num_disp
        if max_bytes is None:  # a quarter of the card (20 GB on an H100: ~80 VGA pairs a chunk), 12 GB on the CPU
            max_bytes = int(0.25 * wp.get_device(device).total_memory) if str(device).startswith("cuda") else 12 << 30
        # cost_volume: a stored cost volume (the CPU's default) or costs from the census on
        # the fly (CUDA's: 1.9x faster on an H100, less memory); same results.
        cuda = str(device).startswith("cuda")
        self.cost_volume = (not cuda) if cost_volume is None else bool(cost_volume)
        ad = self.p.ad_term()  # None: the census cost; else ad_census' (unit, cap)
        per = _bytes_per_pair(self.h, self.w, nd, self.layout, self.cost_volume, ad is not None)
        if chunk is not None and int(chunk) < 1:
            raise ValueError(f"Sgm: chunk={chunk} must be >= 1")
        most = int(chunk) if chunk else max(1, min(self.n, max_bytes // per))
        planar = self.layout == "planar"
        nw = num_words(nd)
        cells = 4 * nw if planar else nd  # cells a pixel in a volume
        # The path kernels address a chunk's volumes a row (pair, slot) at a time with a
        # 64-bit row offset (raw2_*): a chunk may pass 2^31 cells (64 VGA pairs at D = 64
        # are 10 G), one volume may not pass 2^31 bytes (Warp's int32 strides; S is uint16).
        if 2 * cells * self.h * self.w >= 2**31:
            raise ValueError(f"Sgm: {self.h}x{self.w} x {nd} disparities is over 2^30 cells a volume "
                             f"(Warp's int32 byte strides); reduce the image or num_disp")
        # The stored-cost pass (aggregate) takes a chunk's 8 path volumes as one 4D array,
        # whose first stride (8 volumes of bytes) must fit int32 too: Warp truncates it
        # silently, and every pair after a chunk's first would write over the wrong volume.
        if self.cost_volume and 8 * cells * self.h * self.w >= 2**31:
            raise ValueError(f"Sgm: {self.h}x{self.w} x {nd} disparities with a stored cost volume is over 2^28 "
                             f"cells a volume (its 8 path volumes' int32 byte stride); use cost_volume=False "
                             f"(the CUDA default), or reduce the image or num_disp")
        # Equal chunks (64 pairs at most 57 a chunk: 32 + 32, not 57 + 7): a small last
        # chunk would run its passes with too few threads to fill the GPU.
        self.chunk = -(-self.n // -(-self.n // most))
        k, h, w = self.chunk, self.h, self.w
        vol = (k, nw, h * w * 4) if planar else (k, h * w, nd)
        self.left = wp.empty((self.n, h, w), dtype=float, device=device)
        self.right = wp.empty((self.n, h, w), dtype=float, device=device)
        # The right census (and its transpose) with nd * max(H, W) words in front: the
        # on-the-fly path step loads the right pixel p - d for every d without a bounds
        # select (at most nd - 1 rows or columns before the chunk's first pixel).
        self._pad = nd * max(h, w)
        self.cl = wp.empty((k, h, w), dtype=wp.uint32, device=device)
        self.bl = wp.empty(k * h * w, dtype=float, device=device)  # 3x3 box sums of each eye (census input)
        self.br = wp.empty(k * h * w, dtype=float, device=device)
        ad_otf = ad is not None and not self.cost_volume
        if ad is not None:  # ad_census: both eyes' q words (_ad_q_words), (pair, v, u)
            self.ql = wp.empty((k, h, w), dtype=wp.uint32, device=device)
            # on the fly the right words are loaded as the right census: padded in front
            self._qr_buf = wp.zeros(self._pad + k * h * w if ad_otf else k * h * w, dtype=wp.uint32, device=device)
            self.qr = self._qr_buf[self._pad if ad_otf else 0:].reshape((k, h, w))
        self._cr_buf = wp.zeros(self._pad + k * h * w, dtype=wp.uint32, device=device)
        self.cr = self._cr_buf[self._pad:].reshape((k, h, w))
        self.paths = wp.empty((k, 8) + vol[1:], dtype=wp.uint8, device=device)
        self.total = wp.empty(vol, dtype=wp.uint16, device=device)
        if self.cost_volume:
            self.cost = wp.empty(vol, dtype=wp.uint8, device=device)
            if planar:  # the horizontal passes walk the transposed image (pixel u * H + v)
                self.cost_t = wp.empty(vol, dtype=wp.uint8, device=device)
        else:  # costs from the census on the fly; horizontal passes read it transposed
            self.cl_t = wp.empty((k, w, h), dtype=wp.uint32, device=device)
            self._cr_t_buf = wp.zeros(self._pad + k * h * w, dtype=wp.uint32, device=device)
            self.cr_t = self._cr_t_buf[self._pad:].reshape((k, w, h))
            if ad_otf:  # and ad_census' q words, transposed the same way
                self.ql_t = wp.empty((k, w, h), dtype=wp.uint32, device=device)
                self._qr_t_buf = wp.zeros(self._pad + k * h * w, dtype=wp.uint32, device=device)
                self.qr_t = self._qr_t_buf[self._pad:].reshape((k, w, h))
        if planar:
            self.paths_t = wp.empty((k, 2) + vol[1:], dtype=wp.uint8, device=device)
        self.dl = wp.empty((k, h, w), dtype=float, device=device)
        # (da, db, slot) of the path launches' directions in the walk frame (see aggregate)
        groups = ([(0, du, s) for s, (du, dv) in enumerate(DIRECTIONS) if dv == 0],
                  [(du, dv, s) for s, (du, dv) in enumerate(DIRECTIONS) if dv != 0])
        self._dirs_h, self._dirs_v = (wp.array(np.array(g, np.int32), dtype=wp.vec3i, device=device) for g in groups)
        self.out = wp.empty((self.n, h, w), dtype=float, device=device)
        # unroll: code generation only (same results), default per device, see _Kernels._make
        unroll = cuda if unroll is None else bool(unroll)
        self.kernels = _kernels(nd, self.layout, unroll, ad)
        if not self.cost_volume:  # census steps per disparity: 1 (vertical group), H (horizontal)
            self._otf_v = self.kernels.aggregate_otf(1 if unroll else 0)
            self._otf_h = self.kernels.aggregate_otf(h if unroll else 0)

    def volumes(self, k: int | None = None) -> dict:
        """The last chunk's cost (k, H*W, D) uint8, paths (k, 8, H*W, D) uint8 and total
        (k, H*W, D) uint16 as numpy, in the reference's (pixel) order whatever the layout."""
        k = self.chunk if k is None else k
        out = {"paths": self.paths.numpy()[:k], "total": self.total.numpy()[:k]}
        if self.cost_volume:  # (computed on the fly otherwise: paths and S imply it)
            out["cost"] = self.cost.numpy()[:k]
        if self.layout == "planar":  # (..., word, pixel * 4 + d % 4) -> (..., pixel, d)
            nd, hw = self.p.num_disp, self.h * self.w
            for key, a in out.items():
                a = a.reshape(a.shape[:-2] + (a.shape[-2], hw, 4))
                a = np.swapaxes(a, -3, -2)
                out[key] = a.reshape(a.shape[:-2] + (-1,))[..., :nd]
        return out

    def disparity_device(self, left: wp.array, right: wp.array, out: wp.array | None = None) -> wp.array:
        """Disparity of the left images, (N, H, W) px float32 on the device, -1 where
        invalid (LR check failed, or no match inside the right image). left, right:
        (N, H, W) float32 grey 0-255 on ``self.device``."""
        dev, h, w = self.device, self.h, self.w
        for a in (left, right):
            if tuple(a.shape) != (self.n, h, w) or a.dtype != wp.float32:
                raise ValueError(f"Sgm: images must be float32 {(self.n, h, w)}, got {a.dtype} {tuple(a.shape)}")
        out = self.out if out is None else out
        planar = self.layout == "planar"
        nd = self.p.num_disp
        nw = num_words(nd)
        ad = self.p.cost == "ad_census"
        for i0 in range(0, self.n, self.chunk):
            i1 = min(self.n, i0 + self.chunk)
            k = i1 - i0
            cl, cr, paths, total, dl = (a if k == self.chunk else a[:k] for a in
                                        (self.cl, self.cr, self.paths, self.total, self.dl))
            # flat views (contiguous: asserted by reshape); the box sums' buffers hold a chunk
            imgs = [a[i0:i1].reshape((k * h * w,)) for a in (left, right)]
            bl, br = (a[:k * h * w] for a in (self.bl, self.br))
            wp.launch(_box3, dim=(2, k, h * w), inputs=[*imgs, w, h], outputs=[bl, br], device=dev)
            wp.launch(_census, dim=(2, k, h * w), inputs=[*imgs, bl, br, w, h], outputs=[cl, cr], device=dev)
            if ad:  # ad_census: the q words of both eyes (the only float division of its AD term)
                ql, qr = (a if k == self.chunk else a[:k] for a in (self.ql, self.qr))
                wp.launch(_ad_q_words, dim=(2, k * h * w), inputs=[bl, br, w, float(self.p.ad_unit)],
                          outputs=[ql.reshape((k * h * w,)), qr.reshape((k * h * w,))], device=dev)
            kn = self.kernels
            paths_t = (self.paths_t if k == self.chunk else self.paths_t[:k]) if planar else None
            if self.cost_volume:
                cost = self.cost if k == self.chunk else self.cost[:k]
                wp.launch(kn.cost, dim=(k, h * w), inputs=[cl, cr] + ([ql, qr] if ad else []), outputs=[cost],
                          device=dev)
                if planar:
                    cost_t = self.cost_t if k == self.chunk else self.cost_t[:k]
                    _transpose(_words(cost, (k, nw, h, w)), 1, _words(cost_t, (k, nw, w, h)), 1, dev)
            else:
                cl_t, cr_t = (a if k == self.chunk else a[:k] for a in (self.cl_t, self.cr_t))
                pairs = [(cl, cl_t), (cr, cr_t)]
                if ad:  # ad_census: the q words too (the same transpose: 32-bit words)
                    ql_t, qr_t = (a if k == self.chunk else a[:k] for a in (self.ql_t, self.qr_t))
                    pairs += [(ql, ql_t), (qr, qr_t)]
                for a, b in pairs:  # through the shared tiles of the planes' transpose (one plane a pair)
                    _transpose(a.reshape((k, 1, h, w)), 1, b.reshape((k, 1, w, h)), 1, dev)
            # Two launches: the horizontal directions (lanes over rows) and the other six
            # (lanes over columns); one launch per direction left the GPU a third full (a
            # chunk of 64-86 pairs is only 30-55k line threads).
            for dirs, horizontal in ((self._dirs_h, True), (self._dirs_v, False)):
                ng = dirs.shape[0]
                if horizontal:  # along rows: lanes over rows v, steps over columns u
                    if planar:  # transposed image: pixel u * H + v, lanes contiguous
                        args, dst = (h, w, 1, h), paths_t
                    else:
                        args, dst = (h, w, w, 1), paths
                else:  # lanes over columns u, steps over rows v, a wraps on diagonals
                    args, dst = (w, h, 1, w), paths
                if self.cost_volume:
                    src = (cost_t if planar else cost) if horizontal else cost
                    wp.launch(kn.aggregate, dim=(k, ng * args[0]), inputs=[src, *args, dirs, self.p1, self.p2],
                              outputs=[dst], device=dev)
                else:  # census in the walk frame [c, b, a]: transposed for the horizontal passes
                    sig, shift = ((cl_t, cr_t), (0, 1)) if horizontal else ((cl, cr), (1, 0))
                    if ad:  # ad_census: the q words in the same frame
                        sig += (ql_t, qr_t) if horizontal else (ql, qr)
                    sig = tuple(x.reshape((x.size,)) for x in sig)  # flat views (contiguous: asserted by reshape)
                    wp.launch(self._otf_h if horizontal else self._otf_v, dim=(k, ng * args[0]),
                              inputs=[*sig, *args, dirs, *shift, dst.shape[1], self.p1, self.p2],
                              outputs=[dst.reshape((k * dst.shape[1], dst.shape[2] * dst.shape[3]))], device=dev)
            if planar:  # horizontal slots back to row-major pixels, into slots 0-1
                _transpose(_words(paths_t, (k * 2, nw, w, h)), 2, _words(paths, (k * 8, nw, h, w)), 8, dev)
            wp.launch(kn.wta, dim=(k, h * w), inputs=[paths.reshape((k * 8, paths.shape[2] * paths.shape[3])), w,
                                                      h * w, float(self.p.uniqueness)],
                      outputs=[total.reshape((k, total.shape[1] * total.shape[2])), dl], device=dev)
            wp.launch(kn.lr_check, dim=(k, h, w), inputs=[total.reshape((k, total.shape[1] * total.shape[2])), dl,
                                                          float(self.p.lr_max_diff), h * w],
                      outputs=[out[i0:i1]], device=dev)
        return out

    def disparity(self, left, right):
        """Disparity (N, H, W) px of the left images, -1 where invalid: a host copy for
        numpy inputs; for Warp inputs on the device, ``disparity_device`` into a fresh
        array (the caller may keep it while the next frame is matched)."""
        shape = (self.n, self.h, self.w)
        if isinstance(left, wp.array) and isinstance(right, wp.array):
            out = wp.empty(shape, dtype=float, device=self.device)
            return self.disparity_device(left.reshape(shape), right.reshape(shape), out)
        self.left.assign(np.ascontiguousarray(left, np.float32).reshape(shape))
        self.right.assign(np.ascontiguousarray(right, np.float32).reshape(shape))
        # .numpy() of a CPU array aliases its memory: copy, or the next call overwrites it.
        return self.disparity_device(self.left, self.right).numpy().copy()


def ad_levels(box, unit: float) -> np.ndarray:
    """ad_census' q levels of box sums (float32, any shape), as the kernels' ad_level:
    floor(box / unit) (a correctly rounded float32 division, truncated), clamped to
    0..AD_LEVEL_MAX (0 for NaN); uint8."""
    t = np.asarray(box, np.float32) / np.float32(unit)
    with np.errstate(invalid="ignore"):
        keep = t >= 0
    return np.where(keep, np.minimum(np.where(keep, t, 0), np.float32(AD_LEVEL_MAX)), 0).astype(np.uint8)


def ad_words(q) -> np.ndarray:
    """The kernels' q words (_ad_q_words) of q levels (N, H, W): byte i of the word at u is
    q(u - i), 0 where u - i < 0; uint32."""
    q = np.asarray(q, np.uint32)
    w = q.copy()
    for i in range(1, 4):
        w[..., i:] |= q[..., :-i] << np.uint32(8 * i)
    return w


def sgm_reference(left, right, params: SgmParams | None = None) -> dict:
    """Numpy reference of every stage above, same integer arithmetic: census (N, H, W)
    uint32 of both eyes, cost (N, H*W, D) uint8 (params.cost: the census' Hamming
    distance, plus the AD term of the quantised box sums for ad_census, whose q levels,
    (N, H, W) uint8, are "q_left" and "q_right"), paths (N, 8, H*W, D)
    uint8 (slots as in DIRECTIONS), total (N, H*W, D), the right image's WTA ("disp_right", (N, H, W) int)
    and disparities before ("wta") and after ("disp") the LR check, (N, H, W) float32 px
    with -1 invalid."""
    p = params or SgmParams()
    p1, p2 = p.int_penalties()
    nd = p.num_disp
    L = np.asarray(left, np.float32)
    R = np.asarray(right, np.float32)
    n, h, w = L.shape

    def box3(img):
        pad = np.pad(img, ((0, 0), (1, 1), (1, 1)), mode="edge")
        box = np.zeros((n, h, w), np.float32)  # 3x3 sums, float32 adds in _box_at's order
        for dv in range(-1, 2):
            for du in range(-1, 2):
                box = box + pad[:, 1 + dv:1 + dv + h, 1 + du:1 + du + w]
        return pad, box

    def census(img):
        pad, box = box3(img)
        pad_box = np.pad(box, ((0, 0), (4, 4), (4, 4)), mode="edge")
        sig = np.zeros((n, h, w), np.uint32)
        for bit, (du, dv) in enumerate(CENSUS_RAW + CENSUS_BOX):
            src, r, centre = (pad, 1, img) if bit < len(CENSUS_RAW) else (pad_box, 4, box)
            sig |= (src[:, r + dv:r + dv + h, r + du:r + du + w] < centre).astype(np.uint32) << np.uint32(bit)
        return sig

    cl, cr = census(L), census(R)
    cost = np.full((n, h, w, nd), CENSUS_MAX, np.int32)
    for d in range(min(nd, w)):
        x = cl[:, :, d:] ^ cr[:, :, :w - d]
        cost[:, :, d:, d] = np.unpackbits(x.view(np.uint8).reshape(*x.shape, 4), axis=-1).sum(-1)
    ad = p.ad_term()
    out = {}
    if ad is not None:  # + min(|q_L - q_R|, cap) of the quantised box sums; not where u < d
        ql, qr = (ad_levels(box3(img)[1], ad[0]) for img in (L, R))
        out = {"q_left": ql, "q_right": qr}
        ql, qr = ql.astype(np.int32), qr.astype(np.int32)
        for d in range(min(nd, w)):
            cost[:, :, d:, d] += np.minimum(np.abs(ql[:, :, d:] - qr[:, :, :w - d]), ad[1])

    def step(c, prev):
        # prev (..., D) path costs of the predecessors, c (..., D) costs here
        m = prev.min(-1, keepdims=True)
        best = np.minimum(prev, m + p2)
        best[..., 1:] = np.minimum(best[..., 1:], prev[..., :-1] + p1)
        best[..., :-1] = np.minimum(best[..., :-1], prev[..., 1:] + p1)
        return c + best - m

    paths = np.zeros((n, 8, h, w, nd), np.int32)
    for slot, (du, dv) in enumerate(DIRECTIONS):
        Lr = paths[:, slot]
        if dv == 0:  # walk the columns; each column's predecessor is the previous column
            cols = range(w) if du > 0 else range(w - 1, -1, -1)
            prev = None
            for u in cols:
                Lr[:, :, u] = cost[:, :, u] if prev is None else step(cost[:, :, u], prev)
                prev = Lr[:, :, u]
            continue
        rows = range(h) if dv > 0 else range(h - 1, -1, -1)
        prev = None
        for v in rows:  # walk the rows; the predecessor of (u, v) is (u - du, v - dv)
            if prev is None:
                Lr[:, v] = cost[:, v]
            else:
                if du == 0:
                    src, has = prev, np.ones(w, bool)
                else:
                    src = np.roll(prev, du, axis=1)  # src[:, u] = prev[:, u - du]
                    has = np.ones(w, bool)
                    has[0 if du > 0 else w - 1] = False  # predecessor outside: a path starts
                Lr[:, v] = np.where(has[None, :, None], step(cost[:, v], src), cost[:, v])
            prev = Lr[:, v]
    assert paths.max() <= 255
    total = paths.sum(1)
    bd = total.argmin(-1)
    bc = np.take_along_axis(total, bd[..., None], -1)[..., 0]
    ok = np.ones((n, h, w), bool)
    if p.uniqueness > 0:
        far = np.abs(np.arange(nd) - bd[..., None]) > 1
        ok = ~(far & (total.astype(np.float32) * np.float32(1.0 - p.uniqueness) < bc[..., None])).any(-1)
    u = np.arange(w)[None, None, :]
    wta = np.where(ok & (bd < u + 1), bd, -1).astype(np.float32)
    inner = (bd > 0) & (bd < nd - 1) & (wta >= 0)
    a = np.take_along_axis(total, np.clip(bd - 1, 0, nd - 1)[..., None], -1)[..., 0]
    b = np.take_along_axis(total, np.clip(bd + 1, 0, nd - 1)[..., None], -1)[..., 0]
    den = a - 2 * bc + b
    sub = inner & (den > 0)
    wta[sub] = (bd[sub] + np.float32(0.5) * (a[sub] - b[sub]).astype(np.float32) / den[sub].astype(np.float32))
    # Right-image WTA: right pixel q matches left q + k; first minimum over valid k.
    tr = np.full((n, h, w, nd), np.iinfo(np.int32).max, np.int64)
    for k in range(min(nd, w)):
        tr[:, :, :w - k, k] = total[:, :, k:, k]
    disp_r = tr.argmin(-1)
    # OpenCV's rule: valid if the right disparity at u - floor(d) or at u - ceil(d) agrees.
    valid = np.zeros((n, h, w), bool)
    for q in (u - np.floor(wta).astype(np.int64), u - np.ceil(wta).astype(np.int64)):
        dr = np.take_along_axis(disp_r, np.clip(q, 0, w - 1), -1)
        valid |= (wta >= 0) & (q >= 0) & (np.abs(dr - wta) <= p.lr_max_diff)
    disp = np.where(valid, wta, np.float32(INVALID)).astype(np.float32)
    return {"census_left": cl, "census_right": cr, "cost": cost.reshape(n, h * w, nd).astype(np.uint8),
            "paths": paths.reshape(n, 8, h * w, nd).astype(np.uint8), "total": total.reshape(n, h * w, nd),
            "wta": wta, "disp_right": disp_r, "disp": disp, **out}


@wp.func
def _median_valid(disp: wp.array(dtype=float), base: int, u: int, v: int, width: int, height: int) -> float:
    # 3x3 median over the valid disparities of the window (needs 5 of 9; else the pixel
    # keeps its own value); invalid pixels stay invalid. The nine values in registers, the
    # missing ones padded with -inf and +inf so that the network's median of nine is the
    # valid median, or the lower and then the upper middle of an even count (valid_keys).
    ul = wp.max(u - 1, 0)
    ur = wp.min(u + 1, width - 1)
    t = base + wp.max(v - 1, 0) * width
    m = base + v * width
    b = base + wp.min(v + 1, height - 1) * width
    it = v > 0
    ib = v + 1 < height
    il = u > 0
    ir = u + 1 < width
    d = disp[m + u]
    pad = -wp.inf
    n = int(0)
    a0, b0, pad, n = valid_keys(disp[t + ul], it and il, 0, pad, n)
    a1, b1, pad, n = valid_keys(disp[t + u], it, 1, pad, n)
    a2, b2, pad, n = valid_keys(disp[t + ur], it and ir, 2, pad, n)
    a3, b3, pad, n = valid_keys(disp[m + ul], il, 3, pad, n)
    a4, b4, pad, n = valid_keys(d, True, 4, pad, n)
    a5, b5, pad, n = valid_keys(disp[m + ur], ir, 5, pad, n)
    a6, b6, pad, n = valid_keys(disp[b + ul], ib and il, 6, pad, n)
    a7, b7, pad, n = valid_keys(disp[b + u], ib, 7, pad, n)
    a8, b8, pad, n = valid_keys(disp[b + ur], ib and ir, 8, pad, n)
    if d >= 0.0 and n >= 5:
        d = unkey(disp, base, u, v, width, height, median9(a0, a1, a2, a3, a4, a5, a6, a7, a8))
        if n % 2 == 0:
            d = 0.5 * (d + unkey(disp, base, u, v, width, height, median9(b0, b1, b2, b3, b4, b5, b6, b7, b8)))
    return d


@wp.kernel
def _median(disp: wp.array(dtype=float), width: int, height: int, out: wp.array(dtype=float)):
    c, pix = wp.tid()
    v = pix // width
    base = c * width * height
    out[base + pix] = _median_valid(disp, base, pix - v * width, v, width, height)


@wp.kernel
def _to_depth(disp: wp.array(dtype=float), width: int, height: int, fb: float, zmin: float, zmax: float,
              depth_out: wp.array(dtype=float)):
    # The 3x3 median (_median_valid), then z = f b / (d + 1e-6), clipped to [zmin, zmax]
    # (else 0).
    c, pix = wp.tid()
    v = pix // width
    base = c * width * height
    d = _median_valid(disp, base, pix - v * width, v, width, height)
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


def median_disparity(disp, *, device: str = "cpu"):
    """The 3x3 median of spec 3.5.2 step 4 on disparities (N, H, W) px (< 0 invalid):
    each valid pixel takes the median of the valid ones of its window where at least 5 of
    the 9 are; invalid pixels stay invalid. ``disparity_to_depth`` applies the same median
    (same code) before its depth conversion. numpy or Warp in, the same kind out."""
    src, shape = images(disp, "median_disparity: disp", device)
    n, h, w = shape
    out = wp.empty_like(src)
    wp.launch(_median, dim=(n, h * w), inputs=[src, w, h], outputs=[out], device=device)
    return result(out, shape, is_device(disp))


def disparity_to_depth(disp, fx: float, baseline: float, *, min_range: float = 0.3, max_range: float = 10.0,
                       out_size: int | None = 64, device: str = "cpu"):
    """Spec 3.5.2 steps 4-6: 3x3 median, z = f b / (d + eps), clip, bilinear downsample.

    disp (N, H, W) px (< 0 invalid), numpy or Warp (the result follows it,
    rapid_kernels.arrays). Returns depth (N, out, out) m (or (N, H, W) when out_size is
    None); invalid pixels read 0."""
    src, shape = images(disp, "disparity_to_depth: disp", device)
    n, h, w = shape
    z = wp.empty_like(src)
    wp.launch(_to_depth, dim=(n, h * w), inputs=[src, w, h, float(fx * baseline), float(min_range), float(max_range)],
              outputs=[z], device=device)
    if out_size is None:
        return result(z, shape, is_device(disp))
    return downsample_depth(result(z, shape, True), out_size, device=device, host=not is_device(disp))


def downsample_depth(depth, out_size: int = 64, *, device: str = "cpu", host: bool | None = None):
    """Hole-aware bilinear downsample of depth (N, H, W) m to (N, out, out); numpy or
    Warp in, the same kind out unless ``host`` says (True: numpy)."""
    src, (n, h, w) = images(depth, "downsample_depth: depth", device)
    out = wp.empty(n * out_size * out_size, dtype=float, device=device)
    wp.launch(_downsample, dim=(n, out_size * out_size), inputs=[src, w, h, out_size, out_size], outputs=[out],
              device=device)
    on_device = is_device(depth) if host is None else not host
    return result(out, (n, out_size, out_size), on_device)
