"""The wavefront ESDF: from scratch, after random edits and after rolls, against scipy."""

import numpy as np
import pytest
import warp as wp

from rapid_kernels.esdf import OCCUPIED, UNKNOWN, esdf_reference
from rapid_kernels.wavefront import WavefrontEsdf


def _reference(occ, res, trunc, unknown_occupied):
    return np.stack([np.clip(esdf_reference(o, res, unknown_occupied=unknown_occupied), -trunc, trunc) for o in occ])


def _assert_close(wf, occ, res, trunc, unknown_occupied):
    """Nearest-site propagation may miss the exact site in rare configurations (see the
    module doc): allow at most 1 in 10^4 voxels off, and those by under a tenth of a voxel."""
    want = _reference(occ, res, trunc, unknown_occupied)
    err = np.abs(wf.esdf.numpy().reshape(want.shape) - want)
    assert (err > 1e-5).mean() <= 1e-4, f"{(err > 1e-5).sum()} voxels differ"
    assert err.max() <= 0.1 * res, f"max error {err.max()} m"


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
    _assert_close(wf, occ, res, trunc, unknown_occupied)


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
def test_wavefront_incremental_edits_equal_full_recompute(device, unknown_occupied):
    rng = np.random.default_rng(5)
    shape, B, res, trunc = (40, 36, 16), 2, 0.2, 1.0
    occ = (rng.random((B,) + shape) < 0.03).astype(np.uint8)
    occ[rng.random((B,) + shape) < 0.05] = UNKNOWN
    wf = WavefrontEsdf(shape, res, trunc, batch=B, device=device, unknown_occupied=unknown_occupied)
    wf.update(_state(occ, device))
    for step in range(6):
        # Blobs added, cleared or made unknown in one map; the other map is untouched.
        b = step % B
        c = rng.integers(0, np.array(shape))
        sl = tuple(slice(max(0, c[d] - 2), c[d] + 3) for d in range(3))
        occ[(b,) + sl] = [0, OCCUPIED, UNKNOWN][step % 3]
        touched = wf.update(_state(occ, device))
        assert 0 < touched < B * np.prod(shape)
        assert wf.last_rounds <= wf.R + 4
        _assert_close(wf, occ, res, trunc, unknown_occupied)
    assert wf.update(_state(occ, device)) == 0  # nothing changed: nothing rewritten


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
        _assert_close(wf, occ, res, trunc, unknown_occupied)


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
        _assert_close(wf, occ, res, trunc, False)
    assert (wf.ring_offsets != 0).any()
