"""The benchmarks (each registers itself). Sizes follow the spec's map sizes."""

from __future__ import annotations

import numpy as np

from rapid_kernels.shapes import optical_quat_from_yaw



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




def _scene_occupancy(size: str, device: str):
    """uint8 occupancy codes (1, nx, ny, nz) of a voxelised scene, on ``device``."""
    from rapid_kernels.types import GridSpec

    from ..scenes import generate_scene

    family, extent = {"250x250x50": ("forest", (50.0, 50.0, 10.0)), "500x500x100": ("jungle", (100.0, 100.0, 20.0))}[size]
    scene = generate_scene(family, 1)
    grid = GridSpec.covering((-0.5 * extent[0], -0.5 * extent[1], 0.0), (0.5 * extent[0], 0.5 * extent[1], extent[2]),
                             0.2)
    occ = scene.primitives(device).occupancy(grid)
    return grid, occ.reshape((grid.num_voxels,)), family


def _esdf_case(size: str, device: str) -> Case:
    from rapid_kernels.esdf import ExactEsdf, esdf_reference

    grid, occ, family = _scene_occupancy(size, device)
    eng = ExactEsdf(grid.shape, grid.resolution, device=device)
    out = eng.compute(occ)
    host = occ.numpy().reshape(grid.shape)
    return Case(size=size, work=f"{grid.num_voxels / 1e6:.2f} M voxels ({family} at 0.2 m), signed",
                run=lambda: eng.compute(occ, out=out), peer=lambda: esdf_reference(host, grid.resolution))


register(Benchmark(
    name="esdf",
    description="full exact signed ESDF (Warp Felzenszwalb passes) vs scipy distance_transform_edt (x2, signed)",
    sizes=["250x250x50", "500x500x100"],
    quick_sizes=["250x250x50"],
    heavy=["500x500x100"],
    peer_name="scipy edt",
    prepare=_esdf_case,
))


def _incremental_case(size: str, device: str) -> Case:
    from rapid_kernels.esdf import esdf_reference

    from ..config import ScenesConfig
    from ..mapping.global_map import GlobalMap
    from ..scenes import generate_scene
    from ..scenes.dynamic import sample_dynamic_obstacles

    method, _, dims = size.rpartition(":")
    family, height, L = {"250x250x50": ("forest", None, 50.0), "500x500x100": ("jungle", 20.0, 100.0)}[dims]
    scene = generate_scene(family, 1)
    gm = GlobalMap(scene, 0.2, truncation=2.0, device=device, height=height)
    if method == "wavefront":
        from rapid_kernels.wavefront import WavefrontEsdf

        # The same tick with the wavefront in place of the map's windowed exact update
        # (GlobalMap.update_dynamic calls esdf.update(state), which both provide). T = 2 m
        # at 0.2 m is R = 10 voxels: the key fits (R <= 31), and 2 x the voxels (its two
        # key channels) fit int32 at both sizes (25 M voxels at 500x500x100, 41 bytes each).
        gm.esdf = WavefrontEsdf(gm.grid.shape, 0.2, 2.0, device=device)
        gm.esdf.update(gm.state)
    rng = np.random.default_rng(0)
    h = 0.3 * L
    dyn = sample_dynamic_obstacles(ScenesConfig(), rng, [-h, -h, 2], [h, h, 3], L=L, force=True)
    clock = {"t": 0.0}

    def tick():
        clock["t"] += 0.1  # 10 Hz (spec 7.3.2)
        return gm.update_dynamic(dyn, clock["t"])

    host = gm.state.numpy().reshape(gm.grid.shape)
    how = "wavefront (nearest-site) update" if method == "wavefront" else "windowed exact update"
    return Case(size=size, work=f"{gm.grid.num_voxels / 1e6:.2f} M voxels, {dyn.count} moving obstacle(s), "
                                f"truncation 2 m: stamp + {how}",
                run=tick, peer=lambda: esdf_reference(host, 0.2))


register(Benchmark(
    name="esdf-incremental",
    description="global ESDF update per 10 Hz tick with moving obstacles (Algorithm 10), windowed exact (SIZE) or "
                "wavefront (wavefront:SIZE), vs scipy full recompute",
    sizes=["250x250x50", "500x500x100", "wavefront:250x250x50", "wavefront:500x500x100"],
    quick_sizes=["250x250x50", "wavefront:250x250x50"],
    peer_name="scipy edt",
    prepare=_incremental_case,
))


