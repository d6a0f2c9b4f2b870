"""Kernels against references: exact occupancy, signed distance, ray casting, bounds."""

import numpy as np
import pytest

from rapid_kernels.geometry import PrimitiveSet
from rapid_kernels.raycast import MeshHandle, raycast_reference
from rapid_kernels.reference import inside_primitive, occupancy_reference
from rapid_kernels.shapes import (primitive_aabbs, quat_from_axis_angle, quat_to_matrix, quat_wxyz_to_xyzw,
                                  quat_xyzw_to_wxyz)
from rapid_kernels.types import BOX, CONE, CYLINDER, SPHERE, GridSpec


def random_prims(rng, n, extent=4.0):
    kind = rng.integers(0, 4, n)
    pos = rng.uniform(-extent, extent, (n, 3))
    quat = quat_from_axis_angle(rng.normal(size=(n, 3)), rng.uniform(0, 2 * np.pi, n))
    params = np.zeros((n, 4))
    params[:, :3] = rng.uniform(0.1, 1.2, (n, 3))
    cones = kind == CONE
    params[cones, rng.integers(0, 2, cones.sum())] *= rng.integers(0, 2, cones.sum())  # some pointed
    return kind, pos, quat, params


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_occupancy_matches_point_in_shape_reference(device, seed):
    rng = np.random.default_rng(seed)
    kind, pos, quat, params = random_prims(rng, 50)
    grid = GridSpec((-5.1, -4.9, -5.0), 0.13, (78, 76, 77))
    occ = PrimitiveSet(kind, pos, quat, params, device=device).occupancy(grid, bin_size=1.5).numpy()
    ref = occupancy_reference(kind, pos, quat, params, grid)
    # Voxel centres within 1e-4 m of a surface may go either way in float32.
    amb = occupancy_reference(kind, pos, quat, params, grid, 1e-4) != occupancy_reference(kind, pos, quat, params, grid, -1e-4)
    assert ref.sum() > 10000
    assert np.array_equal(occ[~amb], ref[~amb])
    assert amb.mean() < 1e-3


def test_occupancy_with_margin_matches_grown_shapes(device):
    rng = np.random.default_rng(5)
    kind, pos, quat, params = random_prims(rng, 25)
    grid = GridSpec((-6, -6, -6), 0.2, (60, 60, 60))
    occ = PrimitiveSet(kind, pos, quat, params, device=device).occupancy(grid, margin=0.5).numpy()
    ref = occupancy_reference(kind, pos, quat, params, grid, pad=0.5)
    amb = occupancy_reference(kind, pos, quat, params, grid, 0.5 + 1e-4) != occupancy_reference(kind, pos, quat, params, grid, 0.5 - 1e-4)
    assert np.array_equal(occ[~amb], ref[~amb])


def test_signed_distance_analytic(device):
    # A unit sphere at the origin, a box 2x1x0.5 (half 1, 0.5, 0.25) at x = 5.
    ps = PrimitiveSet([SPHERE, BOX], [[0, 0, 0], [5, 0, 0]], [[0, 0, 0, 1]] * 2,
                      [[1, 0, 0, 0], [1, 0.5, 0.25, 0]], device=device)
    pts = np.array([[0, 0, 0], [2, 0, 0], [0, 0, 1.5], [5, 0, 0], [5, 0, 1.25], [7, 1.5, 0], [2.5, 0, 0]])
    want = np.array([-1, 1, 0.5, -0.25, 1.0, np.hypot(1, 1), 1.5])
    np.testing.assert_allclose(ps.distance(pts, cutoff=10.0), want, atol=1e-5)
    # Cut off beyond the cutoff; own object excluded on request.
    assert ps.distance([[0, 0, 30]], cutoff=2.0)[0] == pytest.approx(2.0)
    assert ps.distance([[0, 0, 0]], cutoff=10.0, exclude_obj=[0])[0] == pytest.approx(4.0, abs=1e-5)


