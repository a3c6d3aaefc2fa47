"""Trajectory metrics (SPEC section 3), in physical units.

Arrays are ``[N, T_p, 4]`` with channels [angle_l, angle_r, velocity_l, velocity_r]. Each metric is
computed over a channel group -- ``angle`` (the 2 angle channels), ``velocity`` (the 2 velocity
channels), ``combined`` (all 4) -- and a horizon h (the first h predicted steps):

- ``ade``: mean over windows and steps of the 2-norm over the group's channels.
- ``r2_paper``: the paper's R^2 = 1 - sum ||y - y_hat||_2 / sum ||y - y_bar||_2 (norms, NOT
  squares), y_bar the grand mean of y over windows and steps (per channel).
- ``r2``: the usual coefficient of determination per channel, 1 - SSE / SST (squared errors,
  mean over windows and steps of that channel); a group's value is the mean over its channels.
"""

from __future__ import annotations

import numpy as np

from exotraj.data.channels import TARGET_CHANNELS

GROUPS: dict[str, tuple[int, ...]] = {"angle": (0, 1), "velocity": (2, 3), "combined": (0, 1, 2, 3)}
HORIZONS: tuple[int, ...] = (20, 40)


def _check(y: np.ndarray, y_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    y = np.asarray(y, dtype=np.float64)
    y_hat = np.asarray(y_hat, dtype=np.float64)
    if y.shape != y_hat.shape or y.ndim != 3 or y.shape[2] != 4:
        raise ValueError(f"expected two [N, T_p, 4] arrays, got {y.shape} and {y_hat.shape}")
    return y, y_hat


def ade(y, y_hat, channels=GROUPS["combined"], horizon: int | None = None) -> float:
    y, y_hat = _check(y, y_hat)
    h = horizon or y.shape[1]
    ch = list(channels)
    return float(np.linalg.norm(y[:, :h, ch] - y_hat[:, :h, ch], axis=-1).mean())


def r2_paper(y, y_hat, channels=GROUPS["combined"], horizon: int | None = None) -> float:
    y, y_hat = _check(y, y_hat)
    h = horizon or y.shape[1]
    ch = list(channels)
    a, b = y[:, :h, ch], y_hat[:, :h, ch]
    ybar = a.reshape(-1, len(ch)).mean(0)
    den = np.linalg.norm(a - ybar, axis=-1).sum()
    return float(1.0 - np.linalg.norm(a - b, axis=-1).sum() / den) if den > 0 else float("nan")


def r2_per_channel(y, y_hat, horizon: int | None = None) -> np.ndarray:
    y, y_hat = _check(y, y_hat)
    h = horizon or y.shape[1]
    a, b = y[:, :h].reshape(-1, 4), y_hat[:, :h].reshape(-1, 4)
    sst = ((a - a.mean(0)) ** 2).sum(0)
    sse = ((a - b) ** 2).sum(0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(sst > 0, 1.0 - sse / sst, np.nan)


def r2(y, y_hat, channels=GROUPS["combined"], horizon: int | None = None) -> float:
    return float(np.mean(r2_per_channel(y, y_hat, horizon)[list(channels)]))


def ade_per_step(y, y_hat) -> dict[str, list[float]]:
    """Mean over windows of the group's 2-norm error at each horizon step (step 1 first)."""
    y, y_hat = _check(y, y_hat)
    return {g: np.linalg.norm(y[:, :, list(ch)] - y_hat[:, :, list(ch)], axis=-1).mean(0).tolist()
            for g, ch in GROUPS.items()}


def horizons_for(pred_steps: int, horizons=HORIZONS) -> list[int]:
    hs = [h for h in horizons if h <= pred_steps]
    return hs or [pred_steps]


def all_metrics(y, y_hat, horizons=HORIZONS) -> dict:
    """``{"ade"|"r2_paper"|"r2": {group: {str(h): value}}, "r2_per_channel": {channel: {str(h)}}, "n_windows"}``."""
    y, y_hat = _check(y, y_hat)
    hs = horizons_for(y.shape[1], horizons)
    out: dict = {}
    for key, fn in (("ade", ade), ("r2_paper", r2_paper), ("r2", r2)):
        out[key] = {g: {str(h): fn(y, y_hat, ch, h) for h in hs} for g, ch in GROUPS.items()}
    per = {str(h): r2_per_channel(y, y_hat, h) for h in hs}
    out["r2_per_channel"] = {c: {h: float(per[h][j]) for h in per} for j, c in enumerate(TARGET_CHANNELS)}
    out["ade_per_step"] = ade_per_step(y, y_hat)
    out["n_windows"] = int(y.shape[0])
    return out
