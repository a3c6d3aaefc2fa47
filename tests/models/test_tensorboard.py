"""TensorBoard curves of the training loop, read back with tensorboard's EventAccumulator."""

import json

import pytest

from exotraj.models.train import TrainConfig, train_predictor

from helpers import sinusoid_trials, windows
from test_predictors import make

event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator",
                                        reason="the tensorboard package is not installed")


def _scalars(tb_dir):
    acc = event_accumulator.EventAccumulator(str(tb_dir))
    acc.Reload()
    return {tag: [e.step for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_event_files_have_one_scalar_per_logged_step(tmp_path):
    P = sinusoid_trials()
    tr, va = windows(P, frac=(0, 0.8)), windows(P, frac=(0.8, 1), stride=4)
    cfg = TrainConfig(max_steps=20, batch_size=8, val_every=10, log_every=5, warmup_steps=2, num_threads=1,
                      patience=100, grad_clip=0.01)
    s = train_predictor(make("tcn", seed=0, P=P), tr, va, cfg, tmp_path / "run", progress=False)
    got = _scalars(tmp_path / "run" / "tb")
    for tag in ("train/loss", "train/lr", "train/grad_norm", "train/clipped_fraction"):
        assert got[tag] == [5, 10, 15, 20], tag
    assert got["val/loss"] == [10, 20]
    acc = event_accumulator.EventAccumulator(str(tmp_path / "run" / "tb"))
    acc.Reload()
    # clipping at 0.01 is active on every step
    assert [e.value for e in acc.Scalars("train/clipped_fraction")] == [1.0] * 4
    assert [round(e.value, 6) for e in acc.Scalars("val/loss")] == [round(h["val_loss"], 6) for h in s["history"]]
    # the JSON training log keeps its shape
    log = json.loads((tmp_path / "run" / "train_log.json").read_text())
    assert [h["step"] for h in log["history"]] == [10, 20] and "tensorboard" not in log


def test_tensorboard_off(tmp_path):
    P = sinusoid_trials()
    tr, va = windows(P, frac=(0, 0.8)), windows(P, frac=(0.8, 1), stride=4)
    cfg = TrainConfig(max_steps=4, batch_size=8, val_every=2, num_threads=1, tensorboard=False)
    train_predictor(make("tcn", seed=0, P=P), tr, va, cfg, tmp_path / "run", progress=False)
    assert (tmp_path / "run" / "model.pt").exists() and not (tmp_path / "run" / "tb").exists()
