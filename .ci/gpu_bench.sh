#!/usr/bin/env bash
# GPU benchmark run used for docs/benchmarks.md (run on the device machine after the
# wheels are installed): JSON results under $OUT.
set -u
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total --format=csv > "$OUT/gpu.txt"
python3 -m rapid_app.cli bench mapping --repeats 5 --device cuda:0 --format json > "$OUT/mapping_cuda.json" 2> "$OUT/mapping_err.txt"
python3 -m rapid_app.cli bench voxelize scenes --repeats 5 --device cuda:0 --format json > "$OUT/scenes_cuda.json" 2> "$OUT/scenes_err.txt"
timeout 300 python3 -m pytest -q -p no:cacheprovider tests/test_kernels_esdf.py tests/test_kernels_query.py \
  tests/test_kernels_occupancy.py tests/test_kernels_localmap.py -k cuda > "$OUT/pytest_cuda.txt" 2>&1
tail -3 "$OUT/pytest_cuda.txt"; tail -3 "$OUT/mapping_err.txt"
