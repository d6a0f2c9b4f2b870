"""Scratch files for the image fields of a flying fleet's records (pipeline/spill.py)."""

import subprocess
import sys

import numpy as np
import pytest

from rapid_app.dataset.schema import Field
from rapid_app.pipeline.spill import StepSpill, fleet_spill_bytes


def test_rows_come_back_in_place_and_outlive_the_files(tmp_path):
    fields = {"depth_seq": Field("depth_seq", (2, 3, 3), "float32", ""), "bev": Field("bev", (4,), "float32", "")}
    sp = StepSpill(tmp_path, n=3, rows=5, fields=fields)
    assert not list(tmp_path.iterdir())  # unlinked at once: a kill leaves nothing behind
    rng = np.random.default_rng(0)
    want = {name: rng.normal(size=(3, 5) + f.shape).astype(np.float32) for name, f in fields.items()}
    for k in (0, 1, 2):  # drone 1 first, out of order: slots are fixed
        for i in (1, 0, 2):
            for name in fields:
                sp.put(name, i, k, want[name][i, k].astype(np.float64))  # cast on the way in
    got = {name: [sp.get(name, i, 3) for i in range(3)] for name in fields}
    with pytest.raises(IndexError):
        sp.put("bev", 3, 0, np.zeros(4))
    with pytest.raises(IndexError):
        sp.put("bev", 0, 5, np.zeros(4))
    with pytest.raises(ValueError, match="shape"):
        sp.put("bev", 0, 0, np.zeros(5))
    sp.close()
    for name in fields:  # the maps outlive the closed descriptors
        for i in range(3):
            assert got[name][i].dtype == np.float32 and not got[name][i].flags.writeable
            np.testing.assert_array_equal(got[name][i], want[name][i, :3])
    assert fleet_spill_bytes(fields, 3, 5) == 3 * 5 * 18 * 4  # "bev" is not a spilled schema field


def test_a_write_that_cannot_land_raises_instead_of_killing(tmp_path):
    """A full disk (here the file-size limit) raises OSError from put, where a write through
    a memory map would kill the process; nothing is left in the folder."""
    code = f"""
import resource, signal, numpy as np, pathlib
from rapid_app.dataset.schema import Field
from rapid_app.pipeline.spill import StepSpill
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (1 << 20, 1 << 20))
root = pathlib.Path({str(tmp_path)!r})
sp = StepSpill(root, n=64, rows=100, fields={{"depth_seq": Field("depth_seq", (4, 64, 64), "float32", "")}})
sp.put("depth_seq", 0, 0, np.ones((4, 64, 64)))
try:
    sp.put("depth_seq", 10, 0, np.ones((4, 64, 64)))
except OSError as e:
    print("raised", e.errno)
del sp
print("left", len(list(root.iterdir())))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "raised" in r.stdout and "left 0" in r.stdout, r.stdout
