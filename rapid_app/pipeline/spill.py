"""Scratch files for the large per-step fields of a fleet's records.

A logging step of one drone holds ~105 kB of images (the K = 4 aligned 64 x 64 depth
frames, 64 kB, and the 100 x 100 BEV, 40 kB) against ~1 kB of everything else; 1024
drones flying 60 s episodes at 20 Hz would hold ~130 GB of them until the fleet lands.
:class:`StepSpill` writes each such row to a fixed slot of a scratch file as it is taken
(``os.pwrite``: a full disk raises ``OSError`` there, where a write through a memory map
would kill the process with SIGBUS) and hands each episode its rows back as a read-only
memory map, so the writer pages them in one episode at a time.
"""

from __future__ import annotations

import os
import tempfile
import weakref
from pathlib import Path

import numpy as np

# Fields moved to scratch files when a fleet's records would be large (schema names).
SPILL_FIELDS = ("depth_seq", "local_esdf_bev")


def default_spill_bytes() -> int:
    """Spill above a quarter of this machine's physical memory."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 4
    except (ValueError, OSError, AttributeError):
        return 4 << 30


def fleet_spill_bytes(fields: dict, n: int, rows: int) -> int:
    """Bytes the SPILL_FIELDS of ``fields`` (schema name -> Field) take for n drones x rows steps."""
    return n * rows * sum(int(np.prod(f.shape)) * np.dtype(f.dtype).itemsize
                          for name, f in fields.items() if name in SPILL_FIELDS)


class StepSpill:
    """Per-step rows of some fields for n drones x ``rows`` steps, one scratch file a field
    in ``root``; row k of drone i lies at slot i * rows + k (sparse files: only written
    slots take disk). ``close`` unlinks the files; maps handed out stay valid."""

    def __init__(self, root, n: int, rows: int, fields: dict):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.n, self.rows = int(n), int(rows)
        self.files = {}
        # Unlinked at close() or, after an exception, when the spill is collected.
        self._fin = weakref.finalize(self, _remove, self.files)
        try:
            for name, f in fields.items():
                fd, path = tempfile.mkstemp(prefix=name.replace("/", "_") + ".", suffix=".bin", dir=self.root)
                dt = np.dtype(f.dtype)
                self.files[name] = (fd, path, tuple(f.shape), dt, int(np.prod(f.shape)) * dt.itemsize)
        except BaseException:
            self.close()
            raise

    def __contains__(self, name) -> bool:
        return name in self.files

    def put(self, name: str, i: int, k: int, value):
        """Row k of drone i (cast to the field's dtype and shape)."""
        fd, path, shape, dt, rec = self.files[name]
        if not 0 <= i < self.n or not 0 <= k < self.rows:
            raise IndexError(f"StepSpill: row {k} of drone {i} outside {self.n} x {self.rows}")
        buf = memoryview(np.ascontiguousarray(np.broadcast_to(value, shape), dtype=dt)).cast("B")
        off = (i * self.rows + k) * rec
        while buf:  # regular files write whole or raise; loop for the odd short write
            done = os.pwrite(fd, buf, off)
            buf, off = buf[done:], off + done

    def get(self, name: str, i: int, count: int) -> np.ndarray:
        """Rows 0..count-1 of drone i, (count, *shape), a read-only memory map."""
        fd, path, shape, dt, rec = self.files[name]
        if count == 0:
            return np.zeros((0,) + shape, dt)
        return np.memmap(path, dtype=dt, mode="r", offset=i * self.rows * rec, shape=(count,) + shape)

    def close(self):
        self._fin()


def _remove(files: dict):
    for fd, path, *_ in files.values():
        try:
            os.close(fd)
        finally:
            try:
                os.unlink(path)
            except FileNotFoundError:
                pass
    files.clear()
