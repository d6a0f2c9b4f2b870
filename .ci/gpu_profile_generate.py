"""Host-side profile of one warm run of the generate bench (the first run compiles and
loads every kernel module; only the second is profiled). Prints the stage split and the
top functions by cumulative and own time.
Usage: python .ci/gpu_profile_generate.py cuda:0 sgm:640x480:1024:4"""
import cProfile
import pstats
import sys
import time

import warp as wp

import rapid_app.bench.generate_cases  # noqa: F401
from rapid_app.bench import REGISTRY

wp.config.quiet = True
dev, size = sys.argv[1], sys.argv[2]
case = REGISTRY["generate"].prepare(size, dev)
case.run()
wp.synchronize_device(dev)
prof = cProfile.Profile()
t = time.perf_counter()
prof.enable()
case.run()
wp.synchronize_device(dev)
prof.disable()
print(f"warm run {time.perf_counter() - t:.2f} s (profiled); details {case.details() if case.details else ''}", flush=True)
st = pstats.Stats(prof)
st.sort_stats("cumulative").print_stats(45)
st.sort_stats("tottime").print_stats(30)
