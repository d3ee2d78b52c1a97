#!/usr/bin/env bash
# Session 38's device calls (carry `.whl` and `.ab`, the tree before the PCF grid change:
#   rm -rf .ab && mkdir .ab && git archive 0ca7ecd torch_hdao | tar -x -C .ab && mv .ab/torch_hdao .ab/torch_hdao_old).
# PART=ab: pcf_fused on a (column, row, image) grid against the old tree's divisions, in one
# process (scripts/tree_ab.py --only pcf), then the PCF GPU tests. PART=targets: issue 7's targets
# with their same-run baselines on this tree, then the HDAO GPU tests. Each stage's limit is an
# environment variable (AB_S, TESTS_S, TARGETS_S; each at least 1, since `timeout 0` sets no limit).
set -u
. "$(dirname "$0")/gpu_env.sh"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
python3 -c "import torch, triton; print('torch', torch.__version__, 'triton', triton.__version__)" | tee -a "$OUT/gpu.txt"
date -u | tee -a "$OUT/gpu.txt"
if [ "${PART:-ab}" = ab ]; then
  timeout ${AB_S:-150} python3 scripts/tree_ab.py --old .ab --only pcf --rounds ${ROUNDS:-3} > "$OUT/tree_ab.txt" 2>&1
  grep -v '^{"device' "$OUT/tree_ab.txt" | cut -c1-330
  date -u | tee -a "$OUT/gpu.txt"
  run_gpu_tests ${TESTS_S:-300} "${TESTS_K:-pcf_triton_matches_reference}"
else
  timeout ${TARGETS_S:-480} python3 scripts/gpu_targets.py --parts hdao,baselines,pcf --json "$OUT/targets.json" \
    > "$OUT/targets.txt" 2>&1
  grep -v "^{\"device" "$OUT/targets.txt" | cut -c1-300 | tail -40
  date -u | tee -a "$OUT/gpu.txt"
  run_gpu_tests ${TESTS_S:-100} "${TESTS_K:-triton_equals_shift}"
fi
date -u | tee -a "$OUT/gpu.txt"
