"""Shared fixtures: the devices to test on and a session-wide Warp kernel warm-up."""

import os

import numpy as np
import pytest

os.environ.setdefault("RAPID_WARP_VERBOSE", "")
import rapid_kernels  # noqa: E402,F401  (configures Warp logging)

from rapid_app.device import available_devices  # noqa: E402

DEVICES = available_devices()


@pytest.fixture(scope="session", autouse=True)
def warm_kernels():
    """Compile (or load from ~/.cache/warp) every kernel module once per session and device."""
    from rapid_kernels.geometry import PrimitiveSet
    from rapid_kernels.raycast import MeshHandle
    from rapid_kernels.dynamic import obstacle_positions
    from rapid_kernels.types import BOX, GridSpec

    for dev in DEVICES:
        ps = PrimitiveSet([BOX], [[0, 0, 0]], [[0, 0, 0, 1]], [[1, 1, 1, 0]], device=dev)
        ps.occupancy(GridSpec((-1, -1, -1), 0.5, (4, 4, 4)))
        ps.distance(np.zeros((1, 3)))
        MeshHandle(np.eye(3), [[0, 1, 2]], device=dev).cast(np.zeros((1, 3)), [[1, 1, 1]])
        obstacle_positions([[0, 0, 0]], [[1, 0, 0]], [0.0], [0.0], [0.0], [[1, 0, 0]], [0.0], device=dev)
    yield


@pytest.fixture(params=DEVICES)
def device(request):
    return request.param