def _depth_frames(n, h, w, device, seed=0):
    rng = np.random.default_rng(seed)
    # Synthetic frames: depth U(1, 8) m with 5 % no-return pixels; the work per ray is the
    # voxel walk, which this exercises at realistic lengths.
    d = rng.uniform(1.0, 8.0, (n, h, w)).astype(np.float32)
    d[rng.random((n, h, w)) < 0.05] = 0.0
    return d


def _occupancy_case(size: str, device: str) -> Case:
    import math

    from rapid_kernels.occupancy import Intrinsics, OccupancyMaps

    img, maps = size.split(":")
    w, h = (int(v) for v in img.split("x"))
    dims = [int(v) for v in maps.split("x")]
    batch, shape = (dims[0], tuple(dims[1:])) if len(dims) == 4 else (1, tuple(dims))
    res = 0.2
    ext = np.array(shape) * res
    om = OccupancyMaps(shape, res, batch=batch, device=device, origins=np.tile(-0.5 * ext * [1, 1, 0], (batch, 1)))
    f = 0.5 * w / math.tan(math.radians(36.0))  # 72 deg horizontal FOV (spec 3.5.1)
    intr = Intrinsics(f, f, 0.5 * w, 0.5 * h, w, h)
    import warp as wp

    depth = wp.array(_depth_frames(batch, h, w, device).reshape(-1), dtype=float, device=device)
    rng = np.random.default_rng(1)
    yaw = rng.uniform(0, 2 * math.pi, batch)
    quat = wp.array(optical_quat_from_yaw(yaw).astype(np.float32), dtype=wp.quat, device=device)
    pos = wp.array(np.tile([0.0, 0.0, 0.5 * ext[2]], (batch, 1)).astype(np.float32), dtype=wp.vec3, device=device)
    return Case(size=size, work=f"{batch} map(s) {'x'.join(map(str, shape))}, {batch * w * h / 1e6:.2f} M rays",
                run=lambda: om.integrate(depth, pos, quat, intr))


register(Benchmark(
    name="occupancy",
    description="depth integration with free-space carving (log-odds), one frame per map",
    sizes=["640x480:250x250x50", "640x480:500x500x100", "64x64:16x100x100x30", "64x64:1024x100x100x30",
           "640x480:1024x100x100x30"],
    quick_sizes=["64x64:16x100x100x30"],
    heavy=["64x64:1024x100x100x30", "640x480:1024x100x100x30", "640x480:500x500x100"],
    peer_name=None,
    prepare=_occupancy_case,
))


def _local_esdf_case(size: str, device: str) -> Case:
    import warp as wp

    from rapid_kernels.esdf import ExactEsdf, esdf_reference
    from rapid_kernels.localmap import IncrementalEsdf

    mode, dims = size.split(":")
    batch, nx, ny, nz = (int(v) for v in dims.split("x"))
    rng = np.random.default_rng(2)
    occ = (rng.random((batch, nx, ny, nz)) < 0.02).astype(np.uint8)
    occ_w = wp.array(occ.reshape(-1), dtype=wp.uint8, device=device)
    # scipy on every map up to 16, on 4 of them past that (its time per map does not
    # depend on N): the ratio compares the time per map (Case.peer_items).
    n_peer = batch if batch <= 16 else 4

    def peer():
        return [esdf_reference(occ[b], 0.2) for b in range(n_peer)]

    peer_note = "" if n_peer == batch else f"; scipy on {n_peer} of them"
    if mode == "full":
        eng = ExactEsdf((nx, ny, nz), 0.2, batch=batch, device=device)
        out = eng.compute(occ_w, truncation=2.0, far=2.0)
        return Case(size=size, work=f"{batch} local maps {nx}x{ny}x{nz}, truncated 2 m{peer_note}",
                    run=lambda: eng.compute(occ_w, truncation=2.0, far=2.0, out=out), peer=peer, items=batch,
                    unit="maps", peer_items=n_peer)
    if mode == "wavefront":
        from rapid_kernels.wavefront import WavefrontEsdf

        inc = WavefrontEsdf((nx, ny, nz), 0.2, 2.0, batch=batch, device=device)
    else:
        inc = IncrementalEsdf((nx, ny, nz), 0.2, 2.0, batch=batch, device=device)
    inc.update(occ_w)
    states = []
    for k in range(2):  # alternate two states that differ by one 1 m blob per map
        o = occ.copy()
        c = rng.integers(5, np.array([nx, ny, nz]) - 5)
        o[:, c[0] - 2:c[0] + 3, c[1] - 2:c[1] + 3, c[2] - 2:c[2] + 3] = 1 - k
        states.append(wp.array(o.reshape(-1), dtype=wp.uint8, device=device))
    flip = {"k": 0}

    def step():
        flip["k"] ^= 1
        return inc.update(states[flip["k"]])

    return Case(size=size, work=f"{batch} local maps {nx}x{ny}x{nz}, one 1 m blob changed per map{peer_note}",
                run=step, peer=peer, items=batch, unit="maps", peer_items=n_peer)


