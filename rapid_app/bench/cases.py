"""The benchmarks (each registers itself). Sizes follow the spec's map sizes."""

from __future__ import annotations



from . import Benchmark, Case, register


def _scene_case(size: str, device: str) -> Case:
    from ..scenes import generate_scene

    family, seed = size.split(":")
    return Case(size=size, work=f"{family} map, seed {seed}",
                run=lambda: generate_scene(family, int(seed)))


register(Benchmark(
    name="scenes",
    description="procedural scene generation (layout + Poisson fill + materials), host",
    sizes=["office:1", "forest:1", "maze:1", "mine:1", "jungle:1"],
    quick_sizes=["office:1", "forest:1"],
    peer_name=None,
    prepare=_scene_case,
))


def _voxel_case(size: str, device: str) -> Case:
    from rapid_kernels.reference import occupancy_reference
    from rapid_kernels.types import GridSpec

    from ..scenes import generate_scene

    family, res = {"250x250x50": ("forest", 0.2), "500x500x75": ("jungle", 0.2), "125x125x25": ("office", 0.4)}[size]
    scene = generate_scene(family, 1)
    lo, hi = scene.bounds()
    grid = GridSpec.covering(lo, hi, res)
    prims = scene.primitives(device)
    out = prims.occupancy(grid)

    def peer():
        return occupancy_reference(scene.prim_kind, scene.prim_pos, scene.prim_quat, scene.prim_params, grid)

    return Case(size=size, work=f"{grid.num_voxels / 1e6:.2f} M voxels, {scene.prim_kind.shape[0]} primitives ({family})",
                run=lambda: prims.occupancy(grid, out=out), peer=peer)


register(Benchmark(
    name="voxelize",
    description="exact occupancy of scene primitives at voxel centres (Warp) vs numpy per-primitive stamping",
    sizes=["125x125x25", "250x250x50", "500x500x75"],
    quick_sizes=["125x125x25"],
    peer_name="numpy stamp",
    prepare=_voxel_case,
))


