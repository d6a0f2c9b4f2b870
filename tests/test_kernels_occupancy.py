"""Occupancy integration: a rendered depth image of a known box gives that box."""

import math

import numpy as np
import pytest
import warp as wp
from scipy.spatial.transform import Rotation

from rapid_app.scenes.mesh import tessellate
from rapid_kernels.geometry import PrimitiveSet
from rapid_kernels.occupancy import Intrinsics, OccupancyMaps, OccupancyParams
from rapid_kernels.raycast import MeshHandle
from rapid_kernels.shapes import optical_quat_from_yaw, quat_from_axis_angle
from rapid_kernels.types import BOX, GridSpec

RES = 0.1
SHAPE = (60, 60, 30)
ORIGIN = np.array([-3.0, -3.0, 0.0])
BOX_C = np.array([0.5, 0.2, 1.2])
BOX_H = np.array([0.4, 0.6, 0.5])
BOX_Q = quat_from_axis_angle([0, 0, 1], 0.3)


def optical_to_world(yaw):
    return optical_quat_from_yaw(yaw)


def render_depth(cam_pos, cam_q, intr, device):
    mesh = tessellate([BOX], [BOX_C], [BOX_Q], [[*BOX_H, 0]], [0])
    h = MeshHandle(mesh.vertices, mesh.faces, device=device)
    u, v = np.meshgrid(np.arange(intr.width) + 0.5, np.arange(intr.height) + 0.5)
    dc = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1).reshape(-1, 3)
    R = Rotation.from_quat(cam_q).as_matrix()
    dw = dc @ R.T
    t, f = h.cast(np.broadcast_to(cam_pos, dw.shape), dw, max_t=100.0)
    z = t / np.linalg.norm(dc, axis=1)
    z[f < 0] = 0.0  # no return
    return z.reshape(intr.height, intr.width).astype(np.float32)


@pytest.mark.parametrize("yaw", [0.0, 0.35])
def test_depth_of_a_known_box_gives_the_box(device, yaw):
    intr = Intrinsics(fx=60.0, fy=60.0, cx=40.0, cy=30.0, width=80, height=60)
    cam_pos = np.array([-2.0, 0.1 - 2.0 * math.sin(yaw), 1.3])
    cam_q = optical_to_world(yaw)
    depth = render_depth(cam_pos, cam_q, intr, device)
    assert (depth > 0).mean() > 0.1
    maps = OccupancyMaps(SHAPE, RES, batch=2, device=device, origins=[ORIGIN, ORIGIN + 0.05],
                         params=OccupancyParams(max_range=4.0))
    maps.integrate(np.stack([depth, depth]), np.stack([cam_pos, cam_pos]), np.stack([cam_q, cam_q]), intr)
    state = maps.state().numpy().reshape((2,) + SHAPE)[0]
    lo = maps.logodds.numpy().reshape((2,) + SHAPE)[0]
    grid = GridSpec(tuple(ORIGIN), RES, SHAPE)
    centres = grid.centres()
    box = PrimitiveSet([BOX], [BOX_C], [BOX_Q], [[*BOX_H, 0]], device=device)
    occ_idx = np.argwhere(state == 1)
    free_idx = np.argwhere(state == 0)
    half_diag = RES * math.sqrt(3) / 2
    # Occupied voxels are exactly the voxels of the depth points (surface of the box).
    d_occ = box.distance(centres[tuple(occ_idx.T)], cutoff=1.0)
    assert len(occ_idx) > 100 and np.abs(d_occ).max() <= half_diag + 1e-4
    u, v = np.meshgrid(np.arange(intr.width) + 0.5, np.arange(intr.height) + 0.5)
    dc = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1).reshape(-1, 3)
    pts = (dc * depth.reshape(-1, 1)) @ Rotation.from_quat(cam_q).as_matrix().T + cam_pos
    pts = pts[depth.reshape(-1) > 0]
    want = {tuple(i) for i in grid.index_of(pts)}
    frac = (pts - ORIGIN) / RES
    near_face = (np.abs(frac - np.round(frac)) < 1e-3).any(1)
    got = {tuple(i) for i in occ_idx}
    strict = {tuple(i) for i in grid.index_of(pts[~near_face])}
    # Points farther than 1e-3 voxel from a voxel face land in their voxel; the few on a
    # face may land on either side (float32 in the kernel, float64 here).
    assert strict <= got
    assert len(got - want) <= near_face.sum()
    # Free voxels are never inside the box; voxels hidden behind it stay unknown.
    d_free = box.distance(centres[tuple(free_idx.T)], cutoff=1.0)
    assert len(free_idx) > 1000 and d_free.min() > -half_diag
    behind = grid.index_of([BOX_C + np.array([math.cos(yaw), math.sin(yaw), 0]) * 0.8])[0]
    assert state[tuple(behind)] == 2
    assert lo[tuple(occ_idx[0])] == pytest.approx(maps.params.l_hit)
    # The second map sees the same frame with a shifted origin: its own voxels.
    st2 = maps.state().numpy().reshape((2,) + SHAPE)[1]
    assert abs(int((st2 == 1).sum()) - len(occ_idx)) < 0.2 * len(occ_idx)


