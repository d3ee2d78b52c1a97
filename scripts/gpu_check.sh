#!/usr/bin/env bash
# One device call for issue 7: the Triton build variants (scripts/gpu_probe.py, with the host's
# profile; skipped when the variant lists are empty), Nsight Compute on the row kernel (the speed of
# light, occupancy and warp states, then which pipes its instructions go to), issue 7's targets
# beside the CUDA graph replays (scripts/gpu_targets.py), then the GPU tests in 8 processes
# (pytest-xdist is on the device image).
#
#   bash scripts/gpu_check.sh "rows:8,rows:8:64" "rows:8"      (depth-only variants, normals variants)
#   bash scripts/gpu_check.sh "" ""                            (no variants)
#
# Carry `.whl` (kornia). Logs come back in $OUT.
set -u
depth_variants=${1-rows:8}
normals_variants=${2-rows:8}
. "$(dirname "$0")/gpu_env.sh"
export TRITON_CACHE_DIR=$PWD/.gpu_caches/triton TORCHINDUCTOR_CACHE_DIR=$PWD/.gpu_caches/inductor
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
[ -n "$depth_variants" ] && timeout 220 python3 scripts/gpu_probe.py --rings 4 --variants "$depth_variants" \
  --profile-host 2>&1 | tee "$OUT/probe_depth.txt"
[ -n "$normals_variants" ] && timeout 150 python3 scripts/gpu_probe.py --rings 4 --normals \
  --variants "$normals_variants" 2>&1 | tee "$OUT/probe_normals.txt"
rows_call="import torch; from torch_hdao import hdao, scenes; s = scenes.render(1080, 1920, seed=0); \
d = s.depth.cuda(); [hdao(d, near=s.near, far=s.far, skip=False) for _ in range(4)]; torch.cuda.synchronize()"
# Which pipe limits the row kernel: session 4 read 74% compute (SM) throughput and guessed the ALU pipe.
timeout 90 ncu --kernel-name regex:hdao_rows --launch-skip 2 --launch-count 1 --section SpeedOfLight \
  --section ComputeWorkloadAnalysis --section InstructionStats --section Occupancy --section WarpStateStats \
  --print-details all python3 -c "$rows_call" > "$OUT/ncu_rows.txt" 2>&1
timeout 60 ncu --kernel-name regex:hdao_rows --launch-skip 2 --launch-count 1 \
  --metrics "regex:^sm__inst_executed_pipe_[a-z_]+\.avg\.pct_of_peak_sustained_active$,regex:^sm__pipe_[a-z_]+_cycles_active\.avg\.pct_of_peak_sustained_active$,sm__inst_executed.sum,smsp__cycles_active.avg" \
  python3 -c "$rows_call" > "$OUT/ncu_pipes.txt" 2>&1
timeout 130 python3 scripts/gpu_targets.py --parts hdao,pcf,skip --json "$OUT/targets.json" 2>&1 | tail -60 \
  > "$OUT/targets.txt"
# -v and SIGINT at the limit: pytest still prints each test's result and the durations (with -q and
# a plain kill, sessions 4 and 5 lost the summary and the name of the test left running).
timeout -s INT 270 python3 -m pytest -v -n 8 -m gpu tests/test_gpu.py -p no:cacheprovider --durations=0 \
  > "$OUT/gpu_tests.txt" 2>&1
tail -5 "$OUT/gpu_tests.txt"
