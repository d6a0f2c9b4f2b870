"""SGM matching-cost experiment on the numpy reference (CPU): the census cost against
variants (raw-bit weight, grid step, an AD term on the 3x3 box sums: AD-census), after the
3x3 median, against cv2.StereoSGBM on the test pairs (tests/test_kernels_sgm.py).
Usage: python .ci/sgm_cost_experiment.py [kernels] [vga]   (2026-12-21: docs/sensors.md)
``kernels``: only the built costs (SgmParams.cost census and ad_census) through the real
Sgm kernels on the CPU (equal to the reference's, tested), as a table per row."""
import inspect
import sys
import warnings

from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
warnings.filterwarnings("ignore")
import warp as wp; wp.config.quiet = True
import rapid_kernels.sgm as S
from test_kernels_sgm import pairs, bad_pixel_rate, opencv_disparity
from rapid_app.scenes import generate_scene
from rapid_kernels.camera import Intrinsics
from rapid_kernels.sgm import median_disparity
from rapid_kernels.stereo import add_image_noise

src = inspect.getsource(S.sgm_reference)
a = src.index("    def census(img):"); b = src.index("    def step(c, prev):")
src = src[:a] + "    cost, cl, cr = COSTFN(L, R, nd)\n\n" + src[b:]
src = src.replace("def sgm_reference(", "def ref_cost(COSTFN, ")
src = src.replace("p1, p2 = p.int_penalties()", "p1, p2 = P12 if P12 else p.int_penalties()")
src = src.replace("def ref_cost(COSTFN, left, right, params: SgmParams | None = None) -> dict:", "def ref_cost(COSTFN, left, right, params=None, P12=None):")
ns = dict(vars(S)); exec(src, ns); ref_cost = ns["ref_cost"]

def box3(img):
    n, h, w = img.shape
    pad = np.pad(img, ((0, 0), (1, 1), (1, 1)), mode="edge"); box = np.zeros_like(img)
    for dv in range(-1, 2):
        for du in range(-1, 2):
            box = box + pad[:, 1 + dv:1 + dv + h, 1 + du:1 + du + w]
    return box

def bits(img, centre, offs, r):
    n, h, w = img.shape
    pad = np.pad(img, ((0, 0), (r, r), (r, r)), mode="edge")
    return np.stack([(pad[:, r + dv:r + dv + h, r + du:r + du + w] < centre) for du, dv in offs], -1)

RAW = S.CENSUS_RAW
def grid(step, half=2):
    return tuple((du, dv) for dv in range(-half*step, half*step+1, step) for du in range(-half*step, half*step+1, step) if (du, dv) != (0, 0))

def make_cost(raw_w=1, step=2, half=2, raw_offs=RAW):
    def fn(L, R, nd):
        n, h, w = L.shape
        def sig(img):
            bx = box3(img)
            return bits(img, img, raw_offs, 2), bits(bx, bx, grid(step, half), half*step)
        (rl, gl), (rr, gr) = sig(L), sig(R)
        maxc = raw_w * len(raw_offs) + len(grid(step, half))
        cost = np.full((n, h, w, nd), maxc, np.int32)
        for d in range(min(nd, w)):
            cost[:, :, d:, d] = raw_w * (rl[:, :, d:] != rr[:, :, :w - d]).sum(-1) + (gl[:, :, d:] != gr[:, :, :w - d]).sum(-1)
        return cost, None, None
    return fn

def run(variants, sizes=((320, 240), (160, 120)), fams=("forest", "warehouse"), n=3):
    data = []
    for W, H in sizes:
        intr = Intrinsics.from_fov(W, H, 72.0)
        for fam in fams:
            L, R, gt = pairs(fam, "cpu", n=n, intr=intr)
            lux = float(generate_scene(fam, 2).appearance["illuminance_lux"])
            for name, light in (("clean", None), ("own", lux), ("50lux", 50.0)):
                if light is None: l, r = L, R
                else:
                    l = add_image_noise(L, light, seed=0, frame=0, device="cpu"); r = add_image_noise(R, light, seed=0, frame=1, device="cpu")
                data.append((f"{W} {fam} {name}", np.asarray(l), np.asarray(r), gt, bad_pixel_rate(opencv_disparity(l, r), gt)[0]))
    table = {}
    for vname, fn, p12 in variants:
        line = []; worse = 0
        for key, l, r, gt, cv in data:
            if isinstance(fn, S.SgmParams):  # a built cost: the real kernels (CPU)
                d = S.Sgm(len(l), l.shape[1], l.shape[2], params=fn, device="cpu").disparity(l, r)
            else:
                d = ref_cost(fn, l, r, P12=p12)["disp"]
            ours = median_disparity(d, device="cpu")
            a = bad_pixel_rate(ours, gt)[0]; line.append(f"{100*a:5.2f}/{100*cv:5.2f}{'*' if a > cv else ' '}"); worse += a > cv
            table.setdefault(key, {"OpenCV": cv})[vname] = a
        print(f"{vname:28s} worse {worse:2d}: " + " ".join(line), flush=True)
    print("cols:", [k for k, *_ in data])
    return table


def make_adc(q=18.0, tau=8, raw_w=1, step=2):
    """Census plus min(|box_L - box_R| / q, tau) on the 3x3 box sums (q = 9 * 3: 3 grey
    levels of the mean per cost unit)."""
    base = make_cost(raw_w=raw_w, step=step)

    def fn(L, R, nd):
        cost, _, _ = base(L, R, nd)
        n, h, w = L.shape
        bl, br = box3(L), box3(R)
        for d in range(min(nd, w)):
            cost[:, :, d:, d] += np.minimum(np.abs(bl[:, :, d:] - br[:, :, :w - d]) / q, tau).astype(np.int32)
        return cost, None, None
    return fn


if __name__ == "__main__":
    if sys.argv[1:2] == ["kernels"]:  # the built costs, through the kernels: a markdown table
        names = ("census", "ad_census")
        kv = [(c, S.SgmParams(cost=c), None) for c in names]
        table = run(kv, sizes=((640, 480),), n=2) if sys.argv[2:] == ["vga"] else run(kv)
        print("| row | ours census | ours ad_census (integer) | OpenCV |\n|---|---|---|---|")
        for key, r in table.items():
            cells = [f"{100 * r[c]:.2f}{' (worse)' if r[c] > r['OpenCV'] else ''}" for c in names]
            print(f"| {key} | " + " | ".join(cells) + f" | {100 * r['OpenCV']:.2f} |")
        sys.exit(0)
    variants = [("census (ours)", make_cost(), None), ("census, 1-px grid", make_cost(step=1), None),
                ("census, raw bits x2", make_cost(raw_w=2), None),
                ("AD-census q18 t16 P30/120", make_adc(tau=16), (30, 120)), ("AD-census q27 t16", make_adc(q=27.0, tau=16), None)]
    if sys.argv[1:] == ["vga"]:
        run(variants, sizes=((640, 480),), n=2)
    else:
        run(variants)
