"""Seeded disturbances of predicted trajectories (paper Section 5.3, Table 4).

References are windows ``(T, n_ref, 4)``: at each tick a new predicted trajectory. Gaussian
noise N(0, variance) is added to every step of every window; an impulse of a given amplitude is
added at ONE random step of each window. Both act on all four channels (angles and velocities,
in their own units) unless ``channels`` says otherwise. Same seed, same disturbance.
"""

from __future__ import annotations

import numpy as np

from exotraj.errors import ConfigError

GAUSS_VARIANCES = (0.1, 0.2, 0.5)
PULSE_AMPLITUDES = (0.5, 1.0, 2.0)
#: the paper's six disturbances plus the clean case, as (kind, level)
DISTURBANCES: tuple[tuple[str, float], ...] = (
    *(("gauss", v) for v in GAUSS_VARIANCES),
    *(("pulse", a) for a in PULSE_AMPLITUDES),
    ("none", 0.0),
)


def gaussian_noise(refs: np.ndarray, variance: float, seed: int, channels=slice(None)) -> np.ndarray:
    if variance < 0:
        raise ConfigError(f"noise variance must be >= 0, got {variance}")
    rng = np.random.default_rng(seed)
    out = np.array(refs, dtype=float, copy=True)
    out[..., channels] += rng.normal(0.0, np.sqrt(variance), out[..., channels].shape)
    return out


def single_impulse(refs: np.ndarray, amplitude: float, seed: int, channels=slice(None)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = np.array(refs, dtype=float, copy=True)
    T, n = out.shape[:2]
    step = rng.integers(0, n, size=T)
    out[np.arange(T), step, channels] += amplitude
    return out


def disturb(refs: np.ndarray, kind: str, level: float, seed: int) -> np.ndarray:
    """``kind`` in {"gauss" (level = variance), "pulse" (level = amplitude), "none"}."""
    if refs.ndim != 3 or refs.shape[-1] != 4:
        raise ConfigError(f"references must be windows (T, n_ref, 4), got shape {refs.shape}")
    if kind == "gauss":
        return gaussian_noise(refs, level, seed)
    if kind == "pulse":
        return single_impulse(refs, level, seed)
    if kind == "none":
        return np.array(refs, dtype=float, copy=True)
    raise ConfigError(f"unknown disturbance {kind!r}; expected 'gauss', 'pulse' or 'none'")
