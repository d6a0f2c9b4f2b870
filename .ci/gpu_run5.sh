#!/usr/bin/env bash
# GPU calls of 2026-12-17 (third session), results under $OUT:
#   .ci/gpu_run5.sh bench   the local replan A/B (L-BFGS a thread vs a block a drone), the SGM
#                           and ESDF variants untimed since 12-14 (~330 s)
#   .ci/gpu_run5.sh tests   every CUDA-parametrised test on 8 workers (CALL_S, default 560 s)
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
case "${1:-bench}" in
  bench)
    timeout 120 python3 .ci/gpu_local.py cuda:0 16 1024 4096 > "$OUT/local_ab.txt" 2>&1; cat "$OUT/local_ab.txt"
    timeout 150 python3 .ci/gpu_sgm.py cuda:0 planar-otf > "$OUT/sgm_ab.txt" 2>&1; cat "$OUT/sgm_ab.txt"
    timeout 60 python3 .ci/gpu_esdf.py cuda:0 > "$OUT/esdf_ab.txt" 2>&1; cat "$OUT/esdf_ab.txt"
    for rows in 0 1; do  # local maps' per-voxel kernels: a thread a voxel (CUDA default) vs a z row
      RAPID_LOCALMAP_ROWS=$rows timeout 60 python3 .ci/kernel_split.py cuda:0 local-fleet wavefront:64x64:1024 \
        > "$OUT/local_fleet_rows$rows.txt" 2>&1; head -14 "$OUT/local_fleet_rows$rows.txt"
    done
    # generate at 64 drones, 1 s of flight (4.45 drone-s/s on 12-14, before the RGB stayed on the device)
    BENCH_TIMEOUT=$((${CALL_S:-560} - SECONDS - 10)) bash .ci/gpu_all.sh generate@sgm:640x480:64@1 \
      > "$OUT/generate_log.txt" 2>&1; cat "$OUT/generate_log.txt"
    python3 - "$OUT"/generate_cuda.json <<'PY'
import json, sys
for r in json.load(open(sys.argv[1]))["results"]:
    print(r["size"], "%.2f s" % r["median_s"], "%.2f drone-s/s" % r["throughput"],
          {k: round(v, 1) for k, v in (r.get("details") or {}).items()})
PY
    ;;
  tests)
    left=$((${CALL_S:-560} - SECONDS)); echo "tests get ${left} s"
    timeout "$left" python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda tests \
      > "$OUT/pytest_cuda.txt" 2>&1
    grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -40 ;;
esac
