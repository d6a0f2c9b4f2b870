#!/usr/bin/env bash
# One GPU call: the 1024-drone generate bench twice in one process (the second run would
# run out of memory if the first fleet's buffers were still held), the warm run profiled.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
(while sleep 20; do nvidia-smi --query-gpu=memory.used --format=csv,noheader >> "$OUT/mem.txt"; done) &
timeout ${GEN_S:-540} python3 .ci/gpu_profile_generate.py cuda:0 sgm:640x480:1024:4 > "$OUT/profile.txt" 2>&1
echo "rc $?"; kill %1
grep -E "warm run|Error|error" "$OUT/profile.txt" | head -5; cat "$OUT/mem.txt" | tr '\n' ' '; echo
grep -A40 "Ordered by: cumulative" "$OUT/profile.txt" | head -45
