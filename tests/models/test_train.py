import os

import numpy as np
import pytest
import torch

from exotraj.errors import ExotrajError
from exotraj.models.registry import load_predictor, read_payload
from exotraj.models.train import TrainConfig, lr_factor, train_predictor

from helpers import sinusoid_trials, windows
from test_predictors import make


def test_lr_schedule():
    cfg = TrainConfig(max_steps=100, warmup_steps=10, min_lr_ratio=0.1)
    assert lr_factor(0, cfg) == pytest.approx(0.1)
    assert lr_factor(9, cfg) == pytest.approx(1.0)
    assert lr_factor(10, cfg) == pytest.approx(1.0)
    assert lr_factor(100, cfg) == pytest.approx(0.1)
    assert lr_factor(55, cfg) == pytest.approx(0.55)
    assert lr_factor(20, cfg, time_frac=1.0) == pytest.approx(0.1)   # time budget spent


def test_checkpoint_contents(tmp_path):
    P = sinusoid_trials()
    tr, va = windows(P, frac=(0, 0.8)), windows(P, frac=(0.8, 1), stride=4)
    cfg = TrainConfig(max_steps=8, batch_size=8, val_every=4, warmup_steps=2, seed=1, num_threads=1,
                      offset_aug_rad=0.05)
    train_predictor(make("lstm", seed=1, P=P), tr, va, cfg, tmp_path / "b", extra={"preprocess": {"x": 1}},
                    progress=False)
    p = read_payload(tmp_path / "b")
    assert p["train_state"]["step"] == 8 and p["extra"]["train_config"]["max_steps"] == 8
    assert p["exotraj_version"] and p["preprocess"] == {"x": 1} and p["name"] == "lstm"
    assert load_predictor(tmp_path / "b").name == "lstm"
    with pytest.raises(ExotrajError):
        train_predictor(make("lstm", P=P), tr, va, cfg, tmp_path / "missing", resume=True, progress=False)


def test_resume_continues_same_trajectory(tmp_path):
    P = sinusoid_trials()
    tr, va = windows(P, frac=(0, 0.8)), windows(P, frac=(0.8, 1), stride=4)
    cfg = TrainConfig(max_steps=10, batch_size=8, val_every=5, warmup_steps=0, min_lr_ratio=1.0, seed=2,
                      num_threads=1, patience=100)
    ma = make("tcn", seed=2, P=P)
    train_predictor(ma, tr, va, cfg, tmp_path / "a", progress=False)
    last_a = read_payload(tmp_path / "a")["train_state"]["model_state"]
    # interrupted run: 5 steps, then resume to 10 (constant lr so the schedule is not involved)
    mb = make("tcn", seed=2, P=P)
    train_predictor(mb, tr, va, TrainConfig(**{**cfg.to_dict(), "max_steps": 5}), tmp_path / "b", progress=False)
    mc = make("tcn", seed=2, P=P)
    s = train_predictor(mc, tr, va, cfg, tmp_path / "b", resume=True, progress=False)
    assert s["steps"] == 10
    last_b = read_payload(tmp_path / "b")["train_state"]["model_state"]
    for k in last_a:
        assert torch.allclose(last_a[k], last_b[k], atol=1e-6), k


def test_ddp_single_process_path(tmp_path):
    import torch.distributed as dist

    os.environ.setdefault("MASTER_ADDR", "127.0.0.1")
    os.environ.setdefault("MASTER_PORT", str(29500 + os.getpid() % 1000))
    dist.init_process_group("gloo", rank=0, world_size=1)
    try:
        P = sinusoid_trials()
        m = make("fastfm", P=P)
        cfg = TrainConfig(max_steps=4, batch_size=8, val_every=2, warmup_steps=1, num_threads=1)
        s = train_predictor(m, windows(P), windows(P, stride=8), cfg, tmp_path, progress=False)
        assert s["world_size"] == 1 and s["steps"] == 4
        assert (tmp_path / "model.pt").exists()
    finally:
        dist.destroy_process_group()


def test_onnx_export(tmp_path):
    pytest.importorskip("onnx")
    m = make("fastfm").eval()
    m.nfe = 2
    obs = torch.randn(1, m.obs_steps, m.n_features)
    torch.onnx.export(m, (obs,), str(tmp_path / "m.onnx"), dynamo=False, input_names=["obs"], output_names=["y"])
    assert (tmp_path / "m.onnx").stat().st_size > 0
    ort = pytest.importorskip("onnxruntime")
    sess = ort.InferenceSession(str(tmp_path / "m.onnx"))
    (y,) = sess.run(None, {"obs": obs.numpy()})
    with torch.no_grad():
        ref = m(obs).numpy()
    np.testing.assert_allclose(y, ref, atol=1e-4)
