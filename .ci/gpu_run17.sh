#!/usr/bin/env bash
# One GPU call (CALL_S, default 560 s) after the seventeenth session: the CUDA tests of every
# kernel changed since run 5 (IR dots, masked positive_share, the census SGM, the noise model
# on the output grid, IMU log, wavefront, local maps), then SGM per VGA pair and the camera
# stage at 1024 drones, then the end-to-end generate of 1024 VGA-SGM drones on 4 maps.
export PYTHONPATH=/root/site:$PWD
CALL_S=${CALL_S:-560}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 230 python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_stereo.py tests/test_sensors_camera.py tests/test_kernels_sgm.py tests/test_kernels_depth.py \
  tests/test_kernels_imu.py tests/test_kernels_wavefront.py tests/test_kernels_localmap.py \
  tests/test_kernels_occupancy.py tests/test_kernels_query.py tests/test_kernels_local_opt.py \
  tests/test_planning_local.py > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -25
left=$((CALL_S - SECONDS)); echo "benches get ${left} s"
[ "$left" -gt 120 ] && WARMUP=1 BENCH_TIMEOUT=110 bash .ci/gpu_all.sh sgm@640x480:64@3 camera@sgm:640x480:1024@3 2>&1 | grep -v "^name\|NVIDIA"
left=$((CALL_S - SECONDS - 10)); echo "generate gets ${left} s"
if [ "$left" -gt 90 ]; then
  WARMUP=0 BENCH_TIMEOUT=$left bash .ci/gpu_all.sh generate@sgm:640x480:1024:4@1 > "$OUT/generate_log.txt" 2>&1
  tail -5 "$OUT/generate_log.txt"
fi
