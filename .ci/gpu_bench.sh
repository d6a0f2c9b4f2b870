#!/usr/bin/env bash
# GPU run behind docs/benchmarks.md (on the device machine, after the wheels are
# installed into /root/site): CUDA tests of the mapping kernels, then the benchmarks,
# JSON under $OUT.
set -u
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total --format=csv > "$OUT/gpu.txt"
timeout 200 python3 -m pytest -q -p no:cacheprovider tests/test_kernels_esdf.py tests/test_kernels_query.py \
  tests/test_kernels_occupancy.py tests/test_kernels_localmap.py tests/test_kernels_wavefront.py -k cuda > "$OUT/pytest_cuda.txt" 2>&1
tail -2 "$OUT/pytest_cuda.txt"
timeout 300 python3 -m rapid_app.cli bench mapping --repeats 5 --device cuda:0 --format json \
  > "$OUT/mapping_cuda.json" 2> "$OUT/mapping_err.txt"
tail -3 "$OUT/mapping_err.txt"
timeout 200 python3 .ci/gpu_profile.py cuda:0 wavefront:64x64:1024 full:64x64:1024 > "$OUT/profile.txt" 2>&1
cat "$OUT/profile.txt"
python3 - "$OUT/mapping_cuda.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
for r in d["results"]:
    print(r["benchmark"], r["size"], "%.3f ms" % (r["median_s"] * 1e3), "iqr %.3f" % (r["iqr_s"] * 1e3),
          ("peer %.1f ms ratio %.0fx" % (r["peer_median_s"] * 1e3, r["ratio"])) if "ratio" in r else "")
PY
