"""The one place that turns ``--device auto|cpu|cuda:N`` into a Warp device name.

Everything that computes is handed the resolved name; nothing else looks for a GPU.
"""

from __future__ import annotations

import re

from .config import ConfigError

_CUDA = re.compile(r"^cuda(:(\d+))?$")


def cuda_count() -> int:
    import warp as wp

    wp.init()
    return int(wp.get_cuda_device_count())


def resolve_device(spec: str) -> str:
    """'auto' -> 'cuda:0' when a CUDA device exists, else 'cpu'; validates 'cpu' / 'cuda:N'."""
    spec = (spec or "auto").strip()
    if spec == "auto":
        spec = "cuda:0" if cuda_count() > 0 else "cpu"
    if spec == "cpu":
        return "cpu"
    m = _CUDA.match(spec)
    if not m:
        raise ConfigError(f"device: {spec!r} is not allowed; use auto, cpu or cuda:N")
    idx = int(m.group(2) or 0)
    n = cuda_count()
    if idx >= n:
        have = f"{n} CUDA device(s)" if n else "no CUDA device"
        raise ConfigError(f"device: {spec!r} is not available; this machine has {have} (use --device cpu or auto)")
    keep_memory_pool(f"cuda:{idx}")
    return f"cuda:{idx}"


def keep_memory_pool(device: str, fraction: float = 0.9) -> None:
    """Let the CUDA memory pool keep freed memory (up to ``fraction`` of the card) instead
    of returning it to the driver at every synchronisation (CUDA's default threshold is 0),
    as PyTorch's caching allocator does: the camera frees and re-allocates ~80 MB image
    stacks every tick. (Suspected of the camera's 0.5 s a frame outside kernels on an
    H100; it was not: that was the RGB host round trip.) No-op on the CPU."""
    import warp as wp

    if str(device).startswith("cuda") and wp.is_mempool_supported(device):
        wp.set_mempool_release_threshold(device, float(fraction))


def synchronize(device: str, *, default_stream_only: bool = False) -> None:
    """Wait for all work queued on ``device`` (a no-op on the CPU); with
    default_stream_only, for its default stream's only (not a side stream's)."""
    import warp as wp

    if device.startswith("cuda"):
        if default_stream_only:
            wp.synchronize_stream(wp.get_stream(device))
        else:
            wp.synchronize_device(device)


def available_devices() -> list[str]:
    """'cpu' and every CUDA device: what tests parametrise over."""
    return ["cpu"] + [f"cuda:{i}" for i in range(cuda_count())]


def device_kind(device: str) -> str:
    """What results depend on besides config and seed: the same kernels give the same
    bits on the same kind (a CUDA architecture, or the host's CPU type; Warp compiles CPU
    kernels for the host) and may differ in the last bits across kinds. 'cuda sm_90
    (NVIDIA H100 80GB HBM3)' or 'cpu x86_64'."""
    import platform

    import warp as wp

    if str(device).startswith("cuda"):
        d = wp.get_device(device)
        return f"cuda sm_{d.arch} ({d.name})"
    return f"cpu {platform.machine()}"
