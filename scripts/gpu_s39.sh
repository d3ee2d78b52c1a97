#!/usr/bin/env bash
# Session 39's device calls (carry `.whl` and `.ab`, v22's tree, without v23's hdao_rows grid:
#   rm -rf .ab && mkdir .ab && git archive 44373c5 torch_hdao | tar -x -C .ab && mv .ab/torch_hdao .ab/torch_hdao_old).
# PART=ab: v23 against v22 in one process (scripts/tree_ab.py, the depth-only, normals and noise
# tiles cases at batch 1, skip on and off), then the HDAO GPU tests on v23. PART=skip: the
# kernels' skip sweep (gpu_targets.py --parts skip). Each stage's limit is an environment variable
# (AB_S, TESTS_S, SKIP_S; each at least 1, since `timeout 0` sets no limit).
set -u
. "$(dirname "$0")/gpu_env.sh"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
python3 -c "import torch, triton; print('torch', torch.__version__, 'triton', triton.__version__)" | tee -a "$OUT/gpu.txt"
git log -1 --format='tree at %h' 2>/dev/null | tee -a "$OUT/gpu.txt"
date -u | tee -a "$OUT/gpu.txt"
if [ "${PART:-ab}" = ab ]; then
  timeout ${AB_S:-300} python3 scripts/tree_ab.py --old .ab --only "${ONLY:-b1 skip}" --rounds ${ROUNDS:-2} > "$OUT/tree_ab.txt" 2>&1
  grep -v '^{"device' "$OUT/tree_ab.txt" | cut -c1-330
  date -u | tee -a "$OUT/gpu.txt"
  run_gpu_tests ${TESTS_S:-150} "${TESTS_K:-triton_equals_shift}"
else
  timeout ${SKIP_S:-300} python3 scripts/gpu_targets.py --parts skip --json "$OUT/skip.json" > "$OUT/skip.txt" 2>&1
  grep -v "^{\"device" "$OUT/skip.txt" | cut -c1-300 | tail -40
fi
date -u | tee -a "$OUT/gpu.txt"
