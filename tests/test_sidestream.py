"""The camera's side stream (rapid_kernels.sidestream): non-blocking, with its own pool, so
work on it overlaps the default stream and the host, and its temporaries are never
reused while its kernels run. CUDA only (the CPU has no streams: InOrder)."""

import numpy as np
import pytest
import warp as wp

from rapid_kernels.sidestream import InOrder, SideStream

from rapid_app.device import available_devices

CUDA = [d for d in available_devices() if d.startswith("cuda")] or [pytest.param("cuda:0", marks=pytest.mark.skip("no CUDA device"))]


@wp.kernel(enable_backward=False)
def _spin(n: int, seed: float, out: wp.array(dtype=float)):
    # long serial work in each thread (a busy side stream)
    i = wp.tid()
    x = seed + float(i)
    for _ in range(n):
        x = x * 0.999999 + 1.0e-3
    out[i] = x


@wp.kernel(enable_backward=False)
def _scale(a: wp.array(dtype=float), s: float, out: wp.array(dtype=float)):
    i = wp.tid()
    out[i] = a[i] * s


def test_cpu_has_no_side_stream_and_inorder_is_a_no_op():
    assert SideStream.for_device("cpu") is None
    side = InOrder()
    with side.scope():
        pass
    side.wait()
    side.trim()


@pytest.mark.parametrize("device", CUDA)
def test_side_stream_does_not_block_the_default_stream(device):
    side = SideStream.for_device(device)
    assert side is not None and not side.stream.is_blocking
    with side.scope():
        busy = wp.empty(64, dtype=float, device=device)
        wp.launch(_spin, dim=64, inputs=[20_000_000, 0.0], outputs=[busy], device=device)
    a = wp.array(np.arange(1000, dtype=np.float32), device=device)
    b = wp.empty_like(a)
    wp.launch(_scale, dim=1000, inputs=[a, 2.0], outputs=[b], device=device)
    for _ in range(50):  # frees on the legacy stream in between must not join the streams
        wp.empty(1 << 20, dtype=float, device=device)
    np.testing.assert_array_equal(b.numpy(), 2.0 * np.arange(1000, dtype=np.float32))  # syncs the default stream
    assert not side.stream.is_complete  # the side work is still running
    side.wait()
    assert side.stream.is_complete


@pytest.mark.parametrize("device", CUDA)
def test_side_stream_temporaries_are_not_reused_while_in_use(device):
    """Many short-lived side-stream temporaries, dropped by Python while their kernels are
    queued, while the default stream allocates and writes: every result stays right."""
    side = SideStream.for_device(device)
    rng = np.random.default_rng(0)
    want, got = [], []
    for r in range(20):
        x = rng.normal(size=1 << 16).astype(np.float32)
        with side.scope():
            wp.launch(_spin, dim=64, inputs=[200_000, 0.0], outputs=[wp.empty(64, dtype=float, device=device)],
                      device=device)
            t = wp.array(x, device=device)
            u = wp.empty_like(t)
            wp.launch(_scale, dim=t.size, inputs=[t, 3.0], outputs=[u], device=device)
            del t  # freed on the side stream, after the launch above
            v = wp.empty_like(u)
            wp.launch(_scale, dim=u.size, inputs=[u, 0.5], outputs=[v], device=device)
            got.append(v)
        junk = wp.full(1 << 16, -1.0, dtype=float, device=device)  # default stream, meanwhile
        del junk
        want.append(x * 3.0 * 0.5)
    side.wait()
    for w, g in zip(want, got):
        np.testing.assert_array_equal(g.numpy(), w)
    got.clear()
    side.trim()
