#!/usr/bin/env bash
# One GPU call of about 450 s (wheels installed in /root/site): the SGM layouts, generate
# at 1024 and 64 drones, the camera's kernel split, the CUDA tests of this change.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"
timeout 130 python3 .ci/gpu_sgm.py cuda:0 > "$OUT/sgm_ab.txt" 2>&1; cat "$OUT/sgm_ab.txt"
BENCH_TIMEOUT=170 bash .ci/gpu_all.sh generate@sgm:640x480:1024:4@1 > /dev/null 2>&1
mv "$OUT/generate_cuda.json" "$OUT/generate1024_cuda.json" 2>/dev/null; tail -2 "$OUT/generate_err.txt"
timeout 60 python3 .ci/kernel_split.py cuda:0 camera sgm:640x480:64 esdf 250x250x50 > "$OUT/camera_split.txt" 2>&1
head -14 "$OUT/camera_split.txt"; grep -A5 "^esdf" "$OUT/camera_split.txt"
BENCH_TIMEOUT=60 bash .ci/gpu_all.sh generate@sgm:640x480:64@1 > /dev/null 2>&1
mv "$OUT/generate_cuda.json" "$OUT/generate64_cuda.json" 2>/dev/null
python3 - "$OUT"/generate*_cuda.json <<'PY'
import json, sys
for f in sys.argv[1:]:
    try:
        rows = json.load(open(f))["results"]
    except Exception as e:
        print(f, "unreadable", e); continue
    for r in rows:
        print(r["size"], "%.2f s" % r["median_s"], "%.2f drone-s/s" % r["throughput"],
              {k: round(v, 1) for k, v in (r.get("details") or {}).items()})
PY
timeout 90 python3 -m pytest -q -p no:cacheprovider -k cuda tests/test_kernels_depth.py tests/test_planning_actions.py \
  tests/test_kernels_sgm.py tests/test_cli.py > "$OUT/pytest_cuda.txt" 2>&1; tail -6 "$OUT/pytest_cuda.txt"
