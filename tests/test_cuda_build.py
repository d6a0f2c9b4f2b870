"""Every Warp kernel module of rapid_kernels builds for CUDA (sm_90: H100/H200) on a
machine without a GPU: NVRTC, which ships in Warp's wheel, compiles the generated CUDA
source ahead of time (``wp.compile_aot_module``). The CPU tests run the same kernels'
logic, but not their CUDA code generation and compile; this catches what only a GPU
session would otherwise find (a CUDA-only codegen error, a construct NVRTC rejects).
Where a GPU is present the CUDA tests build and run every module, so this is skipped."""

import importlib
import pkgutil

import pytest
import warp as wp

import rapid_kernels

# Modules whose kernels launch tiled with a fixed block size (the module is built per
# block_dim): build them at the sizes they run at (the L-BFGS block: a warp per 32 control
# points, 64 at most).
_BLOCK_DIM = {"rapid_kernels.local_opt_block": (32, 64), "rapid_kernels.sgm": (128,)}


def _sgm_stage_modules():
    """SGM's stage kernels are made per disparity count and layout (``module="unique"``,
    built on first use), so they are not module-level kernels: the instance the camera
    runs on CUDA by default (64 disparities, planar words, unrolled, costs on the fly with
    the census step 1 and H = 480 a compile-time constant; the stored-cost pair too), and
    10 disparities (a last word with spare bytes); and the ad_census cost's own kernels
    (SgmParams.cost: the stored cost, the on-the-fly path steps, the q words of the box sums)."""
    from rapid_kernels import sgm

    k64 = sgm._kernels(64, "planar", True)
    k10 = sgm._kernels(10, "planar", True)
    ad64 = sgm._kernels(64, "planar", True, sgm.SgmParams(cost="ad_census").ad_term())
    ks = {"64": [k64.aggregate_otf(1), k64.aggregate_otf(480), k64.wta, k64.lr_check, k64.cost, k64.aggregate],
          "10": [k10.aggregate_otf(1), k10.wta],
          "64 ad_census": [ad64.aggregate_otf(1), ad64.aggregate_otf(480), ad64.cost, sgm._ad_q_words]}
    return {f"{k.module.name} (sgm {nd})": k.module for nd, kk in ks.items() for k in kk}


def _esdf_modules():
    """The exact ESDF's compile-time-shape passes (``module="unique"``, generic in the g
    storage): the local maps' instances (100 x 100 x 30, T = 2 m at 0.2 m: reach 10, int8
    g), the y and x window passes with their packed 16-bit pairs (inline PTX min.s16x2)
    and the mask z pass."""
    from rapid_kernels import esdf

    i8 = wp.array(dtype=wp.int8)
    ks = [wp.overload(esdf.window_pass_c(4, 10, 100, inner, True), {"g_in": i8, "g_out": i8}) for inner in (30, 3000)]
    ks.append(wp.overload(esdf.first_mask(8, 30, 10), {"g_out": i8}))
    return {f"{k.module.name} (esdf)": k.module for k in ks}


def _modules():
    mods = {}
    for mi in pkgutil.iter_modules(rapid_kernels.__path__):
        m = importlib.import_module(f"rapid_kernels.{mi.name}")
        for v in vars(m).values():
            if isinstance(v, wp.Kernel) and v.module.name.startswith("rapid_kernels."):
                mods[v.module.name] = v.module
    mods.update(_sgm_stage_modules())
    mods.update(_esdf_modules())
    return mods


MODULES = _modules()
CASES = [(name, bd) for name in sorted(MODULES) for bd in _BLOCK_DIM.get(name, (None,))]


def test_every_kernel_module_is_listed():
    assert len(MODULES) >= 38 and "rapid_kernels.local_opt_block" in MODULES and "rapid_kernels.sgm" in MODULES
    assert sum("aggregate_otf" in n for n in MODULES) == 5


@pytest.mark.parametrize("name,block_dim", CASES)
def test_module_builds_for_sm90(name, block_dim, tmp_path):
    if wp.is_cuda_available():
        pytest.skip("a GPU is present: the CUDA tests build and run this module")
    m = MODULES[name]
    had, old = "block_dim" in m.options, m.options.get("block_dim")
    if block_dim is not None:
        m.options["block_dim"] = block_dim
    try:
        paths = wp.compile_aot_module(m, arch=90, module_dir=tmp_path, use_ptx=False)
    finally:
        if had:
            m.options["block_dim"] = old
        else:
            m.options.pop("block_dim", None)
    assert paths and all(p.exists() and p.stat().st_size > 0 and p.suffix == ".cubin" for p in paths), paths
