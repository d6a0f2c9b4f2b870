"""Frame delay ring buffer (10.2.2): the frame seen at tick t is the one pushed at t - K;
zeros (and valid False) until a drone has K earlier frames; per-drone reset."""

from collections import deque

import numpy as np
import pytest
import warp as wp

from rapid_kernels.delay import FrameDelay, delay_frames


def test_delay_in_frames_from_seconds_and_rate():
    assert delay_frames(0.05, 20.0) == 1  # the spec's 50 ms at 20 Hz
    assert delay_frames(0.0, 20.0) == 0 and delay_frames(0.1, 20.0) == 2 and delay_frames(0.05, 50.0) == 2
    with pytest.raises(ValueError):
        delay_frames(-0.01, 20.0)


@pytest.mark.parametrize("k", [0, 1, 3])
def test_ring_returns_the_frame_pushed_k_ticks_earlier(device, k):
    n, h, w = 3, 4, 5
    dl = FrameDelay(n, h, w, k, device=device)
    rng = np.random.default_rng(k)
    ref = [deque() for _ in range(n)]  # per drone: the frames since its last reset
    for t in range(9):
        if t == 5:  # drone 1's episode restarts: its older frames must never come back
            dl.reset([False, True, False])
            ref[1].clear()
        f = rng.uniform(0.3, 10.0, size=(n, h, w)).astype(np.float32)
        out = dl.push(f)
        for i in range(n):
            ref[i].append(f[i])
            want = ref[i][-1 - k] if len(ref[i]) > k else np.zeros((h, w), np.float32)
            np.testing.assert_array_equal(out[i], want)
            assert dl.valid[i] == (len(ref[i]) > k)
    assert k == 0 or not np.shares_memory(out, dl.out.numpy())  # push hands back a copy


def test_first_frames_are_zero_until_the_delay_has_passed(device):
    dl = FrameDelay(2, 2, 2, 2, device=device)
    outs = [dl.push(np.full((2, 2, 2), float(t + 1))) for t in range(4)]
    assert not outs[0].any() and not outs[1].any()
    assert (outs[2] == 1.0).all() and (outs[3] == 2.0).all()
    dl.reset()
    assert not dl.push(np.full((2, 2, 2), 9.0)).any() and not dl.valid.any()


def test_device_push_takes_warp_arrays_and_checks_shapes(device):
    dl = FrameDelay(2, 3, 3, 1, device=device)
    a = wp.array(np.ones((2, 9), np.float32), dtype=float, device=device)
    out = dl.push_device(a)
    assert out.shape == (2, 9) and not out.numpy().any()
    assert (dl.push_device(wp.zeros((2, 9), dtype=float, device=device)).numpy() == 1.0).all()
    with pytest.raises(ValueError, match="expected"):
        dl.push(np.zeros((2, 3, 4)))
    with pytest.raises(ValueError, match="expected"):
        dl.push_device(wp.zeros((2, 8), dtype=float, device=device))
