"""The Viser viewer: scene meshes, ESDF slices, trajectories and episode replay.

One :class:`Viewer` owns one ``viser.ViserServer``. It reads a dataset lazily: the
Parquet index when it opens, then one episode (and the executed paths of that episode's
start-goal pair, one field each) when the GUI picks it. The scene of a map is rebuilt
from (family, seed) with the dataset's own ``metadata/generation_config.yaml``, and its
hash is checked against the registry, so the geometry is the geometry the expert flew.

Frames: world ENU (z up, m). viser is z-up by default and takes [w, x, y, z] quaternions,
the dataset's order, so poses pass through unchanged.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from . import geometry as G

SLICE_MODES = ("global ESDF", "local ESDF BEV", "off")
ANY = "any"


class Viewer:
    """Viewer of a dataset (``dataset``: rapid_app.dataset.Dataset) or of one scene
    (``scene``: (family, seed)). ``cfg`` is the Config the scenes are generated with;
    ``device`` runs the ESDF (Warp); the server binds ``host``:``port`` (port 0: any free)."""

    def __init__(self, *, cfg, dataset=None, scene=None, device: str = "cpu", host: str = "127.0.0.1",
                 port: int = 8080):
        import viser  # lazy: only the viewer needs it (the `viewer` extra)

        self.cfg = cfg
        self.ds = dataset
        self.device = device
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.gui.configure_theme(control_width="large")
        self.lock = threading.RLock()
        self.ready = threading.Event()  # set once a scene is on the server
        self._mute = False  # True while the code itself rewrites GUI values
        self.scene = None
        self.gmap = None
        self.esdf = None
        self.episode = None
        self.episode_row = None
        self._map_key = None
        self._nodes = {}
        self._playing = False
        self._registry = self._read_registry() if dataset is not None else {}
        self._build_gui()
        if dataset is not None:
            self._refresh_maps()
        else:
            self.show_scene(*scene)
        threading.Thread(target=self._play_loop, daemon=True).start()

    # ---- addresses -------------------------------------------------------------------
    @property
    def url(self) -> str:
        host = self.server.get_host()
        return f"http://{'127.0.0.1' if host in ('0.0.0.0', '') else host}:{self.server.get_port()}"

    def look_at(self, position, target):
        """Camera of clients that connect from now on: at ``position``, looking at ``target`` (m, world)."""
        self.server.initial_camera.position = tuple(map(float, position))
        self.server.initial_camera.look_at = tuple(map(float, target))

    def stop(self):
        self._playing = False
        self.server.stop()

    # ---- GUI -------------------------------------------------------------------------
    def _build_gui(self):
        gui = self.server.gui
        self.g = g = {}
        if self.ds is not None:
            fams = sorted({r["scene_family"] for r in self.ds.rows}) or ["(none)"]
            reasons = sorted({r["terminal_reason"] for r in self.ds.rows})
            with gui.add_folder("Dataset"):
                g["family"] = gui.add_dropdown("Family", tuple(fams), initial_value=fams[0])
                g["success"] = gui.add_dropdown("Success", (ANY, "success", "failure"), initial_value=ANY)
                g["reason"] = gui.add_dropdown("Terminal", tuple([ANY] + reasons), initial_value=ANY)
                g["difficulty"] = gui.add_multi_slider("Difficulty", 0.0, 1.0, 0.01, (0.0, 1.0))
                g["map"] = gui.add_dropdown("Map", ("(none)",))
                g["episode"] = gui.add_dropdown("Episode", ("(none)",))
            for k in ("family", "success", "reason", "difficulty"):
                g[k].on_update(lambda _e: self._guarded(self._refresh_maps))
            g["map"].on_update(lambda _e: self._guarded(self._refresh_episodes))
            g["episode"].on_update(lambda _e: self._guarded(self._load_selected_episode))
        with gui.add_folder("Replay"):
            g["step"] = gui.add_slider("Step", 0, 1, 1, 0)
            g["play"] = gui.add_checkbox("Play", False)
            g["speed"] = gui.add_dropdown("Speed", ("0.5x", "1x", "2x", "4x"), initial_value="1x")
            g["depth"] = gui.add_image(np.zeros((192, 192, 3), np.uint8), label="depth (m, 0-10, turbo)")
            g["stepinfo"] = gui.add_markdown("")
        g["step"].on_update(lambda _e: self._guarded(self._draw_step))
        g["play"].on_update(lambda _e: self._set_playing(g["play"].value))
        with gui.add_folder("Layers"):
            g["mesh"] = gui.add_checkbox("Scene meshes", True)
            g["ceiling"] = gui.add_checkbox("Ceiling", False)
            g["slice"] = gui.add_dropdown("ESDF slice", SLICE_MODES, initial_value=SLICE_MODES[0])
            g["height"] = gui.add_slider("Slice height (m)", 0.0, 10.0, 0.1, 2.0)
            g["dmax"] = gui.add_slider("Colour max (m)", 0.5, 8.0, 0.5, 3.0)
            g["voxels"] = gui.add_checkbox("Occupied voxels", False)
            g["pair"] = gui.add_checkbox("Pair's paths by class", True)
            g["plan"] = gui.add_checkbox("Planned waypoints", True)
        for k in ("mesh", "ceiling"):
            g[k].on_update(lambda _e: self._guarded(self._draw_mesh))
        for k in ("slice", "height", "dmax"):
            g[k].on_update(lambda _e: self._guarded(self._draw_slice))
        g["voxels"].on_update(lambda _e: self._guarded(self._draw_voxels))
        g["pair"].on_update(lambda _e: self._guarded(self._draw_pair))
        g["plan"].on_update(lambda _e: self._guarded(self._draw_step))
        # Last and closed: the metadata table is long and would push the controls away.
        with gui.add_folder("Episode metadata", expand_by_default=False):
            g["meta"] = gui.add_markdown("")

    def _guarded(self, fn):
        if self._mute:
            return
        with self.lock:
            fn()

    def _set_options(self, handle, options, value=None):
        """Replace a dropdown's options without firing the callbacks that react to the user."""
        self._mute = True
        try:
            handle.options = tuple(options)
            handle.value = value if value in options else options[0]
        finally:
            self._mute = False

    def _filtered_rows(self):
        g = self.g
        fam = g["family"].value
        succ = {"success": True, "failure": False}.get(g["success"].value)
        reason = None if g["reason"].value == ANY else g["reason"].value
        lo, hi = g["difficulty"].value
        rows = self.ds.query(family=fam, success=succ, terminal_reason=reason, difficulty=(lo, hi + 1e-9))
        return sorted(rows, key=lambda r: (r["scene_seed"], r["pair_id"], r["homotopy_id"]))

    def _refresh_maps(self):
        rows = self._filtered_rows()
        seeds = [str(s) for s in sorted({r["scene_seed"] for r in rows})] or ["(none)"]
        self._set_options(self.g["map"], seeds, self.g["map"].value)
        self._refresh_episodes()

    def _episode_label(self, r) -> str:
        return (f"pair {r['pair_id']} class {r['homotopy_id']} {r['terminal_reason']} "
                f"d={r['difficulty_score']:.2f} [{r['episode_id'][:8]}]")

    def _refresh_episodes(self):
        seed = self.g["map"].value
        rows = [r for r in self._filtered_rows() if str(r["scene_seed"]) == seed]
        self._labels = {self._episode_label(r): r for r in rows}
        labels = list(self._labels) or ["(none)"]
        self._set_options(self.g["episode"], labels, self.g["episode"].value)
        self._load_selected_episode()

    def _load_selected_episode(self):
        r = self._labels.get(self.g["episode"].value)
        if r is None:
            self.g["meta"].content = "*No episode matches the filters.*"
            return
        self.load_episode(r["episode_id"])

    # ---- scene -----------------------------------------------------------------------
    def _read_registry(self) -> dict:
        import json

        p = self.ds.root / "metadata" / "scene_registry.json"
        try:
            return json.loads(p.read_text()).get("scenes", {})
        except (OSError, ValueError):
            return {}

    def show_scene(self, family: str, seed: int, *, density=None, trap=None, expect_hash=None):
        """Generate (family, seed), compute its privileged ESDF and draw both."""
        from ..mapping.global_map import GlobalMap
        from ..scenes import generate_scene

        with self.lock:
            key = (family, int(seed), density, trap)
            if key == self._map_key:
                return
            scene = generate_scene(family, int(seed), self.cfg.scenes, density=density, trap=trap)
            self._hash_note = ""
            if expect_hash and scene.scene_hash != expect_hash:
                self._hash_note = (f"\n\n**Warning:** scene hash {scene.scene_hash} differs from the dataset's "
                                   f"{expect_hash} (other numpy or generator version): the geometry may differ.")
            res = self.cfg.planner.esdf_resolution
            # The map the expert planned on (pipeline.loop): shapes grown by half a voxel
            # diagonal so thin poles stay visible, truncated at 8 m.
            self.gmap = GlobalMap(scene, res, device=self.device, truncation=8.0, margin=0.5 * math.sqrt(3.0) * res)
            self.esdf = self.gmap.distance_field()
            self.scene = scene
            self._map_key = key
            self._mute = True
            try:
                self.g["height"].max = float(scene.H)
                self.g["height"].value = float(min(self.g["height"].value, scene.H))
            finally:
                self._mute = False
            L, H = scene.L, scene.H
            self.server.initial_camera.position = (0.0, -0.95 * L, 0.9 * L)
            self.server.initial_camera.look_at = (0.0, 0.0, 0.0)
            self._draw_mesh()
            self._draw_slice()
            self._draw_voxels()
            if self.ds is None:
                self.g["stepinfo"].content = (f"**{scene.scene_id}**: {scene.num_obstacles} obstacles, "
                                              f"{L:.0f} x {L:.0f} x {H:.0f} m, hash {scene.scene_hash}")
            self.ready.set()

    def _put(self, name, make):
        """(Re)create the scene node ``name``; make() returns its handle or None."""
        old = self._nodes.pop(name, None)
        if old is not None:
            old.remove()
        h = make()
        if h is not None:
            self._nodes[name] = h

    def _draw_mesh(self):
        if self.scene is None:
            return
        import trimesh

        if not self.g["mesh"].value:
            self._put("/scene", lambda: None)
            return
        m = G.scene_mesh_coloured(self.scene, include_ceiling=self.g["ceiling"].value)
        if m is None:
            self._put("/scene", lambda: None)
            return
        v, f, c = m
        tm = trimesh.Trimesh(vertices=v, faces=f, vertex_colors=c, process=False)
        self._put("/scene", lambda: self.server.scene.add_mesh_trimesh(
            "/scene", tm, cast_shadow=False, receive_shadow=False))  # shadows double the draw cost

    def _draw_slice(self):
        if self.esdf is None:
            return
        mode, h, dmax = self.g["slice"].value, float(self.g["height"].value), float(self.g["dmax"].value)
        if mode == "global ESDF":
            grid = self.gmap.grid
            org, res = np.asarray(grid.origin, np.float64), float(grid.resolution)
            nx, ny, nz = grid.shape
            iz = int(np.clip(math.floor((h - org[2]) / res), 0, nz - 1))
            img = G.esdf_image(self.esdf[:, :, iz], d_max=dmax)
            centre = (org[0] + 0.5 * nx * res, org[1] + 0.5 * ny * res, org[2] + (iz + 0.5) * res)
            self._put("/slice", lambda: self.server.scene.add_image(
                "/slice", img, nx * res, ny * res, format="png", position=centre, cast_shadow=False,
                receive_shadow=False))
        elif mode == "local ESDF BEV" and self.episode is not None and "local_esdf_bev" in self.episode.steps:
            t = int(self.g["step"].value)
            bev = self.episode.steps["local_esdf_bev"][t]
            res = 0.2  # LocalMapFleet's default grid: 100 x 100 x 30 at 0.2 m, centred on the VIO pose
            shape = (bev.shape[0], bev.shape[1], 30)
            org = G.local_map_origin(self.episode.steps["odom/position"][t], shape=shape, resolution=res)
            img = G.esdf_image(bev, d_max=min(dmax, 2.0))  # the local ESDF is truncated at 2 m
            centre = (org[0] + 0.5 * shape[0] * res, org[1] + 0.5 * shape[1] * res, h)
            self._put("/slice", lambda: self.server.scene.add_image(
                "/slice", img, shape[0] * res, shape[1] * res, format="png", position=centre, cast_shadow=False,
                receive_shadow=False))
        else:
            self._put("/slice", lambda: None)

    def _draw_voxels(self):
        if self.esdf is None or not self.g["voxels"].value:
            self._put("/voxels", lambda: None)
            return
        grid = self.gmap.grid
        pts, z = G.surface_voxels(self.esdf, grid.origin, float(grid.resolution))
        col = G.colormap(z, 0.0, self.scene.H)
        self._put("/voxels", lambda: self.server.scene.add_point_cloud(
            "/voxels", pts, col, point_size=float(grid.resolution), point_shape="square"))

    # ---- episodes --------------------------------------------------------------------
    def select_episode(self, episode_id: str):
        """Point the GUI at one episode (filters reset to 'any') and load it."""
        r = self.ds._by_id[episode_id]
        with self.lock:
            self._mute = True
            try:
                self.g["family"].value = r["scene_family"]
                self.g["success"].value = ANY
                self.g["reason"].value = ANY
                self.g["difficulty"].value = (0.0, 1.0)
            finally:
                self._mute = False
            self._refresh_maps_to(str(r["scene_seed"]), self._episode_label(r))

    def _refresh_maps_to(self, seed: str, label: str):
        rows = self._filtered_rows()
        seeds = [str(s) for s in sorted({r["scene_seed"] for r in rows})]
        self._set_options(self.g["map"], seeds, seed)
        rows = [r for r in rows if str(r["scene_seed"]) == seed]
        self._labels = {self._episode_label(r): r for r in rows}
        self._set_options(self.g["episode"], list(self._labels), label)
        self._load_selected_episode()

    def load_episode(self, episode_id: str):
        """Read one episode (all its steps) and show its map, paths and step 0."""
        with self.lock:
            r = self.ds._by_id[episode_id]
            fam, seed = r["scene_family"], int(r["scene_seed"])
            entry = next((e for e in self._registry.values() if e.get("family") == fam
                          and int(e.get("seed", -1)) == seed), {})
            forced = entry.get("params", {}).get("forced", {}) or {}
            self.episode = self.ds.load(episode_id)
            self.episode_row = r
            self.show_scene(fam, seed, density=forced.get("density"), trap=forced.get("trap"),
                            expect_hash=self.episode.meta.get("scene_hash"))
            T = len(self.episode.steps["t"])
            self._playing = False
            self._mute = True
            try:
                self.g["play"].value = False
                self.g["step"].max = max(T - 1, 1)
                self.g["step"].value = 0
            finally:
                self._mute = False
            self._show_meta()
            self._draw_paths()
            self._draw_pair()
            self._draw_step()
            self._draw_slice()

    def _show_meta(self):
        m = self.episode.meta
        keys = ["episode_id", "scene_family", "scene_seed", "pair_id", "homotopy_id", "success", "terminal_reason",
                "duration", "distance_traveled", "avg_speed", "max_speed", "num_steps", "num_replans",
                "num_actions_rescaled", "difficulty_score", "D_scene", "D_speed", "D_dynamic", "D_wind", "wind_speed",
                "num_moving_obstacles", "valid_step_ratio"]

        def fmt(v):
            return f"{v:.3g}" if isinstance(v, float) else str(v)

        lines = [f"| {k} | {fmt(m[k])} |" for k in keys if k in m]
        self.g["meta"].content = "| key | value |\n|---|---|\n" + "\n".join(lines) + getattr(self, "_hash_note", "")

    @staticmethod
    def _polyline(points):
        p = np.asarray(points, np.float32)
        return np.stack([p[:-1], p[1:]], 1) if len(p) >= 2 else np.zeros((0, 2, 3), np.float32)

    def _draw_paths(self):
        s = self.episode.steps
        m = self.episode.meta
        gt = self._polyline(s["ground_truth/position"])
        self._put("/episode/executed", lambda: self.server.scene.add_line_segments(
            "/episode/executed", gt, (255, 255, 255), thickness=0.08))
        for name, key, col in (("start", "start_pose", (0, 200, 0)), ("goal", "goal_pose", (230, 0, 0))):
            pos = (m.get(key) or {}).get("position")
            if pos is not None:
                self._put(f"/episode/{name}", lambda pos=pos, col=col, name=name: self.server.scene.add_icosphere(
                    f"/episode/{name}", radius=0.4, color=col, position=tuple(pos)))

    def _draw_pair(self):
        """Every episode of this start-goal pair (same map and pair_id), coloured by
        homotopy class: the planned global trajectory (thin, from the episode's
        ``global_plan``) and the executed path (thick)."""
        for name in [n for n in self._nodes if n.startswith("/pair/")]:
            self._put(name, lambda: None)
        if self.episode_row is None or not self.g["pair"].value:
            return
        r0 = self.episode_row
        for r in self.ds.rows:
            if (r["scene_family"], r["scene_seed"], r["pair_id"]) != (r0["scene_family"], r0["scene_seed"],
                                                                       r0["pair_id"]):
                continue
            if r["episode_id"] == r0["episode_id"]:
                pos = self.episode.steps["ground_truth/position"]
            else:  # one field of one more episode: still lazy
                pos = self.ds.load(r["episode_id"], fields=["ground_truth/position"]).steps["ground_truth/position"]
            name = f"/pair/class_{r['homotopy_id']}_{r['episode_id'][:8]}"
            seg = self._polyline(pos)
            col = G.class_colour(r["homotopy_id"])
            self._put(name, lambda name=name, seg=seg, col=col: self.server.scene.add_line_segments(
                name, seg, col, thickness=0.18))
            meta = self.episode.meta if r["episode_id"] == r0["episode_id"] else \
                self.ds.load(r["episode_id"], fields=[]).meta
            plan = G.global_plan_points(meta.get("global_plan"))
            if plan is not None:
                pname = f"{name}_plan"
                pseg = self._polyline(plan)
                light = tuple(int(0.5 * c + 127) for c in col)
                self._put(pname, lambda pname=pname, pseg=pseg, light=light: self.server.scene.add_line_segments(
                    pname, pseg, light, thickness=0.06))

    def _draw_step(self):
        if self.episode is None:
            return
        s = self.episode.steps
        t = int(np.clip(self.g["step"].value, 0, len(s["t"]) - 1))
        p, q = s["ground_truth/position"][t], s["ground_truth/quaternion"][t]
        self._put("/drone", lambda: self.server.scene.add_frame(
            "/drone", wxyz=tuple(map(float, q)), position=tuple(map(float, p)), axes_length=0.8, axes_radius=0.05))
        cp, cq = G.camera_pose(p, q)
        sc = self.cfg.sensor
        depth = s["depth_seq"][t, -1]  # the newest of the K frames (oldest first)
        img = G.depth_image(depth, max_range=float(sc.max_range), upscale=3)
        vfov = G.vertical_fov(sc.hfov_deg, sc.width, sc.height)
        aspect = math.tan(math.radians(sc.hfov_deg) / 2) / math.tan(vfov / 2)
        self._put("/camera", lambda: self.server.scene.add_camera_frustum(
            "/camera", fov=vfov, aspect=aspect, scale=1.2, color=(255, 200, 0), image=img, format="png",
            wxyz=tuple(cq), position=tuple(cp)))
        self.g["depth"].image = img
        if self.g["plan"].value:
            w = G.waypoints_to_world(s["action/waypoints"][t], s["odom/position"][t], s["odom/quaternion"][t],
                                     s["action/num_valid"][t])
            pts = np.concatenate([s["odom/position"][t][None].astype(np.float64), w])
            seg = self._polyline(pts)
            col = (0, 255, 255) if bool(s["action/valid"][t]) else (255, 0, 255)
            self._put("/plan/line", lambda: self.server.scene.add_line_segments("/plan/line", seg, col,
                                                                                 thickness=0.1))
            self._put("/plan/points", lambda: self.server.scene.add_point_cloud(
                "/plan/points", w.astype(np.float32), col, point_size=0.25, point_shape="circle"))
        else:
            self._put("/plan/line", lambda: None)
            self._put("/plan/points", lambda: None)
        if self.g["slice"].value == "local ESDF BEV":
            self._draw_slice()
        v = s["ground_truth/velocity_world"][t]
        names = {0: "-", 1: "GOAL_REACHED", 2: "COLLISION", 3: "TIMEOUT", 4: "EMERGENCY_STOP"}
        self.g["stepinfo"].content = (
            f"t = {float(s['t'][t]):.2f} s (step {t} / {len(s['t']) - 1}), speed {np.linalg.norm(v):.2f} m/s, "
            f"true clearance {float(s['safety/min_distance'][t]):.2f} m, plan {int(s['action/num_valid'][t])} "
            f"waypoints ({'valid' if s['action/valid'][t] else 'invalid'}), terminal "
            f"{names.get(int(s['terminal_type'][t]), '?')}")

    # ---- replay ----------------------------------------------------------------------
    def _set_playing(self, on: bool):
        if self._mute:
            return
        self._playing = bool(on)

    def _play_loop(self):
        """Advance the step slider at the logging rate (20 Hz) times the speed while playing."""
        while True:
            time.sleep(0.05 / float(self.g["speed"].value.rstrip("x")))
            if not self._playing or self.episode is None:
                continue
            with self.lock:
                T = len(self.episode.steps["t"])
                t = int(self.g["step"].value)
                if t >= T - 1:
                    self._playing = False
                    self._mute = True
                    try:
                        self.g["play"].value = False
                    finally:
                        self._mute = False
                    continue
                self._mute = True
                try:
                    self.g["step"].value = t + 1
                finally:
                    self._mute = False
                self._draw_step()
