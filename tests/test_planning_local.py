"""Fleet local replanning (rapid_app.planning.local): plans that the replanner accepts
pass the reference gate at fine sampling and start at the drone's state; masked-off
drones are left alone; a blocked line falls back to kinodynamic A* or an EmergencyStop
that brakes along the velocity; the batched step replays as a CUDA graph."""

import numpy as np
import pytest

from local_cases import esdf_of, pillar_maps
from rapid_app.planning import local as lp
from rapid_kernels import bspline as bs
from rapid_kernels.feasibility import EsdfGrids, check_bspline_reference, trilinear_reference

RES = 0.2


def _fleet(B, seed, device, **kw):
    rng = np.random.default_rng(seed)
    occ, org, pos, vel, ref, _ = pillar_maps(B, rng, ahead=(4.0, 5.0))
    esdf = esdf_of(occ, device=device)
    rp = lp.LocalReplanner(B, map_shape=occ.shape[1:], device=device, **kw)
    rp.set_reference(ref)
    return rp, occ, org, pos, vel, esdf


def _walls(occ, org, pos, vel, gap_for=()):
    """A wall 3 m ahead across the whole map; drones in gap_for get a 2 m gap 2-4 m to the left."""
    nx, ny, nz = occ.shape[1:]
    c = (np.indices((nx, ny, nz)).transpose(1, 2, 3, 0) + 0.5) * RES
    occ = np.zeros_like(occ)
    for b in range(occ.shape[0]):
        P = org[b] + c
        u = vel[b] / np.linalg.norm(vel[b])
        w = np.array([-u[1], u[0], 0.0])
        wall = np.abs((P - pos[b]) @ u - 3.0) < 0.25
        if b in gap_for:
            lat = (P - pos[b]) @ w
            wall &= ~((lat > 2.0) & (lat < 4.0))
        occ[b][wall] = 1
    return occ


def test_accepted_plans_pass_the_reference_gate(device):
    B = 16
    rp, occ, org, pos, vel, esdf = _fleet(B, 11, device, global_fallback=False)
    acc = np.zeros((B, 3))
    r = rp.replan(np.ones(B, bool), pos, vel, acc, np.zeros(B), esdf, org)
    ok = np.isin(r.status, [lp.OK, lp.RETRY_1, lp.RETRY_2, lp.RETRY_3])
    assert ok.mean() >= 0.9, r.counts()
    E = esdf.numpy().copy().reshape(occ.shape)
    grids = EsdfGrids(E, org, RES)
    code, _ = check_bspline_reference(r.ctrl[ok], r.dt, limits=rp.limits, esdf=grids, map_index=np.flatnonzero(ok),
                                      samples_per_span=10)
    assert (code == 0).all()
    assert (r.final_code[ok] == 0).all()
    t = np.linspace(0.0, (rp.n - 3) * r.dt, 1501)
    for b in np.flatnonzero(ok):
        p, v, a, _ = (x[0] for x in bs.evaluate_reference(r.ctrl[b], t, r.dt))
        d = trilinear_reference(E[b], org[b], RES, p)[0]
        assert d.min() >= rp.cfg.d_min - 0.02
        assert abs(r.clearance_min[b] - d.min()) < 0.05
        np.testing.assert_allclose(p[0], pos[b], atol=1e-4)
        np.testing.assert_allclose(v[0], vel[b], atol=1e-3)
        np.testing.assert_allclose(a[0], acc[b], atol=1e-2)
    assert np.all(r.costs[ok, 4] > 0) and np.all(np.isfinite(r.costs))


def test_masked_off_drones_are_skipped(device):
    B = 8
    rp, occ, org, pos, vel, esdf = _fleet(B, 12, device, global_fallback=False)
    first = rp.replan(np.ones(B, bool), pos, vel, np.zeros((B, 3)), np.zeros(B), esdf, org)
    mask = np.arange(B) % 2 == 0
    second = rp.replan(mask, pos + 0.1, vel, np.zeros((B, 3)), np.full(B, 0.1), esdf, org)
    assert (second.status[~mask] == lp.SKIPPED).all()
    assert (second.status[mask] != lp.SKIPPED).all()
    np.testing.assert_array_equal(second.ctrl[~mask], first.ctrl[~mask])


