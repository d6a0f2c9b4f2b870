#!/usr/bin/env bash
# Twenty-first session, GPU part A: the camera's side stream on/off on the 1024-drone
# generate bench (wall time, episodes equal?), a host profile of the pipelined run, and
# SGM census vs ad_census (never timed on a GPU).
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 300 python3 .ci/gpu_pipeline_ab.py cuda:0 sgm:640x480:1024:4 2 > "$OUT/pipeline_ab.txt" 2>&1
grep -v Warn "$OUT/pipeline_ab.txt" | tail -8
timeout 130 python3 .ci/gpu_profile_generate.py cuda:0 sgm:640x480:1024:4 > "$OUT/profile.txt" 2>&1
head -c 1500 "$OUT/profile.txt" | grep -v Warn
timeout 100 python3 .ci/gpu_sgm_ad.py cuda:0 64 > "$OUT/sgm_ad.txt" 2>&1; grep -v Warn "$OUT/sgm_ad.txt"
