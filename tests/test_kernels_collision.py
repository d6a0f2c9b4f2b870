"""Exact collision monitor (spec 8.4.1: true distance < 0.3 m) against float64 numpy
references: static primitives of several scene sets, moving obstacles in closed form, the
sub-voxel pole a 0.2 m ESDF misses, and graph replay against plain launches."""

import numpy as np
import pytest
import warp as wp

from rapid_app.scenes.dynamic import SHAPE_BOX, SHAPE_SPHERE, DynamicObstacles
from rapid_kernels.collision import CollisionMonitor, advance
from rapid_kernels.geometry import PrimitiveSet
from rapid_kernels.reference import _seg_dist, inside_primitive
from rapid_kernels.shapes import quat_to_matrix
from rapid_kernels.types import BOX, CONE, CYLINDER, SPHERE, GridSpec


def _sdf_reference(kind, pos, quat, params, pts):
    """Signed distance (M,) float64 of world points to the union of primitives: distance to
    each shape's boundary (boxes in closed form, cylinders and cones as the distance to the
    boundary of their (rho, z) half-section), signed by ``inside_primitive``."""
    R = quat_to_matrix(np.asarray(quat, np.float64))
    best = np.full(len(pts), np.inf)
    for n in range(len(kind)):
        p = (pts - pos[n]) @ R[n]  # R^T (x - c), row form
        k, prm = int(kind[n]), params[n]
        if k == BOX:
            q = np.abs(p) - prm[:3]
            d = np.where((q > 0).any(1), np.linalg.norm(np.maximum(q, 0), axis=1), -np.min(-q, axis=1))
            best = np.minimum(best, np.abs(d) * np.where(inside_primitive(k, prm, p), -1, 1))
            continue
        if k == SPHERE:
            best = np.minimum(best, np.linalg.norm(p, axis=1) - prm[0])
            continue
        r0, r1, hh = (prm[0], prm[0], prm[1]) if k == CYLINDER else (prm[0], prm[1], prm[2])
        rho, z = np.hypot(p[:, 0], p[:, 1]), p[:, 2]
        d = np.minimum.reduce([_seg_dist(rho, z, 0.0, -hh, r0, -hh), _seg_dist(rho, z, r0, -hh, r1, hh),
                               _seg_dist(rho, z, r1, hh, 0.0, hh)])
        best = np.minimum(best, np.where(inside_primitive(k, prm, p), -d, d))
    return best


def _random_set(rng, kinds, n):
    kind = rng.choice(kinds, n)
    pos = rng.uniform(-4, 4, (n, 3))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    params = np.zeros((n, 4))
    for i, k in enumerate(kind):
        if k == BOX:
            params[i, :3] = rng.uniform(0.1, 1.0, 3)
        elif k == CYLINDER:
            params[i, :2] = rng.uniform(0.05, 0.8), rng.uniform(0.2, 1.5)
        elif k == SPHERE:
            params[i, 0] = rng.uniform(0.1, 1.0)
        else:
            params[i, :3] = rng.uniform(0.0, 0.8), rng.uniform(0.0, 0.8), rng.uniform(0.2, 1.5)
    return kind, pos, q, params


def _body_q(pts, device):
    q = np.zeros((len(pts), 7), np.float32)
    q[:, :3] = pts
    q[:, 6] = 1.0
    return wp.array(q, dtype=wp.transform, device=device)


def _near(rng, pos, m):
    """m points within about 1.5 m of random primitive centres."""
    return pos[rng.integers(len(pos), size=m)] + rng.uniform(-1.5, 1.5, (m, 3))


