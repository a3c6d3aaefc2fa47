"""Tiny synthetic data and tiny model configs for the model tests (no conftest)."""

from __future__ import annotations

import numpy as np

from exotraj.data.channels import FEATURE_PRESETS
from exotraj.data.normalize import Normalizer
from exotraj.data.preprocess import PreparedTrial
from exotraj.data.trial import Trial
from exotraj.data.windows import Segment, WindowSet
from exotraj.timing import Timing

FEATURES = FEATURE_PRESETS["kang-1imu"]
TIMING = Timing(obs_steps=20, pred_steps=8, usage_steps=6, horizon=3, latency_steps=1)
TINY = {
    "fastfm": dict(d_model=16, n_heads=2, enc_layers=1, dec_layers=1, d_ff=32, patch=4),
    "fm": dict(d_model=16, n_heads=2, enc_layers=1, dec_layers=1, d_ff=32, patch=4, nfe=3),
    "transformer": dict(d_model=16, n_heads=2, enc_layers=1, dec_layers=1, d_ff=32, patch=4),
    "lstm": dict(hidden=16, layers=1, patch=4, head_hidden=32),
    "tcn": dict(channels=16, levels=2, patch=2, head_hidden=32),
    "linear": dict(lin_lags=8),
}


def sinusoid_trials(n_trials: int = 3, n: int = 1200, fs: float = 200.0, seed: int = 0) -> list[PreparedTrial]:
    """Gait-like sinusoids: angles (anti-phase), their velocities, and IMU-like channels."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_trials):
        t = np.arange(n) / fs
        f = 0.9 + 0.1 * k
        ph = 2 * np.pi * f * t
        al, ar = 0.4 * np.sin(ph), 0.4 * np.sin(ph + np.pi)
        vl, vr = 0.4 * 2 * np.pi * f * np.cos(ph), 0.4 * 2 * np.pi * f * np.cos(ph + np.pi)
        imu = np.stack([np.sin(ph * (j + 1) / 2) for j in range(6)], 1)
        feats = np.concatenate([np.stack([al, ar, vl, vr], 1), imu], 1)
        feats = feats + 0.01 * rng.standard_normal(feats.shape)
        trial = Trial(subject=f"S{k:02d}", name="walk", sample_rate_hz=fs,
                      channels={c: feats[:, j] for j, c in enumerate(FEATURES)}, activity=np.ones(n, np.int8))
        out.append(PreparedTrial(trial=trial, features=feats.astype(np.float32),
                                 targets=np.stack([al, ar, vl, vr], 1)))
    return out


def windows(prepared, timing=TIMING, stride=1, frac=(0.0, 1.0)):
    segs = [Segment(i, int(frac[0] * len(p)), int(frac[1] * len(p))) for i, p in enumerate(prepared)]
    return WindowSet(prepared, segs, timing, stride=stride)


def normalizer(prepared) -> Normalizer:
    return Normalizer.fit([p.features for p in prepared], [p.targets for p in prepared])


def models_cli(argv) -> int:
    """The CLI dispatcher of exotraj.cli.main, restricted to the predictor commands (so the model
    command tests do not depend on the other command groups)."""
    import argparse
    import sys

    from exotraj.commands import models as model_commands
    from exotraj.errors import ExotrajError

    parser = argparse.ArgumentParser(prog="exotraj")
    model_commands.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ExotrajError as e:
        print(f"exotraj: error: {e}", file=sys.stderr)
        return 2
