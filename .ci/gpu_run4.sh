#!/usr/bin/env bash
# The next GPU call (prepared 2026-12-17; no GPU could be had that day): times what is untimed (lean SGM path step,
# grouped path launches, split-lane paths; unchecked ESDF scans and the sweep first pass;
# generate at 256 drones). `.ci/gpu_all.sh tests` is the call after it.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 150 python3 .ci/gpu_sgm.py cuda:0 planar-otf > "$OUT/sgm_ab.txt" 2>&1; cat "$OUT/sgm_ab.txt"
timeout 60 python3 .ci/gpu_esdf.py cuda:0 > "$OUT/esdf_ab.txt" 2>&1; cat "$OUT/esdf_ab.txt"
BENCH_TIMEOUT=$((560 - SECONDS)) bash .ci/gpu_all.sh generate@sgm:640x480:256:4@1 > "$OUT/generate_log.txt" 2>&1
cat "$OUT/generate_log.txt"
python3 - "$OUT"/generate_cuda.json <<'PY'
import json, sys
for r in json.load(open(sys.argv[1]))["results"]:
    print(r["size"], "%.2f s" % r["median_s"], "%.2f drone-s/s" % r["throughput"],
          {k: round(v, 1) for k, v in (r.get("details") or {}).items()})
PY
