#!/usr/bin/env bash
set -u
export PYTHONPATH=/root/site:$PWD
timeout 100 python3 -m pytest -q -p no:cacheprovider tests/test_kernels_esdf.py tests/test_kernels_localmap.py tests/test_kernels_occupancy.py -k cuda 2>&1 | tail -1
for spec in "esdf" "local-esdf --size full:1024x100x100x30" "local-fleet --size 64x64:1024"; do
  timeout 120 python3 -m rapid_app.cli bench $spec --repeats 5 --device cuda:0 --no-peer 2>/dev/null | tail -n +4
done
nvidia-smi --query-gpu=name --format=csv,noheader
