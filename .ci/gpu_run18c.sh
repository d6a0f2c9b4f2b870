#!/usr/bin/env bash
# One GPU call (CALL_S, default 560 s) at the end of the eighteenth session: CUDA tests of
# the ESDF and the local maps (window passes now the default), the ESDF variants with the
# saturated-window skip, the local-fleet update split, then the end-to-end generate of
# 1024 VGA-SGM drones on 4 maps.
export PYTHONPATH=/root/site:$PWD
CALL_S=${CALL_S:-560}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 150 python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_esdf.py tests/test_kernels_localmap.py tests/test_fleet_maps.py > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -8
timeout 120 python3 .ci/gpu_esdf_fleet.py cuda:0 1024 2>&1 | tee "$OUT/esdf_ab.txt" | grep -v "qb=16\|qb_z=16"
timeout 60 python3 .ci/kernel_split.py cuda:0 local-fleet full:64x64:1024 > "$OUT/split_full.txt" 2>&1
echo "== full (defaults)"; head -8 "$OUT/split_full.txt"
left=$((CALL_S - SECONDS - 10)); echo "generate gets ${left} s"
if [ "$left" -gt 90 ]; then
  WARMUP=0 BENCH_TIMEOUT=$left bash .ci/gpu_all.sh generate@sgm:640x480:1024:4@1 > "$OUT/generate_log.txt" 2>&1
  tail -6 "$OUT/generate_log.txt"
fi
