"""The depth camera of spec 3.5 as one stage for N drones (``sensor`` config section).

``sgm`` mode (default, 3.5.2): render the stereo pair, add the image sensor noise (shot
+ read, stronger in low light), run SGM, convert disparity to
depth (3x3 median, clip to [0.3, 10] m); the matching supplies the noise. ``analytic``
mode: the ray-cast depth, with the eq. 77 Gaussian. In both, edge fattening and motion
blur act at full resolution, then the hole-aware bilinear downsample to ``output_size``
(64 or 128), and the noise model of 10.2.2 is drawn on that output grid: the eq. 77
Gaussian (analytic mode only) on the downsampled clean depth, then random, specular and
textureless dropout, the last two with the masks computed at full resolution and
carried over as the share of each output pixel's footprint
(``rapid_kernels.noise.footprint_shares``). The stored frame thus has eq. 77's sigma and
the configured dropout rates; drawn at full resolution, the downsample's ~4-pixel
average cut sigma to 0.63x and removed every dropout (an output pixel was empty only
when all its inputs were). ``full_resolution`` frames draw the same model per native
pixel (rapid_app.sensors.calibration measures them). Frames are reproducible from
(seed, frame).

The stereo images are shaded from each object's material (``shading``: PBR Lambert +
GGX, or Lambert), with the scene's fog and, when ``rain`` is on, rain streaks at the
scene's ``rain_intensity`` (the same drops in both eyes). With ``rgb`` on, each capture
also keeps the left camera's RGB image (N, H, W, 3) uint8 in ``self.rgb`` (same lighting,
fog, rain, and its own shot + read noise). ``step`` runs ``capture`` through the
``frame_delay_s`` ring buffer: what the policy sees at tick t is the frame captured at
t - delay (zeros, "no return", until a drone has a delayed frame; see
``rapid_kernels.delay``).

Moving obstacles (``dyn``, a :class:`~rapid_app.scenes.dynamic.DynamicObstacles`, at the
frame time ``t``) are rendered in both eyes, shaded with the stereo renderer's default
obstacle material, so both depth modes see them. Rolling shutter (10.2.2,
``rolling_shutter_s``, 30 ms): a frame's time ``t`` and pose are those of its first row;
row v is read ``v / (H - 1) * rolling_shutter_s`` later. The caller gives the camera's
velocity ``cam_vel`` (world, m/s) and angular velocity ``cam_omega`` (world, rad/s), and
the last row's pose is extrapolated at constant velocity (what the simulator knows at
the capture tick, and it follows the configured read-out; rows in between interpolate);
the obstacles are taken at ``t`` and ``t + rolling_shutter_s``. Without velocities, or
with ``rolling_shutter_s = 0``, the shutter is global.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import warp as wp

from rapid_kernels.arrays import is_device
from rapid_kernels.camera import Intrinsics
from rapid_kernels.delay import FrameDelay, delay_frames
from rapid_kernels.imageops import positive_counts
from rapid_kernels.noise import NoiseParams, apply_noise_model, edge_fatten, footprint_shares, motion_blur
from rapid_kernels.sgm import Sgm, SgmParams, disparity_to_depth, downsample_depth
from rapid_kernels.rain import RainParams
from rapid_kernels.shapes import quat_from_axis_angle, quat_mul
from rapid_kernels.stereo import StereoRenderer, add_image_noise
from rapid_kernels.types import BOX, SPHERE

from ..config import SensorConfig
from ..scenes.dynamic import SHAPE_SPHERE


def extrapolate_pose(cam_pos, cam_quat, cam_vel, cam_omega, dt: float):
    """Pose dt (s) later at constant velocity: position (N, 3) m + cam_vel (N, 3) m/s * dt,
    orientation (N, 4) xyzw turned by exp(cam_omega dt) with cam_omega (N, 3) rad/s in the
    world frame (left-multiplied). Either velocity may be None (zero)."""
    p = np.asarray(cam_pos, np.float64).reshape(-1, 3)
    q = np.asarray(cam_quat, np.float64).reshape(p.shape[0], 4)
    if cam_vel is not None:
        p = p + np.asarray(cam_vel, np.float64).reshape(p.shape) * dt
    if cam_omega is not None:
        w = np.asarray(cam_omega, np.float64).reshape(p.shape) * dt
        q = quat_mul(quat_from_axis_angle(w, np.linalg.norm(w, axis=1)), q)
    return p, q


def obstacle_args(dyn, t: float, readout_s: float = 0.0) -> dict:
    """DepthRenderer/StereoRenderer moving-obstacle arguments of ``dyn`` (DynamicObstacles
    or None) for a frame whose first row is read at t (s) and last row readout_s later."""
    if dyn is None or dyn.count == 0:
        return {}
    kind = np.where(np.asarray(dyn.shape) == SHAPE_SPHERE, SPHERE, BOX).astype(np.int32)
    return dict(dyn_kind=kind, dyn_pos=dyn.positions(t), dyn_size=np.asarray(dyn.size, np.float64),
                dyn_pos_end=dyn.positions(t + readout_s) if readout_s > 0.0 else None)


def kept_share(frame, truth, *, min_truth: float = 0.02, device: str = "cpu", lazy: bool = False):
    """Sensor dropout as QC sensor_ok reads it (9.1.2, < 20 %): the share (N,) of the
    pixels where the ray-cast truth has a return that the stored frame also returns, on
    the output grid; frame and truth (N, h, w) m, 0 = no return. Returns that the truth
    lacks (SGM matching the sky or space past max range) do not make up for dropped ones;
    a frame whose truth returns fewer than ``min_truth`` of its pixels (sky, open space)
    counts as kept (1). Two Warp stacks are counted on ``device`` (N numbers come back);
    numpy otherwise. lazy: a :class:`Deferred` whose ``get()`` reads the counts (the
    pipelined camera reads them once its frame is done)."""
    if is_device(frame) and is_device(truth):
        t_d, both_d = _shares(positive_counts(truth, device)), _shares(positive_counts(frame, device, mask=truth))

        def shares():
            return t_d.get(), both_d.get()
    else:
        f, tr = np.asarray(frame) > 0, np.asarray(truth) > 0
        per = float(tr[0].size) if len(tr) else 1.0
        t0, b0 = tr.sum(axis=(1, 2)) / per, (f & tr).sum(axis=(1, 2)) / per

        def shares():
            return t0, b0

    def value():
        t, both = shares()
        return np.where(t >= min_truth, both / np.maximum(t, 1e-12), 1.0)

    d = Deferred(value)
    return d if lazy else d.get()


class Deferred:
    """A host value computed from device results on first ``get()`` (then kept)."""

    def __init__(self, fn):
        self._fn, self._value = fn, None

    def get(self):
        if self._fn is not None:
            self._value, self._fn = self._fn(), None
        return self._value


def _shares(counts_per) -> Deferred:
    counts, per = counts_per
    return Deferred(lambda: counts.numpy().astype(np.float64) / max(per, 1))


class DepthCamera:
    """Depth frames for N drones in one scene. capture(...) -> (N, out, out) m, 0 = no data."""

    def __init__(self, scene, n: int, cfg: SensorConfig | None = None, *, device: str = "cpu", seed: int = 0):
        self.cfg = cfg or SensorConfig()
        c = self.cfg
        self.n = int(n)
        self.device = device
        self.seed = int(seed)
        self.intr = Intrinsics.from_fov(c.width, c.height, c.hfov_deg)
        self.stereo = StereoRenderer.for_scene(scene, self.intr, baseline=c.baseline, device=device,
                                               min_range=c.min_range, max_range=c.max_range, shading=c.shading)
        self.metallic = np.asarray(scene.materials["metallic"])
        self.illuminance = float(scene.appearance.get("illuminance_lux", 1e4))
        self.fog = float(scene.appearance.get("fog_density", 0.0))
        self.rain = float(scene.appearance.get("rain_intensity", 0.0)) if c.rain else 0.0
        # The IR dots' irradiance relative to the scene's (the image is exposed for the scene).
        self.ir_dots = c.ir_projector_lux_m2 / max(self.illuminance, 1.0)
        self.rain_params = RainParams(drops=c.rain_drops, alpha=c.rain_alpha, exposure=c.rain_exposure_s)
        self._sgm = None  # built on first use: a multi-map fleet matches all maps' pairs in one Sgm
        self.delay = FrameDelay(self.n, c.output_size, c.output_size, delay_frames(c.frame_delay_s, c.rate_hz),
                                device=device)
        self._rgb_dev = self._rgb_host = None  # the last capture's RGB (see the rgb property)
        # Deferred shares of the last capture (see the last_truth_valid / last_kept properties):
        # read from the device only when asked, so a capture can run ahead of the host.
        self._truth = self._kept = None
        # keep_analytic: each capture also keeps the analytic-mode frame of the same render
        # (ray-cast depth + eq. 77 noise + the same artefacts) in last_analytic, and step()
        # delays it like the sensor frame (analytic_delayed): the expert's own map can use it.
        self.keep_analytic = False
        self.last_analytic = None
        self.analytic_delayed = None
        self._analytic_delay = None

    def _noise(self, sigma: bool) -> NoiseParams:
        c = self.cfg
        return NoiseParams(sigma0=c.sigma0 if sigma else 0.0, k_d=c.k_d if sigma else 0.0,
                           sigma0_low_light=c.sigma0_low_light if sigma else 0.0, low_light_lux=c.low_light_lux,
                           p_drop=c.dropout, p_specular=c.specular_dropout, specular_metallic=c.specular_metallic,
                           min_range=c.min_range, max_range=c.max_range)

    def capture(self, cam_pos, cam_quat, *, frame: int = 0, speed=None, exclude_obj=None, full_resolution=False,
                dyn=None, t: float = 0.0, cam_vel=None, cam_omega=None):
        """cam_pos (N, 3) m, cam_quat (N, 4) xyzw of the left optical frames (at the first
        row's read-out); speed (N,) m/s for motion blur; exclude_obj (N,) each camera's own
        body object id. dyn: DynamicObstacles (or None), placed at t (s). cam_vel (N, 3) m/s
        and cam_omega (N, 3) rad/s (world frame): the camera's motion over the rolling-shutter
        read-out (see the module docstring). Returns depth (N, out, out) (or (N, H, W) with
        full_resolution), m, 0 = no data."""
        return self.finish_capture(self.begin_capture(cam_pos, cam_quat, frame=frame, speed=speed,
                                                      exclude_obj=exclude_obj, full_resolution=full_resolution,
                                                      dyn=dyn, t=t, cam_vel=cam_vel, cam_omega=cam_omega))

    @property
    def last_truth_valid(self) -> np.ndarray | None:
        """(N,) share of pixels with a true return in range, last capture."""
        return None if self._truth is None else self._truth.get()

    @property
    def last_kept(self) -> np.ndarray | None:
        """(N,) share of the last frame's truth returns (on the output grid) that the frame
        returns; 1 where the truth returns fewer than 2 % of the grid (QC sensor_ok)."""
        return None if self._kept is None else self._kept.get()

    @property
    def rgb(self) -> np.ndarray | None:
        """(N, H, W, 3) uint8 RGB of the last capture when cfg.rgb (else None), fetched
        from the device and rounded on first access."""
        if self._rgb_host is None and self._rgb_dev is not None:
            n, h, w3 = self._rgb_dev.shape
            self._rgb_host = np.rint(self._rgb_dev.numpy()).reshape(n, h, w3 // 3, 3).astype(np.uint8)
        return self._rgb_host

    @property
    def sgm(self) -> Sgm | None:
        """The camera's own matcher (N pairs), None in analytic mode."""
        if self._sgm is None and self.cfg.depth_mode == "sgm":
            c = self.cfg
            self._sgm = Sgm(self.n, c.height, c.width, params=SgmParams(num_disp=c.num_disparities, cost=c.sgm_cost),
                            device=self.device)
        return self._sgm

    def begin_capture(self, cam_pos, cam_quat, *, frame: int = 0, speed=None, exclude_obj=None,
                      full_resolution=False, dyn=None, t: float = 0.0, cam_vel=None, cam_omega=None) -> dict:
        """The first half of ``capture`` (same arguments): render and, in sgm mode, the
        noisy left and right images (``"left"``, ``"right"``: (N, H, W) Warp arrays on the
        device) that ``finish_capture`` needs matched. Split so that several cameras' pairs
        can go through one batched SGM (the pipeline's multi-map fleet)."""
        c = self.cfg
        dev = self.device
        rs = float(c.rolling_shutter_s)
        shutter = {}
        if rs > 0.0 and (cam_vel is not None or cam_omega is not None):
            pe, qe = extrapolate_pose(cam_pos, cam_quat, cam_vel, cam_omega, rs)
            shutter = dict(cam_pos_end=pe, cam_quat_end=qe)
        # Every full-resolution image stays on the device; only the output frame (and N
        # shares) come back (rapid_kernels.arrays).
        fr = self.stereo.render(cam_pos, cam_quat, right=c.depth_mode == "sgm", rgb=c.rgb, fog=self.fog,
                                exclude_obj=exclude_obj, rain=self.rain, rain_params=self.rain_params, seed=self.seed,
                                frame=frame, on_device=True, ir_dots=self.ir_dots, **shutter,
                                **obstacle_args(dyn, t, rs))
        left, obj = fr.left, fr.objects
        # Share of pixels the scene can return at all (ray-cast truth within range): sensor
        # dropout is judged against it, not against sky or far space (QC sensor_ok, 9.1.2).
        self._truth = _shares(positive_counts(fr.depth, dev))
        if c.rgb:
            # Its own noise stream (eye 2): the RGB sensor is not the left mono sensor.
            # The noisy image stays on the device; ``rgb`` fetches it only when read (the
            # host round trip of a 64-drone VGA stack cost an H100 0.5 s a frame).
            n, h, w = left.shape
            self._rgb_dev = add_image_noise(fr.rgb.view(wp.float32).reshape((n, h, w * 3)), self.illuminance,
                                            seed=self.seed, frame=frame, eye=2, device=dev)
            self._rgb_host = None
        st = dict(fr=fr, left=left, right=None, obj=obj, frame=frame, speed=speed, full_resolution=full_resolution)
        if c.depth_mode == "sgm":
            # Sensor noise of both eyes (shot + read, stronger in low light; a stream per
            # eye), then matching.
            st["left"] = add_image_noise(left, self.illuminance, seed=self.seed, frame=frame, eye=0, device=dev)
            st["right"] = add_image_noise(fr.right, self.illuminance, seed=self.seed, frame=frame, eye=1, device=dev)
        return st

    def finish_capture(self, st: dict, disp=None, *, host: bool = True):
        """The second half of ``capture``: ``disp`` (N, H, W) px, the SGM disparity of
        ``st["left"], st["right"]`` (matched here by the camera's own Sgm when None; sgm mode
        only), then depth, artefacts and the downsample. Returns what ``capture`` returns
        (with ``host`` False, the Warp array on the device: nothing waits for the frame)."""
        c = self.cfg
        dev = self.device
        fr, obj, frame, speed, full_resolution = (st[k] for k in ("fr", "obj", "frame", "speed", "full_resolution"))
        if c.depth_mode == "sgm":
            if disp is None:
                disp = self.sgm.disparity(st["left"], st["right"])
            depth = disparity_to_depth(disp, self.intr.fx, c.baseline, min_range=c.min_range, max_range=c.max_range,
                                       out_size=None, device=dev)
            if self.keep_analytic:  # analytic mode's frame of this render, without its dropouts
                self.last_analytic = self._artefacts(fr.depth, obj, fr.left, frame, speed, True, full_resolution,
                                                     dropouts=False, host=host)
            out = self._artefacts(depth, obj, st["left"], frame, speed, False, full_resolution, host=False)
        else:
            out = self._artefacts(fr.depth, obj, st["left"], frame, speed, True, full_resolution, host=False)
            if self.keep_analytic:
                self.last_analytic = self._artefacts(fr.depth, obj, st["left"], frame, speed, True, full_resolution,
                                                     dropouts=False, host=host)
        # Counted where the frame is (on the device in the pipeline): N shares come back.
        self._kept = None if full_resolution else kept_share(out, downsample_depth(fr.depth, c.output_size,
                                                                                     device=dev), device=dev, lazy=True)
        return out.numpy() if host and is_device(out) else out

    def _artefacts(self, depth, obj, left, frame, speed, sigma: bool, full_resolution: bool, dropouts: bool = True,
                   host: bool = True):
        """The 10.2.2 model on a full-resolution depth (N, H, W) m (Warp arrays on the
        device, or numpy for a host chain; obj (N, H, W) hit ids, left (N, H, W) the left
        image the textureless mask reads). Returns a host (N, out, out) array (with ``host``
        False, a Warp array when the inputs are), or (N, H, W)
        with full_resolution, m, 0 = no data.

        Edge fattening and motion blur act on the native pixels (10.2.2 states them in
        native pixels), then the downsample; the eq. 77 Gaussian (``sigma``: analytic
        mode only, in sgm mode the matching is the noise) and the random, specular and
        textureless dropouts are drawn on the returned grid, the two masks carried from
        full resolution as footprint shares: drawn before the downsample, they did not
        survive its ~4-input average (module docstring). ``dropouts`` False: the same frame
        (the same Gaussian draws) with no pixel dropped, the expert map's twin (a dropout
        reads 0, and a map carves free space along a ray with no return)."""
        c = self.cfg
        dev = self.device
        depth = edge_fatten(depth, jump=c.edge_jump_m, device=dev)
        if speed is not None:
            depth = motion_blur(depth, speed, px_per_mps=c.motion_blur_px_per_mps, device=dev)
        h, w = depth.shape[1:]
        grid = (h, w) if full_resolution else (c.output_size, c.output_size)
        textureless, specular = footprint_shares(depth, obj, self.metallic, left, grid,
                                                 grad_min=c.textureless_gradient,
                                                 specular_metallic=c.specular_metallic, device=dev)
        if not full_resolution:
            depth = downsample_depth(depth, c.output_size, device=dev)
        params = self._noise(sigma=sigma)
        p_tex = c.textureless_dropout
        if not dropouts:
            params = dataclasses.replace(params, p_drop=0.0, p_specular=0.0)
            p_tex = 0.0
        elif not sigma and c.sgm_dropouts != "all":  # a matched depth: SGM's own failures stand
            params = dataclasses.replace(params, p_drop=0.0,
                                         p_specular=params.p_specular if c.sgm_dropouts == "specular" else 0.0)
            p_tex = 0.0
        out = apply_noise_model(depth, textureless, specular, params=params, p_textureless=p_tex,
                                illuminance_lux=self.illuminance, seed=self.seed, frame=frame, device=dev)
        return out.numpy() if host and is_device(out) else out

    def step(self, cam_pos, cam_quat, *, dyn=None, t: float = 0.0, **kw) -> np.ndarray:
        """capture(...) through the frame-delay ring: returns the (N, out, out) depth captured
        ``frame_delay_s`` earlier (round(delay * rate_hz) calls ago; zeros while a drone has
        none yet, see ``self.delay.valid``). Call once per sensor tick; keyword arguments as
        for capture, the moving obstacles ``dyn`` at this tick's time ``t`` and the camera
        velocities for the rolling shutter included (full_resolution is not allowed: the
        ring holds output-size frames)."""
        if kw.get("full_resolution"):
            raise ValueError("DepthCamera.step: full_resolution frames are not delayed; use capture")
        return self.delay_frame(self.capture(cam_pos, cam_quat, dyn=dyn, t=t, **kw))

    def delay_frame(self, frame_now: np.ndarray) -> np.ndarray:
        """The delay ring of ``step``: push this tick's (N, out, out) frame (and, with
        keep_analytic, its analytic twin), return the one captured ``frame_delay_s`` ago."""
        out = self.delay.push(frame_now)
        if self.keep_analytic:
            if self._analytic_delay is None:
                c = self.cfg
                self._analytic_delay = FrameDelay(self.n, c.output_size, c.output_size, self.delay.frames,
                                                  device=self.device)
            self.analytic_delayed = self._analytic_delay.push(self.last_analytic)
        return out

    def drop_last(self) -> None:
        """Forget the last capture's device results (shares, analytic twin, RGB), so that
        their memory can go back to its pool now (the pipelined fleet camera's close)."""
        self._truth = self._kept = self.last_analytic = self._rgb_dev = self._rgb_host = None
        r = self.stereo.depth  # the last eye's full-resolution cast, kept for shading
        r.last_depth = r.last_objs = r.last_prims = r.last_poses = r.last_obstacles = None

    def reset(self, mask=None) -> None:
        """Start drones over (mask (N,) bool, all when None): their delayed frames are dropped."""
        self.delay.reset(mask)
        if self._analytic_delay is not None:
            self._analytic_delay.reset(mask)