register(Benchmark(
    name="local-esdf",
    description="ESDF of N local maps: batched full recompute vs windowed exact vs wavefront incremental update, vs "
                "scipy edt per map (on 4 of the maps past 16)",
    sizes=["full:16x100x100x30", "incremental:16x100x100x30", "wavefront:16x100x100x30", "full:1024x100x100x30",
           "incremental:1024x100x100x30", "wavefront:1024x100x100x30"],
    quick_sizes=["full:16x100x100x30", "wavefront:16x100x100x30"],
    heavy=["full:1024x100x100x30", "incremental:1024x100x100x30", "wavefront:1024x100x100x30"],
    peer_name="scipy edt",
    prepare=_local_esdf_case,
))


def _fleet_case(size: str, device: str) -> Case:
    import math

    import warp as wp

    from rapid_kernels.occupancy import Intrinsics

    from ..mapping.local_map import LocalMapFleet

    method, img, n = size.split(":")
    w, h = (int(v) for v in img.split("x"))
    batch = int(n)
    fleet = LocalMapFleet(batch, device=device, esdf_method=method)
    f = 0.5 * w / math.tan(math.radians(36.0))
    intr = Intrinsics(f, f, 0.5 * w, 0.5 * h, w, h)
    depths = [wp.array(_depth_frames(batch, h, w, device, seed=s).reshape(-1), dtype=float, device=device)
              for s in (0, 1)]
    rng = np.random.default_rng(3)
    pos0 = rng.uniform(-20, 20, (batch, 3))
    yaw = rng.uniform(0, 2 * math.pi, batch)
    quat = wp.array(optical_quat_from_yaw(yaw).astype(np.float32), dtype=wp.quat, device=device)
    # Every update the drones move 0.4 m (2 voxels: every map rolls) and see a new frame,
    # as at 7 m/s and 20 Hz; they shuttle between two positions so the maps stay busy.
    poses = [pos0, pos0 + np.array([0.4, 0.0, 0.0])]
    cams = [wp.array(p.astype(np.float32), dtype=wp.vec3, device=device) for p in poses]
    fleet.update(poses[0], depths[0], cams[0], quat, intr)
    k = {"i": 0}

    def step():
        k["i"] ^= 1
        i = k["i"]
        return fleet.update(poses[i], depths[i], cams[i], quat, intr)

    return Case(size=size, work=f"{batch} drones moving 0.4 m (a 2-voxel roll) per update: integrate a {w}x{h} frame "
                                f"each + {method} ESDF (T 2 m) + BEV of 100x100x30 maps", run=step)


register(Benchmark(
    name="local-fleet",
    description="one 10 Hz local-map update of a fleet (Algorithm 6): integrate, ESDF, BEV",
    sizes=[f"{m}:64x64:{n}" for n in (16, 1024) for m in ("wavefront", "full", "windowed")],
    quick_sizes=["wavefront:64x64:16"],
    heavy=[f"{m}:64x64:1024" for m in ("wavefront", "full", "windowed")],
    peer_name=None,
    prepare=_fleet_case,
))


# --- sensors: depth ray casting (peer: Newton's SensorCamera) and SGM (peer: OpenCV) ---

# Newton's camera frame is the USD/OpenGL one (x right, y up, looking along -z); ours is the
# optical frame (x right, y down, z forward): R_newton = R_optical * Rx(pi).
_RX_PI_XYZW = np.array([1.0, 0.0, 0.0, 0.0])


