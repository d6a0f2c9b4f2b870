"""Multi-map fleets (issue 7): the episodes of several maps fly as one fleet, each drone
in its own map's frame, seeing, colliding with and reading d_clear from its own map."""

from pathlib import Path

import numpy as np
import pytest

from rapid_app.config import load_config

TWO_MAPS = str(Path(__file__).parent / "data" / "tiny_generate_2maps.yaml")
STEPS = 30  # 1.5 s of flight: enough for the delayed frames and a few replans


@pytest.fixture(scope="module")
def two_plans():
    from rapid_app.pipeline.loop import plan_map
    from rapid_app.pipeline.workplan import make_workplan

    # No moving obstacles: the collision distance below is then a function of position alone.
    cfg = load_config(TWO_MAPS, ["scenes.dynamic_share=0.0"])
    jobs = make_workplan(cfg, families=cfg.generate.families)
    plans = [plan_map(job, cfg, device="cpu", log=lambda m: None) for job in jobs]
    assert sorted(p.job.family for p in plans) == ["office", "warehouse"] and all(p.episodes for p in plans)
    return cfg, plans


@pytest.mark.parametrize("mode", ["analytic", "sgm"])
def test_map_cameras_render_each_drones_own_map(two_plans, mode):
    """Camera of a two-map fleet: drone j's frame equals a one-map camera of map j at the
    same pose (same noise stream: map seed, place among the map's drones), and the two
    maps' frames differ (drone 1 does not see map 0). In sgm mode the fleet matches both
    maps' pairs in one batched SGM; each one-map camera matches its own."""
    import dataclasses

    from rapid_app.pipeline.loop import _MapCameras, camera_pose, yaw_quat
    from rapid_app.sensors.depth_camera import DepthCamera

    cfg, plans = two_plans
    s_cfg = dataclasses.replace(cfg.sensor, depth_mode=mode)
    starts = np.stack([p.episodes[0].start for p in plans])
    cp, cq = camera_pose(starts, yaw_quat(np.zeros(2)))
    cams = _MapCameras(plans, [1, 1], s_cfg, device="cpu", keep_analytic=False)
    assert (cams.sgm is not None) == (mode == "sgm")
    z = np.zeros((2, 3))
    for k in range(3):  # past the frame delay, so frames are real
        fleet_depth = cams.step(cp, cq, t=0.05 * k, frame=k, speed=np.zeros(2), cam_vel=z, cam_omega=z)
    assert cams.valid.all() and (fleet_depth > 0).any(axis=(1, 2)).all()
    for j, plan in enumerate(plans):
        one = DepthCamera(plan.scene, 1, s_cfg, device="cpu", seed=plan.job.scene_seed % (2**31 - 2))
        for k in range(3):
            d = np.asarray(one.step(cp[j:j + 1], cq[j:j + 1], frame=k, speed=np.zeros(1), cam_vel=z[:1],
                                    cam_omega=z[:1]))
        np.testing.assert_array_equal(fleet_depth[j], d[0])
    # Drone 1 at drone 0's pose, rendered in map 1, is not map 0's picture.
    other = DepthCamera(plans[1].scene, 1, s_cfg, device="cpu", seed=plans[1].job.scene_seed % (2**31 - 2))
    assert not np.array_equal(np.asarray(other.capture(cp[:1], cq[:1])), fleet_depth[:1])


