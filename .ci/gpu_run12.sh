#!/usr/bin/env bash
# One GPU call (CALL_S, default 400 s): .ci/gpu_run11.sh (the ring-buffer local maps of 1024
# drones, SGM at 64 VGA pairs against the kernels before the packed step in abold/, the CUDA
# tests of the changed kernels, the local maps before the ring buffers in abmap/), then the
# end-to-end generate of 1024 VGA-SGM drones on 4 maps (one repeat, as run 5) in what is left.
export PYTHONPATH=/root/site:$PWD
CALL_S=${CALL_S:-400}
CALL_S=$((CALL_S - 130)) bash .ci/gpu_run11.sh
left=$((CALL_S - SECONDS - 10)); echo "generate gets ${left} s"
if [ "$left" -gt 60 ]; then
  WARMUP=0 BENCH_TIMEOUT=$left bash .ci/gpu_all.sh generate@sgm:640x480:1024:4@1 > "$OUT/generate_log.txt" 2>&1
  cat "$OUT/generate_log.txt"
  python3 - "$OUT"/generate_cuda.json <<'PY'
import json, sys
for r in json.load(open(sys.argv[1]))["results"]:
    print(r["size"], "%.2f s" % r["median_s"], "%.2f drone-s/s" % r["throughput"],
          {k: round(v, 1) for k, v in (r.get("details") or {}).items()})
PY
fi
