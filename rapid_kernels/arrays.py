"""Host/device plumbing for the image kernels' Python wrappers.

Every image function (noise, dropouts, edge fattening, motion blur, rain, SGM depth,
downsampling) takes numpy arrays or Warp arrays. Given numpy it uploads, launches and
returns a fresh numpy array. Given Warp arrays on its device it only launches and
returns a Warp array of the input's shape: a chain of such calls keeps full-resolution
frames on the GPU, and only what the caller needs (the 64x64 output) crosses to the
host. Per VGA frame of 64 drones a host round trip moves 79 MB each way, which cost
more than the kernels themselves (docs/benchmarks.md, 2026-12-14).
"""

from __future__ import annotations

import numpy as np
import warp as wp

_NP = {wp.float32: np.float32, wp.int32: np.int32, wp.uint8: np.uint8}


def is_device(x) -> bool:
    return isinstance(x, wp.array)


def shape_of(x) -> tuple:
    return tuple(x.shape) if is_device(x) else np.shape(x)


def flat(x, dtype, device, name: str = "array") -> wp.array:
    """x (numpy or Warp, any shape) as a 1-D Warp array of ``dtype`` on ``device``; a Warp
    input is reshaped without a copy and must already have that dtype and device."""
    if is_device(x):
        if x.dtype != dtype:
            raise ValueError(f"{name}: Warp array of {wp.types.type_repr(dtype)} expected, "
                             f"got {wp.types.type_repr(x.dtype)}")
        if wp.get_device(device) != x.device:
            raise ValueError(f"{name}: array is on {x.device}, the call runs on {wp.get_device(device)}")
        if not x.is_contiguous:
            raise ValueError(f"{name}: Warp array must be contiguous")
        return x.reshape((x.size,))
    return wp.array(np.ascontiguousarray(x, _NP[dtype]).reshape(-1), dtype=dtype, device=device)


def images(x, name: str, device) -> tuple:
    """(flat float32 Warp array, (n, h, w)) of an (N, H, W) image stack, numpy or Warp;
    any other rank is refused, naming ``name``."""
    shape = shape_of(x)
    if len(shape) != 3:
        raise ValueError(f"{name}: expected (N, H, W), got {shape}")
    return flat(x, wp.float32, device, name), tuple(int(s) for s in shape)


def result(out: wp.array, shape, on_device: bool):
    """The wrapper's return value: ``out`` reshaped on the device, or a host copy."""
    shape = tuple(int(s) for s in shape)
    return out.reshape(shape) if on_device else out.numpy().reshape(shape)


def host_copy(a: wp.array):
    """A numpy array of ``a`` that later launches cannot change. A CUDA array's
    ``numpy()`` is already a fresh host copy (a second copy of a 1024-drone step's depth
    sequences and BEVs is ~110 MB of memcpy a step); a CPU array's aliases its memory, so
    that one is copied."""
    h = a.numpy()
    return h if a.device.is_cuda else h.copy()

