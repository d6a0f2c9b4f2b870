"""Exact ESDF kernel against scipy's distance_transform_edt, on every device."""

import numpy as np
import pytest
import warp as wp

from rapid_kernels.esdf import OCCUPIED, UNKNOWN, ExactEsdf, check_grid_size, esdf_reference

# "scan+sweep": the scan method with its first pass as two sweeps per line; "scan+window":
# the y and x passes of truncated fields as window passes (float g, unrolled);
# "scan+zwindow": the z pass of truncated fields windowed too (3 voxels a thread: lines of
# 5 and 6 end mid-window), g compact (int8 / int16); "scan+mask": the z pass from bit
# masks of each thread's window (up to 64 voxels); "scan+loop": the window passes
# with a run-time reach on float g ("scan" and "scan+sweep" with the scan passes: window=0)
# "scan+mask" takes the packed 16-bit pairs of all-free threads (qb 4, compact g), "scan+float"
# the same passes on floats (window_packed=False)
METHODS = ["envelope", "scan", "scan+sweep", "scan+window", "scan+zwindow", "scan+mask", "scan+loop", "scan+float"]


def _esdf(shape, res, batch, device, method):
    m, _, first = method.partition("+")
    if first == "mask":  # 3 voxels a thread (lines of 5 and 6 end mid-window)
        return ExactEsdf(shape, res, batch=batch, device=device, method=m, first_axis="mask", window=32,
                         window_qb_z=3)
    if first == "float":
        return ExactEsdf(shape, res, batch=batch, device=device, method=m, window_packed=False)
    if first == "loop":
        return ExactEsdf(shape, res, batch=batch, device=device, method=m, first_axis="window", window=32,
                         passes="loop")
    if first == "window":
        return ExactEsdf(shape, res, batch=batch, device=device, method=m, first_axis="scan", window=32)
    if first == "zwindow":
        return ExactEsdf(shape, res, batch=batch, device=device, method=m, first_axis="window", window=32,
                         window_qb=3, window_qb_z=3)
    return ExactEsdf(shape, res, batch=batch, device=device, method=m, first_axis=first or "scan", window=0)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("shape", [(7, 9, 5), (40, 33, 21), (64, 3, 2), (1, 1, 6), (2, 50, 1)])