def test_repeated_frames_clamp_and_no_return_carves(device):
    intr = Intrinsics(fx=40.0, fy=40.0, cx=20.0, cy=15.0, width=40, height=30)
    cam_pos = np.array([-2.0, 0.2, 1.3])
    cam_q = optical_to_world(0.0)
    depth = render_depth(cam_pos, cam_q, intr, device)
    maps = OccupancyMaps(SHAPE, RES, device=device, origins=[ORIGIN], params=OccupancyParams(max_range=4.0))
    for _ in range(12):
        maps.integrate(depth[None], cam_pos[None], cam_q[None], intr)
    lo = maps.logodds.numpy()
    p = maps.params
    assert lo.max() == pytest.approx(p.l_max) and lo.min() == pytest.approx(p.l_min)
    # Sky pixels (no return) carve free space up to max_range and mark nothing occupied.
    empty = np.zeros_like(depth)
    m2 = OccupancyMaps(SHAPE, RES, device=device, origins=[ORIGIN], params=OccupancyParams(max_range=2.0))
    m2.integrate(empty[None], cam_pos[None], cam_q[None], intr)
    st = m2.state().numpy().reshape(SHAPE)
    assert (st == 1).sum() == 0 and (st == 0).sum() > 500
    free_c = GridSpec(tuple(ORIGIN), RES, SHAPE).centres()[st == 0]
    assert np.linalg.norm(free_c - cam_pos, axis=1).max() <= 2.0 + RES * math.sqrt(3)


def test_optical_frame_quaternion():
    from scipy.spatial.transform import Rotation
    R = Rotation.from_quat(optical_quat_from_yaw(0.5)).as_matrix()
    np.testing.assert_allclose(R @ [0, 0, 1], [math.cos(0.5), math.sin(0.5), 0], atol=1e-12)  # forward
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, -1], atol=1e-12)  # image down = world down
    np.testing.assert_allclose(R @ [1, 0, 0], [math.sin(0.5), -math.cos(0.5), 0], atol=1e-12)  # right


def test_nan_pixels_are_ignored_and_sizes_checked(device):
    intr = Intrinsics(fx=10.0, fy=10.0, cx=5.0, cy=5.0, width=10, height=10)
    m = OccupancyMaps(SHAPE, RES, device=device, origins=[ORIGIN], params=OccupancyParams(max_range=2.0))
    cam_pos = np.array([[-2.0, 0.0, 1.0]])
    cam_q = optical_to_world(0.0)[None]
    m.integrate(np.full((1, 10, 10), np.nan, np.float32), cam_pos, cam_q, intr)
    assert m.observed.numpy().sum() == 0  # nothing carved by invalid pixels
    with pytest.raises(ValueError, match="depth"):
        m.integrate(np.zeros((1, 5, 10), np.float32), cam_pos, cam_q, intr)


def test_fused_state_equals_integrate_then_state(device):
    """integrate(..., state_out=) (flags applied and the codes written in one pass) leaves
    the same log-odds and observed flags and gives the same codes as integrate + state,
    frame after frame, with unobserved, free and occupied voxels all present."""
    import warp as wp

    rng = np.random.default_rng(12)
    intr = Intrinsics(fx=40.0, fy=40.0, cx=20.0, cy=15.0, width=40, height=30)
    a = OccupancyMaps(SHAPE, RES, batch=2, device=device, origins=[ORIGIN, ORIGIN + 0.3])
    b = OccupancyMaps(SHAPE, RES, batch=2, device=device, origins=[ORIGIN, ORIGIN + 0.3])
    out = wp.zeros(a.size, dtype=wp.uint8, device=device)
    for k in range(4):
        cam_pos = np.array([[-2.0, 0.2, 1.3], [-1.5, -0.4, 1.0]]) + rng.normal(0, 0.1, (2, 3))
        cam_q = np.stack([optical_to_world(rng.uniform(-0.3, 0.3)) for _ in range(2)])
        depth = np.stack([render_depth(cam_pos[i], cam_q[i], intr, device) for i in range(2)])
        depth[:, ::7] = 0.0  # some sky rows
        a.integrate(depth, cam_pos, cam_q, intr)
        want = a.state().numpy()
        b.integrate(depth, cam_pos, cam_q, intr, state_out=out)
        np.testing.assert_array_equal(out.numpy(), want)
        np.testing.assert_array_equal(b.logodds.numpy(), a.logodds.numpy())
        np.testing.assert_array_equal(b.observed.numpy(), a.observed.numpy())
    assert {0, 1, 2} <= set(np.unique(want).tolist())
    with pytest.raises(ValueError, match="state_out"):
        b.integrate(depth, cam_pos, cam_q, intr, state_out=wp.zeros(7, dtype=wp.uint8, device=device))


