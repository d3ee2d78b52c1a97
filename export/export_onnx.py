#!/usr/bin/env python3
"""Export torch_hdao's HDAO or PCF to ONNX (the console script ``torch-hdao-export``, from a checkout).

    python export/export_onnx.py hdao --rings 4 --normals --out out/hdao.onnx --check
    python export/export_onnx.py pcf --size 8 --kernel gaussian --out out/pcf.onnx --check
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout without installing

from torch_hdao.export_cli import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
