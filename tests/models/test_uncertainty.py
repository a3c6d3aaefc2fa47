"""Spread calibration of sampled trajectories (the validation block fits the scale)."""

import numpy as np
import torch

from exotraj.models.evaluate import calibrate_spread, uncertainty
from exotraj.models.registry import build_predictor
from exotraj.models.train import TrainConfig, train_predictor

from helpers import FEATURES, TIMING, TINY, normalizer, sinusoid_trials, windows


def test_calibrated_interval_covers_its_level_where_it_was_fitted():
    P = sinusoid_trials()
    torch.manual_seed(0)
    m = build_predictor("fastfm", "cpu", TIMING, FEATURES, normalizer(P), **TINY["fastfm"])
    train_predictor(m, windows(P, frac=(0, 0.7)), windows(P, frac=(0.7, 0.85), stride=3),
                    TrainConfig(max_steps=30, batch_size=16, val_every=15, warmup_steps=2, num_threads=1),
                    progress=False)
    val = windows(P, frac=(0.7, 0.85), stride=2)
    raw = uncertainty(m, val, k=8, max_windows=400, seed=0)["groups"]["combined"]["calibrated_coverage"]["95"]
    info = calibrate_spread(m, val, k=8, max_windows=400, seed=0)
    assert info["available"] and len(info["spread_scale"]) == 4
    assert np.all(np.asarray(info["spread_scale"]) > 0)
    got = uncertainty(m, val, k=8, max_windows=400, seed=0)["groups"]
    # the same windows and seed: each channel's 95 % interval covers 95 % of its outcomes
    assert abs(got["combined"]["calibrated_coverage"]["95"] - 0.95) < 0.01, got["combined"]
    assert got["combined"]["calibrated_coverage"]["50"] < got["combined"]["calibrated_coverage"]["95"]
    assert raw != got["combined"]["calibrated_coverage"]["95"]
