#!/usr/bin/env bash
# One device call's share of the full CUDA benchmark (issue 5), resumable over several calls.
#
#   bash scripts/gpu_bench.sh SECONDS [DIR]   (on the device machine, from the repository root;
#                                              DIR defaults to out/gpu_bench)
#
# Carry `.whl` (kornia), `.bench_cache` (the ray-traced ground truth, computed on a CPU first:
# `python -m torch_hdao.bench --quick` and the full run fill it) and, from the second call on,
# `out/gpu_bench` (this script's last output, unpacked). The benchmark's records and the Triton and
# Inductor caches come back as two archives in $OUT: the next call resumes the records and skips
# the compiles. (The device tool returns files of up to 16 MB: in session 4 the caches were larger
# and stayed there; the records came back.)
set -u
seconds=${1:-450}
dir=${2:-out/gpu_bench}
. "$(dirname "$0")/gpu_env.sh"
export TRITON_CACHE_DIR=$PWD/.gpu_caches/triton TORCHINDUCTOR_CACHE_DIR=$PWD/.gpu_caches/inductor
mkdir -p "$dir/results"
[ -f "$dir/caches.tgz" ] && tar xzf "$dir/caches.tgz"
# The Triton and Inductor compiles first, in 6 processes (--jobs; 12 ran out of GPU memory in
# session 4); then the timed run, one configuration at a time, stopping after $seconds
# (--time-limit) with the rest left to --resume.
timeout 540 python3 -m torch_hdao.bench --out "$dir/results" --cache .bench_cache --compile few --min-time 0.25 \
  --memory-limit-gb 40 --time-limit "$seconds" --resume --jobs 6 2>&1 | grep -v "warn_once\|Dynamo\|lru_cache"
python3 -m torch_hdao.bench --summary "$dir/results" > /dev/null
tar czf "$OUT/caches.tgz" .gpu_caches
tar czf "$OUT/results.tgz" -C "$dir" results
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv > "$OUT/gpu.txt"
python3 -c "import torch, triton; print('torch', torch.__version__, 'triton', triton.__version__)" >> "$OUT/gpu.txt"
