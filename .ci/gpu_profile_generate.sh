#!/usr/bin/env bash
# Host-side profile of the 1024-drone generate bench (cProfile; the stage timers
# synchronise, so GPU waits land in the stage that waits): top functions by own and
# cumulative time into $OUT.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout ${GEN_S:-400} python3 -m cProfile -o "$OUT/gen.prof" -m rapid_app.cli bench generate --size sgm:640x480:1024:4 \
  --repeats 1 --warmup 0 --device cuda:0 --format json > "$OUT/generate_cuda.json" 2> "$OUT/generate_err.txt"
tail -3 "$OUT/generate_err.txt"
python3 - "$OUT/gen.prof" > "$OUT/gen_prof.txt" <<'PY'
import pstats, sys
p = pstats.Stats(sys.argv[1])
p.sort_stats("tottime").print_stats(45)
p.sort_stats("cumulative").print_stats(60)
PY
head -75 "$OUT/gen_prof.txt" | tail -55
