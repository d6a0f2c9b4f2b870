#!/usr/bin/env bash
set -u
export PYTHONPATH=/root/site:$PWD
timeout 120 python3 -m pytest -q -p no:cacheprovider tests/test_kernels_esdf.py tests/test_kernels_localmap.py -k cuda 2>&1 | tail -2
for spec in "esdf" "esdf-incremental --size 250x250x50" "local-esdf --size full:16x100x100x30 --size full:1024x100x100x30" "local-fleet"; do
  timeout 200 python3 -m rapid_app.cli bench $spec --repeats 5 --device cuda:0 --no-peer 2>/dev/null | tail -n +4
done
