"""Temporal parts of the state (spec 5.2, 5.3): the depth sequence aligned into the
current camera frame (eq. 17) and the motion history buffer (eqs. 20-23), batched over
B drones on the device.

Depth frames are z-depth in the camera optical frame (x right, y down, z forward), m,
0 = no return; camera poses are world positions (B, 3) m and optical-frame quaternions
(B, 4) xyzw, as the renderers use them.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .camera import Intrinsics

wp.set_module_options({"enable_backward": False})

_FAR = 1.0e30


@wp.kernel
def _push_frame(
    K: int,
    # Data in:
    depth_in: wp.array3d(dtype=float),
    pos_in: wp.array(dtype=wp.vec3),
    quat_in: wp.array(dtype=wp.quat),
    # Out: rings (B, K, H, W) and (B, K), slot = the oldest frame
    head: wp.array(dtype=wp.int32),
    frames: wp.array4d(dtype=float),
    pos_ring: wp.array2d(dtype=wp.vec3),
    quat_ring: wp.array2d(dtype=wp.quat),
    count: wp.array(dtype=wp.int32),
):
    b, v, u = wp.tid()
    slot = head[b]
    frames[b, slot, v, u] = depth_in[b, v, u]
    if v == 0 and u == 0:
        pos_ring[b, slot] = pos_in[b]
        quat_ring[b, slot] = quat_in[b]


@wp.kernel
def _advance(K: int, head: wp.array(dtype=wp.int32), count: wp.array(dtype=wp.int32)):
    b = wp.tid()
    head[b] = (head[b] + 1) % K
    count[b] = wp.min(count[b] + 1, K)


@wp.kernel
def _clear_out(out: wp.array4d(dtype=float)):
    b, k, v, u = wp.tid()
    out[b, k, v, u] = _FAR


@wp.kernel
def _warp_frames(
    K: int,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    min_range: float,
    max_range: float,
    # Data in:
    head: wp.array(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),
    frames: wp.array4d(dtype=float),
    pos_ring: wp.array2d(dtype=wp.vec3),
    quat_ring: wp.array2d(dtype=wp.quat),
    use_target: int,
    target_pos: wp.array(dtype=wp.vec3),
    target_quat: wp.array(dtype=wp.quat),
    # Out: (B, K, H, W), k = 0 oldest ... K - 1 current
    out: wp.array4d(dtype=float),
):
    # Forward warp with a z-buffer: each pixel of an old frame is lifted to 3-D, moved into
    # the current camera (T_t^-1 T_{t-i}) and splatted to its nearest pixel (atomic min).
    b, k, v, u = wp.tid()
    n = count[b]
    age = K - 1 - k  # frames back from the current one
    if age >= n:
        return  # not captured yet: stays empty (0 after finishing)
    cur = (head[b] - 1 + K) % K
    src = (head[b] - 1 - age + 2 * K) % K
    d = frames[b, src, v, u]
    if d <= 0.0:
        return
    if age == 0 and use_target == 0:  # the newest frame is the reference: copied, not re-projected
        wp.atomic_min(out, b, k, v, u, d)
        return
    p_old = wp.vec3((float(u) + 0.5 - cx) / fx * d, (float(v) + 0.5 - cy) / fy * d, d)
    pw = wp.quat_rotate(quat_ring[b, src], p_old) + pos_ring[b, src]
    tp = pos_ring[b, cur]
    tq = quat_ring[b, cur]
    if use_target != 0:
        tp = target_pos[b]
        tq = target_quat[b]
    q = wp.quat_rotate_inv(tq, pw - tp)
    if q[2] < min_range or q[2] > max_range:
        return
    uf = fx * q[0] / q[2] + cx
    vf = fy * q[1] / q[2] + cy
    ui = int(wp.floor(uf))
    vi = int(wp.floor(vf))
    if ui < 0 or vi < 0 or ui >= out.shape[3] or vi >= out.shape[2]:
        return
    wp.atomic_min(out, b, k, vi, ui, q[2])


@wp.kernel
def _finish(out: wp.array4d(dtype=float)):
    b, k, v, u = wp.tid()
    if out[b, k, v, u] >= _FAR:
        out[b, k, v, u] = 0.0


class DepthHistory:
    """The last K depth frames of B drones and their camera poses, on the device.

    ``push(depth, cam_pos, cam_quat)`` stores the newest frame (B, H, W);
    ``aligned()`` returns (B, K, H, W): every stored frame forward-warped into the newest
    camera frame (eq. 17), oldest first, the newest unchanged. Frames not captured yet
    (the first K - 1 pushes after a reset) and pixels no old point lands on are 0 (no
    return). Intrinsics are those of the stored (downsampled) frames.
    """

    def __init__(self, batch: int, K: int, intr: Intrinsics, *, device: str = "cpu", min_range: float = 0.3,
                 max_range: float = 10.0):
        if not 1 <= K <= 16:
            raise ValueError(f"DepthHistory: K = {K} must be in [1, 16]")
        self.batch, self.K, self.intr = int(batch), int(K), intr
        self.device = device
        self.min_range, self.max_range = float(min_range), float(max_range)
        H, W = intr.height, intr.width
        self.frames = wp.zeros((self.batch, self.K, H, W), dtype=float, device=device)
        self.pos = wp.zeros((self.batch, self.K), dtype=wp.vec3, device=device)
        self.quat = wp.zeros((self.batch, self.K), dtype=wp.quat, device=device)
        self.head = wp.zeros(self.batch, dtype=wp.int32, device=device)
        self.count = wp.zeros(self.batch, dtype=wp.int32, device=device)
        self.out = wp.zeros((self.batch, self.K, H, W), dtype=float, device=device)

    def reset(self, mask=None):
        """Forget the history of the masked drones (all if None), e.g. at an episode start."""
        if mask is None:
            self.count.zero_()
            return
        c = self.count.numpy().copy()
        c[np.asarray(mask, bool)] = 0
        self.count.assign(c)

    def push(self, depth, cam_pos, cam_quat):
        H, W = self.intr.height, self.intr.width
        dev = self.device
        d = depth if isinstance(depth, wp.array) else wp.array(np.asarray(depth, np.float32), dtype=float, device=dev)
        d = d.reshape((self.batch, H, W))
        p = cam_pos if isinstance(cam_pos, wp.array) else wp.array(np.asarray(cam_pos, np.float32), dtype=wp.vec3,
                                                                     device=dev)
        q = cam_quat if isinstance(cam_quat, wp.array) else wp.array(np.asarray(cam_quat, np.float32), dtype=wp.quat,
                                                                       device=dev)
        wp.launch(_push_frame, dim=(self.batch, H, W), inputs=[self.K, d, p, q],
                  outputs=[self.head, self.frames, self.pos, self.quat, self.count], device=dev)
        wp.launch(_advance, dim=self.batch, inputs=[self.K, self.head, self.count], device=dev)

    def aligned(self, cam_pos=None, cam_quat=None):
        """(B, K, H, W) frames warped into the newest frame's camera, or, given cam_pos
        (B, 3) m / cam_quat (B, 4) xyzw, into that camera (e.g. the current one when the
        frames arrive with a latency): then the newest frame is warped too."""
        i = self.intr
        dim = (self.batch, self.K, i.height, i.width)
        dev = self.device
        use = cam_pos is not None
        if use:
            tp = wp.array(np.asarray(cam_pos, np.float32).reshape(self.batch, 3), dtype=wp.vec3, device=dev)
            tq = wp.array(np.asarray(cam_quat, np.float32).reshape(self.batch, 4), dtype=wp.quat, device=dev)
        else:
            # Not read when use_target is 0; the kernel still takes arrays of its declared type.
            tp, tq = self.pos[:, 0], self.quat[:, 0]
        wp.launch(_clear_out, dim=dim, outputs=[self.out], device=dev)
        wp.launch(_warp_frames, dim=dim,
                  inputs=[self.K, i.fx, i.fy, i.cx, i.cy, self.min_range, self.max_range, self.head, self.count,
                          self.frames, self.pos, self.quat, int(use), tp, tq], outputs=[self.out], device=dev)
        wp.launch(_finish, dim=dim, outputs=[self.out], device=dev)
        return self.out


def align_reference(frames, pos, quat, intr: Intrinsics, *, min_range=0.3, max_range=10.0, target=None):
    """numpy reference of eq. 17 for one drone: frames (K, H, W) oldest first with camera
    poses pos (K, 3), quat (K, 4) xyzw; all warped into the last frame's camera, or into
    ``target`` = (pos (3,), quat (4,)) (then the last frame too)."""
    from scipy.spatial.transform import Rotation

    K, H, W = frames.shape
    out = np.full((K, H, W), np.inf)
    t_pos, t_quat = (pos[-1], quat[-1]) if target is None else target
    Rc = Rotation.from_quat(t_quat).as_matrix()
    v, u = np.mgrid[0:H, 0:W]
    for k in range(K):
        if k == K - 1 and target is None:
            out[k] = np.where(frames[k] > 0, frames[k], np.inf)
            continue
        d = frames[k].astype(np.float64)
        m = d > 0
        P = np.stack([(u + 0.5 - intr.cx) / intr.fx * d, (v + 0.5 - intr.cy) / intr.fy * d, d], -1)[m]
        pw = P @ Rotation.from_quat(quat[k]).as_matrix().T + pos[k]
        q = (pw - t_pos) @ Rc
        ok = (q[:, 2] >= min_range) & (q[:, 2] <= max_range)
        q = q[ok]
        ui = np.floor(intr.fx * q[:, 0] / q[:, 2] + intr.cx).astype(int)
        vi = np.floor(intr.fy * q[:, 1] / q[:, 2] + intr.cy).astype(int)
        ok = (ui >= 0) & (vi >= 0) & (ui < W) & (vi < H)
        np.minimum.at(out[k], (vi[ok], ui[ok]), q[ok, 2])
    out[np.isinf(out)] = 0.0
    return out.astype(np.float32)


@wp.func
def _euler_zyx(q: wp.quat) -> wp.vec3:
    """(yaw, roll, pitch) of a body-to-world quaternion (x, y, z, w), ZYX convention."""
    x = q[0]
    y = q[1]
    z = q[2]
    w = q[3]
    yaw = wp.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    pitch = wp.asin(wp.clamp(2.0 * (w * y - z * x), -1.0, 1.0))
    roll = wp.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    return wp.vec3(yaw, roll, pitch)


@wp.kernel
def _motion_push(
    L: int,
    pos_scale: float,
    vel_scale: float,
    ang_scale: float,
    # Data in:
    p_in: wp.array(dtype=wp.vec3),
    v_body_in: wp.array(dtype=wp.vec3),
    q_in: wp.array(dtype=wp.quat),
    # Out:
    last: wp.array2d(dtype=float),
    count: wp.array(dtype=wp.int32),
    hist: wp.array3d(dtype=float),
):
    b = wp.tid()
    for i in range(L - 1):  # oldest first: drop row 0
        for c in range(9):
            hist[b, i, c] = hist[b, i + 1, c]
    p = p_in[b]
    vb = v_body_in[b]
    e = _euler_zyx(q_in[b])
    row = L - 1
    if count[b] == 0:
        for c in range(9):
            hist[b, row, c] = 0.0
    else:
        for a in range(3):
            hist[b, row, a] = (p[a] - last[b, a]) * pos_scale
            hist[b, row, 3 + a] = (vb[a] - last[b, 3 + a]) * vel_scale
            da = e[a] - last[b, 6 + a]
            hist[b, row, 6 + a] = wp.atan2(wp.sin(da), wp.cos(da)) * ang_scale  # wrapped to [-pi, pi]
    for a in range(3):
        last[b, a] = p[a]
        last[b, 3 + a] = vb[a]
        last[b, 6 + a] = e[a]
    count[b] = wp.min(count[b] + 1, L + 1)


class MotionHistory:
    """Motion history H_t (eq. 20) of B drones: (B, L, 9), oldest row first.

    Row i = [dp (3, world), dv (3, body), dpsi, dphi, dtheta] between consecutive logged
    steps, normalised as eqs. 21-23: dp * f_log / v_max, dv * f_log / a_max, angle
    changes / omega_max (the spec's eq. 23, not rate-scaled), wrapped to [-pi, pi]. The
    spec's rows have 9 columns but name 7 (dp, dv, dpsi): the last two hold the roll and
    pitch changes (ZYX Euler angles), the same normalisation as the yaw change. Rows
    before the first pushes of an episode are 0.
    """

    def __init__(self, batch: int, L: int = 8, *, f_log: float = 20.0, v_max: float = 8.0, a_max: float = 10.0,
                 omega_max: float = 4.0, device: str = "cpu"):
        if not 1 <= L <= 64:
            raise ValueError(f"MotionHistory: L = {L} must be in [1, 64]")
        self.batch, self.L, self.device = int(batch), int(L), device
        self.scales = (float(f_log / v_max), float(f_log / a_max), float(1.0 / omega_max))
        self.hist = wp.zeros((self.batch, self.L, 9), dtype=float, device=device)
        self.last = wp.zeros((self.batch, 9), dtype=float, device=device)
        self.count = wp.zeros(self.batch, dtype=wp.int32, device=device)

    def reset(self, mask=None):
        h = self.hist.numpy().copy()
        c = self.count.numpy().copy()
        m = np.ones(self.batch, bool) if mask is None else np.asarray(mask, bool)
        h[m] = 0.0
        c[m] = 0
        self.hist.assign(h)
        self.count.assign(c)

    def push(self, p_world, v_body, quat):
        """p_world (B, 3) m, v_body (B, 3) m/s, quat (B, 4) xyzw body to world."""
        dev = self.device

        def arr(x, dtype):
            return x if isinstance(x, wp.array) else wp.array(np.asarray(x, np.float32), dtype=dtype, device=dev)

        wp.launch(_motion_push, dim=self.batch,
                  inputs=[self.L, *self.scales, arr(p_world, wp.vec3), arr(v_body, wp.vec3), arr(quat, wp.quat)],
                  outputs=[self.last, self.count, self.hist], device=dev)
        return self.hist


def motion_history_reference(p, v_body, quat, L, *, f_log=20.0, v_max=8.0, a_max=10.0, omega_max=4.0):
    """numpy reference: the history after pushing states p (T, 3), v_body (T, 3), quat (T, 4) xyzw."""
    from scipy.spatial.transform import Rotation

    e = Rotation.from_quat(quat).as_euler("ZYX")  # yaw, pitch, roll
    ang = np.stack([e[:, 0], e[:, 2], e[:, 1]], 1)  # yaw, roll, pitch
    T = len(p)
    rows = [np.zeros(9)]
    for t in range(1, T):
        da = np.arctan2(np.sin(ang[t] - ang[t - 1]), np.cos(ang[t] - ang[t - 1]))
        rows.append(np.concatenate([(p[t] - p[t - 1]) * f_log / v_max, (v_body[t] - v_body[t - 1]) * f_log / a_max,
                                    da / omega_max]))
    rows = [np.zeros(9)] * max(0, L - T) + rows[-L:]
    return np.array(rows, np.float32)
