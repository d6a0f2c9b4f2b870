"""ESDF queries: trilinear distance/gradient against scipy and finite differences; the
forward-cone clearance of eq. 31 against a brute-force numpy reference."""

import math

import numpy as np
import pytest
from scipy import ndimage

from rapid_kernels.query import EsdfQuery


def _setup(device, B=3, shape=(17, 12, 9), res=0.2, seed=0):
    rng = np.random.default_rng(seed)
    esdf = rng.normal(size=(B,) + shape).astype(np.float32)
    origins = rng.uniform(-5, 5, (B, 3))
    return rng, esdf, origins, EsdfQuery(shape, res, batch=B, device=device)


def test_trilinear_matches_scipy_map_coordinates(device):
    rng, esdf, origins, q = _setup(device)
    shape = esdf.shape[1:]
    m = 500
    mi = rng.integers(0, 3, m)
    u = rng.uniform(0.0, np.array(shape) - 1.0, (m, 3))  # inside the centre lattice
    pts = origins[mi] + (u + 0.5) * 0.2
    d, _ = q.distance(esdf, origins, pts, mi)
    ref = np.array([ndimage.map_coordinates(esdf[b], u[n][:, None], order=1)[0] for n, b in enumerate(mi)])
    np.testing.assert_allclose(d, ref, atol=2e-5)
    # Outside the lattice: the ``outside`` value and a zero gradient.
    d, g = q.distance(esdf, origins, origins[:1] - 1.0, [0], outside=7.5)
    assert d[0] == 7.5 and not g.any()


def test_gradient_matches_finite_differences_and_linear_fields(device):
    rng, esdf, origins, q = _setup(device, seed=1)
    shape = esdf.shape[1:]
    m = 300
    mi = rng.integers(0, 3, m)
    u = rng.uniform(0.1, np.array(shape) - 1.1, (m, 3))
    u = np.floor(u) + np.clip(u - np.floor(u), 0.1, 0.9)  # stay off cell faces (kinks)
    pts = origins[mi] + (u + 0.5) * 0.2
    _, g = q.distance(esdf, origins, pts, mi)
    h = 1e-3
    fd = np.zeros_like(g)
    for a in range(3):
        e = np.zeros(3)
        e[a] = h
        dp, _ = q.distance(esdf, origins, pts + e, mi)
        dm, _ = q.distance(esdf, origins, pts - e, mi)
        fd[:, a] = (dp.astype(np.float64) - dm) / (2 * h)
    np.testing.assert_allclose(g, fd, atol=2e-2 * np.abs(g).max() / 10 + 5e-3)
    # A linear field is reproduced exactly, gradient included.
    idx = np.indices(shape).transpose(1, 2, 3, 0)
    a = np.array([0.3, -1.2, 2.0])
    lin = np.broadcast_to(((idx + 0.5) * 0.2 @ a).astype(np.float32), esdf.shape).copy()
    d, g = q.distance(lin, origins, pts, mi)
    np.testing.assert_allclose(d, (pts - origins[mi]) @ a, atol=1e-4)
    np.testing.assert_allclose(g, np.broadcast_to(a, g.shape), atol=1e-3)


def test_cone_clearance_matches_brute_force(device):
    rng, esdf, origins, q = _setup(device, B=4, shape=(40, 40, 15), res=0.2, seed=2)
    apex = origins + np.array([4.0, 4.0, 1.5]) + rng.uniform(-1, 1, (4, 3))
    direction = rng.normal(size=(4, 3))
    direction[3] = 0.0  # hovering: the whole 5 m ball
    got = q.cone_clearance(esdf, origins, apex, direction, length=3.0, half_angle_deg=30.0)
    idx = np.indices(esdf.shape[1:]).reshape(3, -1).T
    for b in range(4):
        x = origins[b] + (idx + 0.5) * 0.2
        r = x - apex[b]
        dist = np.linalg.norm(r, axis=1)
        inside = dist <= 3.0
        if np.linalg.norm(direction[b]) > 0:
            cosang = (r @ direction[b]) / np.maximum(dist * np.linalg.norm(direction[b]), 1e-12)
            inside &= (cosang >= math.cos(math.radians(30))) | (dist < 1e-6)
        want = esdf[b].reshape(-1)[inside].min()
        assert got[b] == pytest.approx(want, abs=1e-6)
    # Many cones on chosen maps (several drones sharing one map): cone c reads map_index[c].
    mi = np.array([2, 2, 0, 3, 1, 2])
    ap = origins[mi] + np.array([4.0, 4.0, 1.5]) + rng.uniform(-1, 1, (6, 3))
    dr = rng.normal(size=(6, 3))
    got = q.cone_clearance(esdf, origins, ap, dr, length=3.0, half_angle_deg=30.0, map_index=mi)
    for c in range(6):
        one = q.cone_clearance(esdf, origins, np.repeat(ap[c:c + 1], 4, 0), np.repeat(dr[c:c + 1], 4, 0),
                               length=3.0, half_angle_deg=30.0)
        assert got[c] == one[mi[c]]


def test_last_centre_single_voxel_axis_and_size_checks(device):
    q = EsdfQuery((5, 4, 1), 0.5, device=device)
    esdf = np.arange(20, dtype=np.float32).reshape(1, 5, 4, 1)
    # The last centre (4, 3) is inside the lattice; a one-voxel z axis is constant across it.
    d, g = q.distance(esdf, [[0, 0, 0]], [[2.25, 1.75, 0.1], [0.25, 0.25, 0.4]], [0, 0], outside=-1.0)
    np.testing.assert_allclose(d, [19.0, 0.0])
    assert g[0, 2] == 0.0
    with pytest.raises(ValueError, match="expected 1x5x4x1"):
        q.distance(np.zeros(7, np.float32), [[0, 0, 0]], [[0, 0, 0]], [0])
