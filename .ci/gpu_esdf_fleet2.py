"""Compact ESDF passes A/B on a GPU: ExactEsdf's z pass (window, mask) x its y/x window
passes (loop: float g and a run-time reach; unrolled: float g, compile-time reach;
compact: int8 / int16 g, compile-time reach) on the local maps and the global maps, then
the whole local-fleet "full" update.
Every variant's field must equal the first one's.
Usage: python .ci/gpu_esdf_fleet2.py cuda:0 [B]"""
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


def timed(f, reps=10):
    return _timed(dev, f, reps)


def fleet_setup(fleet):
    return _fleet_setup(fleet, dev, B)


# (first_axis, passes, window_qb, window_qb_z)
VARIANTS = [("window", "loop", 4, 8), ("window", "compact", 4, 8), ("mask", "compact", 4, 8), ("mask", "compact", 4, 4),
            ("mask", "compact", 4, 16)]


def ab(label, shape, res, batch, state, trunc, variants):
    ref = None
    for fa, passes, qb, qz in variants:
        e = ExactEsdf(shape, res, batch=batch, device=dev, method="scan", first_axis=fa, passes=passes, window_qb=qb,
                      window_qb_z=qz)
        out = wp.empty(state.size, dtype=float, device=dev)
        ms = timed(lambda: e.compute(state, truncation=trunc, far=trunc, out=out))
        got = out.numpy()
        same = "" if ref is None else f", max diff to the first {np.abs(got - ref).max():.2e}"
        ref = got if ref is None else ref
        print(f"{label} first_axis={fa} passes={passes} qb={qb} qb_z={qz} g={list(e._gbuf)}: {ms:.3f} ms{same}",
              flush=True)


fleet = LocalMapFleet(B, device=dev, esdf_method="full")
fleet_setup(fleet)
st = fleet.state
codes = np.bincount(st.numpy(), minlength=3) / st.size
print(f"local maps {B} x 100x100x30: free {codes[0]:.3f} occupied {codes[1]:.4f} unknown {codes[2]:.3f}", flush=True)
ab(f"local {B}x100x100x30 T=2", fleet.shape, fleet.res, B, st, 2.0, VARIANTS)
del fleet
for size in ("250x250x50", "500x500x100"):
    grid, occ, fam = _scene_occupancy(size, dev)
    ab(f"global {size} ({fam}, {grid.resolution} m) T=4", grid.shape, grid.resolution, 1, occ, 4.0,
       VARIANTS[:3])

# The whole update (integrate + ESDF + BEV), "full" method; the wavefront for scale.
FLEETS = [("old: window z, loop passes", dict(exact={"first_axis": "window", "passes": "loop"})),
          ("window z, compact", dict(exact={"first_axis": "window"})),
          ("mask z, compact (default)", dict())]
for rnd in (1, 2):
    ref = None
    for label, kw in FLEETS:
        fl = LocalMapFleet(B, device=dev, esdf_method="full", **kw)
        step = fleet_setup(fl)
        ms = timed(step)
        e = fl.esdf.numpy()
        same = "" if ref is None else f", max diff to the first {np.abs(e - ref).max():.2e}"
        ref = e if ref is None else ref
        print(f"fleet update round {rnd} {label}: {ms:.2f} ms{same}", flush=True)
        del fl, step
    if rnd == 1:
        fl = LocalMapFleet(B, device=dev, esdf_method="wavefront")
        step = fleet_setup(fl)
        print(f"fleet update wavefront: {timed(step):.2f} ms", flush=True)
        del fl, step
