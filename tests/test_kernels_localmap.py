"""Rolling local maps: shift, BEV, and the incremental ESDF equal to a full recompute."""

import numpy as np
import pytest

from rapid_kernels.esdf import OCCUPIED, UNKNOWN, ExactEsdf, esdf_reference
from rapid_kernels.localmap import IncrementalEsdf, bev_min, shift_maps

import warp as wp


@pytest.mark.parametrize("rows", [0, 1])
def test_shift_preserves_overlap_and_marks_unknown(device, rows):
    rng = np.random.default_rng(0)
    shape, B = (20, 16, 8), 3
    lo = rng.normal(size=(B,) + shape).astype(np.float32)
    obs = rng.integers(0, 2, (B,) + shape).astype(np.uint8)
    shifts = np.array([[2, -3, 1], [0, 0, 0], [-25, 0, 0]])
    lo_w = wp.array(lo.reshape(-1), dtype=float, device=device)
    obs_w = wp.array(obs.reshape(-1), dtype=wp.uint8, device=device)
    nlo, nobs = shift_maps(lo_w, obs_w, shifts, shape, B, device=device, rows=rows)
    nlo = nlo.numpy().reshape((B,) + shape)
    nobs = nobs.numpy().reshape((B,) + shape)
    # new[i] = old[i + s]: overlap copied bit for bit, the rest unknown (0, unobserved).
    np.testing.assert_array_equal(nlo[0, :18, 3:, :7], lo[0, 2:, :13, 1:])
    np.testing.assert_array_equal(nobs[0, :18, 3:, :7], obs[0, 2:, :13, 1:])
    assert (nlo[0, 18:] == 0).all() and (nobs[0, :, :3] == 0).all() and (nobs[0, :, :, 7] == 0).all()
    np.testing.assert_array_equal(nlo[1], lo[1])
    assert (nobs[2] == 0).all()  # shifted farther than the map: all unknown


def test_bev_is_min_over_z(device):
    rng = np.random.default_rng(1)
    e = rng.normal(size=(2, 10, 7, 5)).astype(np.float32)
    got = bev_min(wp.array(e.reshape(-1), dtype=float, device=device), (10, 7, 5), 2, device=device).numpy()
    np.testing.assert_array_equal(got, e.min(axis=3))


@pytest.mark.parametrize("unknown_occupied", [False, True])
def test_incremental_update_equals_full_recompute(device, unknown_occupied):
    rng = np.random.default_rng(2)
    shape, B, res, trunc = (40, 36, 16), 2, 0.2, 1.0
    occ = (rng.random((B,) + shape) < 0.03).astype(np.uint8)
    occ[rng.random((B,) + shape) < 0.05] = UNKNOWN
    inc = IncrementalEsdf(shape, res, trunc, batch=B, device=device, unknown_occupied=unknown_occupied)
    full = ExactEsdf(shape, res, batch=B, device=device)
    state = wp.array(occ.reshape(-1), dtype=wp.uint8, device=device)
    inc.update(state)
    for step in range(6):
        # Random local edits: a few blobs added or cleared in one map, none in the other.
        b = step % B
        c = rng.integers(0, np.array(shape))
        sl = tuple(slice(max(0, c[d] - 2), c[d] + 3) for d in range(3))
        occ[(b,) + sl] = OCCUPIED if step % 3 else 0
        state = wp.array(occ.reshape(-1), dtype=wp.uint8, device=device)
        touched = inc.update(state)
        assert 0 < touched < B * np.prod(shape)
        want = full.compute(state, unknown_occupied=unknown_occupied, truncation=trunc, far=trunc).numpy()
        np.testing.assert_allclose(inc.esdf.numpy().reshape((B,) + shape), want, atol=1e-6)
        ref = np.clip(esdf_reference(occ[b], res, unknown_occupied=unknown_occupied), -trunc, trunc)
        np.testing.assert_allclose(want[b], ref, atol=1e-6)
    # No change: nothing is rewritten.
    assert inc.update(state) == 0