@pytest.mark.parametrize("delay_s", [0.0, 0.05, 0.1])
def test_map_cameras_delay_line_matches_the_cameras_own(two_plans, delay_s, device):
    """The fleet camera keeps the delay line itself (collect capture k - 1, then submit k:
    the order the CUDA side stream runs in). Frame, valid, kept share, analytic twin and RGB
    of each step are those of the capture delay_s earlier, as DepthCamera.step's ring and
    its own last_kept / rgb of that capture give them, with moving poses. On CUDA the fleet
    camera's captures run on the side stream, the one-map cameras' on the default one."""
    import dataclasses

    from rapid_app.pipeline.loop import _MapCameras, camera_pose, yaw_quat
    from rapid_app.sensors.depth_camera import DepthCamera

    cfg, plans = two_plans
    s_cfg = dataclasses.replace(cfg.sensor, depth_mode="sgm", frame_delay_s=delay_s, rgb=True)
    d = int(round(delay_s * s_cfg.rate_hz))
    starts = np.stack([p.episodes[0].start for p in plans])
    cams = _MapCameras(plans, [1, 1], s_cfg, device=device, keep_analytic=True)
    assert cams.delay_frames == d and (cams.side is None) == (d == 0)
    ones = [DepthCamera(p.scene, 1, s_cfg, device=device, seed=p.job.scene_seed % (2**31 - 2)) for p in plans]
    for cam in ones:
        cam.keep_analytic = True
    hist = []  # per step: each map's (kept, rgb) of that step's capture
    z = np.zeros((2, 3))
    for k in range(4):
        cp, cq = camera_pose(starts + [0.3 * k, 0.0, 0.0], yaw_quat(np.full(2, 0.2 * k)))
        kw = dict(frame=k, speed=np.full(2, 2.0), cam_vel=z + [2.0, 0.0, 0.0], cam_omega=z)
        got = cams.step(cp, cq, t=0.05 * k, **kw)
        hist.append([])
        for j, cam in enumerate(ones):
            one = {a: b[j:j + 1] for a, b in kw.items() if a != "frame"}
            want = np.asarray(cam.step(cp[j:j + 1], cq[j:j + 1], frame=k, **one))
            hist[-1].append((cam.last_kept.copy(), cam.rgb.copy()))
            np.testing.assert_array_equal(got[j], want[0])
            np.testing.assert_array_equal(cams.analytic_delayed[j], np.asarray(cam.analytic_delayed)[0])
            assert cams.valid[j] == cam.delay.valid[0] == (k >= d)
            if k >= d:  # (before a frame exists the kept share is not read: valid is False)
                np.testing.assert_array_equal(cams.kept[j:j + 1], hist[k - d][j][0])
                np.testing.assert_array_equal(cams.rgb_delayed[j], hist[k - d][j][1][0])
            else:
                assert not cams.rgb_delayed[j].any()
    assert (got > 0).any()
    cams.close()


def test_privileged_clearance_reads_each_drones_own_map(two_plans):
    """d_clear of a two-map fleet equals each map's own one-map query."""
    from rapid_app.pipeline.loop import _PrivilegedClearance
    from rapid_kernels.query import EsdfQuery

    _, plans = two_plans
    rng = np.random.default_rng(0)
    owner = np.array([0, 1, 1, 0, 1])
    pos = np.stack([np.r_[rng.uniform(-10, 10, 2), rng.uniform(1, 3)] for _ in owner])
    vel = rng.normal(size=(len(owner), 3))
    kw = dict(length=5.0, half_angle_deg=30.0, empty=8.0)
    got = _PrivilegedClearance([p.gmap for p in plans], owner, device="cpu")(pos, vel, **kw)
    for j, p in enumerate(plans):
        g = p.gmap.grid
        q = EsdfQuery(g.shape, g.resolution, batch=1, device="cpu")
        m = owner == j
        want = q.cone_clearance(p.gmap.esdf.esdf, [g.origin], pos[m], vel[m], map_index=np.zeros(m.sum(), np.int32),
                                **kw)
        np.testing.assert_array_equal(got[m], want)


@pytest.fixture(scope="module")
def two_map_flight(two_plans):
    from rapid_app.pipeline.loop import fly
    from rapid_app.pipeline.run import schema_for

    cfg, plans = two_plans
    return fly(plans, cfg, schema_for(cfg), device="cpu", max_steps=STEPS)


def test_spilled_records_equal_the_in_memory_flight(two_plans, two_map_flight, tmp_path):
    """With the image fields spilled to scratch files (a 0-byte budget) the same fleet
    logs the same episodes, array for array; the spilled fields come back as read-only
    maps and the scratch folder holds no file (unlinked at creation)."""
    from rapid_app.pipeline.loop import fly
    from rapid_app.pipeline.run import schema_for
    from rapid_app.pipeline.spill import SPILL_FIELDS

    cfg, plans = two_plans
    eps = fly(plans, cfg, schema_for(cfg), device="cpu", max_steps=STEPS, scratch=tmp_path / "scratch", spill_bytes=0)
    assert not list((tmp_path / "scratch").iterdir())
    for a, b in zip(two_map_flight, eps, strict=True):
        assert a.meta == b.meta and sorted(a.steps) == sorted(b.steps)
        for k in a.steps:
            np.testing.assert_array_equal(a.steps[k], b.steps[k], err_msg=k)
            assert b.steps[k].flags.writeable == (k not in SPILL_FIELDS)


