"""The wavefront ESDF: from scratch, after random edits and after rolls, against scipy."""

import numpy as np
import pytest
import warp as wp

from rapid_kernels.esdf import OCCUPIED, UNKNOWN, esdf_reference
from rapid_kernels.wavefront import WavefrontEsdf


def _reference(occ, res, trunc, unknown_occupied):
    return np.stack([np.clip(esdf_reference(o, res, unknown_occupied=unknown_occupied), -trunc, trunc) for o in occ])


# The wavefront must equal the exact transform, not approximate it. Tolerance, metres:
# both sides are res * sqrt(d2) for an integer d2 <= (T / res)^2 in float32 (ours the
# sqrt of the key's d2, scipy's a float64 sqrt cast), so the exact answer differs by
# float32 rounding only, a few ulp of at most T (< 1e-6 m). A wrong or missed site moves
# the value by at least res * (sqrt(d2 + 1) - sqrt(d2)) >= res / (2 sqrt(R^2 + 1)) (the
# tests' T / res are whole numbers R): 0.01 m at 0.2 m and R = 10, 0.0016 m at the
# smallest case here (0.1 m, R = 30); 1e-5 m is over 100x below any miss and 10x above
# the rounding.
ATOL = 1e-5


def _assert_exact(wf, occ, res, trunc, unknown_occupied):
    """The wavefront field equals the clamped exact transform (scipy) at every voxel."""
    want = _reference(occ, res, trunc, unknown_occupied)
    got = wf.esdf.numpy().reshape(want.shape)
    err = np.abs(got - want)
    bad = np.argwhere(err > ATOL)
    assert bad.size == 0, (f"{len(bad)} of {err.size} voxels off (max {err.max():.3g} m), first at (b, i, j, k) = "
                           f"{tuple(bad[0])}: got {got[tuple(bad[0])]}, want {want[tuple(bad[0])]}")


def _state(occ, device):
    return wp.array(np.ascontiguousarray(occ).reshape(-1), dtype=wp.uint8, device=device)


@pytest.mark.parametrize("unknown_occupied", [False, True])
@pytest.mark.parametrize("shape,density", [((24, 20, 12), 0.03), ((9, 31, 5), 0.2), ((16, 16, 16), 0.001)])
def test_wavefront_from_scratch_matches_scipy(device, shape, density, unknown_occupied):
    rng = np.random.default_rng(hash((shape, density)) % 2**32)
    occ = (rng.random((2,) + shape) < density).astype(np.uint8)
    occ[rng.random((2,) + shape) < 0.1] = UNKNOWN
    res, trunc = 0.2, 1.2
    wf = WavefrontEsdf(shape, res, trunc, batch=2, device=device, unknown_occupied=unknown_occupied)
    wf.update(_state(occ, device))
    _assert_exact(wf, occ, res, trunc, unknown_occupied)


@pytest.mark.parametrize("case", ["free", "occupied", "single"])
def test_wavefront_special_grids(device, case):
    shape, res, trunc = (11, 7, 9), 0.1, 0.5
    occ = np.zeros((1,) + shape, np.uint8)
    if case == "occupied":
        occ[:] = OCCUPIED
    elif case == "single":
        occ[0, 5, 3, 4] = OCCUPIED
    wf = WavefrontEsdf(shape, res, trunc, device=device)
    wf.update(_state(occ, device))
    got = wf.esdf.numpy().reshape(occ.shape)
    if case == "free":
        assert np.all(got == trunc)
    elif case == "occupied":
        assert np.all(got == -trunc)
    else:
        np.testing.assert_allclose(got, _reference(occ, res, trunc, False), atol=1e-6)