def test_incremental_windows_of_many_shapes_build_no_shape_specific_kernels(device):
    """The windowed update's engines take the run-time-shape passes: windows of new sizes
    (as moving obstacles give, tick after tick) build no new kernel module mid-flight."""
    import rapid_kernels.esdf as esdf_mod

    rng = np.random.default_rng(9)
    shape, res, trunc = (64, 60, 24), 0.2, 1.0
    occ = (rng.random((1,) + shape) < 0.02).astype(np.uint8)
    inc = IncrementalEsdf(shape, res, trunc, device=device)
    inc.update(wp.array(occ.reshape(-1), dtype=wp.uint8, device=device))
    before = [f.cache_info().currsize for f in (esdf_mod.window_pass_c, esdf_mod.first_mask)]
    for half in (1, 4, 9):  # change boxes of three sizes: three window shapes
        occ[0, 20 - half:20 + half + 1, 30 - half:30 + half + 1, 10:12] ^= OCCUPIED
        inc.update(wp.array(occ.reshape(-1), dtype=wp.uint8, device=device))
    assert len(inc._sub) >= 3
    assert all(e.passes == "loop" for e, *_ in inc._sub.values())
    after = [f.cache_info().currsize for f in (esdf_mod.window_pass_c, esdf_mod.first_mask)]
    assert after == before
    want = np.clip(esdf_reference(occ[0], res), -trunc, trunc)
    np.testing.assert_allclose(inc.esdf.numpy().reshape(shape), want, atol=1e-6)


@pytest.mark.parametrize("res", [0.4, 0.2, 0.1])  # 0.2 and 0.1: the spec's two global resolutions
def test_global_map_with_moving_obstacles_equals_full_recompute(device, res):
    from rapid_app.config import ScenesConfig
    from rapid_app.mapping.global_map import GlobalMap
    from rapid_app.scenes import generate_scene
    from rapid_app.scenes.dynamic import sample_dynamic_obstacles
    from rapid_kernels.reference import occupancy_reference

    sc = generate_scene("office", 5)
    gm = GlobalMap(sc, res, truncation=2.0, device=device)
    static = occupancy_reference(sc.prim_kind, sc.prim_pos, sc.prim_quat, sc.prim_params, gm.grid)
    amb = occupancy_reference(sc.prim_kind, sc.prim_pos, sc.prim_quat, sc.prim_params, gm.grid, 1e-4) != \
        occupancy_reference(sc.prim_kind, sc.prim_pos, sc.prim_quat, sc.prim_params, gm.grid, -1e-4)
    assert np.array_equal(gm.static.numpy().reshape(gm.grid.shape)[~amb], static[~amb])
    rng = np.random.default_rng(3)
    dyn = sample_dynamic_obstacles(ScenesConfig(), rng, [-15, -10, 2], [15, 12, 3], L=50.0, force=True)
    full = ExactEsdf(gm.grid.shape, res, device=device)
    for t in (0.0, 0.5, 1.0, 4.0):
        touched = gm.update_dynamic(dyn, t)
        assert touched < gm.grid.num_voxels
        want = full.compute(gm.state, truncation=2.0, far=2.0).numpy().reshape(gm.grid.shape)
        np.testing.assert_allclose(gm.distance_field(), want, atol=1e-6)
        # The state is the static map plus the obstacles' voxels at their positions p(t).
        pos = dyn.positions(t)
        kind = np.where(dyn.shape == 0, 2, 0)
        prm = np.zeros((dyn.count, 4))
        prm[:, :3] = dyn.size
        moving = occupancy_reference(kind, pos, np.tile([0, 0, 0, 1.0], (dyn.count, 1)), prm, gm.grid)
        state = gm.state.numpy().reshape(gm.grid.shape)
        assert moving.any()
        assert np.array_equal(state[~amb], (static | moving)[~amb])


def _local_fleet(batch, method, **kw):
    """LocalMapFleet by test method name: "full+scan" is the full update with the exact
    transform's scan method (the GPU's, with compact g: on every device)."""
    from rapid_app.mapping.local_map import LocalMapFleet

    name, _, variant = method.partition("+")
    if variant:
        kw.update(exact={"method": "scan"})
    return LocalMapFleet(batch, esdf_method=name, **kw)


