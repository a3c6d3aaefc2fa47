"""Normalisation statistics, computed on training data only and saved with the model."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Normalizer:
    """Per-channel mean and standard deviation of inputs and targets."""

    feat_mean: np.ndarray
    feat_std: np.ndarray
    targ_mean: np.ndarray
    targ_std: np.ndarray

    @classmethod
    def fit(cls, features: list[np.ndarray], targets: list[np.ndarray], min_std: float = 1e-6) -> "Normalizer":
        f = np.concatenate(features, axis=0).astype(np.float64)
        y = np.concatenate(targets, axis=0).astype(np.float64)
        return cls(
            feat_mean=f.mean(0), feat_std=np.maximum(f.std(0), min_std),
            targ_mean=y.mean(0), targ_std=np.maximum(y.std(0), min_std),
        )

    def to_dict(self) -> dict:
        return {k: getattr(self, k).tolist() for k in ("feat_mean", "feat_std", "targ_mean", "targ_std")}

    @classmethod
    def from_dict(cls, d: dict) -> "Normalizer":
        return cls(**{k: np.asarray(d[k], dtype=np.float64) for k in ("feat_mean", "feat_std", "targ_mean", "targ_std")})
