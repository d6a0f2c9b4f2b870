"""A killed or failing ``rapid-app generate`` loses no finished episode and leaves no
corrupt shard: SIGKILL at several points then resume, and a write that fails as a full
disk fails. Their own file (apart from tests/test_generate.py) so that pytest-xdist runs
these two long tests beside the rest of the suite."""

import subprocess
import sys
from pathlib import Path

import numpy as np

from rapid_app.dataset import open_dataset


def _episodes(root):
    ds = open_dataset(root)
    return {r["episode_id"]: ds.load(r["episode_id"]) for r in ds.rows}


def _processes_with(mark: bytes) -> list:
    """PIDs whose environment holds ``mark`` (Linux /proc; [] elsewhere)."""
    found = []
    for env in Path("/proc").glob("[0-9]*/environ"):
        try:
            if mark in env.read_bytes().split(b"\0"):
                found.append(int(env.parent.name))
        except OSError:
            continue
    return found


def test_killed_generate_resumes_to_the_uninterrupted_dataset(tmp_path):
    """SIGKILL a run at several points, rerun until it finishes: the dataset equals an
    uninterrupted run's, episode for episode and array for array (the killed runs spill
    their records to scratch files, the reference keeps them in memory), and no planning
    worker outlives a kill."""
    import signal
    import time

    import os
    import uuid

    cfg = str(Path(__file__).parent / "data" / "tiny_generate_2maps.yaml")
    cmd = [sys.executable, "-m", "rapid_app.cli", "generate", "--config", cfg, "--device", "cpu", "--out"]
    # The reference plans in-process; the killed runs plan in 2 worker processes (the
    # dataset must not depend on generate.plan_workers).
    ref = tmp_path / "ref"
    r = subprocess.run(cmd + [str(ref), "--set", "generate.plan_workers=0"], capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    out = tmp_path / "killed"
    kills = 0
    mark = f"RAPID_TEST_RUN={uuid.uuid4().hex}".encode()
    env = dict(os.environ, RAPID_TEST_RUN=mark.split(b"=")[1].decode())
    # The killed runs also spill every fleet's image fields to scratch files (spill_gb=0):
    # a kill leaves them behind, the next run clears them, and the dataset equals the
    # in-memory reference's.
    for delay in (5.0, 12.0, 19.0):
        p = subprocess.Popen(cmd + [str(out), "--set", "generate.plan_workers=2", "--set", "generate.spill_gb=0"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        time.sleep(delay)
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
            kills += 1
        p.wait()
        time.sleep(1.0)
        assert not _processes_with(mark), "a planning worker outlived its killed generate"
    r = subprocess.run(cmd + [str(out), "--set", "generate.spill_gb=0"], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    assert kills >= 2
    assert not (out / "scratch").exists()  # removed at the end of the finished run
    a, b = _episodes(ref), _episodes(out)
    assert sorted(a) == sorted(b) and len(a) >= 1
    for ep_id in a:
        assert a[ep_id].meta == b[ep_id].meta
        for k, v in a[ep_id].steps.items():
            np.testing.assert_array_equal(v, b[ep_id].steps[k], err_msg=k)
    assert not list(out.rglob("*.tmp"))


def test_full_disk_is_a_clear_error_and_finished_shards_stay(tmp_path):
    """A write that fails (here: the file-size limit, as a full disk fails) exits 2 with a
    message; the shards already finished are untouched and the next run completes."""
    import resource
    import signal

    cfg = str(Path(__file__).parent / "data" / "tiny_generate_2maps.yaml")
    out = tmp_path / "ds"
    # Seed 2: both maps' episodes pass QC, so the run after the first has one to write (at
    # seed 0 the office episode ends in an emergency stop after 2.8 s and is rejected).
    cmd = [sys.executable, "-m", "rapid_app.cli", "generate", "--config", cfg, "--device", "cpu", "--out", str(out),
           "--seed", "2"]
    r = subprocess.run(cmd + ["--max-episodes", "1"], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    shards = {p: p.read_bytes() for p in (out / "shards").rglob("*.h5")}
    assert len(shards) == 1

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # fail the write (EFBIG) instead of killing
        resource.setrlimit(resource.RLIMIT_FSIZE, (1 << 20, 1 << 20))

    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900, preexec_fn=limit)
    assert r.returncode == 2 and "cannot write the dataset" in r.stderr, (r.returncode, r.stderr[-2000:])
    assert {p: p.read_bytes() for p in shards} == shards
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    assert len(open_dataset(out)) == 2 and not list(out.rglob("*.tmp"))
