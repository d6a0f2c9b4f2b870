"""Division-free flat-index decomposition (rapid_kernels.indexing) against numpy."""

import numpy as np
import pytest
import warp as wp

from rapid_kernels.indexing import Grid, magic, make_grid, row_of, udiv, voxel_of


@wp.kernel(enable_backward=False)
def _div_kernel(m: wp.uint64, s: wp.uint64, n_in: wp.array(dtype=int), q_out: wp.array(dtype=int)):
    t = wp.tid()
    q_out[t] = udiv(n_in[t], m, s)


@wp.kernel(enable_backward=False)
def _decompose_kernel(g: Grid, vox_out: wp.array2d(dtype=int), row_out: wp.array2d(dtype=int)):
    t = wp.tid()
    v = voxel_of(t, g)
    for c in range(4):
        vox_out[t, c] = v[c]
    if t < g.total / g.dims[2]:
        r = row_of(t, g)
        for c in range(3):
            row_out[t, c] = r[c]


@pytest.mark.parametrize("d", [1, 2, 3, 5, 7, 30, 64, 100, 3000, 300000, 300001, 12345677, 2**30, 2**31 - 1])
def test_magic_division_is_exact_over_int32(device, d):
    rng = np.random.default_rng(d)
    edges = np.concatenate([np.arange(0, 4096), 2**31 - 1 - np.arange(4096)])
    mult = d * np.arange(1, 2049, dtype=np.int64)
    n = np.concatenate([rng.integers(0, 2**31, 200000), edges, mult, mult - 1, mult + 1])
    n = n[(n >= 0) & (n < 2**31)].astype(np.int32)
    m, s = magic(d)
    assert m < 2**33
    q = wp.zeros(n.size, dtype=int, device=device)
    wp.launch(_div_kernel, dim=n.size, inputs=[wp.uint64(m), wp.uint64(s), wp.array(n, dtype=int, device=device)],
              outputs=[q], device=device)
    np.testing.assert_array_equal(q.numpy(), n.astype(np.int64) // d)


@pytest.mark.parametrize("shape,batch", [((100, 100, 30), 3), ((9, 31, 5), 7), ((1, 1, 1), 4), ((4, 1, 17), 2)])
def test_voxel_and_row_decomposition_match_numpy(device, shape, batch):
    g = make_grid(shape, batch)
    total = batch * int(np.prod(shape))
    vox = wp.zeros((total, 4), dtype=int, device=device)
    rows = wp.zeros((total // shape[2], 3), dtype=int, device=device)
    wp.launch(_decompose_kernel, dim=total, inputs=[g], outputs=[vox, rows], device=device)
    want = np.stack(np.unravel_index(np.arange(total), (batch,) + tuple(shape)), axis=1)
    np.testing.assert_array_equal(vox.numpy(), want)
    want_rows = np.stack(np.unravel_index(np.arange(total // shape[2]), (batch, shape[0], shape[1])), axis=1)
    np.testing.assert_array_equal(rows.numpy(), want_rows)


def test_magic_refuses_a_zero_divisor():
    with pytest.raises(ValueError, match="divisor 0"):
        magic(0)
