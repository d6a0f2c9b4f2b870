#!/usr/bin/env bash
# One GPU call: the 1024-drone generate bench before (abold/: the tree of e8cdddc) and
# after (the batched step record, the mapping changes), then the new one's kernel split.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
for side in new old; do
  pp=/root/site:$PWD; [ "$side" = old ] && pp=/root/site:$PWD/abold:$PWD
  PYTHONPATH=$pp timeout 200 python3 -m rapid_app.cli bench generate --size sgm:640x480:1024:4 --device cuda:0 \
    --repeats 2 --warmup 1 > "$OUT/generate_$side.txt" 2>&1; echo "== generate $side"; tail -n 3 "$OUT/generate_$side.txt"
done
timeout 170 python3 .ci/kernel_split.py cuda:0 generate sgm:640x480:1024:4 > "$OUT/gen_split.txt" 2>&1; head -30 "$OUT/gen_split.txt"
