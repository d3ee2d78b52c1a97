#!/usr/bin/env bash
# One device call, in the order of what it must bring back: gpu_targets.py's parts (PARTS; session
# 17's default sources,hdao,pcf: hdao_sources' row-loop A/B with the targets and PCF; session 23's
# quads,hdao,pcf: the quad-minima test's A/B) within TARGETS_S, then the GPU tests (WORKERS
# processes, SIGINT at TESTS_S) with their results listed. Carry `.whl`.
set -u
. "$(dirname "$0")/gpu_env.sh"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
python3 -c "import torch, triton; print('torch', torch.__version__, 'triton', triton.__version__)" | tee -a "$OUT/gpu.txt"
date -u | tee -a "$OUT/gpu.txt"
timeout ${TARGETS_S:-200} python3 scripts/gpu_targets.py --parts ${PARTS:-sources,hdao,pcf} --json "$OUT/targets.json" \
  > "$OUT/targets.txt" 2>&1
grep -v "^{\"device" "$OUT/targets.txt" | cut -c1-400 | tail -60
timeout -s INT ${TESTS_S:-200} python3 -m pytest -v -n ${WORKERS:-12} -m gpu tests/test_gpu.py -p no:cacheprovider \
  --durations=0 > "$OUT/gpu_tests.txt" 2>&1
gpu_test_results "$OUT/gpu_tests.txt"