def _quat_mul_xyzw(a, b) -> np.ndarray:
    """Hamilton product a * b of (..., 4) xyzw quaternions."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, np.float64), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, np.float64), -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], axis=-1)


class NewtonDepthPeer:
    """Newton's ``SensorCamera`` forward (z) depth of a scene's static primitives
    (``rapid_app.sim.static_scene``: boxes, cylinders, spheres exact; cones as 16-sided
    convex hulls) for N cameras with our pinhole intrinsics. Poses as ours: position
    (N, 3) m and optical-frame quaternion (N, 4) xyzw in the world. ``render()`` launches
    into the preallocated ``depth`` (N, H, W) m (0: no hit within ``max_distance``, which
    covers z = max_range on the image corners). Newton is imported here, lazily."""

    def __init__(self, scene, intr, pos, quat, *, device: str, max_range: float = 10.0):
        from ..sim import import_newton

        newton = import_newton()
        import warp as wp
        from newton.sensors import SensorCamera

        from ..sim.static_scene import add_scene_shapes

        builder = newton.ModelBuilder()
        add_scene_shapes(builder, scene)
        self.model = builder.finalize(device=device)
        self.state = self.model.state()
        n = len(pos)
        corner = np.sqrt(1.0 + (max(intr.cx, intr.width - intr.cx) / intr.fx) ** 2
                         + (max(intr.cy, intr.height - intr.cy) / intr.fy) ** 2)
        # Depth only: no lights, shadows or textures (the renderer still shades nothing
        # unless a colour output is asked for).
        cfg = SensorCamera.RenderConfig(enable_shadows=False, enable_ambient_lighting=False, enable_textures=False,
                                        enable_particles=False, max_distance=float(max_range * corner))
        self.camera = SensorCamera(self.model, load_textures=False, default_render_config=cfg)
        self.rays = SensorCamera.compute_camera_rays_pinhole_opencv(intr.width, intr.height, intr.fx, intr.fy, intr.cx,
                                                                    intr.cy, device=device)
        q = _quat_mul_xyzw(np.asarray(quat, np.float64).reshape(n, 4), _RX_PI_XYZW)
        xf = np.concatenate([np.asarray(pos, np.float64).reshape(n, 3), q], axis=1).astype(np.float32)
        self.transforms = wp.array(xf, dtype=wp.transformf, device=device)
        # All views render the one world the static shapes live in (world -1: global).
        self.worlds = wp.zeros(n, dtype=wp.int32, device=device)
        self.depth = self.camera.allocate_image_depth_forward(n, intr.width, intr.height)

    def render(self):
        self.camera.update(self.state, self.transforms, self.rays, forward_depth_image=self.depth,
                           world_indices=self.worlds, sync_deformables=False)
        return self.depth


class DepthLaunch:
    """Our depth kernel launched into preallocated device buffers: the same launch as
    ``DepthRenderer.render`` without its per-call allocation, pose upload and host copy,
    so that it times the ray casting as the Newton peer's ``render`` does."""

    def __init__(self, renderer, pos, quat):
        import warp as wp

        from rapid_kernels.depth import _depth_kernel

        self.kernel = _depth_kernel
        # Hold the renderer: the launch takes its BVH by id, and the BVH dies with it.
        self.renderer = r = renderer
        dev = r.device
        i = r.intr
        n = len(pos)
        cp = wp.array(np.asarray(pos, np.float32).reshape(n, 3), dtype=wp.vec3, device=dev)
        cq = wp.array(np.asarray(quat, np.float32).reshape(n, 4), dtype=wp.quat, device=dev)
        ex = wp.full(n, -1, dtype=wp.int32, device=dev)
        dk, dp, ds = r._empty_dyn
        self.depth = wp.empty((n, i.height, i.width), dtype=float, device=dev)
        self.objs = wp.empty(n * i.width * i.height, dtype=wp.int32, device=dev)
        self.prims = wp.empty(n * i.width * i.height, dtype=wp.int32, device=dev)
        self.dim = (n, i.width * i.height)
        self.inputs = [r.bvh.id, r.kind, r.pos, r.rot, r.params, r.obj, i.fx, i.fy, i.cx, i.cy, i.width, i.height,
                       r.min_range, r.max_range, cp, cq, cp, cq, ex, dk, dp, ds, 0]
        self.device = dev

    def render(self):
        import warp as wp

        wp.launch(self.kernel, dim=self.dim, inputs=self.inputs,
                  outputs=[self.depth.reshape(-1), self.objs, self.prims], device=self.device)
        return self.depth


