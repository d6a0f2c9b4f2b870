"""Scratch files for the large per-step fields of a fleet's records.

A logging step of one drone holds ~105 kB of images (the K = 4 aligned 64 x 64 depth
frames, 64 kB, and the 100 x 100 BEV, 40 kB) against ~1 kB of everything else; 1024
drones flying 60 s episodes at 20 Hz would hold ~130 GB of them until the fleet lands.
:class:`StepSpill` writes each such row to a fixed slot of a scratch file as it is taken
(``os.pwrite``: a full disk raises ``OSError`` there, where a write through a memory map
would kill the process with SIGBUS) and hands each episode its rows back as a read-only
memory map, so the writer pages them in one episode at a time. The files are unlinked as
soon as they are created and live on through their descriptors and maps: a killed run
leaves nothing on disk, and the space goes back when the last episode's map does.
"""

from __future__ import annotations

import mmap
import os
import tempfile
import weakref
from pathlib import Path

import numpy as np

# Fields moved to scratch files when a fleet's records would be large (schema names).
SPILL_FIELDS = ("depth_seq", "local_esdf_bev", "rgb")


def default_spill_bytes() -> int:
    """Spill above a quarter of this machine's memory (the cgroup's limit if lower)."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        total = 16 << 30
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            limit = Path(path).read_text().strip()
        except OSError:
            continue
        if limit.isdigit():
            total = min(total, int(limit))
    return total // 4


def fleet_spill_bytes(fields: dict, n: int, rows: int) -> int:
    """Bytes the SPILL_FIELDS of ``fields`` (schema name -> Field) take for n drones x rows steps."""
    return n * rows * sum(int(np.prod(f.shape)) * np.dtype(f.dtype).itemsize
                          for name, f in fields.items() if name in SPILL_FIELDS)


class StepSpill:
    """Per-step rows of some fields for n drones x ``rows`` steps, one scratch file a field
    in ``root`` (unlinked at once); row k of drone i lies at slot i * rows + k (sparse
    files: only written slots take disk). ``close`` closes the descriptors; maps handed
    out stay valid."""

    def __init__(self, root, n: int, rows: int, fields: dict):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.n, self.rows = int(n), int(rows)
        self.files = {}
        # Descriptors closed at close() or, after an exception, when the spill is collected.
        self._fin = weakref.finalize(self, _close, self.files)
        for name, f in fields.items():
            fd, path = tempfile.mkstemp(prefix=name.replace("/", "_") + ".", suffix=".bin", dir=self.root)
            os.unlink(path)
            dt = np.dtype(f.dtype)
            self.files[name] = (fd, tuple(f.shape), dt, int(np.prod(f.shape)) * dt.itemsize)

    def __contains__(self, name) -> bool:
        return name in self.files

    def put(self, name: str, i: int, k: int, value):
        """Row k of drone i (the field's shape; cast to its dtype)."""
        fd, shape, dt, rec = self.files[name]
        if not 0 <= i < self.n or not 0 <= k < self.rows:
            raise IndexError(f"StepSpill: row {k} of drone {i} outside {self.n} x {self.rows}")
        a = np.asarray(value)
        if a.shape != shape:
            raise ValueError(f"StepSpill: {name} row of shape {a.shape}, the field is {shape}")
        buf = memoryview(np.ascontiguousarray(a, dtype=dt)).cast("B")
        off = (i * self.rows + k) * rec
        while buf:  # regular files write whole or raise; loop for the odd short write
            done = os.pwrite(fd, buf, off)
            if done <= 0:
                raise OSError(f"StepSpill: {name}: pwrite wrote nothing at offset {off}")
            buf, off = buf[done:], off + done

    def get(self, name: str, i: int, count: int) -> np.ndarray:
        """Rows 0..count-1 of drone i, (count, *shape), a read-only memory map."""
        fd, shape, dt, rec = self.files[name]
        if count == 0:
            return np.zeros((0,) + shape, dt)
        start = i * self.rows * rec
        base = start - start % mmap.ALLOCATIONGRANULARITY
        mm = mmap.mmap(fd, start - base + count * rec, access=mmap.ACCESS_READ, offset=base)
        return np.frombuffer(mm, dtype=dt, count=count * int(np.prod(shape)), offset=start - base).reshape(
            (count,) + shape)

    def close(self):
        self._fin()


def _close(files: dict):
    for fd, *_ in files.values():
        os.close(fd)
    files.clear()
