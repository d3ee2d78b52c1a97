#!/usr/bin/env bash
# Session 34's device call (carry `.whl` and `.ab`), run at 4703938 (v15): hdao_sources' row
# carry with normals (the normals' z components of the row below carried to the next row, as v13
# did and v13b kept for depth only) against the tree before it, 88be74a's, in one process
# (scripts/tree_ab.py, whose first stage checks both trees against the shift engine), then the
# GPU tests of the HDAO kernels with normals, then Nsight Compute on the new hdao_sources with
# normals. Limits: AB_S, TESTS_S, NCU_S (each >= 1).
#   rm -rf .ab && mkdir .ab && git archive 88be74a torch_hdao | tar -x -C .ab && mv .ab/torch_hdao .ab/torch_hdao_old
set -u
. "$(dirname "$0")/gpu_env.sh"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
python3 -c "import torch, triton; print('torch', torch.__version__, 'triton', triton.__version__)" | tee -a "$OUT/gpu.txt"
date -u | tee -a "$OUT/gpu.txt"
timeout ${AB_S:-240} python3 scripts/tree_ab.py --old .ab --only normals --rounds 3 > "$OUT/tree_ab.txt" 2>&1
grep -v '^{"device' "$OUT/tree_ab.txt" | grep -E "equal|normals|Error|error" | cut -c1-330
date -u | tee -a "$OUT/gpu.txt"
run_gpu_tests ${TESTS_S:-150} "triton_equals_shift or kernel_scale_and_auto"
date -u | tee -a "$OUT/gpu.txt"
ncu_profile hdao_sources normals ${NCU_S:-60} "$OUT/ncu_sources_normals.txt"
