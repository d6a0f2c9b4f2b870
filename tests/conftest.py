"""Shared fixtures: the devices to test on and a session-wide Warp kernel warm-up."""

import os

import numpy as np
import pytest

os.environ.setdefault("RAPID_WARP_VERBOSE", "")
import rapid_kernels  # noqa: E402,F401  (configures Warp logging)

from rapid_app.device import available_devices  # noqa: E402

DEVICES = available_devices()


@pytest.fixture(scope="session", autouse=True)
def warm_kernels():
    """Compile (or load from ~/.cache/warp) every kernel module once per session and device."""
    from rapid_kernels.geometry import PrimitiveSet
    from rapid_kernels.raycast import MeshHandle
    from rapid_kernels.delay import FrameDelay
    from rapid_kernels.depth import DepthRenderer
    from rapid_kernels.dynamic import obstacle_positions
    from rapid_kernels.imu import Imu
    from rapid_kernels.noise import add_depth_noise
    from rapid_kernels.esdf import ExactEsdf
    from rapid_kernels.localmap import IncrementalEsdf
    from rapid_kernels.wavefront import WavefrontEsdf
    from rapid_kernels.temporal import DepthHistory, MotionHistory
    from rapid_kernels.occupancy import Intrinsics, OccupancyMaps
    from rapid_kernels.query import EsdfQuery
    from rapid_kernels.sgm import Sgm, SgmParams, disparity_to_depth
    from rapid_kernels.stereo import StereoRenderer
    from rapid_kernels.types import BOX, GridSpec
    from rapid_kernels import bspline
    from rapid_kernels.feasibility import EsdfGrids, FeasibilityGate
    from rapid_kernels.actions import ActionKernels

    for dev in DEVICES:
        ps = PrimitiveSet([BOX], [[0, 0, 0]], [[0, 0, 0, 1]], [[1, 1, 1, 0]], device=dev)
        ps.occupancy(GridSpec((-1, -1, -1), 0.5, (4, 4, 4)))
        ps.distance(np.zeros((1, 3)))
        MeshHandle(np.eye(3), [[0, 1, 2]], device=dev).cast(np.zeros((1, 3)), [[1, 1, 1]])
        obstacle_positions([[0, 0, 0]], [[1, 0, 0]], [0.0], [0.0], [0.0], [[1, 0, 0]], [0.0], device=dev)
        occ = np.zeros((1, 4, 4, 4), np.uint8)
        occ[0, 1, 1, 1] = 1
        esdf = ExactEsdf((4, 4, 4), 0.1, device=dev).compute(occ)
        EsdfQuery((4, 4, 4), 0.1, device=dev).distance(esdf, [[0, 0, 0]], [[0.2, 0.2, 0.2]], [0])
        om = OccupancyMaps((4, 4, 4), 0.1, device=dev)
        om.integrate(np.ones((1, 2, 2), np.float32), np.zeros((1, 3)), np.array([[0, 0, 0, 1.0]]),
                     Intrinsics(1.0, 1.0, 1.0, 1.0, 2, 2))
        IncrementalEsdf((4, 4, 4), 0.1, 0.2, device=dev).update(om.state())
        wf = WavefrontEsdf((4, 4, 4), 0.1, 0.2, device=dev)
        wf.update(om.state())
        wf.update(om.state(), shifts=[[1, 0, 0]])
        dh = DepthHistory(1, 2, Intrinsics(2.0, 2.0, 1.0, 1.0, 2, 2), device=dev)
        dh.push(np.ones((1, 2, 2), np.float32), [[0, 0, 0]], [[0, 0, 0, 1.0]])
        dh.aligned()
        MotionHistory(1, 2, device=dev).push([[0, 0, 0]], [[0, 0, 0]], [[0, 0, 0, 1.0]])
        r = DepthRenderer([BOX], [[3, 0, 0]], [[0, 0, 0, 1]], [[1, 1, 1, 0]], [0], Intrinsics(1, 1, 1, 1, 2, 2), device=dev)
        d, h = r.render([[0, 0, 0]], [[0, 0, 0, 1]])
        add_depth_noise(d, h, [0.0], device=dev)
        Imu(1, device=dev).sample([[0, 0, 0, 1.0]], [[0, 0, 0.0]], [[0, 0, 0.0]])
        StereoRenderer([BOX], [[3, 0, 0]], [[0, 0, 0, 1]], [[1, 1, 1, 0]], [0], [0.5], [1], Intrinsics(1, 1, 1, 1, 2, 2),
                       device=dev).render([[0, 0, 0]], [[0, 0, 0, 1]], rgb=True, rain=1.0)
        FrameDelay(1, 2, 2, 1, device=dev).push(np.zeros((1, 2, 2)))
        Sgm(1, 8, 8, params=SgmParams(num_disp=4), device=dev).disparity(np.zeros((1, 8, 8)), np.zeros((1, 8, 8)))
        Sgm(1, 8, 8, device=dev).disparity(np.zeros((1, 8, 8)), np.zeros((1, 8, 8)))  # default 64: own kernels
        disparity_to_depth(np.ones((1, 8, 8)), 10.0, 0.1, out_size=4, device=dev)
        # Quadrotor fleet: Newton's solver modules and our controller/actuator/wind/odometry/
        # collision kernels, plain and captured (Newton compiles 20-40 s cold).
        from rapid_app.sim.fleet import QuadrotorFleet
        from rapid_kernels.collision import CollisionMonitor

        fleet = QuadrotorFleet(2, device=dev, collision=CollisionMonitor(2, esdf, (4, 4, 4), 0.1, [[0, 0, 0]],
                                                                          device=dev))
        fleet.step(1)
        fleet.capture()
        fleet.step(1)
        bspline.evaluate(np.zeros((1, 4, 3)), [0.0], 0.1, device=dev)
        grids = EsdfGrids(np.ones((1, 4, 4, 4), np.float32), np.zeros((1, 3)), 0.1)
        FeasibilityGate(device=dev).check_bspline(np.zeros((1, 4, 3)), 0.1, esdf=grids)
        FeasibilityGate(device=dev).check_waypoints(np.zeros((1, 4, 3)), 0.1, esdf=grids)
        ak = ActionKernels(1, device=dev)
        ak.horizon([1.0], [1.0])
        ak.to_cylindrical(np.zeros((1, 20, 3)), np.zeros((1, 3)), [0.0], [10])
        ak.to_cartesian(np.zeros((1, 20)), np.zeros((1, 20)), np.zeros((1, 3)), [0.0], [10])
        ak.speed_profile(np.ones((1, 4, 4, 4), np.float32), np.zeros((1, 3)), 0.1, (4, 4, 4), np.zeros((1, 20, 3)),
                         np.zeros((1, 3)), [10], [0.0], v_max=8.0, a_max=10.0)
        ak.perturb(np.array([[1.0, 0, 0, 0]]), [0.0], np.zeros((1, 20)), np.zeros((1, 2)))
        from rapid_app.planning.local import LocalReplanner

        lr = LocalReplanner(1, map_shape=(4, 4, 4), resolution=0.1, global_fallback=False, device=dev)
        lr.replan([True], [[0.2, 0.2, 0.2]], np.zeros((1, 3)), np.zeros((1, 3)), [0.0], np.ones((1, 4, 4, 4)),
                  np.zeros((1, 3)))
        lr.opt.cost_and_grad(np.ones((1, 4, 4, 4)), np.zeros((1, 3)), np.zeros((1, lr.n, 3)),
                             np.zeros((1, 10)), np.zeros((1, 3)), np.zeros((1, 3)))
    yield


@pytest.fixture(params=DEVICES)
def device(request):
    return request.param