@pytest.mark.parametrize("unknown_occupied", [False, True])
@pytest.mark.parametrize("shape,trunc", [((40, 36, 16), 1.0), ((60, 60, 30), 2.0)], ids=["R5", "R10"])
def test_wavefront_incremental_edits_equal_full_recompute(device, shape, trunc, unknown_occupied):
    """R10: the production local map's T = 2 m at 0.2 m (R = 10 voxels)."""
    rng = np.random.default_rng(5)
    B, res = 2, 0.2
    occ = (rng.random((B,) + shape) < 0.03).astype(np.uint8)
    occ[rng.random((B,) + shape) < 0.05] = UNKNOWN
    wf = WavefrontEsdf(shape, res, trunc, batch=B, device=device, unknown_occupied=unknown_occupied)
    assert wf.R == round(trunc / res)
    wf.update(_state(occ, device))
    _assert_exact(wf, occ, res, trunc, unknown_occupied)
    for step in range(6):
        # Blobs added, cleared or made unknown in one map; the other map is untouched.
        b = step % B
        c = rng.integers(0, np.array(shape))
        sl = tuple(slice(max(0, c[d] - 2), c[d] + 3) for d in range(3))
        occ[(b,) + sl] = [0, OCCUPIED, UNKNOWN][step % 3]
        touched = wf.update(_state(occ, device))
        assert 0 < touched < B * np.prod(shape)
        assert wf.last_rounds <= wf.R + 4
        _assert_exact(wf, occ, res, trunc, unknown_occupied)
    for _ in range(2):
        # Scattered flips (0.5 % of the voxels, any code) in both maps: sites appear and
        # vanish everywhere at once, the change box is the whole map.
        flip = rng.random(occ.shape) < 0.005
        occ[flip] = rng.integers(0, 3, int(flip.sum()))
        wf.update(_state(occ, device))
        _assert_exact(wf, occ, res, trunc, unknown_occupied)
    assert wf.update(_state(occ, device)) == 0  # nothing changed: nothing rewritten


@pytest.mark.parametrize("shape,res,trunc", [((40, 40, 24), 0.1, 2.0), ((32, 32, 32), 0.1, 3.0)], ids=["R20", "R30"])
def test_wavefront_sparse_sites_long_range(device, shape, res, trunc):
    """A few (2-6) obstacle voxels per map with a long truncation (R = 20, 30 voxels): the
    waves travel far from few sites; then about half the sites vanish and new ones appear,
    and the update must follow exactly."""
    rng = np.random.default_rng(11)
    B = 8
    occ = np.zeros((B,) + shape, np.uint8)

    def scatter(m):
        for b in range(B):
            occ[b][tuple(rng.integers(0, np.array(shape), (m[b], 3)).T)] = OCCUPIED

    scatter(rng.integers(2, 7, B))
    wf = WavefrontEsdf(shape, res, trunc, batch=B, device=device)
    assert wf.R == round(trunc / res)
    wf.update(_state(occ, device))
    _assert_exact(wf, occ, res, trunc, False)
    for _ in range(2):
        gone = (occ == OCCUPIED) & (rng.random(occ.shape) < 0.5)
        occ[gone] = 0
        scatter(rng.integers(1, 4, B))
        wf.update(_state(occ, device))
        _assert_exact(wf, occ, res, trunc, False)


def _numpy_shift(occ, shifts):
    """new[i] = old[i + s], UNKNOWN shifted in (the reference of shift_maps)."""
    out = np.full_like(occ, UNKNOWN)
    for b, s in enumerate(shifts):
        src = tuple(slice(max(0, s[d]), min(occ.shape[d + 1], occ.shape[d + 1] + s[d])) for d in range(3))
        dst = tuple(slice(max(0, -s[d]), min(occ.shape[d + 1], occ.shape[d + 1] - s[d])) for d in range(3))
        out[(b,) + dst] = occ[(b,) + src]
    return out


@pytest.mark.parametrize("rows", [0, 1])
@pytest.mark.parametrize("unknown_occupied", [False, True])
def test_wavefront_follows_rolls(device, unknown_occupied, rows):
    """rows: a thread per z row (the CPU's code path) or per voxel (CUDA's), both everywhere."""
    rng = np.random.default_rng(6)
    shape, B, res, trunc = (30, 26, 14), 3, 0.2, 1.0
    occ = (rng.random((B,) + shape) < 0.02).astype(np.uint8)
    occ[rng.random((B,) + shape) < 0.2] = UNKNOWN
    wf = WavefrontEsdf(shape, res, trunc, batch=B, device=device, unknown_occupied=unknown_occupied, rows=rows)
    wf.update(_state(occ, device))
    for step in range(5):
        shifts = rng.integers(-3, 4, (B, 3))
        shifts[0] = 0  # one map stands still
        if step % 2:
            shifts[2] = 0  # only one map of three rolls
        occ = _numpy_shift(occ, shifts)
        c = rng.integers(0, np.array(shape))
        sl = tuple(slice(max(0, c[d] - 3), c[d] + 4) for d in range(3))
        b = step % B
        occ[(b,) + sl] = rng.integers(0, 3, occ[(b,) + sl].shape)
        wf.update(_state(occ, device), shifts=shifts)
        _assert_exact(wf, occ, res, trunc, unknown_occupied)