@pytest.mark.parametrize("method", ["full", "full+scan", "windowed", "wavefront"])
def test_local_map_fleet_rolls_keeps_world_content_and_matches_reference(device, method):
    import math

    from scipy.spatial.transform import Rotation

    from rapid_kernels.occupancy import Intrinsics

    fleet = _local_fleet(2, method, shape=(50, 50, 20), resolution=0.2, device=device)
    intr = Intrinsics(30.0, 30.0, 16.0, 12.0, 32, 24)
    R = Rotation.from_matrix(np.array([[0, 0, 1.0], [-1, 0, 0], [0, -1, 0]])).as_quat()  # looking along +x
    rng = np.random.default_rng(0)
    depth = rng.uniform(2.0, 4.0, (2, 24, 32)).astype(np.float32)
    pos = np.array([[0.0, 0.0, 2.0], [10.0, 5.0, 2.0]])
    quat = np.stack([R, R])
    fleet.update(pos, depth, pos, quat, intr)
    st0 = fleet.state.numpy().reshape(2, 50, 50, 20).copy()  # numpy() aliases device memory on the CPU
    org0 = fleet.origins.copy()
    # Move drone 0 by 1.3 m in x (a roll of 6-7 voxels), drone 1 by 0.1 m (no roll).
    pos2 = pos + np.array([[1.3, 0.0, 0.0], [0.1, 0.0, 0.0]])
    depth2 = np.zeros_like(depth)  # drone 0: no returns, free carving only
    depth2[1] = rng.uniform(1.0, 1.5, (24, 32))  # drone 1: new, nearer returns
    shift = fleet.update(pos2, depth2, pos2, quat, intr)
    assert shift[0, 0] in (6, 7) and not shift[1].any()
    st1 = fleet.state.numpy().reshape(2, 50, 50, 20)
    s = shift[0, 0]
    # Occupied voxels seen before keep their world position unless carved by the new rays.
    occ0 = np.argwhere(st0[0] == 1)
    occ0 = occ0[occ0[:, 0] >= s]
    moved = st1[0][occ0[:, 0] - s, occ0[:, 1], occ0[:, 2]]
    assert np.isin(moved, [0, 1]).all() and (moved == 1).mean() > 0.5
    assert (st1[0, 50 - s:] == 2).any()  # shifted-in voxels are unknown unless just carved
    np.testing.assert_allclose(fleet.origins[0], org0[0] + [s * 0.2, 0, 0], atol=1e-9)
    if method == "windowed":  # drone 0 rolled (whole map), drone 1 did not (a window only)
        assert 50 * 50 * 20 < fleet._inc.last_window_voxels < 2 * 50 * 50 * 20
    # ESDF and BEV equal the references on the current state.
    ref = np.stack([np.clip(esdf_reference(st1[b], 0.2), -2, 2) for b in range(2)])
    np.testing.assert_allclose(fleet.esdf.numpy().reshape(ref.shape), ref, atol=1e-6)
    np.testing.assert_allclose(fleet.bev.numpy(), ref.min(axis=3), atol=1e-6)
    assert math.isfinite(float(fleet.bev.numpy().min()))


def test_privileged_clearance_sees_moving_obstacles_as_a_restamped_map_would(device):
    # d_clear (eq. 31) of the flight takes the moving obstacles analytically; the reference
    # is Algorithm 10's re-stamped global map read by the same cone query.
    from rapid_app.config import load_config
    from rapid_app.pipeline.loop import _PrivilegedClearance, privileged_map
    from rapid_app.scenes import generate_scene
    from rapid_app.scenes.dynamic import SHAPE_BOX, SHAPE_SPHERE, DynamicObstacles
    from rapid_kernels.query import EsdfQuery

    cfg = load_config()
    sc = generate_scene("office", 5)
    static = privileged_map(sc, cfg, device)
    moved = privileged_map(sc, cfg, device)
    rng = np.random.default_rng(11)
    free = np.argwhere(static.distance_field() > 3.4)  # no static shape within a 3 m cone
    pick = free[rng.choice(len(free), 3, replace=False)]
    pos = static.grid.origin + (pick + 0.5) * static.grid.resolution
    vel = rng.normal(size=(3, 3))
    vel[2] = 0.0  # at rest: the whole ball
    # One obstacle 2-2.5 m ahead of each drone (a sphere, a box, a sphere), moving across.
    ahead = np.where(np.linalg.norm(vel, axis=1, keepdims=True) > 0, vel, [1.0, 0, 0])
    ahead = ahead / np.linalg.norm(ahead, axis=1, keepdims=True)
    t = 0.7
    v_obs = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.5]])
    p0 = pos + ahead * np.array([[2.0], [2.5], [2.2]]) - v_obs * t
    dyn = DynamicObstacles(kind=np.zeros(3, np.int32), shape=np.array([SHAPE_SPHERE, SHAPE_BOX, SHAPE_SPHERE]),
                           size=np.array([[0.4, 0, 0], [0.3, 0.5, 0.4], [0.6, 0, 0]]), p0=p0, vel=v_obs,
                           amp=np.zeros(3), omega=np.zeros(3), phase=np.zeros(3), direction=np.tile([1.0, 0, 0], (3, 1)))
    clear = _PrivilegedClearance([static], np.zeros(3, int), device=device, dynamics=[dyn], margin=static.margin)
    kw = dict(length=3.0, half_angle_deg=30.0, empty=8.0)
    without = _PrivilegedClearance([static], np.zeros(3, int), device=device)(pos, vel, **kw)
    ours = clear(pos, vel, t=t, **kw)
    moved.update_dynamic(dyn, t)
    q = EsdfQuery(moved.grid.shape, moved.grid.resolution, device=device)
    ref = q.cone_clearance(moved.esdf.esdf, [moved.grid.origin], pos, vel, map_index=np.zeros(3, np.int32),
                           **kw)
    assert np.all(without > ref + 0.5), (without, ref)  # the obstacles are what the cones see nearest
    np.testing.assert_allclose(ours, ref, atol=0.2)  # voxel centres against the cone's own lattice: a voxel


