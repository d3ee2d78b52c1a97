#!/usr/bin/env bash
# The compile checks under another Triton than the dev environment's, with no GPU: the device's
# image has Triton 3.6.0 (KINDS.md), the dev environment the newest, so code that only the older
# compiler rejects or spills shows here rather than in a device call.
#   bash scripts/compile_with_triton.sh 3.6.0                       # tests/test_triton_compile.py
#   bash scripts/compile_with_triton.sh 3.6.0 scripts/compile_report.py --keys --normals
# Triton goes into /tmp/triton-VERSION (no dependencies: torch stays the dev environment's), with
# its own kernel cache, so neither the environment nor its cache is touched.
set -eu
version=$1; shift
python=${PYTHON:-.venv/bin/python}
site=/tmp/triton-$version
[ -d "$site/triton" ] || "$python" -m pip install -q --no-deps --target "$site" "triton==$version"
export PYTHONPATH=$site${PYTHONPATH:+:$PYTHONPATH} TRITON_CACHE_DIR=/tmp/triton-cache-$version
"$python" -c "import triton; print('Triton', triton.__version__, 'from', triton.__file__)"
if [ $# -eq 0 ]; then
  exec "$python" -m pytest -q -p no:cacheprovider tests/test_triton_compile.py
fi
exec "$python" "$@"