def test_two_map_fleet_logs_each_episode_in_its_own_map(two_plans, two_map_flight):
    """One fleet of both maps' episodes: one episode per map in fleet order, tagged with its
    map; starts, goals and every logged position inside that map's bounds, starting at its
    own start; the logged true clearance is the distance to that map's primitives."""
    import warp as wp

    from rapid_kernels.collision import CollisionMonitor

    cfg, plans = two_plans
    eps = two_map_flight
    assert [e.meta["episode_id"] for e in eps] == [p.episodes[0].episode_id for p in plans]
    for ep, plan in zip(eps, plans):
        m, s = ep.meta, ep.steps
        assert m["scene_seed"] == plan.job.scene_seed and m["scene_family"] == plan.job.family
        assert m["scene_hash"] == plan.scene.scene_hash and s["t"].shape == (STEPS,)
        lo, hi = plan.scene.bounds()
        pos = s["ground_truth/position"].astype(np.float64)
        for pt in (pos, s["odom/position"], np.array([m["start_pose"]["position"], m["goal_pose"]["position"]])):
            assert ((pt >= lo) & (pt <= hi)).all()
        np.testing.assert_allclose(pos[0], plan.episodes[0].start, atol=0.05)
        goal = np.asarray(m["goal_pose"]["position"])
        np.testing.assert_allclose(s["goal_vector"], goal - s["odom/position"], atol=1e-4)
        # The clearance the fleet logged is this map's, recomputed at the logged positions.
        T = len(pos)
        col = CollisionMonitor.exact(T, plan.scene.primitives("cpu"), None, threshold=cfg.sim.collision_distance,
                                     cutoff=4.0, bin_size=2.0, dt=1.0 / cfg.data.physics_hz, device="cpu")
        q = np.zeros((T, 7), np.float32)
        q[:, :3] = pos
        q[:, 6] = 1.0
        col.update(wp.array(q, dtype=wp.transform, device="cpu"), wp.zeros(1, dtype=wp.int32, device="cpu"))
        np.testing.assert_allclose(s["safety/min_distance"], col.dist.numpy(), atol=1e-4)
        assert (s["depth_seq"][-1] > 0).any()  # the drone sees something of its map


def test_logged_rows_are_each_steps_own_values(two_map_flight):
    """Each logged row holds its step's value, not a view of a buffer the loop overwrites
    later: the plan costs change from replan to replan (10 Hz, every second 20 Hz step) and
    equal rows come in the replan's pairs; the replan flag marks those steps."""
    for ep in two_map_flight:
        s = ep.steps
        costs = s["planning/costs"]
        trig = s["planning/replan_triggered"]
        assert trig[0] and trig.sum() >= 2 and ep.meta["num_replans"] == trig.sum()
        starts = np.flatnonzero(trig)
        assert len(np.unique(costs[starts], axis=0)) > 1  # (the old per-drone record logged the last replan's)
        for a, b in zip(starts, np.r_[starts[1:], len(costs)]):
            assert (costs[a:b] == costs[a]).all()  # held between replans


def test_fleet_record_rows_grow_and_each_drone_keeps_its_steps():
    """The batched step record: drones leave at different steps, the buffers grow past
    their first 32 rows, values are cast to the field's dtype, and each drone's episode is
    its own rows in step order; a row past the flight's rows is refused."""
    from types import SimpleNamespace

    from rapid_app.pipeline.loop import _FleetRecord

    fields = {"t": SimpleNamespace(dtype="float32"), "v": SimpleNamespace(dtype="int16")}
    rec = _FleetRecord(3, 80, fields)
    ends = [80, 5, 47]  # rows logged per drone
    for k in range(80):
        ids = np.array([i for i in range(3) if k < ends[i]])
        rec.add(ids, {"t": np.full(ids.size, k * 0.05), "v": np.stack([ids * 1000 + k, -ids], axis=1)})
    rec.terminal[:] = [1, 2, 3]
    for i in range(3):
        tr = rec.track(i)
        assert tr.steps["t"].dtype == np.float32 and tr.steps["v"].dtype == np.int16
        np.testing.assert_array_equal(tr.steps["t"], (np.arange(ends[i]) * 0.05).astype(np.float32))
        np.testing.assert_array_equal(tr.steps["v"][:, 0], i * 1000 + np.arange(ends[i]))
        assert (tr.steps["v"][:, 1] == -i).all()
    assert [rec.track(i).terminal for i in range(3)] == ["GOAL_REACHED", "COLLISION", "TIMEOUT"]
    with pytest.raises(IndexError, match="past the 80 rows"):
        rec.add(np.array([0]), {"t": np.zeros(1), "v": np.zeros((1, 2))})
    # consecutive drones at different rows (not a block): each still gets its own next row
    r2 = _FleetRecord(2, 8, fields)
    r2.add(np.array([0]), {"t": [1.0], "v": [[1, 1]]})
    r2.add(np.array([0, 1]), {"t": [2.0, 3.0], "v": [[2, 2], [3, 3]]})
    np.testing.assert_array_equal(r2.track(0).steps["t"], [1.0, 2.0])
    np.testing.assert_array_equal(r2.track(1).steps["t"], [3.0])
