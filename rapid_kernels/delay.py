"""Frame delay (spec 10.2.2: 50 ms between the pose update and depth availability).

:class:`FrameDelay` is a preallocated ring of K + 1 frames per drone on the device. Each
``push(frame)`` (one per sensor tick, for the whole fleet in one launch) stores the new
frame and returns the one pushed K ticks earlier, so what the policy sees at tick t is the
frame rendered at tick t - K, K = round(delay_s * rate_hz) (50 ms at 20 Hz: K = 1).

Before a drone has K frames in its ring (the first K ticks after construction or after
``reset`` of that drone, e.g. at its episode start) there is no delayed frame yet: the
output is all zeros, the depth convention for "no return", and ``valid`` (N,) is False
for that drone. A real camera driver delivers nothing in that interval; the zeros make
the gap explicit instead of showing a frame earlier than its latency allows. K = 0
passes each frame straight through.

Capturable in a CUDA graph: the write position and per-drone fill counts live in device
arrays and are advanced by kernels, so ``push`` launches the same kernels with the same
arguments every tick and allocates nothing.
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _delay_push_kernel(
    # Data in:
    frame_in: wp.array2d(dtype=float),
    head_in: wp.array(dtype=wp.int32),
    count_in: wp.array(dtype=wp.int32),
    lag: int,
    # Out:
    ring_io: wp.array3d(dtype=float),
    frame_out: wp.array2d(dtype=float),
):
    n, p = wp.tid()
    slots = lag + 1
    w = head_in[0]
    ring_io[w, n, p] = frame_in[n, p]
    # The slot after the write position holds the frame pushed `lag` ticks ago (for lag =
    # 0 it is the slot just written, read back by the same thread: no race).
    r = (w + 1) % slots
    if count_in[n] >= lag:
        frame_out[n, p] = ring_io[r, n, p]
    else:
        frame_out[n, p] = 0.0


@wp.kernel
def _delay_advance_kernel(
    lag: int,
    # Data in/out:
    head_io: wp.array(dtype=wp.int32),
    count_io: wp.array(dtype=wp.int32),
    valid_out: wp.array(dtype=wp.int32),
):
    n = wp.tid()
    valid_out[n] = wp.where(count_io[n] >= lag, 1, 0)
    count_io[n] = wp.min(count_io[n] + 1, lag)
    if n == 0:
        head_io[0] = (head_io[0] + 1) % (lag + 1)


@wp.kernel
def _delay_reset_kernel(mask_in: wp.array(dtype=wp.int32), count_io: wp.array(dtype=wp.int32)):
    n = wp.tid()
    if mask_in[n] != 0:
        count_io[n] = 0


def delay_frames(delay_s: float, rate_hz: float) -> int:
    """Ticks of delay: round(delay_s * rate_hz) (the delay is quantised to whole frames)."""
    if delay_s < 0.0 or rate_hz <= 0.0:
        raise ValueError(f"delay_frames: need delay_s >= 0 and rate_hz > 0, got {delay_s}, {rate_hz}")
    return int(round(delay_s * rate_hz))


class FrameDelay:
    """Ring buffer delaying (N, H, W) float32 frames by ``frames`` ticks on ``device``.

    push(frame) -> the delayed (N, H, W) frames (a Warp array owned by this object,
    overwritten by the next push); ``valid`` (N,) bool says which drones already have a
    delayed frame (the others read zeros). reset(mask) starts drones over (their episode
    restarted)."""

    def __init__(self, n: int, height: int, width: int, frames: int, *, device: str = "cpu"):
        if n < 1 or height < 1 or width < 1 or frames < 0:
            raise ValueError(f"FrameDelay: bad size n={n}, {height}x{width}, frames={frames}")
        self.n, self.height, self.width, self.frames = int(n), int(height), int(width), int(frames)
        self.device = device
        px = self.height * self.width
        self.ring = wp.zeros((self.frames + 1, self.n, px), dtype=float, device=device)
        self.out = wp.zeros((self.n, px), dtype=float, device=device)
        self._staging = wp.zeros((self.n, px), dtype=float, device=device)
        self._head = wp.zeros(1, dtype=wp.int32, device=device)
        self._count = wp.zeros(self.n, dtype=wp.int32, device=device)
        self._valid = wp.zeros(self.n, dtype=wp.int32, device=device)
        self._mask = wp.zeros(self.n, dtype=wp.int32, device=device)

    def push_device(self, frame: wp.array) -> wp.array:
        """frame: Warp float32 array (N, H * W) on this device. Returns self.out (N, H * W)."""
        if frame.shape != (self.n, self.height * self.width) or frame.device != wp.get_device(self.device):
            raise ValueError(f"FrameDelay.push_device: expected ({self.n}, {self.height * self.width}) float32 on "
                             f"{self.device}, got {frame.shape} on {frame.device}")
        wp.launch(_delay_push_kernel, dim=(self.n, self.height * self.width),
                  inputs=[frame, self._head, self._count, self.frames], outputs=[self.ring, self.out],
                  device=self.device)
        wp.launch(_delay_advance_kernel, dim=self.n, inputs=[self.frames], outputs=[self._head, self._count,
                                                                                   self._valid], device=self.device)
        return self.out

    def push(self, frame) -> np.ndarray:
        """frame (N, H, W) (numpy or Warp). Returns a copy of the delayed frames (N, H, W)."""
        if isinstance(frame, wp.array):
            frame = frame.reshape((self.n, self.height * self.width))
        else:
            a = np.ascontiguousarray(frame, np.float32)
            if a.shape != (self.n, self.height, self.width):
                raise ValueError(f"FrameDelay.push: expected ({self.n}, {self.height}, {self.width}), got {a.shape}")
            self._staging.assign(a.reshape(self.n, -1))
            frame = self._staging
        return self.push_device(frame).numpy().reshape(self.n, self.height, self.width).copy()

    @property
    def valid(self) -> np.ndarray:
        """(N,) bool: the last push returned a real delayed frame for that drone (not zeros)."""
        return self._valid.numpy().astype(bool)

    def reset(self, mask=None) -> None:
        """Forget the frames of the drones where mask (N,) is true (all when None)."""
        m = np.ones(self.n, np.int32) if mask is None else np.asarray(mask, bool).reshape(self.n).astype(np.int32)
        self._mask.assign(m)
        wp.launch(_delay_reset_kernel, dim=self.n, inputs=[self._mask], outputs=[self._count], device=self.device)