@pytest.mark.parametrize("seed", [0, 1])
def test_exact_distance_matches_reference_per_scene_set(device, seed):
    rng = np.random.default_rng(seed)
    sets = [_random_set(rng, [BOX, SPHERE], 12), _random_set(rng, [CYLINDER, CONE], 12)]
    m = 400
    idx = rng.integers(2, size=m)
    pts = np.where(idx[:, None] == 0, _near(rng, sets[0][1], m), _near(rng, sets[1][1], m))
    mon = CollisionMonitor.exact(m, [PrimitiveSet(*s, device=device) for s in sets], set_index=idx, dt=0.002,
                                 cutoff=4.0, device=device)
    mon.update(_body_q(pts, device), wp.zeros(1, dtype=wp.int32, device=device))
    want = np.where(idx == 0, _sdf_reference(*sets[0], pts), _sdf_reference(*sets[1], pts))
    want = np.minimum(want, 4.0)
    got = mon.dist.numpy().copy()
    assert (np.abs(want) < 0.5).sum() > 50  # the points probe near the surfaces
    np.testing.assert_allclose(got, want, atol=2e-5)
    np.testing.assert_array_equal(mon.hit_step.numpy(), np.where(want < 0.3, 0, -1))
    np.testing.assert_allclose(mon.min_dist.numpy(), got)


def test_far_points_read_cutoff_and_empty_scene(device):
    ps = PrimitiveSet([BOX], [[0, 0, 0]], [[0, 0, 0, 1]], [[1, 1, 1, 0]], device=device)
    empty = PrimitiveSet(np.zeros(0, np.int32), np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 4)), device=device)
    mon = CollisionMonitor.exact(3, [ps, empty], set_index=[0, 0, 1], dt=0.002, cutoff=2.0, device=device)
    mon.update(_body_q([[1.5, 0, 0], [50, 0, 0], [0, 0, 0]], device), wp.zeros(1, dtype=wp.int32, device=device))
    np.testing.assert_allclose(mon.dist.numpy(), [0.5, 2.0, 2.0], atol=1e-6)
    with pytest.raises(ValueError, match="cutoff"):
        CollisionMonitor.exact(1, ps, cutoff=0.2, device=device)
    with pytest.raises(ValueError, match="set_index"):
        CollisionMonitor.exact(2, ps, set_index=[0, 1], device=device)
    with pytest.raises(RuntimeError, match="dt"):
        CollisionMonitor.exact(1, ps, device=device).update(_body_q([[0, 0, 0]], device),
                                                             wp.zeros(1, dtype=wp.int32, device=device))


def test_thin_pole_detected_where_the_esdf_misses_it(device):
    from rapid_kernels.esdf import ExactEsdf

    # Pole radius 0.04 m on the z axis; the 0.2 m grid's voxel centres nearest to it are
    # 0.14 m away, so no voxel is occupied and the ESDF sees free space.
    pole = PrimitiveSet([CYLINDER], [[0, 0, 2]], [[0, 0, 0, 1]], [[0.04, 2.0, 0, 0]], device=device)
    grid = GridSpec((-2.0, -2.0, 0.0), 0.2, (20, 20, 20))
    occ = pole.occupancy(grid).numpy().copy()
    assert occ.sum() == 0
    esdf = ExactEsdf(grid.shape, grid.resolution, device=device).compute(occ[None])
    drones = np.array([[0.25, 0.0, 2.0], [0.0, 0.2, 1.0]])  # true clearance 0.21 m, 0.16 m
    step = wp.zeros(1, dtype=wp.int32, device=device)
    vox = CollisionMonitor(2, esdf, grid.shape, grid.resolution, [grid.origin], device=device)
    ex = CollisionMonitor.exact(2, pole, dt=0.002, device=device)
    for mon in (vox, ex):
        mon.update(_body_q(drones, device), step)
    np.testing.assert_allclose(ex.dist.numpy(), [0.21, 0.16], atol=1e-6)
    np.testing.assert_array_equal(ex.hit_step.numpy(), [0, 0])
    np.testing.assert_array_equal(vox.hit_step.numpy(), [-1, -1])
    assert vox.dist.numpy().min() > 1.0


