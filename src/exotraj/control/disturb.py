"""Seeded disturbances of predicted trajectories (paper Section 5.3, Table 4).

References are per-tick windows ``(T, n_ref, 4)`` (row 0 = now). Both kinds act on all four
channels (angles and velocities, in their own units); same seed, same disturbance.

- Gaussian noise N(0, variance) on every step. Given the schedule (``pred_ids``, ``ages``: the
  prediction each tick reads and its age k, rows starting at its step k - 1), the noise is drawn
  once per PREDICTION over its T_p steps and each tick sees its rows of it, as a noisy predictor
  would produce; otherwise fresh noise per tick.
- Impulse of a given amplitude at ONE step of each tick's reference, drawn uniformly among the
  rows the controller actually reads (``used_rows``: rows 0..N for the MPC, row L for the PD):
  every controller is hit at every tick, and the draws are common random numbers (the same
  uniform variate per tick for every controller), so the comparison is fair. Drawing over all
  rows instead (``used_rows=None``) hits a PD that reads one row of 21 in 1 tick of 21.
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


def gaussian_noise(refs: np.ndarray, variance: float, seed: int, channels=slice(None), pred_ids=None,
                   ages=None, pred_steps: int | None = None) -> np.ndarray:
    if variance < 0:
        raise ConfigError(f"noise variance must be >= 0, got {variance}")
    rng = np.random.default_rng(seed)
    out = np.array(refs, dtype=float, copy=True)
    sd = np.sqrt(variance)
    if pred_ids is None:
        out[..., channels] += rng.normal(0.0, sd, out[..., channels].shape)
        return out
    T, n = out.shape[:2]
    pred_ids, ages = np.asarray(pred_ids), np.asarray(ages)
    if pred_ids.shape != (T,) or ages.shape != (T,):
        raise ConfigError(f"pred_ids and ages must have shape ({T},), got {pred_ids.shape} and {ages.shape}")
    starts = np.maximum(ages - 1, 0)
    T_p = pred_steps or int((starts + n).max())
    noise = {}
    for t in range(T):
        pid = int(pred_ids[t])
        if pid not in noise:  # in order of first use: the same schedule draws the same noise
            noise[pid] = rng.normal(0.0, sd, (T_p, 4))
        s = starts[t]
        out[t, :, channels] += noise[pid][s:s + n, channels]
    return out


def single_impulse(refs: np.ndarray, amplitude: float, seed: int, channels=slice(None),
                   used_rows=None) -> np.ndarray:
    """One impulse per tick at a row drawn uniformly among ``used_rows`` (None: all rows)."""
    rng = np.random.default_rng(seed)
    out = np.array(refs, dtype=float, copy=True)
    T, n = out.shape[:2]
    rows = np.arange(n) if used_rows is None else np.asarray(used_rows, dtype=int)
    if rows.ndim != 1 or len(rows) == 0 or rows.min() < 0 or rows.max() >= n:
        raise ConfigError(f"used_rows must be row indices in 0..{n - 1}, got {np.asarray(used_rows).tolist()}")
    u = rng.random(T)  # common random numbers: one variate per tick, whatever the controller
    step = rows[np.minimum((u * len(rows)).astype(int), len(rows) - 1)]
    out[np.arange(T), step, channels] += amplitude
    return out


def disturb(refs: np.ndarray, kind: str, level: float, seed: int, *, used_rows=None, pred_ids=None,
            ages=None, pred_steps: int | None = None) -> np.ndarray:
    """``kind`` in {"gauss" (level = variance), "pulse" (level = amplitude), "none"} (see the module doc)."""
    if refs.ndim != 3 or refs.shape[-1] != 4:
        raise ConfigError(f"references must be windows (T, n_ref, 4), got shape {refs.shape}")
    if kind == "gauss":
        return gaussian_noise(refs, level, seed, pred_ids=pred_ids, ages=ages, pred_steps=pred_steps)
    if kind == "pulse":
        return single_impulse(refs, level, seed, used_rows=used_rows)
    if kind == "none":
        return np.array(refs, dtype=float, copy=True)
    raise ConfigError(f"unknown disturbance {kind!r}; expected 'gauss', 'pulse' or 'none'")


def hit_rate(clean: np.ndarray, disturbed: np.ndarray, used_rows) -> float:
    """Share of ticks whose rows ``used_rows`` differ between clean and disturbed references."""
    rows = np.asarray(used_rows, dtype=int)
    d = np.abs(disturbed[:, rows] - clean[:, rows]).max(axis=(1, 2))
    return float(np.mean(d > 0))