def test_store_cast_equals_atomic_cast(device, monkeypatch):
    """The ray cast by plain byte stores (misses, then the hits in a second launch) sets
    the same flags as by atomic ORs (hit wins over any ray's miss either way), frame
    after frame: random depths (returns behind other rays' paths, no-return pixels,
    NaN and nearer-than-min-range pixels), a pessimistic free cube first, rays leaving
    the grid; then two casts before one flag pass."""
    rng = np.random.default_rng(4)
    intr = Intrinsics(fx=30.0, fy=30.0, cx=16.0, cy=12.0, width=32, height=24)
    maps = {m: OccupancyMaps(SHAPE, RES, batch=3, device=device, origins=[ORIGIN, ORIGIN + 0.3, ORIGIN - 1.0])
            for m in ("0", "1")}
    outs = {m: wp.zeros(maps[m].size, dtype=wp.uint8, device=device) for m in maps}
    for k in range(4):
        cam_pos = np.array([[-2.0, 0.2, 1.3], [-1.5, -0.4, 1.0], [0.0, 0.0, 1.5]]) + rng.normal(0, 0.2, (3, 3))
        cam_q = np.stack([optical_to_world(rng.uniform(-np.pi, np.pi)) for _ in range(3)])
        depth = rng.uniform(0.5, 4.5, (3, intr.height, intr.width)).astype(np.float32)
        depth[rng.random(depth.shape) < 0.1] = 0.0
        depth[rng.random(depth.shape) < 0.05] = np.nan
        depth[rng.random(depth.shape) < 0.05] = 0.1  # nearer than min_range
        for m, om in maps.items():
            monkeypatch.setenv("RAPID_CAST_STORE", m)
            om.mark_free(cam_pos, 0.4)
            om.cast(depth, cam_pos, cam_q, intr)
        # (a byte >= 2 is a hit: the atomic OR leaves 3 where a miss came first)
        f0, f1 = (np.minimum(maps[m].flags.numpy().view(np.uint8), 2) for m in ("0", "1"))
        np.testing.assert_array_equal(f1, f0)
        assert {0, 1, 2} <= set(np.unique(f0).tolist())
        for m, om in maps.items():
            monkeypatch.setenv("RAPID_CAST_STORE", m)
            # (the flag pass of the flags cast above; then a whole integrate of the same frame)
            om.integrate(np.zeros_like(depth) + np.nan, cam_pos, cam_q, intr)
            om.integrate(depth, cam_pos, cam_q, intr, state_out=outs[m])
        np.testing.assert_array_equal(maps["1"].logodds.numpy(), maps["0"].logodds.numpy())
        np.testing.assert_array_equal(outs["1"].numpy(), outs["0"].numpy())
    # Two casts before one flag pass: the second one's misses must not overwrite the first
    # one's hits (plain stores would; a cast with flags pending takes the atomics).
    wall = np.full((3, intr.height, intr.width), 1.0, np.float32)
    for m, om in maps.items():
        monkeypatch.setenv("RAPID_CAST_STORE", m)
        om.cast(wall, cam_pos, cam_q, intr)
        om.integrate(wall * 3.0, cam_pos, cam_q, intr, state_out=outs[m])
    np.testing.assert_array_equal(outs["1"].numpy(), outs["0"].numpy())
    np.testing.assert_array_equal(maps["1"].logodds.numpy(), maps["0"].logodds.numpy())


