#!/usr/bin/env bash
# The next GPU call (not yet run: the device budget of 2026-12-14 ran out): the lean SGM
# path step and transposes, the CUDA tests of the tie and depth fixes, the camera without
# the RGB round trip, and generate at 1024 drones.
export PYTHONPATH=/root/site:$PWD
timeout 60 python3 .ci/gpu_sgm.py cuda:0 planar-otf > "$OUT/sgm_ab.txt" 2>&1; cat "$OUT/sgm_ab.txt"
timeout 60 python3 .ci/gpu_esdf.py cuda:0 > "$OUT/esdf_ab.txt" 2>&1; cat "$OUT/esdf_ab.txt"
timeout 60 python3 -m pytest -q -p no:cacheprovider -k cuda tests/test_planning_actions.py tests/test_kernels_depth.py \
  > "$OUT/pytest_cuda.txt" 2>&1; tail -3 "$OUT/pytest_cuda.txt"
timeout 50 python3 .ci/kernel_split.py cuda:0 camera sgm:640x480:64 > "$OUT/camera_split.txt" 2>&1
head -8 "$OUT/camera_split.txt"
BENCH_TIMEOUT=175 bash .ci/gpu_all.sh generate@sgm:640x480:1024:4@1 > /dev/null 2>&1
python3 - "$OUT"/generate_cuda.json <<'PY'
import json, sys
for r in json.load(open(sys.argv[1]))["results"]:
    print(r["size"], "%.2f s" % r["median_s"], "%.2f drone-s/s" % r["throughput"],
          {k: round(v, 1) for k, v in (r.get("details") or {}).items()})
PY
