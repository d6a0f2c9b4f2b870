"""Twentieth-session A/B on a GPU: the y / x window passes on floats or on packed 16-bit
pairs (ExactEsdf window_packed), 4 or 8 voxels a thread (window_qb), on the local and
global maps, then the whole local-fleet "full" update. Every variant's field must equal
the first one's.
Usage: python .ci/gpu_esdf_fleet4.py cuda:0 [B]"""
import sys

import numpy as np
import warp as wp
from esdf_ab_common import fleet_setup as _fleet_setup
from esdf_ab_common import timed as _timed

from rapid_app.bench.cases import _scene_occupancy
from rapid_app.mapping.local_map import LocalMapFleet
from rapid_kernels.esdf import ExactEsdf

wp.config.quiet = True
dev = sys.argv[1] if len(sys.argv) > 1 else "cuda:0"
B = int(sys.argv[2]) if len(sys.argv) > 2 else 1024


def timed(f, reps=20):
    return _timed(dev, f, reps)


def fleet_setup(fleet):
    return _fleet_setup(fleet, dev, B)


VARIANTS = [(False, 4), (True, 4), (True, 8), (False, 4), (True, 4)]  # (window_packed, window_qb)


def ab(label, shape, res, batch, state, trunc):
    ref = None
    for packed, qb in VARIANTS:
        e = ExactEsdf(shape, res, batch=batch, device=dev, method="scan", window_packed=packed, window_qb=qb)
        out = wp.empty(state.size, dtype=float, device=dev)
        ms = timed(lambda: e.compute(state, truncation=trunc, far=trunc, out=out))
        got = out.numpy()
        same = "" if ref is None else f", max diff to the first {np.abs(got - ref).max():.2e}"
        ref = got if ref is None else ref
        print(f"{label} window_packed={packed} window_qb={qb}: {ms:.3f} ms{same}", flush=True)


fleet = LocalMapFleet(B, device=dev, esdf_method="full")
fleet_setup(fleet)
st = fleet.state
ab(f"local {B}x100x100x30 T=2", fleet.shape, fleet.res, B, st, 2.0)
del fleet, st
for size in ("250x250x50", "500x500x100"):
    grid, occ, fam = _scene_occupancy(size, dev)
    ab(f"global {size} ({fam}, {grid.resolution} m) T=4", grid.shape, grid.resolution, 1, occ, 4.0)
for rnd in (1, 2):
    ref = None
    for packed, qb in VARIANTS[:3]:
        fl = LocalMapFleet(B, device=dev, esdf_method="full", exact={"window_packed": packed, "window_qb": qb})
        step = fleet_setup(fl)
        ms = timed(step)
        e = fl.esdf.numpy()
        same = "" if ref is None else f", max diff to the first {np.abs(e - ref).max():.2e}"
        ref = e if ref is None else ref
        print(f"fleet update round {rnd} window_packed={packed} window_qb={qb}: {ms:.2f} ms{same}", flush=True)
        del fl, step
