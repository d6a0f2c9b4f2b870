#!/usr/bin/env bash
# Second GPU call of 2026-12-17 (third session), ~300 s, results under $OUT: the local replan
# A/B after the compact-form L-BFGS, SGM chunk sizes now that a chunk may pass 2^31 cells,
# the camera's kernel split at 64 and 1024 drones, generate at 1024 drones, all CUDA tests.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 90 python3 .ci/gpu_local.py cuda:0 16 1024 4096 > "$OUT/local_ab.txt" 2>&1; cat "$OUT/local_ab.txt"
timeout 100 python3 .ci/gpu_sgm.py cuda:0 chunks > "$OUT/sgm_chunks.txt" 2>&1; cat "$OUT/sgm_chunks.txt"
timeout 90 python3 .ci/kernel_split.py cuda:0 camera sgm:640x480:64 camera sgm:640x480:1024 > "$OUT/camera_split.txt" 2>&1
grep -A12 "^camera" "$OUT/camera_split.txt"
WARMUP=0 BENCH_TIMEOUT=150 bash .ci/gpu_all.sh generate@sgm:640x480:1024:4@1 > "$OUT/generate_log.txt" 2>&1
python3 - "$OUT"/generate_cuda.json <<'PY'
import json, sys
for r in json.load(open(sys.argv[1]))["results"]:
    print(r["size"], "%.2f s" % r["median_s"], "%.2f drone-s/s" % r["throughput"],
          {k: round(v, 1) for k, v in (r.get("details") or {}).items()})
PY
left=$((${CALL_S:-560} - SECONDS)); echo "tests get ${left} s"
timeout "$left" python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda tests \
  > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -30