def test_distance_sign_and_lipschitz_on_random_shapes(device):
    rng = np.random.default_rng(7)
    kind, pos, quat, params = random_prims(rng, 40)
    ps = PrimitiveSet(kind, pos, quat, params, device=device)
    pts = rng.uniform(-5, 5, (4000, 3))
    d = ps.distance(pts, cutoff=20.0)
    R = quat_to_matrix(quat)
    inside = np.zeros(len(pts), bool)
    for k in range(len(kind)):
        inside |= inside_primitive(int(kind[k]), params[k], (pts - pos[k]) @ R[k])
    clear = np.abs(d) > 1e-4
    assert np.array_equal((d < 0)[clear], inside[clear])
    # Outside every shape the exact distance is 1-Lipschitz and a ball of that radius is
    # free: sample points on the ball's surface must not be inside any shape.
    out = np.nonzero(d > 0.05)[0][:200]
    dirs = rng.normal(size=(out.size, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    probe = pts[out] + dirs * (d[out, None] * 0.999)
    d2 = ps.distance(probe, cutoff=20.0)
    assert (d2 >= -1e-4).all()
    assert (np.abs(d2 - d[out]) <= d[out] * 0.999 + 1e-4).all()


def test_aabbs_are_tight_bounds():
    rng = np.random.default_rng(3)
    kind, pos, quat, params = random_prims(rng, 60)
    lo, hi = primitive_aabbs(kind, pos, quat, params)
    R = quat_to_matrix(quat)
    for k in range(len(kind)):
        span = hi[k] - lo[k]
        pts = lo[k] + rng.uniform(-0.05, 1.05, (20000, 3)) * span
        inside = inside_primitive(int(kind[k]), params[k], (pts - pos[k]) @ R[k])
        assert inside.any()
        assert (pts[inside] >= lo[k] - 1e-9).all() and (pts[inside] <= hi[k] + 1e-9).all()
    # Tight: a fine tessellation (surface points) reaches every face of the bounds.
    from rapid_app.scenes.mesh import tessellate

    mesh = tessellate(kind, pos, quat, params, np.arange(len(kind)), segments=128)
    vp = np.zeros(len(mesh.vertices), int)
    vp[mesh.faces.ravel()] = np.repeat(mesh.face_prim, 3)
    for k in range(len(kind)):
        v = mesh.vertices[vp == k]
        tol = 1e-3 * max(params[k, :3].max(), 1e-3) + 1e-5
        np.testing.assert_allclose(v.min(0), lo[k], atol=tol)
        np.testing.assert_allclose(v.max(0), hi[k], atol=tol)


def test_raycast_matches_brute_force(device):
    from rapid_app.scenes.mesh import tessellate

    rng = np.random.default_rng(11)
    kind, pos, quat, params = random_prims(rng, 12, extent=3.0)
    mesh = tessellate(kind, pos, quat, params, np.arange(12), segments=8)
    o = rng.uniform(-6, 6, (300, 3))
    d = rng.uniform(-3, 3, (300, 3)) - o  # aimed into the cluster of shapes
    t, f = MeshHandle(mesh.vertices, mesh.faces, device=device).cast(o, d, max_t=50.0)
    tr, fr = raycast_reference(mesh.vertices, mesh.faces, o, d, max_t=50.0)
    assert (fr >= 0).sum() > 60
    assert np.array_equal(f >= 0, fr >= 0)
    np.testing.assert_allclose(t, tr, atol=1e-4)


def test_mesh_vertices_lie_on_primitive_surfaces(device):
    from rapid_app.scenes.mesh import tessellate

    rng = np.random.default_rng(2)
    kind, pos, quat, params = random_prims(rng, 30)
    mesh = tessellate(kind, pos, quat, params, np.arange(30))
    ps = PrimitiveSet(kind, pos, quat, params, device=device)
    own = mesh.face_obj[np.argsort(mesh.faces[:, 0])]
    # Each vertex's distance to its own primitive alone is ~0 (inscribed polygons).
    vert_prim = np.zeros(len(mesh.vertices), int)
    vert_prim[mesh.faces.ravel()] = np.repeat(mesh.face_prim, 3)
    for k in (BOX, CYLINDER, SPHERE, CONE):
        sel = np.nonzero(kind[vert_prim] == k)[0]
        if sel.size == 0:
            continue
        single = [PrimitiveSet(kind[i:i + 1], pos[i:i + 1], quat[i:i + 1], params[i:i + 1], device=device)
                  for i in range(30)]
        d = np.array([single[vert_prim[v]].distance(mesh.vertices[v:v + 1])[0] for v in sel[:200]])
        assert np.abs(d).max() < 1e-4, k
    assert own.shape[0] == mesh.faces.shape[0] and ps.n == 30


def test_quaternion_order_conversion():
    q_xyzw = quat_from_axis_angle([0, 0, 1], np.pi / 2)
    q_wxyz = quat_xyzw_to_wxyz(q_xyzw)
    np.testing.assert_allclose(q_wxyz, [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    np.testing.assert_allclose(quat_wxyz_to_xyzw(q_wxyz), q_xyzw)
    # The rotation itself: +x goes to +y for a +90 deg yaw.
    np.testing.assert_allclose(quat_to_matrix(q_xyzw) @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_grid_spec_centres_and_errors():
    g = GridSpec((-1.0, 0.0, 2.0), 0.5, (4, 2, 3))
    c = g.centres()
    np.testing.assert_allclose(c[0, 0, 0], [-0.75, 0.25, 2.25])
    np.testing.assert_allclose(c[3, 1, 2], [0.75, 0.75, 3.25])
    assert np.array_equal(g.index_of([[0.74, 0.76, 3.26]]), [[3, 1, 2]])
    with pytest.raises(ValueError, match="resolution"):
        GridSpec((0, 0, 0), 0.0, (1, 1, 1))


def test_quat_from_matrix_round_trip():
    from rapid_kernels.shapes import quat_from_matrix
    rng = np.random.default_rng(12)
    q = quat_from_axis_angle(rng.normal(size=(200, 3)), rng.uniform(0, 2 * np.pi, 200))
    back = quat_from_matrix(quat_to_matrix(q))
    np.testing.assert_allclose(np.abs(np.sum(back * q, axis=1)), 1.0, atol=1e-12)  # same rotation (q or -q)
    np.testing.assert_allclose(quat_to_matrix(back), quat_to_matrix(q), atol=1e-12)
