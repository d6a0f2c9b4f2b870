"""Depth-sequence alignment (eq. 17) and motion history (eqs. 20-23) against numpy."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rapid_kernels.camera import Intrinsics
from rapid_kernels.temporal import DepthHistory, MotionHistory, align_reference, motion_history_reference

OPT = Rotation.from_matrix(np.array([[0, 0, 1.0], [-1, 0, 0], [0, -1, 0]]))  # optical axes for a body looking +x


def _wall_depth(intr, dist):
    return np.full((intr.height, intr.width), dist, np.float32)


def test_aligned_sequence_matches_reference(device):
    rng = np.random.default_rng(0)
    intr = Intrinsics.from_fov(32, 24, 72.0)
    B, K = 2, 4
    h = DepthHistory(B, K, intr, device=device)
    frames, poss, quats = [], [], []
    for t in range(6):  # more pushes than K: the ring wraps
        pos = np.array([[0.3 * t, 0.05 * t, 1.0], [0.0, -0.2 * t, 1.5]])
        q = np.stack([(Rotation.from_euler("z", 0.05 * t * (b + 1)) * OPT).as_quat() for b in range(B)])
        d = rng.uniform(1.0, 9.0, (B, intr.height, intr.width)).astype(np.float32)
        d[rng.random(d.shape) < 0.1] = 0.0
        h.push(d, pos, q)
        frames.append(d), poss.append(pos), quats.append(q)
    got = h.aligned().numpy().copy()
    for b in range(B):
        want = align_reference(np.stack([f[b] for f in frames[-K:]]), np.stack([p[b] for p in poss[-K:]]),
                               np.stack([q[b] for q in quats[-K:]]), intr)
        close = np.isclose(got[b], want, atol=1e-4)
        # float32 vs float64 projection may put a point on the other side of a pixel edge.
        assert close.mean() > 0.995
        np.testing.assert_array_equal(got[b, -1], frames[-1][b])  # the newest frame is unchanged
    # Into a later camera (frames that arrive with a latency): every frame, the newest too.
    tgt_p = poss[-1] + np.array([0.2, 0.0, 0.0])
    tgt_q = np.stack([(Rotation.from_euler("z", 0.02) * Rotation.from_quat(q)).as_quat() for q in quats[-1]])
    got = h.aligned(tgt_p, tgt_q).numpy().copy()
    for b in range(B):
        want = align_reference(np.stack([f[b] for f in frames[-K:]]), np.stack([p[b] for p in poss[-K:]]),
                               np.stack([q[b] for q in quats[-K:]]), intr, target=(tgt_p[b], tgt_q[b]))
        assert np.isclose(got[b], want, atol=1e-4).mean() > 0.995


def test_aligned_wall_moves_closer_and_missing_frames_are_empty(device):
    intr = Intrinsics.from_fov(16, 12, 72.0)
    h = DepthHistory(1, 3, intr, device=device)
    q = OPT.as_quat()[None]
    h.push(_wall_depth(intr, 5.0)[None], [[0.0, 0, 1]], q)
    got = h.aligned().numpy().copy()
    assert (got[0, :2] == 0).all()  # only one frame so far
    h.push(_wall_depth(intr, 4.0)[None], [[1.0, 0, 1]], q)  # flew 1 m towards the wall
    got = h.aligned().numpy().copy()
    seen = got[0, 1][got[0, 1] > 0]
    assert seen.size > 0.5 * got[0, 1].size and np.allclose(seen, 4.0, atol=1e-4)
    h.reset()
    h.push(_wall_depth(intr, 3.0)[None], [[2.0, 0, 1]], q)
    assert (h.aligned().numpy()[0, :2] == 0).all()


def test_motion_history_matches_reference(device):
    rng = np.random.default_rng(1)
    B, L, T = 3, 8, 11
    p = rng.normal(size=(T, B, 3))
    v = rng.normal(size=(T, B, 3))
    q = Rotation.from_euler("zyx", rng.uniform(-3, 3, (T * B, 3)) * [1, 0.3, 0.3]).as_quat().reshape(T, B, 4)
    mh = MotionHistory(B, L, device=device)
    for t in range(T):
        if t == 4:
            mh.reset([False, True, False])  # drone 1 starts a new episode at t = 4
        hist = mh.push(p[t], v[t], q[t]).numpy().copy()
    for b in range(B):
        t0 = 4 if b == 1 else 0
        want = motion_history_reference(p[t0:, b], v[t0:, b], q[t0:, b], L)
        np.testing.assert_allclose(hist[b], want, atol=2e-5)
    assert np.abs(hist[:, :, 6:]).max() <= np.pi / 4.0 + 1e-6  # wrapped angle changes / omega_max


def test_bad_sizes():
    with pytest.raises(ValueError, match="K"):
        DepthHistory(1, 0, Intrinsics.from_fov(8, 8, 72.0))
    with pytest.raises(ValueError, match="L"):
        MotionHistory(1, 0)
