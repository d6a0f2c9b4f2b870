#!/usr/bin/env bash
# First GPU call of 2026-12-17 (third session): the untimed SGM and ESDF variants, then every
# CUDA-parametrised test on 8 workers with the time left (CALL_S, default 560 s).
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
git log -1 --format=%h > "$OUT/commit.txt" 2>/dev/null
timeout 150 python3 .ci/gpu_sgm.py cuda:0 planar-otf > "$OUT/sgm_ab.txt" 2>&1; cat "$OUT/sgm_ab.txt"
timeout 60 python3 .ci/gpu_esdf.py cuda:0 > "$OUT/esdf_ab.txt" 2>&1; cat "$OUT/esdf_ab.txt"
left=$((${CALL_S:-560} - SECONDS)); echo "tests get ${left} s"
timeout "$left" python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda tests \
  > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -40
