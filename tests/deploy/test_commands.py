"""``exotraj export`` and ``exotraj bench predictor --json`` end to end (tiny models)."""

from __future__ import annotations

import json

import pytest

from exotraj import cli


def main(argv):
    return cli.main(argv)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, normalizer, prep_cfg):
    from exotraj.models.registry import save_predictor

    from .conftest import tiny_predictor

    d = tmp_path_factory.mktemp("run") / "fastfm"
    save_predictor(tiny_predictor("fastfm", normalizer, prep_cfg.feature_names), d, {"preprocess": prep_cfg.to_dict()})
    return d


def test_export_command_verifies(run_dir, tmp_path, capsys):
    out = tmp_path / "m.onnx"
    assert main(["export", str(run_dir), "--onnx", str(out), "--nfe", "3", "--verify-windows", "32"]) == 0
    text = capsys.readouterr().out
    assert "exported fastfm (cpu, nfe=3, opset 17, 10 features, T_o=250, T_p=40)" in text
    assert "verify: PyTorch vs ONNX Runtime on 32 synthetic windows" in text and ": ok" in text


def test_export_command_real_windows(run_dir, tmp_path, capsys):
    from .conftest import KANG

    if not (KANG / "data").is_dir():
        pytest.skip(f"shared recordings not found at {KANG}")
    out = tmp_path / "k.onnx"
    assert main(["export", str(run_dir), "--onnx", str(out), "--verify-dataset", "hipexo-kang", "--root", str(KANG),
                 "--subjects", "AB01", "--verify-windows", "32"]) == 0
    assert "32 hipexo-kang windows" in capsys.readouterr().out


def test_export_command_errors(tmp_path, capsys):
    assert main(["export", str(tmp_path / "none"), "--onnx", str(tmp_path / "x.onnx")]) == 2
    assert "no saved model" in capsys.readouterr().err


def test_bench_predictor_json(run_dir, capsys):
    assert main(["bench", "predictor", str(run_dir), "--json", "--nfe", "1", "--iters", "10", "--warmup", "2"]) == 0
    cap = capsys.readouterr()
    rows = json.loads(cap.out)
    assert [r["runtime"] for r in rows] == ["torch", "torch_inference", "onnx"]
    for r in rows:
        assert r["model"] == "fastfm" and r["nfe"] == 1
        assert r["median_ms"] > 0 and r["p99_ms"] >= r["median_ms"]
        assert {"cpu", "cpu_count", "torch", "onnxruntime"} <= set(r["machine"])
    assert rows[-1]["onnx_max_abs_diff"] <= 1e-4
    assert "| model | preset |" in cap.err and "Machine:" in cap.err
