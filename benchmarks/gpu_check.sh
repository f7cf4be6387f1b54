#!/usr/bin/env bash
# The GPU check, as one short prepared command for a lent device machine (its image has torch, numpy
# and pytest, not the simulator): the CUDA-only tests, then make bench's update tables on the GPU.
#   bash benchmarks/gpu_check.sh [OUT_DIR]      (from the repository root; about 3-4 minutes)
# --noconftest: the shared fixtures pretrain in the simulator; these tests need none of them.
set -uo pipefail
out=${1:-build}
mkdir -p "$out"
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1 PAPERLIB_REQUIRE_CUDA=1  # the CUDA tests fail here, never skip
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$out/gpu.txt"
python3 -m pytest --noconftest -p no:cacheprovider -q -rs tests/test_agents.py tests/test_replay.py tests/test_batched.py \
    2>&1 | tee "$out/gpu_tests.log"
tests=${PIPESTATUS[0]}
python3 benchmarks/bench.py --no-loop --out "$out/bench_gpu.json" 2>&1 | tee "$out/bench_gpu.log"
bench=${PIPESTATUS[0]}
echo "tests exit $tests, bench exit $bench"
exit $(( tests || bench ))
