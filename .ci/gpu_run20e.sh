#!/usr/bin/env bash
# One GPU call (twentieth session, second machine): generate after and before (abold/),
# then the CUDA tests of the changed kernels.
export PYTHONPATH=/root/site:$PWD
timeout 150 python3 -m rapid_app.cli bench generate --size sgm:640x480:1024:4 --device cuda:0 --repeats 2 --warmup 1 \
  > "$OUT/generate_new.txt" 2>&1; echo "== generate new"; tail -n 2 "$OUT/generate_new.txt"
(cd abold && PYTHONPATH=/root/site:$PWD timeout 130 python3 -m rapid_app.cli bench generate --size sgm:640x480:1024:4 \
  --device cuda:0 --repeats 2 --warmup 1 > "$OUT/generate_old.txt" 2>&1); echo "== generate old"; tail -n 2 "$OUT/generate_old.txt"
timeout 240 python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_esdf.py tests/test_kernels_occupancy.py tests/test_kernels_localmap.py tests/test_fleet_maps.py \
  tests/test_kernels_sgm.py tests/test_sensors_camera.py > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -8
