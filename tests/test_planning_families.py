"""The whole global planner (plan_classes: topological classes, guided kinodynamic A*,
gated B-spline) on every scene family, two scenes each, jungle and ruins one (issue 5:
"many random scenes of every family"). Every plan reported feasible passes the numpy
reference gate at 5x the kernel's sampling (ruins scene 2 found a body-rate peak the
kernel's samples missed), keeps d_min on the planning map along the curve and, against the
scene's own shapes, d_min less what the voxel map cannot see (covered_case: occupancy
covers every voxel a shape touches, so the true distance is at least the map's less half
a voxel diagonal). Its own file so that pytest-xdist runs it beside the rest."""

import math

import numpy as np
import pytest

from rapid_app.config import FAMILIES, PlannerConfig
from rapid_app.planning.topo import plan_classes
from rapid_kernels import feasibility as fe

from planning_cases import covered_case

CFG = PlannerConfig()


# jungle and ruins take 24 and 10 s a scene to generate: one scene each
SEEDS = {"jungle": (2,), "ruins": (2,)}


@pytest.mark.parametrize("family", FAMILIES)
def test_feasible_plans_of_every_family_keep_the_limits_and_the_clearance(family):
    feasible = 0
    for seed in SEEDS.get(family, (1, 2)):
        sc, m, start, goal = covered_case(family, seed, 0)
        if not (m.is_safe(start[None], CFG.d_min)[0] and m.is_safe(goal[None], CFG.d_min)[0]):
            continue  # a start or goal within d_min of a sub-voxel shape of the covering map
        res, plans = plan_classes(m, start, goal, CFG, rng=np.random.default_rng(seed), family=family,
                                  max_classes=3)
        lim = fe.Limits(f_min=CFG.f_min, heading_speed_min=CFG.heading_speed_min)
        for c in plans:
            if not c.ok:
                assert c.reason and c.reason != "feasible"  # a failure says why
                continue
            feasible += 1
            b = c.bspline
            code, t = fe.check_bspline_reference(b.ctrl, b.dt, limits=lim, esdf=m.gate_grids(), samples_per_span=50)
            assert code[0] == fe.OK, (family, seed, c.homotopy_id, fe.VIOLATION_NAMES[code[0]], t)
            pos = b.evaluate(np.linspace(0.0, b.duration, max(200, int(b.duration / 0.01))))[0]
            np.testing.assert_allclose(pos[[0, -1]], np.stack([start, goal]), atol=1e-6)
            assert m.distance(pos).min() >= CFG.d_min - 1e-6
            d_true = sc.primitives().distance(pos[::4], cutoff=3.0)
            assert d_true.min() >= CFG.d_min - math.sqrt(3) * m.res / 2 - 1e-3, (family, seed, d_true.min())
    assert feasible >= 1, f"{family}: no feasible plan"
