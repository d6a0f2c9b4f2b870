"""ad_census parameters (ad_unit, ad_cap) against the census and cv2.StereoSGBM on 6 pairs each
of forest and warehouse at 320x240 and 160x120, noise-free, the scene's light and 50 lux,
split into two halves of 3 pairs (24 rows; not the test's pairs: pairs(n=6) lays out other
cameras). CPU, the real kernels. Usage: python .ci/sgm_ad_sweep.py (2026-12-21: docs/sensors.md)"""
import sys, warnings, time
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
warnings.filterwarnings("ignore")
import numpy as np, warp as wp; wp.config.quiet = True
import rapid_kernels.sgm as S
from test_kernels_sgm import pairs, bad_pixel_rate, opencv_disparity
from rapid_app.scenes import generate_scene
from rapid_kernels.camera import Intrinsics
from rapid_kernels.sgm import median_disparity
from rapid_kernels.stereo import add_image_noise
N = 6
data = []
t0 = time.time()
for W, H in ((320, 240), (160, 120)):
    intr = Intrinsics.from_fov(W, H, 72.0)
    for fam in ("forest", "warehouse"):
        L, R, gt = pairs(fam, "cpu", n=N, intr=intr)
        lux = float(generate_scene(fam, 2).appearance["illuminance_lux"])
        for name, light in (("clean", None), ("own", lux), ("50lux", 50.0)):
            if light is None: l, r = L, R
            else:
                l = add_image_noise(L, light, seed=0, frame=0, device="cpu"); r = add_image_noise(R, light, seed=0, frame=1, device="cpu")
            l, r, g = np.asarray(l), np.asarray(r), np.asarray(gt)
            for part, sl in (("test", slice(0, 3)), ("held", slice(3, 6))):
                cv = bad_pixel_rate(opencv_disparity(l[sl], r[sl]), g[sl])[0]
                data.append((f"{W} {fam} {name} {part}", l[sl], r[sl], g[sl], cv))
print(f"data {time.time()-t0:.0f} s", flush=True)
variants = [("census", S.SgmParams()), ("ad u27 c16", S.SgmParams(cost="ad_census")),
            ("ad u18 c16", S.SgmParams(cost="ad_census", ad_unit=18.0)),
            ("ad u27 c24", S.SgmParams(cost="ad_census", ad_cap=24)),
            ("ad u18 c24", S.SgmParams(cost="ad_census", ad_unit=18.0, ad_cap=24)),
            ("ad u40 c16", S.SgmParams(cost="ad_census", ad_unit=40.0))]
for vn, p in variants:
    w_t = w_h = 0; tot_t = tot_h = 0.0; cells = []
    for key, l, r, g, cv in data:
        d = S.Sgm(len(l), l.shape[1], l.shape[2], params=p, device="cpu").disparity(l, r)
        a = bad_pixel_rate(median_disparity(d, device="cpu"), g)[0]
        if key.endswith("test"):
            w_t += a > cv; tot_t += a - cv
        else:
            w_h += a > cv; tot_h += a - cv
        cells.append(f"{100*a:.2f}/{100*cv:.2f}{'*' if a > cv else ''}")
    print(f"{vn:12s} test worse {w_t:2d} sum(ours-cv) {100*tot_t:+.2f} | held worse {w_h:2d} sum {100*tot_h:+.2f}", flush=True)
    print("   ", " ".join(cells), flush=True)
print("rows:", [k for k, *_ in data])
