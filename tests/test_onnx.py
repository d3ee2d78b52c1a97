"""ONNX export: onnxruntime parity at shapes other than the export's, against torch and float64."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from reference import gaussian_taps, hdao_reference, pcf_reference
from torch_hdao import HDAO, PCF, scenes
from torch_hdao.export_cli import main as export_main
from torch_hdao.onnx import check_onnx, export_onnx

ROOT = Path(__file__).resolve().parent.parent


def _run(path, *inputs):
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    names = [i.name for i in session.get_inputs()]
    return torch.from_numpy(session.run(None, {n: t.numpy() for n, t in zip(names, inputs)})[0])


# Each ring count, with and without normals, covered (ring 4 both ways).
@pytest.mark.parametrize("rings, normals", [(1, False), (2, True), (3, False), (4, False), (4, True)])
def test_hdao_export_parity(tmp_path, rings, normals):
    module = HDAO(rings=rings, use_normals=normals, normal_rejection=normals)
    path = export_onnx(module, tmp_path / "hdao.onnx")
    report = check_onnx(path, module)  # batch 1 and 3, odd and non-square, scene and random
    assert len(report["cases"]) == 4 and len({tuple(c["shapes"][0]) for c in report["cases"]}) >= 3
    assert all(c["differing_fraction"] <= 1e-3 for c in report["cases"])
    # Against the independent float64 spec at yet another shape (not the export's 48x64).
    s = scenes.render(70, 90, seed=rings, dtype=torch.float64)
    inputs = (s.depth.float(), s.normals.float()) if normals else (s.depth.float(),)
    got = _run(path, *inputs)
    want = hdao_reference(inputs[0].double(), inputs[1].double() if normals else None, rings=rings)
    assert ((got.double() - want).abs() > 1e-5).double().mean() <= 1e-3
    assert (want < 1).any()


def test_hdao_export_float64_and_float16(tmp_path):
    module = HDAO(rings=2)
    s = scenes.render(48, 64, seed=5, dtype=torch.float64)
    p64 = export_onnx(module, tmp_path / "h64.onnx", example_inputs=(s.depth,))
    s2 = scenes.render(37, 59, seed=6, dtype=torch.float64)
    got = _run(p64, s2.depth)
    assert got.dtype == torch.float64
    torch.testing.assert_close(got, hdao_reference(s2.depth, None, rings=2), rtol=0, atol=1e-12)
    # float16 in and out, computed in float32 inside: the same decisions as torch on those
    # values. Stated tolerance: 1e-3 absolute (one float16 ulp near 1), on every pixel.
    p16 = export_onnx(module, tmp_path / "h16.onnx", example_inputs=(s.depth.half(),))
    got16 = _run(p16, s2.depth.half())
    assert got16.dtype == torch.float16
    torch.testing.assert_close(got16.float(), module(s2.depth.half()).float(), rtol=0, atol=1e-3)


def test_hdao_unfold_refuses_default_scale_but_exports_fixed_scale(tmp_path):
    for engine in ("unfold", "shift"):
        with pytest.raises(RuntimeError, match="kernel_scale"):
            export_onnx(HDAO(engine=engine, rings=1), tmp_path / "u.onnx")
    module = HDAO(engine="shift", rings=2, kernel_scale=(1.0, 1.0))
    check_onnx(export_onnx(module, tmp_path / "s.onnx"), module)


PCF_CASES = [  # N = 2, 8, 15 x uniform / Gaussian / explicit x every method, covered
    (2, "uniform", "reference"), (2, "gaussian", "gather"), (2, "explicit", "decomposed"),
    (8, "uniform", "decomposed"), (8, "gaussian", "decomposed"), (8, "explicit", "gather"),
    (8, "gaussian", "reference"), (15, "uniform", "gather"), (15, "explicit", "reference"),
    (15, "gaussian", "auto"), (8, "explicit", "fused"),
]


@pytest.mark.parametrize("size, kind, method", PCF_CASES)
def test_pcf_export_parity(tmp_path, size, kind, method):
    g = torch.Generator().manual_seed(size)
    weights = torch.rand(size - 1, size - 1, generator=g, dtype=torch.float64) if kind == "explicit" else None
    kernel = "gaussian" if kind == "gaussian" else "uniform"
    module = PCF(size=size, kernel=kernel, weights=weights, method=method, depth_bias=0.004)
    path = export_onnx(module, tmp_path / "pcf.onnx")
    check_onnx(path, module, atol=1e-5)
    # Against the independent float64 filter at a new shadow-map and receiver shape.
    sm = torch.rand(2, 1, 29, 41, generator=g)
    uvz = torch.cat([torch.rand(2, 2, 11, 17, generator=g) * 1.4 - 0.2, torch.rand(2, 1, 11, 17, generator=g)], 1)
    w = weights if weights is not None else (gaussian_taps(size) if kernel == "gaussian" else torch.ones(size - 1, size - 1, dtype=torch.float64))
    want = pcf_reference(sm.double(), uvz.double(), size, w, 0.004)
    torch.testing.assert_close(_run(path, sm, uvz).double(), want, rtol=0, atol=1e-5)


def test_pcf_export_float64_and_receiver_plane(tmp_path):
    module = PCF(size=5, kernel="gaussian", receiver_plane_bias=True, depth_bias=0.01)
    g = torch.Generator().manual_seed(1)
    sm = torch.rand(1, 1, 20, 24, generator=g, dtype=torch.float64)
    uvz = torch.cat([torch.rand(1, 2, 9, 10, generator=g, dtype=torch.float64), torch.rand(1, 1, 9, 10, generator=g, dtype=torch.float64)], 1)
    path = export_onnx(module, tmp_path / "p64.onnx", example_inputs=(sm, uvz))
    sm2 = torch.rand(2, 1, 17, 31, generator=g, dtype=torch.float64)
    uvz2 = torch.cat([torch.rand(2, 2, 6, 13, generator=g, dtype=torch.float64), torch.rand(2, 1, 6, 13, generator=g, dtype=torch.float64)], 1)
    torch.testing.assert_close(_run(path, sm2, uvz2), module(sm2, uvz2), rtol=0, atol=1e-12)


def test_export_tool_cli(tmp_path, capsys):
    out = tmp_path / "cli.onnx"
    assert export_main(["pcf", "--size", "4", "--kernel", "gaussian", "--out", str(out), "--check"]) == 0
    assert out.exists() and "max |err|" in capsys.readouterr().out
    assert export_main(["pcf", "--size", "1", "--out", str(out)]) == 1
    assert "size" in capsys.readouterr().err
    np.save(tmp_path / "w.npy", np.ones((3, 3)))
    assert export_main(["pcf", "--size", "3", "--weights", str(tmp_path / "w.npy"), "--out", str(out)]) == 1  # 2x2 expected
    # The script under export/ runs from a checkout.
    r = subprocess.run([sys.executable, str(ROOT / "export" / "export_onnx.py"), "hdao", "--rings", "1",
                        "--out", str(tmp_path / "h.onnx"), "--check"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "nodes" in r.stdout