def _looking_along_x():
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.array([[0, 0, 1.0], [-1, 0, 0], [0, -1, 0]])).as_quat()


def test_local_map_rolls_once_the_drone_is_more_than_a_voxel_off_centre(device):
    from rapid_app.mapping.local_map import LocalMapFleet
    from rapid_kernels.occupancy import Intrinsics

    fleet = LocalMapFleet(4, shape=(40, 40, 20), resolution=0.2, device=device)
    intr = Intrinsics(30.0, 30.0, 16.0, 12.0, 32, 24)
    quat = np.tile(_looking_along_x(), (4, 1))
    depth = np.full((4, 24, 32), 3.0, np.float32)
    pos = np.array([[0.0, 0.0, 2.0], [10.03, 5.0, 2.0], [-4.0, 3.07, 2.0], [1.0, 1.0, 2.0]])
    fleet.update(pos, depth, pos, quat, intr)
    centre = fleet.origins + 0.5 * np.array([40, 40, 20]) * 0.2
    # Offsets from the map centre: 0.19 (stay), 0.21 (roll 1), 0.15 diagonal (stay), 0.35 (roll 2).
    off = np.array([[0.19, 0, 0], [0.21, 0, 0], [0.15, 0.15, 0], [0, -0.35, 0]])
    shift = fleet.update(centre + off, depth, centre + off, quat, intr)
    np.testing.assert_array_equal(shift, [[0, 0, 0], [1, 0, 0], [0, 0, 0], [0, -2, 0]])


@pytest.mark.parametrize("method", ["wavefront", "full", "full+scan"])
def test_pessimistic_local_map_reads_unknown_as_occupied_but_the_drone_free(device, method):
    from rapid_app.mapping.local_map import FREE_RADIUS
    from rapid_kernels.occupancy import Intrinsics

    shape, res = (40, 40, 20), 0.2
    intr = Intrinsics(30.0, 30.0, 16.0, 12.0, 32, 24)
    quat = np.tile(_looking_along_x(), (2, 1))
    depth = np.random.default_rng(4).uniform(2.5, 3.5, (2, 24, 32)).astype(np.float32)
    pos = np.array([[0.0, 0.0, 2.0], [3.0, -1.0, 2.1]])
    out = {}
    for pess in (False, True):
        fleet = _local_fleet(2, method, shape=shape, resolution=res, device=device, unknown_occupied=pess)
        fleet.update(pos, depth, pos, quat, intr)
        st = fleet.state.numpy().reshape((2,) + shape)
        e = fleet.esdf.numpy().reshape((2,) + shape)
        for b in range(2):  # the ESDF of the map's own state under its policy
            ref = np.clip(esdf_reference(st[b], res, unknown_occupied=pess), -2, 2)
            np.testing.assert_allclose(e[b], ref, atol=1e-6)
        out[pess] = (st, e, fleet.origins)
    st, e, org = out[True]
    c = np.floor((pos - org) / res).astype(int)  # the drone's voxel
    h = int(FREE_RADIUS / res - 0.5)  # 1: the 3^3 voxels around the drone
    for b in range(2):
        cube = st[b, c[b, 0] - h:c[b, 0] + h + 1, c[b, 1] - h:c[b, 1] + h + 1, c[b, 2] - h:c[b, 2] + h + 1]
        assert (cube == 0).all()  # seen free: the drone's own space
        assert e[b][tuple(c[b])] > 0.0
        behind = (c[b, 0] - 10, c[b, 1], c[b, 2])  # 2 m behind the camera: never seen
        assert st[b][behind] == UNKNOWN and e[b][behind] < 0.0 < out[False][1][b][behind]
    assert (out[False][0] == UNKNOWN).sum() > (st == UNKNOWN).sum()  # only the cubes differ