def test_wavefront_rejects_bad_input(device):
    with pytest.raises(ValueError, match="truncation"):
        WavefrontEsdf((8, 8, 8), 0.1, 4.0, device=device)
    with pytest.raises(ValueError, match="truncation"):
        WavefrontEsdf((8, 8, 8), 0.1, 0.0, device=device)
    with pytest.raises(ValueError, match=r"int32 indexing allows \(\(2\^31 - 1\) / 2\); reduce batch"):
        WavefrontEsdf((100, 100, 30), 0.2, 2.0, batch=4096, device=device)  # 2 x 1.2 G key entries
    wf = WavefrontEsdf((8, 8, 8), 0.1, 0.3, device=device)
    with pytest.raises(ValueError, match="expected 512"):
        wf.update(wp.zeros(100, dtype=wp.uint8, device=device))


@pytest.mark.parametrize("rows", [0, 1])
def test_wavefront_ring_follows_long_rolls(device, rows):
    """Rolls past the truncation and past the map (every voxel enters), the ring offsets
    wrapping several times: still the scipy field of the rolled state."""
    rng = np.random.default_rng(9)
    shape, B, res, trunc = (22, 18, 12), 4, 0.2, 0.8
    occ = (rng.random((B,) + shape) < 0.04).astype(np.uint8)
    wf = WavefrontEsdf(shape, res, trunc, batch=B, device=device, rows=rows)
    wf.update(_state(occ, device))
    plan = [[[7, 0, 0], [0, -9, 0], [0, 0, 5], [22, 18, 12]],
            [[-5, 6, -4], [11, 11, 11], [0, 0, 0], [-22, 3, 1]],
            [[13, -17, 9], [-3, 0, 0], [1, 1, -11], [0, 0, 0]]]
    for shifts in plan:
        shifts = np.array(shifts)
        occ = _numpy_shift(occ, shifts)
        occ[rng.random(occ.shape) < 0.01] = OCCUPIED
        wf.update(_state(occ, device), shifts=shifts)
        _assert_exact(wf, occ, res, trunc, False)
    assert (wf.ring_offsets != 0).any()


# 15^3 voxels of the forest (seed 1) global map at 0.2 m, cropped around an occupied voxel
# (the centre) whose nearest free voxel lies at d2 = 49 (offset (3, -2, -6)): packbits of
# the 0/1 codes, zlib, base64.
_FOREST_CROP = (
    "eNpdkDFyQjEMRM24MJ2PoItk0NH0Mykoc4Qchd+l5AiQoaCMMyliBsWL5fiDJ9vJT16tREUUF3zjjD1eQYWVs8ziqiJ4pG+1ZJXUaKjNnf7gE4dGpdGN"
    "x3srAVw73fW//NytpOC38oFm/miDrBQ0Lc5UKInFsPIuo5Y5Kj9idNncc42xVdtopDb3Wq1OeCmh7TuErKms+QszPEIhHRbc3RdkJ6sSlP7mLschpUyz"
    "3e1ppUGj3TFXqxO2CBqSn1xX9jlmSlytMMGp+6fkj+EYJ3Lr5eUG7rgp9Q==")


@pytest.mark.xfail(strict=True, reason="known miss (a real scene): the centre voxel reads d2 = 50, not 49. None of "
                   "its 26 neighbours keeps the d2 = 49 site: each that has it among equidistant nearest sites keeps "
                   "another by the key's tie-break; the same propagation run as synchronous (Jacobi) rounds gets 49 "
                   "from a neighbour's transient key, so the result depends on the order of offers")
def test_wavefront_forest_crop_tie_break_miss():
    """The wavefront's one miss in the forest 250x250x50 global map (T = 2 m; 26 of 25 M
    voxels in jungle 500x500x100, 1 of 4.8 M in the local-fleet bench's 16 maps, none in
    office or maze), as a 15^3 crop. Strict: when
    the wavefront is made exact here this must become a plain test. CPU only: its thread
    order is fixed, a GPU's is not, and the miss depends on it."""
    import base64
    import zlib

    bits = np.frombuffer(zlib.decompress(base64.b64decode(_FOREST_CROP)), np.uint8)
    occ = np.unpackbits(bits)[:15**3].reshape(1, 15, 15, 15)
    assert occ[0, 7, 7, 7] == OCCUPIED
    wf = WavefrontEsdf((15, 15, 15), 0.2, 2.0, device="cpu")
    wf.update(_state(occ, "cpu"))
    _assert_exact(wf, occ, 0.2, 2.0, False)