def test_blocked_line_global_replan_or_emergency_stop(device):
    B = 4
    rng = np.random.default_rng(13)
    occ, org, pos, vel, ref, _ = pillar_maps(B, rng)
    occ = _walls(occ, org, pos, vel, gap_for=(2, 3))
    esdf = esdf_of(occ, device=device)
    rp = lp.LocalReplanner(B, map_shape=occ.shape[1:], device=device)
    rp.set_reference(ref)
    r = rp.replan(np.ones(B, bool), pos, vel, np.zeros((B, 3)), np.zeros(B), esdf, org)
    # the host A* ran for exactly the drones whose local attempts all failed
    np.testing.assert_array_equal(r.global_requested, np.isin(r.status, [lp.GLOBAL_REPLAN, lp.EMERGENCY_STOP]))
    # no way through the closed walls: brake along the velocity, then hover; or (the
    # optimiser found it within its retries) a feasible plan that slows down short of the wall
    assert (r.status[:2] == lp.EMERGENCY_STOP).any(), r.names()
    t = np.linspace(0.0, (rp.n - 3) * r.dt, 301)
    for b in (0, 1):
        p, v, a, _ = (x[0] for x in bs.evaluate_reference(r.ctrl[b], t, r.dt))
        sp = np.linalg.norm(v, axis=1)
        u = vel[b] / np.linalg.norm(vel[b])
        travel = (p[-1] - pos[b]) @ u
        np.testing.assert_allclose(p[0], pos[b], atol=1e-4)
        assert r.clearance_min[b] >= rp.cfg.d_min  # it stops short of the wall
        if r.status[b] != lp.EMERGENCY_STOP:
            assert r.status[b] in (lp.OK, lp.RETRY_1, lp.RETRY_2, lp.RETRY_3) and r.final_code[b] == 0
            assert ((p - pos[b]) @ u).max() < 3.0 - 0.25 - rp.cfg.d_min + 0.05 and sp[-1] < sp[0]
            continue
        np.testing.assert_allclose(sp[0], np.linalg.norm(vel[b]), rtol=1e-3)
        assert np.all(np.diff(sp) <= 1e-4) and sp[-1] < 1e-3
        assert np.linalg.norm(a, axis=1).max() <= rp.cfg.a_max
        stop = np.linalg.norm(vel[b]) ** 2 / (2 * rp.a_stop)
        assert abs(travel - stop) < 0.1
    # a gap the local optimiser cannot find from the straight line, A* can: at least one
    # drone flies through it; any GLOBAL_REPLAN plan passes the gate
    assert (r.status[2:] == lp.GLOBAL_REPLAN).any(), r.names()
    gr = r.status == lp.GLOBAL_REPLAN
    assert (r.final_code[gr] == 0).all()
    assert (r.clearance_min[gr] >= rp.cfg.d_min).all()


def test_without_fallback_exhausted_drones_stop(device):
    B = 2
    rng = np.random.default_rng(14)
    occ, org, pos, vel, ref, _ = pillar_maps(B, rng)
    occ = _walls(occ, org, pos, vel)
    esdf = esdf_of(occ, device=device)
    rp = lp.LocalReplanner(B, map_shape=occ.shape[1:], device=device, global_fallback=False)
    rp.set_reference(ref)
    r = rp.replan(np.ones(B, bool), pos, vel, np.zeros((B, 3)), np.zeros(B), esdf, org)
    assert not r.global_requested.any()
    # closed walls: each drone ends with an E-stop, or a feasible plan that slows down short of the wall
    assert (r.status == lp.EMERGENCY_STOP).any(), r.names()
    t = np.linspace(0.0, (rp.n - 3) * r.dt, 301)
    for b in np.flatnonzero(r.status != lp.EMERGENCY_STOP):
        assert r.status[b] in (lp.OK, lp.RETRY_1, lp.RETRY_2, lp.RETRY_3) and r.final_code[b] == 0
        p = bs.evaluate_reference(r.ctrl[b], t, r.dt)[0][0]
        u = vel[b] / np.linalg.norm(vel[b])
        assert ((p - pos[b]) @ u).max() < 3.0 - 0.25 - rp.cfg.d_min + 0.05


def test_step_replays_as_a_cuda_graph(device):
    import warp as wp

    if not wp.get_device(device).is_cuda:
        pytest.skip("CUDA graphs need a CUDA device")
    B = 16
    rp, occ, org, pos, vel, esdf = _fleet(B, 15, device, global_fallback=False)
    args = (np.ones(B, bool), pos, vel, np.zeros((B, 3)), np.zeros(B), esdf, org)
    plain = rp.replan(*args)
    graph = rp.replan(*args, use_graph=True)
    again = rp.replan(*args, use_graph=True)
    assert rp._graph is not None
    for g in (graph, again):
        np.testing.assert_array_equal(g.status, plain.status)
        np.testing.assert_allclose(g.ctrl, plain.ctrl, atol=1e-5)


def test_bad_reference_is_refused():
    rp = lp.LocalReplanner(2, map_shape=(20, 20, 10))
    with pytest.raises(ValueError, match="control points"):
        rp.set_reference([np.zeros((2, 3)), np.zeros((5, 3))])
    with pytest.raises(ValueError, match="splines for"):
        rp.set_reference([np.zeros((5, 3))])


def test_config_weights_reach_the_optimiser(device):
    """planner.local_opt_w_*: the replanner's parameters take them, and they act: a 20x
    smoothness weight gives the first-attempt plans round the pillars less jerk (third
    differences of the control points) than the default."""
    from rapid_app.config import PlannerConfig

    cfg = PlannerConfig(local_opt_w_smooth=200.0, local_opt_w_feasibility=30.0, local_opt_w_end=0.25,
                        local_opt_w_end_vel=0.05)
    B = 16
    jerk = {}
    for name, c in (("default", PlannerConfig()), ("smooth", cfg)):
        rp, occ, org, pos, vel, esdf = _fleet(B, 11, device, global_fallback=False, cfg=c)
        if name == "smooth":
            p = rp.params
            assert (p.w_smooth, p.w_feasibility, p.w_end, p.w_end_vel) == (200.0, 30.0, 0.25, 0.05)
        r = rp.replan(np.ones(B, bool), pos, vel, np.zeros((B, 3)), np.zeros(B), esdf, org)
        first = r.status == lp.OK
        assert first.sum() >= B // 2, r.counts()
        d3 = np.diff(r.ctrl[first], 3, axis=1)
        jerk[name] = float(np.median((d3 ** 2).sum((1, 2))))
    assert jerk["smooth"] < 0.5 * jerk["default"], jerk
