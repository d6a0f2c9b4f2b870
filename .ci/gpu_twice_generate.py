"""The generate bench case run twice in one process, the device memory in use printed
after each: a fleet whose buffers outlive its run (the Newton import leak of 2026-12-21,
docs/sim.md) shows as growth, and on an 80 GB card the second 1024-drone run runs out.
Usage: python .ci/gpu_twice_generate.py cuda:0 sgm:640x480:1024:4"""
import subprocess
import sys
import time

import warp as wp

import rapid_app.bench.generate_cases  # noqa: F401
from rapid_app.bench import REGISTRY

wp.config.quiet = True
dev, size = sys.argv[1], sys.argv[2]


def used():
    out = subprocess.run(["nvidia-smi", "--query-gpu=memory.used,memory.total", "--format=csv,noheader"],
                         capture_output=True, text=True).stdout.strip()
    return out


for run in (1, 2):
    case = REGISTRY["generate"].prepare(size, dev)
    t = time.perf_counter()
    case.run()
    wp.synchronize_device(dev)
    print(f"run {run}: {time.perf_counter() - t:.2f} s; device memory used after it (with the run's case still "
          f"referenced): {used()}", flush=True)
    del case
print("both runs finished", flush=True)