def _obstacles(rng, k):
    shape = rng.integers(2, size=k)
    size = np.where(shape[:, None] == SHAPE_SPHERE, rng.uniform(0.3, 0.8, (k, 1)) * np.ones(3),
                    rng.uniform(0.25, 0.9, (k, 3)))
    d = rng.normal(size=(k, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return DynamicObstacles(kind=np.zeros(k, np.int32), shape=shape.astype(np.int32), size=size,
                            p0=rng.uniform(-2, 2, (k, 3)), vel=rng.uniform(-2, 2, (k, 3)), amp=rng.uniform(0, 1.5, k),
                            omega=rng.uniform(0.5, 2.0, k), phase=rng.uniform(0, 6.28, k), direction=d)


def _obstacle_reference(dyn, t, pts):
    c = dyn.positions(t)  # (K, 3)
    out = np.full(len(pts), np.inf)
    for k in range(dyn.count):
        if dyn.shape[k] == SHAPE_BOX:
            out = np.minimum(out, _sdf_reference([BOX], c[k:k + 1], [[0, 0, 0, 1.0]], [[*dyn.size[k], 0]], pts))
        else:
            out = np.minimum(out, np.linalg.norm(pts - c[k], axis=1) - dyn.size[k, 0])
    return out


def test_moving_obstacles_at_the_step_time(device):
    rng = np.random.default_rng(3)
    dyn = [_obstacles(rng, 4), _obstacles(rng, 3)]
    far = PrimitiveSet([BOX], [[40, 40, 40]], [[0, 0, 0, 1]], [[0.5, 0.5, 0.5, 0]], device=device)
    m, dt, t0 = 300, 0.002, 1.25
    idx = rng.integers(2, size=m)
    mon = CollisionMonitor.exact(m, [far, far], dyn, set_index=idx, dt=dt, t0=t0, cutoff=3.0, device=device)
    step = wp.zeros(1, dtype=wp.int32, device=device)
    for s in range(3):
        t = (s + 1) * dt + t0
        pts = np.concatenate([d.positions(t) for d in dyn])[rng.integers(7, size=m)] + rng.uniform(-1.2, 1.2, (m, 3))
        mon.update(_body_q(pts, device), step)
        want = np.minimum(np.where(idx == 0, _obstacle_reference(dyn[0], t, pts), _obstacle_reference(dyn[1], t, pts)),
                          3.0)
        np.testing.assert_allclose(mon.dist.numpy(), want, atol=5e-5)
        advance(step, device)
    # A new time origin is a copy into the same buffer.
    mon.set_time_origin(0.0)
    wp.copy(step, wp.array([9], dtype=wp.int32, device=device))
    mon.update(_body_q(pts, device), step)
    want = np.where(idx == 0, _obstacle_reference(dyn[0], 10 * dt, pts), _obstacle_reference(dyn[1], 10 * dt, pts))
    np.testing.assert_allclose(mon.dist.numpy(), np.minimum(want, 3.0), atol=5e-5)


def test_graph_replay_equals_plain_launches(device):
    rng = np.random.default_rng(5)
    ps = PrimitiveSet(*_random_set(rng, [BOX, SPHERE, CYLINDER, CONE], 20), device=device)
    dyn = _obstacles(rng, 3)
    pts = _near(rng, ps.lo, 64)
    out = []
    for graph in (False, True):
        mon = CollisionMonitor.exact(64, ps, dyn, dt=0.01, device=device)
        step = wp.zeros(1, dtype=wp.int32, device=device)
        bq = _body_q(pts, device)

        def period():
            for _ in range(5):
                mon.update(bq, step)
                advance(step, device)

        if graph:
            period()  # load modules outside the capture
            mon.reset()
            step.zero_()
            with wp.ScopedCapture(device=device) as cap:
                period()
            for _ in range(8):
                wp.capture_launch(cap.graph)
        else:
            for _ in range(8):
                period()
        out.append([a.numpy().copy() for a in (mon.dist, mon.min_dist, mon.hit_step, step)])
    for a, b in zip(*out):
        np.testing.assert_array_equal(a, b)
    assert out[0][3][0] == 40 and (out[0][2] >= 0).any() and (out[0][1] < out[0][0]).any()
