"""Quadrotor fleet benchmark (issue 6): physics + control steps per second for N drones,
a captured graph (CUDA graph on GPUs, Warp's CPU graph elsewhere) against plain launches.

One repeat = 10 control periods = 100 physics steps at 500 Hz (0.2 s of flight) for every
drone, with randomised dynamics, wind + Dryden turbulence, VIO odometry and the ESDF
collision test against a shared 20 x 20 x 5 m map at 0.2 m. Drone-steps per second =
N x 100 / median.
"""

from __future__ import annotations

import numpy as np

from . import Benchmark, Case, register

PERIODS = 10


def _sim_case(size: str, device: str) -> Case:
    from rapid_kernels.collision import CollisionMonitor
    from rapid_kernels.esdf import ExactEsdf

    from ..sim.episode import sample_episode
    from ..sim.fleet import QuadrotorFleet
    from ..sim.reference import FigureEight, load_reference

    n_s, mode = size.split(":")
    n = int(n_s)
    shape, res = (100, 100, 25), 0.2
    occ = np.zeros((1,) + shape, np.uint8)
    occ[0, 70:75, :, :] = 1  # a wall, far from the drones
    esdf = ExactEsdf(shape, res, device=device).compute(occ)
    mon = CollisionMonitor(n, esdf, shape, res, [[-10.0, -10.0, 0.0]], device=device)
    fleet = QuadrotorFleet(n, device=device, collision=mon)
    ref = FigureEight(7.0, a=5.0, b=5.0)
    r0 = ref(np.zeros(1))
    fleet.reset(sample_episode(np.arange(n)), pos=np.tile(r0.p, (n, 1)), vel=np.tile(r0.v, (n, 1)),
                yaw=np.full(n, r0.yaw[0]))
    load_reference(fleet, ref, 2000)
    if mode == "graph":
        fleet.capture()
    work = f"{n} drones x {PERIODS * fleet.substeps} physics steps ({PERIODS} control periods), {mode}"
    return Case(size=size, work=work, run=lambda: fleet.step(PERIODS))


register(Benchmark(
    name="sim-fleet",
    description="quadrotor fleet in Newton, controller in the loop: 10 control periods (100 physics steps), "
                "captured graph vs plain launches",
    sizes=[f"{n}:{m}" for n in (1, 64, 1024, 4096) for m in ("graph", "plain")],
    quick_sizes=["1:graph", "1:plain", "64:graph", "64:plain"],
    heavy=["1024:graph", "1024:plain", "4096:graph", "4096:plain"],
    peer_name=None,
    prepare=_sim_case,
))
