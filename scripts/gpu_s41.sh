#!/usr/bin/env bash
# Session 41's device calls (carry `.whl`; PART=ab also `.ab`, the tree before hdao_rows' one
# bounds reduction: rm -rf .ab && mkdir .ab && git archive 342cc9c torch_hdao | tar -x -C .ab &&
# mv .ab/torch_hdao .ab/torch_hdao_old).
# PART=layouts (ran at c2d0e2b; its sixth layout field, PCF_TILES, went with v24 after the run):
# pcf_fused with PCF_TILES (v24: two or three tiles a program, the next tile's receivers loaded
# before the current one is filtered) and register caps against the default, in one process
# (gpu_targets.py --parts pcf --pcf-layouts, the default first and last), then the targets' PCF
# rows with the fastest exact layout; then the PCF GPU tests.
# PART=ab: hdao_rows' tile test in one four-operand reduction (v25, reverted untimed: first
# `git checkout d4e0c68 -- torch_hdao/triton_jit.py`) against the tree before, in one process
# (tree_ab.py, the built-in scene and the noise tiles, depth only), then the Triton engine's GPU
# tests. Each stage's limit is an environment variable (LAYOUTS_S, AB_S, TESTS_S; at
# least 1).
set -u
. "$(dirname "$0")/gpu_env.sh"
device_header
if [ "${PART:-layouts}" = layouts ]; then
  timeout ${LAYOUTS_S:-330} python3 scripts/gpu_targets.py --parts pcf --json "$OUT/layouts.json" \
    --pcf-layouts ${LAYOUTS:-128:16:4,128:16:4:0:8:2,128:16:4:48:8:2,128:16:4:40:8:2,128:16:4:32,128:16:4:0:8:3,128:16:4} \
    > "$OUT/layouts.txt" 2>&1
  grep -v '^{"device' "$OUT/layouts.txt" | cut -c1-400 | tail -30
  date -u | tee -a "$OUT/gpu.txt"
  run_gpu_tests ${TESTS_S:-200} "${TESTS_K:-pcf_triton_matches_reference}"
else
  timeout ${AB_S:-300} python3 scripts/tree_ab.py --old .ab --only "${ONLY:-noise tiles,depth b1}" \
    --rounds ${ROUNDS:-3} > "$OUT/tree_ab.txt" 2>&1
  grep -v '^{"device' "$OUT/tree_ab.txt" | cut -c1-330
  date -u | tee -a "$OUT/gpu.txt"
  run_gpu_tests ${TESTS_S:-200} "${TESTS_K:-triton_equals_shift}"
fi
date -u | tee -a "$OUT/gpu.txt"
