#!/usr/bin/env bash
# GPU run behind docs/benchmarks.md (device machine, wheels installed in /root/site).
# Usage: .ci/gpu_all.sh tests|profile|sgm-ab|NAME[@SIZE,SIZE[@REPEATS]] ...   results under $OUT
# (NAME a bench name or group: mapping, sensors, camera, generate, ...).
set -u
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt" || true
cat "$OUT/gpu.txt"
for part in "$@"; do
  case "$part" in
    tests)
      timeout 420 python3 -m pytest -q -p no:cacheprovider -k cuda tests > "$OUT/pytest_cuda.txt" 2>&1
      tail -5 "$OUT/pytest_cuda.txt" ;;
    profile)
      timeout 200 python3 .ci/gpu_profile.py cuda:0 wavefront:64x64:1024 full:64x64:1024 > "$OUT/profile.txt" 2>&1
      cat "$OUT/profile.txt" ;;
    sgm-ab)
      timeout 200 python3 .ci/gpu_sgm.py cuda:0 > "$OUT/sgm_ab.txt" 2>&1
      cat "$OUT/sgm_ab.txt" ;;
    *)
      # NAME or NAME@SIZE,SIZE,...@REPEATS (sizes and repeats optional)
      IFS=@ read -r name sizes reps <<< "$part"
      args=(--repeats "${reps:-5}" --warmup "${WARMUP:-1}")
      [ -n "$sizes" ] && for sz in ${sizes//,/ }; do args+=(--size "$sz"); done
      timeout "${BENCH_TIMEOUT:-400}" python3 -m rapid_app.cli bench "$name" "${args[@]}" --device "${DEV:-cuda:0}" \
        --format json > "$OUT/${name}_cuda.json" 2> "$OUT/${name}_err.txt"
      tail -3 "$OUT/${name}_err.txt"
      python3 - "$OUT/${name}_cuda.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
for r in d["results"]:
    m = r.get("median_s")
    print(r["benchmark"], r["size"], "skipped" if m is None else "%.3f ms" % (m * 1e3),
          r.get("throughput", ""), ("peer %.2f ms ratio %.2fx" % (r["peer_median_s"] * 1e3, r["ratio"]))
          if r.get("ratio") else "")
PY
      ;;
  esac
done
