#!/usr/bin/env bash
# Session 30's next device call (carry `.whl` and `.ab`, the tree before v13b: scripts/tree_ab.py),
# in order of need: issue 7's targets on v13b with the same-run baselines (gpu_targets.py's hdao,
# baselines and pcf parts: the record is an H100's, session 28's was v12b), v13b against v13 in one
# process (the carry dropped with normals), then the GPU tests that v13b's defaults changed (PCF's
# tiles 16 wide at N = 16, the normals kernels) and Nsight Compute on hdao_sources with normals
# once the tests have compiled it. Each part's limit is an environment variable (TARGETS_S, AB_S,
# TESTS_S, NCU_S; each at least 1, since `timeout 0` sets no limit); TESTS_K, the tests' -k expression.
#   rm -rf .ab && mkdir .ab && git archive 1619c4a torch_hdao | tar -x -C .ab && mv .ab/torch_hdao .ab/torch_hdao_old
set -u
. "$(dirname "$0")/gpu_env.sh"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
python3 -c "import torch, triton; print('torch', torch.__version__, 'triton', triton.__version__)" | tee -a "$OUT/gpu.txt"
date -u | tee -a "$OUT/gpu.txt"
timeout ${TARGETS_S:-240} python3 scripts/gpu_targets.py --parts hdao,baselines,pcf --json "$OUT/targets.json" \
  > "$OUT/targets.txt" 2>&1
grep -v "^{\"device" "$OUT/targets.txt" | cut -c1-300 | tail -40
date -u | tee -a "$OUT/gpu.txt"
timeout ${AB_S:-200} python3 scripts/tree_ab.py --old .ab > "$OUT/tree_ab.txt" 2>&1
grep -v '^{"device' "$OUT/tree_ab.txt" | grep normals | cut -c1-330
date -u | tee -a "$OUT/gpu.txt"
run_gpu_tests ${TESTS_S:-100} "${TESTS_K:-pcf_triton_matches_reference or triton_equals_shift}"
date -u | tee -a "$OUT/gpu.txt"
ncu_profile hdao_sources normals ${NCU_S:-60} "$OUT/ncu_sources_normals.txt"
