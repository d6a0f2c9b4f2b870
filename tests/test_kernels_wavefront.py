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
            shifts[2] = 0  # only one map of three rolls (the subset path, not the all-maps pass)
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
    wf = WavefrontEsdf((8, 8, 8), 0.1, 0.3, device=device)
    with pytest.raises(ValueError, match="expected 512"):
        wf.update(wp.zeros(100, dtype=wp.uint8, device=device))


@pytest.mark.parametrize("rows", [0, 1])
def test_update_with_occupancy_equals_the_three_step_path(device, rows):
    """The fused roll (occupancy roll + frame + keys' roll in one pass) against
    shift_maps, integrate and update(shifts=...): the same log-odds, observed flags,
    states, keys and ESDF, bit for bit, over rolls of every map, some maps and none."""
    from scipy.spatial.transform import Rotation

    from rapid_kernels.localmap import shift_maps
    from rapid_kernels.occupancy import Intrinsics, OccupancyMaps

    rng = np.random.default_rng(11)
    shape, B, res, trunc = (40, 36, 16), 3, 0.2, 1.0
    intr = Intrinsics(20.0, 20.0, 12.0, 9.0, 24, 18)
    quat = np.tile(Rotation.from_matrix(np.array([[0, 0, 1.0], [-1, 0, 0], [0, -1, 0]])).as_quat(), (B, 1))
    maps = [OccupancyMaps(shape, res, batch=B, device=device) for _ in range(2)]
    wfs = [WavefrontEsdf(shape, res, trunc, batch=B, device=device, rows=rows) for _ in range(2)]
    spare = (wp.empty_like(maps[0].logodds), wp.empty_like(maps[0].observed))
    states = [wp.empty(maps[0].size, dtype=wp.uint8, device=device) for _ in range(2)]
    origin = np.array([[-1.0, -3.6, -1.6]] * B) + np.arange(B)[:, None] * [8.0, 0, 0]
    pos = origin + [1.0, 3.6, 1.6]
    for m in maps:
        m.set_origins(origin)
    for step in range(5):
        depth = rng.uniform(0.8, 6.0, (B, intr.height, intr.width)).astype(np.float32)
        depth[rng.random(depth.shape) < 0.1] = 0.0  # no return: free carving to max range
        shifts = rng.integers(-3, 4, (B, 3)) if step else np.zeros((B, 3), np.int64)
        if step == 2:
            shifts[1:] = 0  # one map rolls
        if step == 3:
            shifts[:] = 0  # none (the path the fleet keeps for updates without a roll)
        origin = origin + shifts * res
        pos = pos + rng.normal(0, 0.3, (B, 3))
        # Reference: three steps.
        m = maps[1]
        if shifts.any():
            lo, ob = shift_maps(m.logodds, m.observed, shifts, shape, B, device=device)
            m.logodds, m.observed = lo, ob
        m.set_origins(origin)
        m.integrate(depth, pos, quat, intr, state_out=states[1])
        wfs[1].update(states[1], shifts=shifts)
        # Fused.
        m = maps[0]
        m.set_origins(origin)
        if step == 0 or not shifts.any():
            m.integrate(depth, pos, quat, intr, state_out=states[0])
            wfs[0].update(states[0], shifts=shifts)
        else:
            m.cast(depth, pos, quat, intr)
            wfs[0].update_with_occupancy(m, shifts, spare, states[0])
            old = (m.logodds, m.observed)
            m.logodds, m.observed = spare
            spare = old
        for a, b in ((maps[0].logodds, maps[1].logodds), (maps[0].observed, maps[1].observed),
                     (states[0], states[1]), (wfs[0].keys, wfs[1].keys), (wfs[0].esdf, wfs[1].esdf)):
            np.testing.assert_array_equal(a.numpy(), b.numpy())
        assert not maps[0].flags.numpy().any()  # every flag applied and cleared
    occ = states[1].numpy().reshape((B,) + shape)
    _assert_close(wfs[0], occ, res, trunc, False)


def test_update_with_occupancy_rejects_mismatched_maps(device):
    from rapid_kernels.occupancy import OccupancyMaps

    wf = WavefrontEsdf((8, 8, 8), 0.1, 0.3, batch=2, device=device)
    st = wp.zeros(2 * 512, dtype=wp.uint8, device=device)
    occ = OccupancyMaps((8, 8, 8), 0.1, batch=2, device=device)
    out = (wp.empty_like(occ.logodds), wp.empty_like(occ.observed))
    with pytest.raises(RuntimeError, match="initialise"):
        wf.update_with_occupancy(occ, np.zeros((2, 3)), out, st)
    wf.update(st)
    with pytest.raises(ValueError, match="occupancy maps 1 x"):
        wf.update_with_occupancy(OccupancyMaps((8, 8, 8), 0.1, batch=1, device=device), np.zeros((2, 3)), out, st)
