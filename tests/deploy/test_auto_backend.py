"""The run-time's default backend: ONNX Runtime, exported once beside the checkpoint (parity
checked), torch when ONNX Runtime is missing; the run summary names the backend that ran."""

from __future__ import annotations

import sys

import pytest


@pytest.fixture
def run_dir(tmp_path, normalizer, prep_cfg):
    from exotraj.models.registry import save_predictor

    from .conftest import tiny_predictor

    d = tmp_path / "fastfm"
    save_predictor(tiny_predictor("fastfm", normalizer, prep_cfg.feature_names), d, {"preprocess": prep_cfg.to_dict()})
    return d


def test_auto_exports_once_and_runs_onnx(run_dir):
    from exotraj.runtime.inference import make_inference_backend

    p = make_inference_backend(run_dir)
    assert p.exotraj_source == (str(run_dir), "onnx")
    cached = run_dir / "model.onnx"
    assert cached.exists()
    mtime = cached.stat().st_mtime_ns
    p2 = make_inference_backend(run_dir)  # the cached export is reused
    assert cached.stat().st_mtime_ns == mtime and p2.exotraj_source[1] == "onnx"


def test_auto_falls_back_to_torch_without_onnxruntime(run_dir, monkeypatch):
    from exotraj.runtime.inference import make_inference_backend

    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import fails
    p = make_inference_backend(run_dir)
    assert p.exotraj_source[1] == "torch"
    assert "onnxruntime not installed" in p.exotraj_backend_note


def test_summary_names_the_backend(run_dir):
    from exotraj.runtime.config import RuntimeConfig
    from exotraj.runtime.controllers import get_controller
    from exotraj.runtime.devices.replay import ReplayDevice
    from exotraj.runtime.fakes import synthetic_gait_trial
    from exotraj.runtime.inference import make_inference_backend
    from exotraj.runtime.loop import RuntimeLoop

    p = make_inference_backend(run_dir)
    ctrl, _ = get_controller("pd", p.timing)
    dev = ReplayDevice([synthetic_gait_trial(duration_s=2.0)], loop=False)
    s = RuntimeLoop(p, ctrl, dev, RuntimeConfig(timing=p.timing, inference_latency_s=0.004)).run()
    assert s["backend"]["name"] == "onnx" and "ONNX Runtime" in s["backend"]["note"]
