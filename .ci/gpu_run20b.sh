#!/usr/bin/env bash
# One GPU call (twentieth session): the 1024-drone generate bench before (abold/, the tree
# of ff30883: run from inside it) and after, then on an 80 GB card two runs in one process
# (the Newton leak check, .ci/gpu_twice_generate.py).
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 170 python3 -m rapid_app.cli bench generate --size sgm:640x480:1024:4 --device cuda:0 --repeats 2 --warmup 1 \
  > "$OUT/generate_new.txt" 2>&1; echo "== generate new"; tail -n 3 "$OUT/generate_new.txt"
(cd abold && PYTHONPATH=/root/site:$PWD timeout 150 python3 -m rapid_app.cli bench generate --size sgm:640x480:1024:4 \
  --device cuda:0 --repeats 2 --warmup 1 > "$OUT/generate_old.txt" 2>&1); echo "== generate old"; tail -n 3 "$OUT/generate_old.txt"
if grep -q H100 "$OUT/gpu.txt"; then
  timeout 200 python3 .ci/gpu_twice_generate.py cuda:0 sgm:640x480:1024:4 > "$OUT/twice.txt" 2>&1; tail -n 8 "$OUT/twice.txt"
fi
