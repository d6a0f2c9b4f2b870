#!/usr/bin/env bash
# Twenty-first session, GPU part A (run from a snapshot of HEAD, abold/ beside it holding
# 41d8fd5): the side stream's CUDA tests; the camera's side stream on/off on the
# 1024-drone generate bench (wall time, episodes equal?); the camera stage's kernel split
# new and old; SGM census vs ad_census (never timed on a GPU).
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 50 python3 -m pytest -q -p no:cacheprovider -rfE tests/test_sidestream.py > "$OUT/pytest_side.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_side.txt" | tail -4
timeout 230 python3 .ci/gpu_pipeline_ab.py cuda:0 sgm:640x480:1024:4 ${REPS:-1} > "$OUT/pipeline_ab.txt" 2>&1
grep -v Warn "$OUT/pipeline_ab.txt" | tail -8
timeout 70 python3 .ci/kernel_split.py cuda:0 camera sgm:640x480:256 > "$OUT/split_new.txt" 2>&1; grep -v Warn "$OUT/split_new.txt" | head -24
if [ -d ../abold ]; then
  (cd ../abold && PYTHONPATH=/root/site:$PWD timeout ${OLD_S:-70} python3 ../anew/.ci/kernel_split.py cuda:0 camera sgm:640x480:256 \
    > "$OUT/split_old.txt" 2>&1); grep -v Warn "$OUT/split_old.txt" | head -24
fi
timeout 80 python3 .ci/gpu_sgm_ad.py cuda:0 64 > "$OUT/sgm_ad.txt" 2>&1; grep -v Warn "$OUT/sgm_ad.txt"
