"""A second CUDA stream whose work overlaps the host and the default stream.

Why not ``wp.Stream``: Warp creates its streams *blocking*, and frees every array with
``cudaFreeAsync`` on the legacy default stream, which waits for all blocking streams. The
generate loop frees hundreds of temporaries a step, so work on a second Warp stream would
be joined to the default stream at every free, and any host read on the default stream
would wait for it. A :class:`SideStream` is a *non-blocking* stream (driver API) with a
memory pool of its own: arrays allocated in its :meth:`scope` come from that pool and are
freed on that stream (stream-ordered, whenever Python drops them), so its temporaries are
never reused by other streams while its kernels may still read them, and nothing on the
default stream waits for it. The price is what any stream contract costs: data crosses
between the two streams only after :meth:`wait` (the host waits for the side stream), and
arrays made outside the scope that its kernels read must not change until then.

On the CPU (and where the driver lacks memory pools) ``SideStream.for_device`` returns
None; :class:`InOrder` is the same interface for a device where everything runs in
order (the CPU), so a caller's pipelined code path is the same on every device.
"""

from __future__ import annotations

import contextlib
import ctypes
import os

import warp as wp

_CU_STREAM_NON_BLOCKING = 1
_CU_MEM_ALLOCATION_TYPE_PINNED = 1
_CU_MEM_LOCATION_TYPE_DEVICE = 1
_CU_MEMPOOL_ATTR_RELEASE_THRESHOLD = 4


class _PoolProps(ctypes.Structure):
    # CUmemPoolProps: 88 bytes (maxSize / usage of newer drivers live in the zeroed tail)
    _fields_ = [("alloc_type", ctypes.c_int), ("handle_types", ctypes.c_int), ("loc_type", ctypes.c_int),
                ("loc_id", ctypes.c_int), ("win32", ctypes.c_void_p), ("reserved", ctypes.c_ubyte * 64)]


_cuda = None
_cache: dict[str, SideStream] = {}


def _driver():
    global _cuda
    if _cuda is None:
        _cuda = ctypes.CDLL("libcuda.so.1")
        for name in ("cuMemAllocFromPoolAsync", "cuMemFreeAsync"):
            getattr(_cuda, name).restype = ctypes.c_int
        _cuda.cuMemAllocFromPoolAsync.argtypes = [ctypes.POINTER(ctypes.c_uint64), ctypes.c_size_t, ctypes.c_void_p,
                                                  ctypes.c_void_p]
        _cuda.cuMemFreeAsync.argtypes = [ctypes.c_uint64, ctypes.c_void_p]
    return _cuda


def _check(res: int, what: str) -> None:
    if res != 0:
        raise RuntimeError(f"SideStream: {what} failed with CUDA driver error {res}")


class _PoolAllocator:
    """Warp allocator (``wp.set_device_allocator`` protocol) drawing from the side
    stream's pool on the side stream; frees go back on the same stream."""

    memory_kind = wp.MemoryKind.CUDA_MEMPOOL

    def __init__(self, pool: ctypes.c_void_p, stream: int):
        self.pool, self.stream = pool, ctypes.c_void_p(stream)
        self.cuda = _driver()

    def allocate(self, size_in_bytes: int) -> int:
        ptr = ctypes.c_uint64(0)
        _check(self.cuda.cuMemAllocFromPoolAsync(ctypes.byref(ptr), size_in_bytes, self.pool, self.stream),
               f"allocating {size_in_bytes} bytes")
        return int(ptr.value)

    def deallocate(self, ptr: int, size_in_bytes: int) -> None:
        # (no raise: called from array.__del__, where Warp swallows errors anyway)
        self.cuda.cuMemFreeAsync(ctypes.c_uint64(ptr), self.stream)


class SideStream:
    """A non-blocking stream of a CUDA device with its own memory pool (see the module
    docstring). One per device for the life of the process (``for_device``)."""

    def __init__(self, device: str):
        cuda = _driver()
        self.device = wp.get_device(device)
        with wp.ScopedDevice(self.device):
            handle = ctypes.c_void_p(0)
            _check(cuda.cuStreamCreate(ctypes.byref(handle), _CU_STREAM_NON_BLOCKING), "cuStreamCreate")
            props = _PoolProps(alloc_type=_CU_MEM_ALLOCATION_TYPE_PINNED, loc_type=_CU_MEM_LOCATION_TYPE_DEVICE,
                               loc_id=self.device.ordinal)
            self.pool = ctypes.c_void_p(0)
            _check(cuda.cuMemPoolCreate(ctypes.byref(self.pool), ctypes.byref(props)), "cuMemPoolCreate")
            # keep freed blocks for reuse (the camera re-allocates the same stacks each frame)
            keep = ctypes.c_uint64(2**64 - 1)
            _check(cuda.cuMemPoolSetAttribute(self.pool, _CU_MEMPOOL_ATTR_RELEASE_THRESHOLD, ctypes.byref(keep)),
                   "cuMemPoolSetAttribute")
        self.stream = wp.Stream(self.device, cuda_stream=handle.value)
        self.allocator = _PoolAllocator(self.pool, handle.value)

    @staticmethod
    def for_device(device: str) -> SideStream | None:
        """The device's side stream; None on the CPU, where Warp's memory pool is unsupported
        or off (its frees would then be cudaFree, which waits for every stream), where the
        driver library cannot be loaded, or with RAPID_SIDE_STREAM=0 (everything then runs
        on the default stream)."""
        if not str(device).startswith("cuda") or os.environ.get("RAPID_SIDE_STREAM", "1") == "0":
            return None
        if not (wp.is_mempool_supported(device) and wp.is_mempool_enabled(device)):
            return None
        key = str(wp.get_device(device))
        if key not in _cache:
            try:
                _driver()
            except OSError:
                return None
            _cache[key] = SideStream(key)
        return _cache[key]

    def scope(self):
        """Context: launches, copies and allocations of the block go to the side stream."""
        return _Scope(self)

    def wait(self) -> None:
        """Block the host until everything queued on the side stream is done."""
        wp.synchronize_stream(self.stream)

    def trim(self) -> None:
        """Wait, then hand the pool's unused memory back to the driver (after a fleet)."""
        self.wait()
        with self.device.context_guard:
            _check(_driver().cuMemPoolTrimTo(self.pool, ctypes.c_size_t(0)), "cuMemPoolTrimTo")


class _Scope:
    def __init__(self, side: SideStream):
        self.side = side

    def __enter__(self):
        dev = self.side.device
        self._prev = getattr(dev, "_custom_allocator", None)  # None: the built-in allocator
        self._stream = wp.ScopedStream(self.side.stream)
        self._stream.__enter__()
        wp.set_device_allocator(dev, self.side.allocator)
        return self.side

    def __exit__(self, *exc):
        wp.set_device_allocator(self.side.device, self._prev)
        self._stream.__exit__(*exc)
        return False


class InOrder:
    """SideStream's interface where work runs in order (the CPU): nothing to wait for."""

    def scope(self):
        return contextlib.nullcontext(self)

    def wait(self) -> None:
        pass

    def trim(self) -> None:
        pass
