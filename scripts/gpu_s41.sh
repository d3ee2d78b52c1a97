#!/usr/bin/env bash
# Session 41's device calls (carry `.whl`). PART=layouts: pcf_fused with PCF_TILES (v24: two or
# three tiles a program, the next tile's receivers loaded before the current one is filtered) and
# register caps against the default, in one process (gpu_targets.py --parts pcf --pcf-layouts,
# the default first and last), then the targets' PCF rows with the fastest exact layout; then the
# PCF GPU tests. Each stage's limit is an environment variable (LAYOUTS_S, TESTS_S; at least 1).
set -u
. "$(dirname "$0")/gpu_env.sh"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
python3 -c "import torch, triton; print('torch', torch.__version__, 'triton', triton.__version__)" | tee -a "$OUT/gpu.txt"
date -u | tee -a "$OUT/gpu.txt"
timeout ${LAYOUTS_S:-330} python3 scripts/gpu_targets.py --parts pcf --json "$OUT/layouts.json" \
  --pcf-layouts ${LAYOUTS:-128:16:4,128:16:4:0:8:2,128:16:4:48:8:2,128:16:4:40:8:2,128:16:4:32,128:16:4:0:8:3,128:16:4} \
  > "$OUT/layouts.txt" 2>&1
grep -v '^{"device' "$OUT/layouts.txt" | cut -c1-400 | tail -30
date -u | tee -a "$OUT/gpu.txt"
run_gpu_tests ${TESTS_S:-200} "${TESTS_K:-pcf_triton_matches_reference}"
date -u | tee -a "$OUT/gpu.txt"