@pytest.mark.parametrize("rows", [0, 1])
@pytest.mark.parametrize("shifts_seq", [
    [[[2, 0, 0], [0, 0, 0]], [[-1, 3, 2], [5, -6, 0]], [[0, 0, 0], [40, 0, -3]]],
    [[[9, 9, 9], [-9, -9, -9]], [[1, -1, 1], [0, 0, 0]]],
])
def test_ring_roll_equals_a_copying_roll(device, shifts_seq, rows):
    """OccupancyMaps.roll (ring offsets, only entering voxels written) against
    localmap.shift_maps (a copy of every voxel): the same states and, read in logical
    order, the same log-odds and observed flags, frame after frame; the flag pass a
    thread a voxel (CUDA's) and a thread a z row (the CPU's), on every device."""
    from scipy.spatial.transform import Rotation

    from rapid_kernels.localmap import shift_maps

    shape, B, res = (20, 16, 10), 2, 0.2
    intr = Intrinsics(12.0, 12.0, 8.0, 6.0, 16, 12)
    quat = np.tile(Rotation.from_matrix(np.array([[0, 0, 1.0], [-1, 0, 0], [0, -1, 0]])).as_quat(), (B, 1))
    rng = np.random.default_rng(4)
    ring, copy = (OccupancyMaps(shape, res, batch=B, device=device) for _ in range(2))
    ring.rows = rows
    origin = np.array([[-0.4, -1.6, -1.0], [5.0, -1.6, -1.0]])
    st = [wp.empty(ring.size, dtype=wp.uint8, device=device) for _ in range(2)]
    for shifts in [np.zeros((B, 3), int)] + [np.array(s) for s in shifts_seq]:
        ring.roll(shifts)
        if shifts.any():
            copy.logodds, copy.observed = shift_maps(copy.logodds, copy.observed, shifts, shape, B, device=device)
        origin = origin + shifts * res
        for m in (ring, copy):
            m.set_origins(origin)
        pos = origin + [0.3, 1.6, 1.0] + rng.normal(0, 0.1, (B, 3))
        depth = rng.uniform(0.5, 3.0, (B, intr.height, intr.width)).astype(np.float32)
        ring.integrate(depth, pos, quat, intr, state_out=st[0])
        copy.integrate(depth, pos, quat, intr, state_out=st[1])
        np.testing.assert_array_equal(st[0].numpy(), st[1].numpy())
        np.testing.assert_array_equal(ring.state().numpy(), st[1].numpy())
        for a, b in ((ring.logodds, copy.logodds), (ring.observed, copy.observed)):
            phys = a.numpy().reshape((B,) + shape)
            logical = np.stack([np.roll(phys[k], tuple(-ring.ring_offsets[k]), axis=(0, 1, 2)) for k in range(B)])
            np.testing.assert_array_equal(logical, b.numpy().reshape((B,) + shape))
    assert (ring.ring_offsets != 0).any()
    with pytest.raises(ValueError, match="shifts"):
        ring.roll(np.zeros((3, 3)))


@pytest.mark.parametrize("qz", [3, 4])
def test_flag_pass_in_row_chunks_equals_the_per_voxel_pass(device, qz, monkeypatch):
    """The flag pass a thread per qz voxels of a z row (rows of 30: a short last chunk)
    gives the same state and log-odds as the default pass, over rolls and carving."""
    import rapid_kernels.occupancy as occ
    from rapid_app.mapping.local_map import LocalMapFleet

    R = Rotation.from_matrix(np.array([[0, 0, 1.0], [-1, 0, 0], [0, -1, 0]])).as_quat()
    intr = Intrinsics(30.0, 30.0, 16.0, 12.0, 32, 24)
    out = []
    for q in (0, qz):
        monkeypatch.setattr(occ, "_zchunk", lambda dev, q=q: q)
        fleet = LocalMapFleet(3, shape=(40, 36, 30), resolution=0.2, device=device, esdf_method="full")
        rng = np.random.default_rng(5)
        pos = np.array([[0.0, 0, 2], [5, 1, 2.5], [-3, 2, 1.5]])
        states = []
        for step in range(3):
            d = rng.uniform(1, 5, (3, 24, 32)).astype(np.float32)
            d[:, :3] = 0.0  # no returns: carving
            p = pos + step * np.array([[0.45, 0, 0], [0, -0.3, 0], [0.2, 0.2, 0.25]])
            fleet.update(p, d, p, np.tile(R, (3, 1)), intr)
            states.append(fleet.state.numpy().copy())
        out.append((np.stack(states), fleet.occ.logodds.numpy().copy(), fleet.occ.flags.numpy().copy()))
    assert (out[0][0] == 1).any()
    for a, b in zip(out[0], out[1]):
        np.testing.assert_array_equal(a, b)
    assert not out[1][2].any()  # every flag cleared