def _depth_case(size: str, device: str) -> Case:
    from rapid_kernels.camera import Intrinsics
    from rapid_kernels.depth import DepthRenderer

    from ..scenes import generate_scene
    from ..scenes.startgoal import free_camera_poses

    img, n = size.split(":")
    w, h = (int(v) for v in img.split("x"))
    n = int(n)
    scene = generate_scene("forest", 1)
    intr = Intrinsics.from_fov(w, h, 72.0)
    r = DepthRenderer.for_scene(scene, intr, device=device)
    pos, quat = free_camera_poses(scene, n, seed=4, device=device)
    ours = DepthLaunch(r, pos, quat)
    peer = NewtonDepthPeer(scene, intr, pos, quat, device=device, max_range=r.max_range)
    return Case(size=size, work=f"{n} cameras x {w}x{h} = {n * w * h / 1e6:.2f} M rays, forest ({len(scene.prim_kind)} "
                                f"primitives)", run=ours.render, peer=peer.render, items=n * w * h, unit="rays",
                peer_device=device)


register(Benchmark(
    name="depth",
    description="batched depth ray casting against the exact scene primitives (BVH), N cameras per launch, vs "
                "Newton's SensorCamera forward depth of the same shapes on the same device",
    sizes=["64x64:16", "64x64:1024", "640x480:64"],
    quick_sizes=["64x64:16"],
    heavy=["64x64:1024", "640x480:64"],
    peer_name="newton SensorCamera",
    prepare=_depth_case,
))


def _stereo_inputs(size: str, device: str):
    from rapid_kernels.camera import Intrinsics
    from rapid_kernels.stereo import StereoRenderer

    from ..scenes import generate_scene
    from ..scenes.startgoal import free_camera_poses

    img, n = size.split(":")
    w, h = (int(v) for v in img.split("x"))
    n = int(n)
    scene = generate_scene("forest", 1)
    intr = Intrinsics.from_fov(w, h, 72.0)
    r = StereoRenderer.for_scene(scene, intr, device=device)
    cams, quat = free_camera_poses(scene, n, seed=5, device=device)
    return n, h, w, r, cams, quat


def _opencv_peer(L, R, n: int):
    """cv2.StereoSGBM with the spec's P1, P2, 5x5 block, 64 disparities, 8 paths (HH),
    LR check 1 px, on at most 64 of the pairs (its time per pair does not depend on N;
    the ratio is per pair)."""
    import cv2

    cv = cv2.StereoSGBM_create(minDisparity=0, numDisparities=64, blockSize=5, P1=8 * 3 * 25, P2=32 * 3 * 25,
                               disp12MaxDiff=1, uniquenessRatio=0, mode=cv2.STEREO_SGBM_MODE_HH)
    k = min(n, 64)
    Lu, Ru = L[:k].astype(np.uint8), R[:k].astype(np.uint8)
    return (lambda: [cv.compute(Lu[c], Ru[c]) for c in range(k)]), k


def _sgm_case(size: str, device: str) -> Case:
    import warp as wp

    from rapid_kernels.sgm import Sgm, SgmParams

    parts = size.split(":")  # WxH:N, or WxH:N:COST (SgmParams.cost; census by default)
    base, cost = ":".join(parts[:2]), (parts[2] if len(parts) > 2 else "census")
    n, h, w, r, cams, quat = _stereo_inputs(base, device)
    L, R, _ = r.render_pair(cams, quat)
    sgm = Sgm(n, h, w, params=SgmParams(cost=cost), device=device)
    Lw = wp.array(L.astype(np.float32), dtype=float, device=device)
    Rw = wp.array(R.astype(np.float32), dtype=float, device=device)
    peer, k = _opencv_peer(L, R, n)
    what = "census" if cost == "census" else "census + AD of the box sums (ad_census)"
    return Case(size=size, work=f"{n} pair(s) {w}x{h}, 64 disparities, 8 paths (3x3 + sampled 9x9 box-sum "
                                f"{what}), chunks of {sgm.chunk}; OpenCV on {k} pair(s)",
                run=lambda: sgm.disparity_device(Lw, Rw), peer=peer, items=n, unit="pairs", peer_items=k)


