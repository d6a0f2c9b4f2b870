#!/usr/bin/env bash
# GPU call of 2026-12-17 (run 4): times what 2026-12-14 left untimed (lean SGM path step and
# transposes, unchecked ESDF scans and the sweep first pass, camera without the RGB round
# trip, generate at 256 drones), then every CUDA test in the time left.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 70 python3 .ci/gpu_sgm.py cuda:0 planar-otf > "$OUT/sgm_ab.txt" 2>&1; cat "$OUT/sgm_ab.txt"
timeout 60 python3 .ci/gpu_esdf.py cuda:0 > "$OUT/esdf_ab.txt" 2>&1; cat "$OUT/esdf_ab.txt"
timeout 50 python3 .ci/kernel_split.py cuda:0 camera sgm:640x480:64 > "$OUT/camera_split.txt" 2>&1
head -12 "$OUT/camera_split.txt"
BENCH_TIMEOUT=140 bash .ci/gpu_all.sh generate@sgm:640x480:256:4@1 > "$OUT/generate_log.txt" 2>&1
cat "$OUT/generate_log.txt"
python3 - "$OUT"/generate_cuda.json <<'PY'
import json, sys
for r in json.load(open(sys.argv[1]))["results"]:
    print(r["size"], "%.2f s" % r["median_s"], "%.2f drone-s/s" % r["throughput"],
          {k: round(v, 1) for k, v in (r.get("details") or {}).items()})
PY
left=$((575 - SECONDS)); echo "tests get ${left} s"
timeout "$left" python3 -m pytest -q -p no:cacheprovider -k cuda tests > "$OUT/pytest_cuda.txt" 2>&1
tail -n 8 "$OUT/pytest_cuda.txt"