@pytest.mark.parametrize("p", [0.01, 0.2, 0.7])
def test_exact_esdf_equals_scipy(device, shape, p, method):
    rng = np.random.default_rng(hash((shape, p)) % 2**32)
    B = 3
    occ = (rng.random((B,) + shape) < p).astype(np.uint8)
    occ[0] = np.where(rng.random(shape) < 0.3, UNKNOWN, occ[0])
    occ[1].flat[rng.integers(occ[1].size)] = OCCUPIED  # at least one obstacle
    occ[2].flat[rng.integers(occ[2].size)] = 0  # at least one free voxel
    e = _esdf(shape, 0.15, B, device, method)
    for unknown_occupied in (False, True):
        got = e.compute(occ, unknown_occupied=unknown_occupied).numpy()
        for b in range(B):
            o = (occ[b] == OCCUPIED) | ((occ[b] == UNKNOWN) & unknown_occupied)
            if o.all() or (~o).all():
                continue  # scipy's result is not defined there: see the dedicated test
            ref = esdf_reference(occ[b], 0.15, unknown_occupied=unknown_occupied)
            np.testing.assert_allclose(got[b], ref, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("p", [0.01, 0.1, 0.6])
def test_truncated_scan_equals_clamped_reference(device, method, p):
    """Truncated fields (the scan's z pass then looks no farther than sqrt(cap) voxels,
    here 4 of 12 and 6 of 30), with unknown space either way."""
    rng = np.random.default_rng(8)
    for shape, trunc in (((30, 25, 12), 0.6), ((9, 7, 30), 1.0)):
        occ = (rng.random((2,) + shape) < p).astype(np.uint8)
        occ[1] = np.where(rng.random(shape) < 0.2, UNKNOWN, occ[1])
        e = _esdf(shape, 0.2, 2, device, method)
        for uo in (False, True):
            got = e.compute(occ, truncation=trunc, far=trunc, unknown_occupied=uo).numpy()
            for b in range(2):
                want = np.clip(esdf_reference(occ[b], 0.2, unknown_occupied=uo), -trunc, trunc)
                np.testing.assert_allclose(got[b], want, atol=1e-6)


@pytest.mark.parametrize("method", ["scan+zwindow", "scan+mask"])
def test_compact_storage_int16(device, method):
    """T = 3 m at 0.2 m: cap 226 needs int16 g (lines of 32 and 37 voxels, whole lines of
    one kind and lines half and half)."""
    from rapid_kernels.esdf import cap_reach, compact_store

    assert compact_store(cap_reach(3.0, 0.2, 1)[0]) == "i16" and compact_store(cap_reach(2.0, 0.2, 1)[0]) == "i8"
    rng = np.random.default_rng(12)
    for shape in ((24, 20, 32), (10, 9, 37)):
        occ = (rng.random((2,) + shape) < 0.02).astype(np.uint8)
        occ[1, :, :, :16] = OCCUPIED  # whole lines of one kind and lines half and half
        e = _esdf(shape, 0.2, 2, device, method)
        # (T = 6.2 m: reach 32, so the mask's window of 3 + 64 voxels is too wide: the
        # windowed z pass takes it)
        for trunc in (3.0, 6.2):
            got = e.compute(occ, truncation=trunc, far=trunc).numpy()
            assert list(e._gbuf) == ["i16"]
            for b in range(2):
                want = np.clip(esdf_reference(occ[b], 0.2), -trunc, trunc)
                np.testing.assert_allclose(got[b], want, atol=1e-6)


def test_addmin16x2_is_a_lane_wise_min_of_sums(device):
    """The packed pairs' helper against numpy: two 16-bit lanes, every lane and every
    lane's sum in 0 .. 32767 (the window pass's precondition)."""
    from rapid_kernels.raw import addmin16x2

    @wp.kernel
    def k(a: wp.array(dtype=int), b: wp.array(dtype=int), c: wp.array(dtype=int), out: wp.array(dtype=int)):
        i = wp.tid()
        out[i] = addmin16x2(a[i], b[i], c[i])

    rng = np.random.default_rng(3)
    n = 4096
    lanes = [rng.integers(0, 16384, (n, 2)) for _ in range(2)] + [rng.integers(0, 32768, (n, 2))]
    lanes[0][:8] = [[0, 0], [16383, 16383], [0, 16383], [16383, 0], [1, 2], [3, 4], [5, 6], [7, 8]]
    pack = [(x[:, 0] | (x[:, 1] << 16)).astype(np.int32) for x in lanes]
    out = wp.zeros(n, dtype=int, device=device)
    wp.launch(k, dim=n, inputs=[wp.array(v, dtype=int, device=device) for v in pack], outputs=[out], device=device)
    got = out.numpy().astype(np.int64)
    want = np.minimum(lanes[0] + lanes[1], lanes[2])
    np.testing.assert_array_equal(np.stack([got & 0xFFFF, (got >> 16) & 0xFFFF], axis=1), want)


@pytest.mark.parametrize("qb", [2, 3, 6, 8])
def test_packed_pairs_at_other_thread_widths(device, qb):
    """The window passes' packed 16-bit pairs at 2, 6 and 8 voxels a thread (3: odd, the
    float path) equal the float passes and scipy, int8 g (T = 2 m at 0.2 m) and int16 g
    (T = 3 m)."""
    rng = np.random.default_rng(qb)
    shape = (37, 34, 30)
    occ = (rng.random((2,) + shape) < 0.01).astype(np.uint8)
    occ[1, :, :, :2] = OCCUPIED
    occ[1, 10:14, 3:9, :] = OCCUPIED
    for trunc in (2.0, 3.0):
        got = [ExactEsdf(shape, 0.2, batch=2, device=device, window_qb=qb, window_packed=pk)
               .compute(occ, truncation=trunc, far=trunc).numpy() for pk in (True, False)]
        np.testing.assert_array_equal(got[0], got[1])
        for b in range(2):
            want = np.clip(esdf_reference(occ[b], 0.2), -trunc, trunc)
            np.testing.assert_allclose(got[0][b], want, atol=1e-6)


def test_cap_and_reach_of_truncated_fields():
    """The passes clamp squared distances at the least integer above (T / res)^2 and look
    no farther than floor(sqrt(cap)) voxels: every clamped value must still read T after
    the final clamp (res * sqrt(cap) > T in float32), every smaller integer stays exact,
    and a site beyond reach is beyond cap."""
    from rapid_kernels.esdf import cap_reach

    assert cap_reach(2.0, 0.2, 1) == (101.0, 10)
    assert cap_reach(3.0, 0.2, 1) == (226.0, 15)
    assert cap_reach(2.0, 0.15, 1) == (178.0, 13)
    assert cap_reach(None, 0.2, 77)[1] == 77
    # (T = 37.22 m at 0.265 m: the least integer above (T / res)^2 reads 37.219997 in float32)
    assert np.float32(0.265) * np.sqrt(np.float32(np.floor((37.22 / 0.265) ** 2) + 1)) < np.float32(37.22)
    for t in np.concatenate([np.linspace(0.05, 6.0, 397), np.arange(30.0, 40.0, 0.01)]):
        for res in (0.05, 0.1, 0.15, 0.2, 0.25, 0.265, 0.3):
            cap, reach = cap_reach(float(t), res, 1)
            k2 = (t / res) ** 2
            assert cap == int(cap) and k2 < cap <= k2 + 2.001
            assert np.float32(res) * np.sqrt(np.float32(cap)) >= np.float32(t)
            assert reach * reach <= cap < (reach + 1) ** 2


@pytest.mark.parametrize("method", ["scan+mask", "scan+loop", "scan+float"])
def test_truncated_floors_walls_and_pillars(device, method):
    """Structured scenes at the local maps' reach (T = 2 m at 0.2 m: 10 voxels) against
    scipy: a floor (g constant along y and x), a wall, a pillar, a floating slab, free
    space beyond reach, scattered voxels and unknown space either way; lines of 40 and
    38 voxels (threads at both ends and inside)."""
    shape = (40, 38, 30)
    occ = np.zeros((3,) + shape, np.uint8)
    occ[:, :, :, :3] = OCCUPIED  # floor
    occ[0, 20:22, :, :] = OCCUPIED  # wall
    occ[1, 10:13, 5:8, :] = OCCUPIED  # pillar
    occ[1, 25:35, 20:30, 14:16] = OCCUPIED  # slab
    occ[2, :, :, :3] = 0
    rng = np.random.default_rng(5)
    occ[2][rng.random(shape) < 0.002] = OCCUPIED
    occ[2, :, 30:, :] = UNKNOWN
    e = _esdf(shape, 0.2, 3, device, method)
    for uo in (False, True):
        got = e.compute(occ, truncation=2.0, far=2.0, unknown_occupied=uo).numpy()
        for k in range(3):
            want = np.clip(esdf_reference(occ[k], 0.2, unknown_occupied=uo), -2.0, 2.0)
            np.testing.assert_allclose(got[k], want, atol=1e-6)


@pytest.mark.parametrize("method", METHODS)
def test_single_voxel_all_free_all_occupied(device, method):
    shape = (11, 8, 6)
    occ = np.zeros((3,) + shape, np.uint8)
    occ[0, 5, 3, 2] = OCCUPIED
    occ[2] = OCCUPIED
    e = _esdf(shape, 0.2, 3, device, method)
    got = e.compute(occ).numpy()
    idx = np.indices(shape).transpose(1, 2, 3, 0)
    want = 0.2 * np.linalg.norm(idx - np.array([5, 3, 2]), axis=-1)
    want[5, 3, 2] = -0.2  # the obstacle voxel: one voxel to the nearest free centre
    np.testing.assert_allclose(got[0], want, atol=1e-6)
    np.testing.assert_allclose(got[1], e.far)  # no obstacle anywhere: +far
    np.testing.assert_allclose(got[2], -e.far)  # no free voxel: -far
    trunc = e.compute(occ, truncation=0.5).numpy()
    assert trunc.max() == pytest.approx(0.5) and trunc.min() == pytest.approx(-0.5)
    np.testing.assert_allclose(trunc[0], np.clip(want, -0.5, 0.5), atol=1e-6)


def test_unknown_optimistic_vs_pessimistic(device):
    occ = np.zeros((1, 20, 20, 4), np.uint8)
    occ[0, 10:, :, :] = UNKNOWN
    occ[0, 2, 2, 1] = OCCUPIED
    e = ExactEsdf((20, 20, 4), 0.1, device=device)
    opt = e.compute(occ).numpy()[0]
    pes = e.compute(occ, unknown_occupied=True).numpy()[0]
    # Optimistic: unknown space is free, the only obstacle is the voxel at (2, 2, 1).
    assert opt[9, 2, 1] == pytest.approx(0.7) and opt[15, 2, 1] > 0
    # Pessimistic: unknown space is an obstacle one voxel beyond x = 9.
    assert pes[9, 2, 1] == pytest.approx(0.1) and pes[15, 2, 1] < 0


def test_refuses_grids_that_cannot_fit():
    with pytest.raises(ValueError, match="reduce batch"):
        check_grid_size((100, 100, 30), 1024 * 1024)
    with pytest.raises(ValueError, match="reduce nx"):
        check_grid_size((2**20, 2**10, 4), 1)
    check_grid_size((500, 500, 100), 1)
    # 2.15 G voxels fit int32, but the envelope scratch does not: an x-pass line holds
    # nx + 1 entries, total + ny * nz in all (indices up to total + ny * nz - 1).
    with pytest.raises(ValueError, match=r"envelope scratch 3218079744 entries .* reduce ny \(now 1048576\)"):
        check_grid_size((2, 2**20, 1023), 1)


def test_refuses_grids_past_host_memory(monkeypatch):
    """On the CPU the memory check reads the host's available memory (here patched to
    64 MiB); the message names the size, the memory and the dimension to reduce."""
    import sys

    import rapid_kernels.esdf as esdf_mod
    from rapid_kernels.wavefront import WavefrontEsdf

    free = esdf_mod.free_memory("cpu")
    assert free > 0 if sys.platform.startswith("linux") else free is None or free > 0  # MemAvailable on Linux
    monkeypatch.setattr(esdf_mod, "free_memory", lambda device="cpu": 64 * 2**20)
    msg = r"grid 1024x20x20x10 needs about {} MiB on cpu, more than the 64.0 MiB available on the host; reduce batch " \
          r"\(now 1024\)"
    with pytest.raises(ValueError, match=msg.format("156.2")):  # 4.1 M voxels x 40 bytes
        check_grid_size((20, 20, 10), 1024, device="cpu")
    with pytest.raises(ValueError, match=msg.format("156.2")):
        ExactEsdf((20, 20, 10), 0.2, batch=1024, device="cpu")
    with pytest.raises(ValueError, match=msg.format("160.2")):  # 41 bytes a voxel
        WavefrontEsdf((20, 20, 10), 0.2, 1.0, batch=1024, device="cpu")
    with pytest.raises(ValueError, match=r"needs about 2.8 GiB on cpu, more than the 64.0 MiB .* reduce nx \(now 500\)"):
        check_grid_size((500, 500, 100), 3, device="cpu")
    ExactEsdf((20, 20, 10), 0.2, batch=16, device="cpu")  # 2.4 MiB: fits


def test_both_first_pass_kernels_agree(device):
    # The per-voxel scan (GPU) and the per-line sweeps (CPU, or the GPU's first_axis="sweep")
    # give the same signed field: +d_occ^2 at free voxels, -d_free^2 at occupied ones (each
    # voxel's distance to its own kind is 0), against a numpy reference along each line.
    import warp as wp

    from rapid_kernels.esdf import _NONE, _scan_first_axis, _sweep_first_axis_g
    rng = np.random.default_rng(5)
    occ = rng.integers(0, 3, (6, 7, 13)).astype(np.uint8)
    occ[0, 0] = 1  # a line with no free voxel: -NONE throughout
    flat = wp.array(occ.reshape(-1), dtype=wp.uint8, device=device)
    g = wp.empty(occ.size, dtype=float, device=device)
    wp.launch(_scan_first_axis, dim=(6 * 7, 13), inputs=[flat, 1, 13, 13], outputs=[g], device=device)
    g2 = wp.empty(occ.size, dtype=float, device=device)
    wp.launch(_sweep_first_axis_g, dim=6 * 7, inputs=[flat, 1, 13], outputs=[g2], device=device)
    o = (occ != 0).reshape(-1, 13)  # unknown_occupied = 1
    k = np.arange(13)
    want = np.empty(o.shape, np.float32)
    for line in range(o.shape[0]):
        for q in range(13):
            other = k[o[line] != o[line, q]]
            d2 = float(np.min((other - q) ** 2)) if other.size else float(np.float32(_NONE))
            want[line, q] = -d2 if o[line, q] else d2
    np.testing.assert_array_equal(g.numpy().reshape(o.shape), want)
    np.testing.assert_array_equal(g2.numpy(), g.numpy())


def test_bad_truncation_and_far_are_refused(device):
    e = ExactEsdf((4, 4, 4), 0.1, device=device)
    occ = np.zeros((1, 4, 4, 4), np.uint8)
    with pytest.raises(ValueError, match="truncation"):
        e.compute(occ, truncation=-0.5)
    with pytest.raises(ValueError, match="far"):
        e.compute(occ, truncation=1.0, far=0.3)
    # No site anywhere: both methods read +T under truncation.
    for method in METHODS:
        got = _esdf((4, 4, 4), 0.1, 1, device, method).compute(occ, truncation=0.2).numpy()
        np.testing.assert_allclose(got, 0.2)


def test_scratch_is_sized_per_pass():
    e = ExactEsdf((500, 4, 50), 0.2, method="envelope")
    assert e._v.size <= 500 * 50 * 5 + 4 * 50 * 501
