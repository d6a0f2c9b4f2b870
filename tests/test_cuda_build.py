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
# block_dim): build them at the size they run at.
_BLOCK_DIM = {"rapid_kernels.local_opt_block": 32, "rapid_kernels.sgm": 128}


def _modules():
    mods = {}
    for mi in pkgutil.iter_modules(rapid_kernels.__path__):
        m = importlib.import_module(f"rapid_kernels.{mi.name}")
        for v in vars(m).values():
            if isinstance(v, wp.Kernel) and v.module.name.startswith("rapid_kernels."):
                mods[v.module.name] = v.module
    return mods


MODULES = _modules()


def test_every_kernel_module_is_listed():
    assert len(MODULES) >= 30 and "rapid_kernels.local_opt_block" in MODULES and "rapid_kernels.sgm" in MODULES


@pytest.mark.parametrize("name", sorted(MODULES))
def test_module_builds_for_sm90(name, tmp_path):
    if wp.is_cuda_available():
        pytest.skip("a GPU is present: the CUDA tests build and run this module")
    m = MODULES[name]
    had, old = "block_dim" in m.options, m.options.get("block_dim")
    if name in _BLOCK_DIM:
        m.options["block_dim"] = _BLOCK_DIM[name]
    try:
        paths = wp.compile_aot_module(m, arch=90, module_dir=tmp_path, use_ptx=False)
    finally:
        if had:
            m.options["block_dim"] = old
        else:
            m.options.pop("block_dim", None)
    assert paths and all(p.exists() and p.stat().st_size > 0 and p.suffix == ".cubin" for p in paths), paths
