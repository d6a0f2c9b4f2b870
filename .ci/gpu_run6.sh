#!/usr/bin/env bash
# Second GPU call of 2026-12-17 (third session), ~260 s (CALL_S), results under $OUT: the local
# replan A/B after the compact-form L-BFGS, generate at 1024 drones, the camera's kernel split
# at 1024 drones, SGM chunk sizes now that a chunk may pass 2^31 cells, the changed CUDA tests.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 60 python3 .ci/gpu_local.py cuda:0 1024 4096 > "$OUT/local_ab.txt" 2>&1; cat "$OUT/local_ab.txt"
WARMUP=0 BENCH_TIMEOUT=80 bash .ci/gpu_all.sh generate@sgm:640x480:1024:4@1 > "$OUT/generate_log.txt" 2>&1
python3 - "$OUT"/generate_cuda.json <<'PY'
import json, sys
for r in json.load(open(sys.argv[1]))["results"]:
    print(r["size"], "%.2f s" % r["median_s"], "%.2f drone-s/s" % r["throughput"],
          {k: round(v, 1) for k, v in (r.get("details") or {}).items()})
PY
timeout 45 python3 .ci/kernel_split.py cuda:0 camera sgm:640x480:1024 > "$OUT/camera_split.txt" 2>&1
head -16 "$OUT/camera_split.txt"
timeout 30 python3 .ci/kernel_split.py cuda:0 local-fleet wavefront:64x64:1024 > "$OUT/local_fleet.txt" 2>&1
head -4 "$OUT/local_fleet.txt"
timeout 40 python3 .ci/gpu_sgm.py cuda:0 chunks > "$OUT/sgm_chunks.txt" 2>&1; grep -v split "$OUT/sgm_chunks.txt"
left=$((${CALL_S:-260} - SECONDS)); echo "tests get ${left} s"
timeout "$left" python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_local_opt.py tests/test_planning_local.py tests/test_kernels_esdf.py tests/test_kernels_sgm.py \
  tests/test_kernels_occupancy.py tests/test_kernels_localmap.py \
  > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -20
