"""Procedural worlds: determinism, Table 3 densities, clearance, free start/goal,
voxelisation against an independent reference, traps, dynamic obstacles, appearance."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial import cKDTree

from rapid_app.config import DIFFICULTY, FAMILIES, ScenesConfig
from rapid_app.scenes.builder import CEILING, FLOOR, OBSTACLE, parts_gap
from rapid_app.scenes.dynamic import CROSSING, LINEAR, OSCILLATORY, sample_dynamic_obstacles
from rapid_app.scenes.generate import generate_scene
from rapid_app.scenes.mesh import scene_mesh
from rapid_app.scenes.startgoal import sample_start_goal
from rapid_app.scenes.traps import has_trap
from rapid_kernels.geometry import PrimitiveSet
from rapid_kernels.reference import inside_primitive, occupancy_reference
from rapid_kernels.shapes import quat_to_matrix
from rapid_kernels.types import GridSpec

from scene_cache import scene

CFG = ScenesConfig()
# Seeds per family for the density sweep: more where generation is cheap.
SWEEP = {"office": 16, "warehouse": 12, "forest": 10, "urban": 8, "cave": 12, "maze": 16, "mine": 8,
         "industrial": 6, "ruins": 6, "jungle": 4}

DIGEST = ("import sys, hashlib, numpy as np; import rapid_kernels; from rapid_app.scenes import generate_scene\n"
          "for a in sys.argv[1:]:\n"
          "    f, s = a.split(':'); sc = generate_scene(f, int(s)); h = hashlib.sha256()\n"
          "    [h.update(np.ascontiguousarray(x).tobytes()) for x in (sc.prim_kind, sc.prim_pos, sc.prim_quat, sc.prim_params, sc.prim_obj)]\n"
          "    print(a, sc.scene_hash, h.hexdigest())\n")


def _digest(sc):
    import hashlib
    h = hashlib.sha256()
    for x in (sc.prim_kind, sc.prim_pos, sc.prim_quat, sc.prim_params, sc.prim_obj):
        h.update(np.ascontiguousarray(x).tobytes())
    return h.hexdigest()


def test_same_family_seed_same_geometry_and_hash_in_two_processes():
    args = ["office:2", "cave:5", "maze:1", "mine:3", "ruins:4"]
    outs = [subprocess.run([sys.executable, "-c", DIGEST, *args], capture_output=True, text=True, check=True).stdout
            for _ in range(2)]
    assert outs[0] == outs[1]
    for line in outs[0].strip().splitlines():
        a, h, d = line.split()
        f, s = a.split(":")
        sc = scene(f, int(s))
        assert (sc.scene_hash, _digest(sc)) == (h, d)
    # Different seeds or families give different scenes.
    assert scene("office", 2).scene_hash != scene("office", 3).scene_hash
    assert len({ln.split()[1] for ln in outs[0].strip().splitlines()}) == len(args)


@pytest.mark.parametrize("family", FAMILIES)
def test_densities_in_table3_range(family):
    lo, hi = CFG.families[family].density
    L = 100.0 if DIFFICULTY[family] == "hard" else 50.0
    for seed in range(SWEEP[family]):
        sc = scene(family, seed)
        assert sc.size == ((L, L, 15.0) if L == 100 else (L, L, 10.0))
        assert lo <= sc.density <= hi, (family, seed, sc.density)
        assert sc.num_obstacles == int(np.sum(sc.roles == OBSTACLE))
    # The upper end of the range is reachable too (the placement does not saturate).
    full = scene(family, 1000, density=hi)
    assert full.density >= hi - 100.0 / full.open_area - 1e-9, full.density


def _other_geometry(sc, device):
    keep = ~np.isin(sc.roles[sc.prim_obj], [FLOOR, CEILING])
    return PrimitiveSet(sc.prim_kind[keep], sc.prim_pos[keep], sc.prim_quat[keep], sc.prim_params[keep],
                        sc.prim_obj[keep], device=device)


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("seed", [1, 2])
def test_poisson_clearance(family, seed, device):
    sc = scene(family, seed)
    c = CFG.clearance
    owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(sc.parts)])
    parts = np.concatenate(sc.parts)
    keep = ~np.isin(sc.roles[owner], [FLOOR, CEILING])
    owner, parts = owner[keep], parts[keep]
    pois = sc.poisson[owner]
    # 1) Bounds: every Poisson part is >= c from every part of every other object.
    centre = 0.5 * (parts[:, :3] + parts[:, 3:])
    rad = 0.5 * np.linalg.norm(parts[:, 3:] - parts[:, :3], axis=1)
    tree = cKDTree(centre)
    pairs = tree.query_pairs(2 * rad.max() + c, output_type="ndarray")
    pairs = pairs[(owner[pairs[:, 0]] != owner[pairs[:, 1]]) & (pois[pairs[:, 0]] | pois[pairs[:, 1]])]
    a, b = parts[pairs[:, 0]], parts[pairs[:, 1]]
    gap = np.sqrt((np.maximum(0, np.maximum(a[:, :3] - b[:, 3:], b[:, :3] - a[:, 3:])) ** 2).sum(1))
    assert gap.size > 0 and gap.min() >= c - 1e-9
    assert parts_gap(a[:1], b[:1])[0, 0] == pytest.approx(gap[0])
    # 2) True shapes: surface points (mesh vertices) of Poisson objects are >= c from the
    #    exact geometry of every other object (the mesh is inscribed: vertices are on it).
    mesh = scene_mesh(sc)
    vo = np.full(len(mesh.vertices), -1)
    vo[mesh.faces.ravel()] = np.repeat(mesh.face_obj, 3)
    sel = np.nonzero(sc.poisson[vo])[0]
    d = _other_geometry(sc, device).distance(mesh.vertices[sel], cutoff=c + 0.5, exclude_obj=vo[sel])
    assert d.min() >= c - 2e-3, d.min()
    # The fill objects count towards the density and they are most of them.
    assert sc.poisson[sc.roles == OBSTACLE].mean() > 0.3


@pytest.mark.parametrize("family", FAMILIES)
def test_start_goal_in_free_space(family, device):
    sc = scene(family, 2)
    rng = np.random.default_rng(9)
    for _ in range(2):
        start, goal = sample_start_goal(sc, rng, CFG, device=device)
        assert 30.0 - 1e-9 <= np.linalg.norm(goal - start) <= 80.0 + 1e-9
        for p in (start, goal):
            assert (np.abs(p[:2]) <= 0.5 * sc.L).all() and 0.2 < p[2] < sc.H
            # Independent check: no primitive grown by d = 0.5 m contains the point.
            R = quat_to_matrix(sc.prim_quat)
            local = np.einsum("nji,nj->ni", R, p[None, :] - sc.prim_pos)
            inside = [inside_primitive(int(k), prm, loc[None], pad=0.5)[0]
                      for k, prm, loc in zip(sc.prim_kind, sc.prim_params, local)]
            assert not any(inside)


@pytest.mark.parametrize("family, res, crop", [("forest", 0.2, None), ("office", 0.2, None), ("cave", 0.1, 12.0),
                                               ("ruins", 0.2, 30.0), ("jungle", 0.25, 25.0)])
def test_scene_voxelisation_matches_reference(family, res, crop, device):
    sc = scene(family, 1)
    lo, hi = sc.bounds()
    if crop:
        lo = np.array([-crop, -crop, 0.0])
        hi = np.array([crop, crop, sc.H])
    grid = GridSpec.covering(lo, hi, res)
    occ = sc.primitives(device).occupancy(grid).numpy()
    args = (sc.prim_kind, sc.prim_pos, sc.prim_quat, sc.prim_params, grid)
    ref = occupancy_reference(*args)
    amb = occupancy_reference(*args, pad=1e-4) != occupancy_reference(*args, pad=-1e-4)
    assert ref[:, :, 2:].sum() > 1000
    assert np.array_equal(occ[~amb], ref[~amb])
    assert amb.mean() < 0.01


def test_trap_share_by_seed():
    for share in (0.10, 0.12, 0.3):
        flags = np.array([has_trap(s, share) for s in range(5000)])
        assert abs(flags.mean() - share) < 0.01
        for n in (20, 50, 100):
            windows = np.convolve(flags, np.ones(n), "valid") / n
            assert np.abs(windows - share).max() <= 3.0 / n + 1e-9
    # With the default share every 50 consecutive seeds hold at least 10 % trap maps.
    flags = np.array([has_trap(s, CFG.trap_share) for s in range(100000)])
    assert (np.convolve(flags, np.ones(50), "valid") >= 5).all()
    for f in ("office", "cave", "maze"):
        for s in range(10):
            assert (scene(f, s).trap is not None) == has_trap(s, CFG.trap_share)
    # Exact for seeds beyond float precision too (no fmod of a huge product).
    big = np.array([has_trap(2**62 + s, CFG.trap_share) for s in range(1000)])
    assert abs(big.mean() - CFG.trap_share) < 0.02


@pytest.mark.parametrize("family, kind", [("office", "corridor"), ("forest", "cul_de_sac"), ("maze", "s_curve"),
                                          ("mine", "corridor"), ("cave", "s_curve"), ("urban", "cul_de_sac")])
def test_trap_is_built_and_crossed(family, kind, device):
    sc = scene(family, 7, trap=kind)
    assert sc.trap["kind"] == kind and "trap_wall" in sc.categories
    lo, hi = CFG.families[family].density
    assert lo <= sc.density <= hi
    start, goal = sample_start_goal(sc, np.random.default_rng(1), CFG, device=device)
    ax = sc.trap["axis"]
    # Start before the barrier, goal beyond it, in one connected free component: the
    # channel (or the far opening) is passable with the clearance.
    assert start[ax] < sc.trap["span"][0] and goal[ax] > sc.trap["span"][1]
    walls = [i for i, c in enumerate(sc.categories) if c == "trap_wall"]
    assert len(walls) >= 2
    from rapid_app.config import ConfigError
    with pytest.raises(ConfigError, match="trap"):
        generate_scene(family, 7, trap="moat")


def test_dynamic_obstacles_are_functions_of_time():
    cfg = ScenesConfig()
    rng = np.random.default_rng(0)
    start, goal = np.array([-20.0, 0, 2]), np.array([20.0, 0, 2])
    kinds = set()
    for _ in range(40):
        dyn = sample_dynamic_obstacles(cfg, rng, start, goal, L=50.0, speed=7.0, force=True)
        assert 1 <= dyn.count <= 3
        t = np.array([0.0, 1.0, 2.5])
        p = dyn.positions(t)
        assert p.shape == (3, dyn.count, 3)
        for k in range(dyn.count):
            kinds.add(int(dyn.kind[k]))
            if dyn.kind[k] in (LINEAR, CROSSING):
                np.testing.assert_allclose(p[:, k], dyn.p0[k] + np.outer(t, dyn.vel[k]), atol=1e-12)
                assert 0.5 <= np.linalg.norm(dyn.vel[k]) <= 3.0
            if dyn.kind[k] == OSCILLATORY:
                assert 1.0 <= dyn.amp[k] <= 3.0 and 0.1 <= dyn.omega[k] <= 0.5
                ts = np.linspace(0, 100, 2001)
                off = dyn.positions(ts)[:, k] - dyn.p0[k]
                assert np.abs(np.linalg.norm(off, axis=1)).max() <= dyn.amp[k] + 1e-9
            if dyn.kind[k] == CROSSING:
                # At t_cross the obstacle is on the start-goal line (y = 0 here).
                tc = -dyn.p0[k, 1] / dyn.vel[k, 1]
                q = dyn.positions(tc)[k]
                assert abs(q[1]) < 1e-9 and -20 <= q[0] <= 20
                assert abs(tc - (q[0] + 20) / 7.0) < 1e-6
    assert kinds == {LINEAR, OSCILLATORY, CROSSING}
    # About the configured share of episodes have moving obstacles.
    on = [sample_dynamic_obstacles(cfg, rng, start, goal, L=50.0).count > 0 for _ in range(4000)]
    assert abs(np.mean(on) - 0.10) < 0.02


@pytest.mark.parametrize("family", FAMILIES)
def test_appearance_and_materials_in_ranges(family):
    sc = scene(family, 3)
    fp = CFG.families[family]
    a = sc.appearance
    assert fp.illuminance_lux[0] - 1e-6 <= a["illuminance_lux"] <= fp.illuminance_lux[1] + 1e-6
    assert fp.fog[0] <= a["fog_density"] <= fp.fog[1] and 0 <= a["rain_intensity"] <= fp.rain_max
    assert a["time_of_day"] in fp.times_of_day and 0.5 <= a["sun_angular_diameter_deg"] <= 2.0
    m = sc.materials
    n = len(sc.categories)
    assert m["albedo"].shape == (n,) and (m["albedo"] >= 0.1).all() and (m["albedo"] <= 0.9).all()
    assert m["tint"].shape == (n, 3)
    assert (m["roughness"] >= 0.2).all() and (m["roughness"] <= 0.9).all()
    glass = np.array([c == "glass_facade" for c in sc.categories])
    assert (m["metallic"][glass] > 0.7).all()
    plain = np.array([c in ("tree", "rock", "bush", "floor", "stalagmite", "maze_wall", "rubble") for c in sc.categories])
    assert (m["metallic"][plain] <= 0.3).all()


def test_bare_metal_share_of_metal_objects_is_specular():
    """Of the metal-category objects (containers, tanks, cars, ...), scenes.bare_metal_share
    (10 % by default) are bare metal (metallic in [0.7, 1.0]); the rest are painted, a dielectric
    (eq. 78's U(0, 0.3)); 0 and 1 make all painted or all bare. Glass is always specular."""
    from rapid_app.config import ScenesConfig
    from rapid_app.scenes.appearance import sample_materials

    cats = ["container"] * 4000 + ["glass_facade"] * 500 + ["rock"] * 500
    flags = [True] * 4000 + [True] * 500 + [False] * 500
    for share in (0.0, 0.3, 1.0):
        cfg = ScenesConfig(bare_metal_share=share)
        m = sample_materials(cats, flags, cfg, np.random.default_rng(1))["metallic"]
        metal = m[:4000]
        assert ((metal >= 0.7) | (metal <= 0.3)).all()
        assert abs((metal >= 0.7).mean() - share) < 0.025
        assert (m[4000:4500] >= 0.7).all() and (m[4500:] <= 0.3).all()
    # The share draws after the others: albedo, roughness and texture seeds do not move.
    a, b = (sample_materials(cats, flags, ScenesConfig(bare_metal_share=s), np.random.default_rng(1))
            for s in (0.0, 1.0))
    for k in ("albedo", "roughness", "texture_seed"):
        np.testing.assert_array_equal(a[k], b[k])


def test_glass_building_share_sets_the_urban_glass_facades():
    """scenes.glass_building_share: 0 gives no glass facade, 1 makes every building one
    (specular), and the geometry does not move (the draw is the same either way)."""
    from rapid_app.scenes.generate import generate_scene

    got = {}
    for share in (0.0, 1.0):
        sc = generate_scene("urban", 2, ScenesConfig(glass_building_share=share))
        cats = np.array(sc.categories)
        got[share] = sc
        buildings = np.isin(cats, ["building", "glass_facade"])
        assert buildings.sum() > 5
        assert ((cats == "glass_facade") == (buildings & (share == 1.0))).all()
        assert (sc.materials["metallic"][cats == "glass_facade"] >= 0.7).all()
    np.testing.assert_array_equal(got[0.0].prim_pos, got[1.0].prim_pos)
    assert got[0.0].scene_hash != got[1.0].scene_hash


def test_registry_entry_replays_the_scene():
    for sc in (scene("urban", 4), scene("forest", 4, density=33.0, trap="s_curve")):
        entry = json.loads(json.dumps(sc.registry_entry()))
        f = entry["params"]["forced"]
        again = generate_scene(entry["family"], entry["seed"], density=f["density"], trap=f["trap"])
        assert again.scene_hash == entry["scene_hash"] == sc.scene_hash
    assert entry["scene_id"] == "forest_000004_d33_trap-s_curve" and entry["numpy_version"] == np.__version__
    sc = scene("urban", 4)
    entry = sc.registry_entry()
    assert entry["num_obstacles"] == sc.num_obstacles and entry["generator_version"] >= 1
    assert entry["density"] == pytest.approx(sc.density, abs=1e-3)


def test_mesh_ids_and_newton_primitives():
    sc = scene("warehouse", 2)
    mesh = scene_mesh(sc)
    assert mesh.faces.max() < len(mesh.vertices)
    assert set(np.unique(mesh.face_obj)) == set(np.unique(sc.prim_obj))
    assert np.array_equal(mesh.face_obj, sc.prim_obj[mesh.face_prim])
    top = scene_mesh(sc, include_ceiling=False)
    assert not np.isin(top.face_obj, np.nonzero(sc.roles == CEILING)[0]).any()
    q = np.linalg.norm(sc.prim_quat, axis=1)
    np.testing.assert_allclose(q, 1.0, atol=1e-12)
    assert (sc.prim_params[:, :3] >= 0).all()


def test_bad_family_density_seed():
    from rapid_app.config import ConfigError
    with pytest.raises(ConfigError, match="unknown scene family 'lava'"):
        generate_scene("lava", 0)
    with pytest.raises(ConfigError, match="density"):
        generate_scene("forest", 0, density=-1.0)
    with pytest.raises(ConfigError, match="seed"):
        generate_scene("forest", -3)
    assert math.isfinite(scene("maze", 0).density)


def test_raster_rects_cover_exactly():
    from rapid_app.scenes.builder import raster_rects
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = rng.random((17, 23)) < 0.6
        cover = np.zeros(a.shape, int)
        for i0, i1, j0, j1 in raster_rects(a):
            cover[i0:i1, j0:j1] += 1
        assert np.array_equal(cover, a.astype(int))


def test_dynamic_positions_kernel_matches_numpy(device):
    from rapid_kernels.dynamic import obstacle_positions
    rng = np.random.default_rng(4)
    dyn = sample_dynamic_obstacles(CFG, rng, [0, 0, 2], [40, 10, 2], L=100.0, force=True)
    t = np.linspace(0, 60, 121)
    got = obstacle_positions(dyn.p0, dyn.vel, dyn.amp, dyn.omega, dyn.phase, dyn.direction, t, device=device)
    np.testing.assert_allclose(got, dyn.positions(t), atol=2e-4)


def test_newton_static_shapes_match_primitives():
    from rapid_app.sim import import_newton
    from rapid_app.sim.static_scene import add_scene_shapes

    newton = import_newton()
    sc = scene("cave", 3)  # boxes, spheres, cylinders and cones
    builder = newton.ModelBuilder()
    ids = add_scene_shapes(builder, sc)
    model = builder.finalize(device="cpu")
    assert model.shape_count == len(sc.prim_kind) and len(set(ids.tolist())) == len(ids)
    types = model.shape_type.numpy()[ids]
    want = {0: int(newton.GeoType.BOX), 1: int(newton.GeoType.CYLINDER), 2: int(newton.GeoType.SPHERE),
            3: int(newton.GeoType.CONVEX_MESH)}
    assert (types == np.array([want[int(k)] for k in sc.prim_kind])).all()
    xf = model.shape_transform.numpy()[ids]
    np.testing.assert_allclose(xf[:, :3], sc.prim_pos, atol=1e-5)
    np.testing.assert_allclose(np.abs(np.sum(xf[:, 3:] * sc.prim_quat, axis=1)), 1.0, atol=1e-5)
    box = sc.prim_kind == 0
    np.testing.assert_allclose(model.shape_scale.numpy()[ids][box], sc.prim_params[box, :3], atol=1e-6)
    assert model.body_count == 0  # all static: attached to the world, no mass
    cones = sc.prim_kind == 3
    assert cones.any()


def test_batched_darts_equal_one_dart_at_a_time():
    """PartGrid.first_free (a chunk of darts in one set of array operations) picks the
    same first free offset as PartGrid.conflicts tried dart by dart, on random clutter with
    near-misses at the clearance; SceneBuilder.place leaves the generator where the
    dart-by-dart loop would (the scene hashes of every family are unchanged by it)."""
    from rapid_app.scenes.builder import PartGrid

    rng = np.random.default_rng(3)
    seen = set()
    for trial in range(31):
        grid = PartGrid(clearance=float(rng.uniform(0.2, 1.0)))
        for _ in range(int(rng.integers(0, 1500))):
            lo = rng.uniform(-20, 20, 3)
            grid.insert(np.concatenate([lo, lo + rng.uniform(0.05, 3.0, 3)])[None], 0)
        if trial == 30:  # one slab over everything: no dart is free
            grid.insert(np.array([[-30.0, -30.0, -5.0, 30.0, 30.0, 5.0]]), 0)
        lo = rng.uniform(-1, 1, (int(rng.integers(1, 8)), 3))
        parts = np.concatenate([lo, lo + rng.uniform(0.05, 2.0, lo.shape)], axis=1)
        plo, phi = parts[:, :3].min(0), parts[:, 3:].max(0)
        xs, ys = rng.uniform(-20, 20, 40), rng.uniform(-20, 20, 40)
        want = -1
        for k in range(40):
            sh = parts + np.array([xs[k], ys[k], 0.0, xs[k], ys[k], 0.0])
            if not grid.conflicts(sh, (plo[0] + xs[k], plo[1] + ys[k]), (phi[0] + xs[k], phi[1] + ys[k])):
                want = k
                break
        for chunk in (1, 8, 40):
            assert grid.first_free(parts, plo, phi, xs, ys, chunk=chunk) == want, (trial, chunk)
        seen.add(want)
    assert -1 in seen and 0 in seen and max(seen) > 8  # misses, hits, and hits past the first chunk