register(Benchmark(
    name="sgm",
    description="semi-global matching of device-resident pairs, batched, vs OpenCV StereoSGBM (8 paths, same "
                "P1/P2/block/range) on the CPU, per pair; sizes WxH:N use the default census cost, "
                "WxH:N:ad_census the census + AD cost (SgmParams.cost, sensor.sgm_cost)",
    sizes=["160x120:4", "640x480:1", "640x480:64", "640x480:512", "160x120:4:ad_census", "640x480:1:ad_census",
           "640x480:64:ad_census", "640x480:512:ad_census"],
    quick_sizes=["160x120:4"],
    heavy=["640x480:1", "640x480:64", "640x480:512", "640x480:1:ad_census", "640x480:64:ad_census",
           "640x480:512:ad_census"],
    peer_name="cv2 StereoSGBM",
    prepare=_sgm_case,
))


def _stereo_sgm_case(size: str, device: str) -> Case:
    from rapid_kernels.sgm import Sgm

    n, h, w, r, cams, quat = _stereo_inputs(size, device)
    sgm = Sgm(n, h, w, device=device)

    def run():
        # As DepthCamera does: the images stay on the device from the renderer to SGM.
        fr = r.render(cams, quat, right=True, on_device=True)
        return sgm.disparity(fr.left, fr.right)

    L, R, _ = r.render_pair(cams, quat)
    peer, k = _opencv_peer(L, R, n)
    return Case(size=size, work=f"{n} pair(s) {w}x{h}: render both eyes (forest) + SGM 64 disparities, 8 paths, on "
                                f"the device; OpenCV SGBM alone on {k} pair(s)",
                run=run, peer=peer, items=n, unit="pairs", peer_items=k)


register(Benchmark(
    name="stereo-sgm",
    description="stereo pair render + SGM per batch (the sgm depth mode's core), vs OpenCV StereoSGBM alone, per pair",
    sizes=["160x120:4", "640x480:64", "640x480:512"],
    quick_sizes=["160x120:4"],
    heavy=["640x480:64", "640x480:512"],
    peer_name="cv2 StereoSGBM",
    prepare=_stereo_sgm_case,
))


def _camera_case(size: str, device: str) -> Case:
    from ..config import SensorConfig
    from ..scenes import generate_scene
    from ..scenes.startgoal import free_camera_poses
    from ..sensors.depth_camera import DepthCamera

    mode, img, n = size.split(":")
    w, h = (int(v) for v in img.split("x"))
    n = int(n)
    scene = generate_scene("forest", 1)
    cfg = SensorConfig(width=w, height=h, depth_mode=mode)
    cam = DepthCamera(scene, n, cfg, device=device, seed=1)
    pos, quat = free_camera_poses(scene, n, seed=5, device=device)
    rng = np.random.default_rng(0)
    vel = rng.normal(0.0, 3.0, (n, 3))
    omega = rng.normal(0.0, 0.5, (n, 3))
    speed = np.linalg.norm(vel, axis=1)
    frame = [0]

    def run():
        frame[0] += 1
        return cam.step(pos, quat, frame=frame[0], speed=speed, cam_vel=vel, cam_omega=omega)

    return Case(size=size, work=f"{n} drones: DepthCamera.step in {mode} mode at {w}x{h} (render, noise, "
                f"{'SGM, ' if mode == 'sgm' else ''}artefacts, rolling shutter, motion blur, 50 ms delay) -> "
                f"{cfg.output_size}x{cfg.output_size}, forest", run=run, items=n, unit="frames")


register(Benchmark(
    name="camera",
    description="the whole depth camera stage of generate (DepthCamera.step) per batch of drones",
    sizes=["analytic:160x120:4", "sgm:160x120:4", "sgm:640x480:64", "analytic:640x480:1024", "sgm:640x480:1024"],
    quick_sizes=["analytic:160x120:4", "sgm:160x120:4"],
    heavy=["sgm:640x480:64", "analytic:640x480:1024", "sgm:640x480:1024"],
    peer_name=None,
    prepare=_camera_case,
))
