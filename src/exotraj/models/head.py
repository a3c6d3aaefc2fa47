"""The anchored output head shared by every learned predictor, and its closed-form linear part.

A network that outputs absolute, globally normalised trajectories has to re-learn the current
hip angle through all its layers. The anchored head gives it that for free:

    y[k] = a + W z + b + s[k] * r[k]        (k = 1 .. T_p, physical units)

- ``a``: the anchor, the last observed hip angle on the angle channels (0 on velocities), so
  the prediction is the *change* from the present;
- ``W z + b``: a ridge regression of that change on ``z``, the newest ``lin_lags`` input steps
  relative to the last one plus the last one itself (:meth:`AnchoredHead.lin_inputs`), fitted
  in closed form before training (:func:`fit_head`) and then fixed;
- ``s[k]``: the linear part's residual standard deviation at horizon step ``k`` and channel,
  so the network's output ``r`` is normalised per horizon step (``r = 0`` is the linear
  prediction exactly: the zeroed-network property);
- ``r``: what the network (or the flow) produces.

The same head with no network is the ``linear`` predictor. Everything here is plain tensor
algebra so that it exports to ONNX with the network.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from exotraj.data.channels import HIP_ANGLE


def angle_pairs(feature_names: tuple[str, ...]) -> list[tuple[int, int]]:
    """(feature index, target index) of the hip-angle inputs: the anchor's sources."""
    return [(feature_names.index(HIP_ANGLE[s]), j) for j, s in enumerate("lr") if HIP_ANGLE[s] in feature_names]


class AnchoredHead(nn.Module):
    def __init__(self, feature_names: tuple[str, ...], obs_steps: int, pred_steps: int, lags: int):
        super().__init__()
        F = len(feature_names)
        self.lags = min(lags, obs_steps)
        self.pred_steps = pred_steps
        sel = torch.zeros(F, 4)
        for fi, ti in angle_pairs(tuple(feature_names)):
            sel[fi, ti] = 1.0
        self.register_buffer("anchor_sel", sel)
        self.register_buffer("W", torch.zeros(self.lags * F, pred_steps * 4))
        self.register_buffer("b", torch.zeros(pred_steps * 4))
        self.register_buffer("scale", torch.ones(pred_steps, 4))
        #: the ridge strength chosen on validation (0 until fitted)
        self.register_buffer("lam", torch.zeros(()))

    @property
    def n_inputs(self) -> int:
        return self.W.shape[0]

    def lin_inputs(self, obs_norm: Tensor) -> Tensor:
        """``z``: the newest ``lags - 1`` steps minus the last one, then the last one ``[B, lags * F]``."""
        last = obs_norm[:, -1:, :]
        rel = obs_norm[:, -self.lags:-1, :] - last
        return torch.cat([rel.flatten(1), last.flatten(1)], dim=1)

    def anchor(self, obs_norm: Tensor, feat_mean: Tensor, feat_std: Tensor) -> Tensor:
        """``a``: the last observed hip angles in physical units on the angle channels ``[B, 4]``."""
        last = obs_norm[:, -1, :] * feat_std + feat_mean
        return last @ self.anchor_sel

    def base(self, obs_norm: Tensor, feat_mean: Tensor, feat_std: Tensor) -> Tensor:
        """``a + W z + b``, physical units ``[B, T_p, 4]``: the head's output for ``r = 0``."""
        lin = (self.lin_inputs(obs_norm) @ self.W + self.b).view(-1, self.pred_steps, 4)
        return lin + self.anchor(obs_norm, feat_mean, feat_std)[:, None, :]

    def compose(self, obs_norm: Tensor, r: Tensor, feat_mean: Tensor, feat_std: Tensor) -> Tensor:
        """Physical trajectory from the network's per-step-normalised remainder ``r``."""
        return self.base(obs_norm, feat_mean, feat_std) + r * self.scale

    def decompose(self, obs_norm: Tensor, y: Tensor, feat_mean: Tensor, feat_std: Tensor) -> Tensor:
        """The remainder ``r`` that :meth:`compose` maps to the physical trajectory ``y``."""
        return (y - self.base(obs_norm, feat_mean, feat_std)) / self.scale


def consistency_penalty(y: Tensor, dt: float, vel_std: Tensor) -> Tensor:
    """Angle-velocity mismatch of physical trajectories ``[B, T_p, 4]``: the finite difference of
    the angle against the trapezoid mean of the velocity, ``(q[k] - q[k-1]) / dt`` vs
    ``(v[k] + v[k-1]) / 2``, squared, in units of the velocity's spread; ``[B]``."""
    dq = (y[:, 1:, :2] - y[:, :-1, :2]) / dt
    vm = 0.5 * (y[:, 1:, 2:] + y[:, :-1, 2:])
    return ((dq - vm) / vel_std).pow(2).flatten(1).mean(1)


# -- the closed-form fit ------------------------------------------------------------------------------
def _fit_rows(n: int, limit: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, limit)).round().astype(np.int64))


@torch.no_grad()
def _stats(head: AnchoredHead, model, ws, rows: np.ndarray, chunk: int = 4096):
    """Yield ``(z, d)`` per chunk: linear inputs and the change to predict (float64 numpy)."""
    for i in range(0, len(rows), chunk):
        obs, tgt = ws.gather(rows[i:i + chunk])
        o = model.normalize_obs(torch.from_numpy(obs))
        z = head.lin_inputs(o).double().numpy()
        a = head.anchor(o, model.feat_mean, model.feat_std).double().numpy()
        d = (tgt.astype(np.float64) - a[:, None, :]).reshape(len(obs), -1)
        yield z, d


def centred_moments(head: AnchoredHead, model, ws, rows: np.ndarray):
    """``(czz, czd, zm, dm, n)``: the covariance of the linear inputs, their cross-covariance with
    the change to predict, both means and the window count, over ``rows`` of ``ws`` (centred, so
    that a ridge solve does not shrink the intercept: ``b = dm - zm W``)."""
    D_in, D_out = head.n_inputs, head.W.shape[1]
    zz, zd, zs, ds, n = np.zeros((D_in, D_in)), np.zeros((D_in, D_out)), np.zeros(D_in), np.zeros(D_out), 0
    for z, d in _stats(head, model, ws, rows):
        zz += z.T @ z
        zd += z.T @ d
        zs += z.sum(0)
        ds += d.sum(0)
        n += len(z)
    zm, dm = zs / n, ds / n
    return zz / n - np.outer(zm, zm), zd / n - np.outer(zm, dm), zm, dm, n


def fit_head(model, train_ws, val_ws, lambdas=(1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0), max_windows: int = 200_000,
             log=None) -> dict:
    """Fit the head's ridge regression in closed form; the strength is chosen on ``val_ws``.

    ``lambda`` is relative to the number of fitting windows (``(Z'Z + lambda n I) W = Z'D`` on
    centred data, so the intercept is not shrunk); the validation score is the mean squared
    error with each output channel divided by its label spread. Then the per-step scale ``s``
    is the residual standard deviation on the fitting windows. Returns a summary.
    """
    head: AnchoredHead = model.anchor_head
    rows = _fit_rows(len(train_ws), max_windows)
    D_in, D_out = head.n_inputs, head.W.shape[1]
    czz, czd, zm, dm, n = centred_moments(head, model, train_ws, rows)
    w_chan = 1.0 / np.tile(model.targ_std.double().numpy(), head.pred_steps) ** 2
    if val_ws is not None and len(val_ws):
        vz, vd = map(np.concatenate, zip(*_stats(head, model, val_ws, _fit_rows(len(val_ws), 20_000))))
    else:
        vz = vd = None
    scores, sols = {}, {}
    eye = np.eye(D_in)
    for lam in lambdas:
        W = np.linalg.solve(czz + lam * eye, czd)
        b = dm - zm @ W
        sols[lam] = (W, b)
        if vz is not None:
            scores[lam] = float((((vz @ W + b - vd) ** 2) * w_chan).mean())
    best = min(scores, key=scores.get) if scores else float(lambdas[len(lambdas) // 2])
    W, b = sols[best]
    sq = np.zeros(D_out)
    for z, d in _stats(head, model, train_ws, rows):
        sq += ((z @ W + b - d) ** 2).sum(0)
    scale = np.maximum(np.sqrt(sq / n), 1e-4).reshape(head.pred_steps, 4)
    head.W.copy_(torch.from_numpy(W).float())
    head.b.copy_(torch.from_numpy(b).float())
    head.scale.copy_(torch.from_numpy(scale).float())
    head.lam.fill_(best)
    out = {"lambda": best, "val_scores": {str(k): v for k, v in scores.items()}, "fit_windows": int(n),
           "scale_step1": scale[0].tolist(), "scale_last": scale[-1].tolist()}
    if log:
        log(f"linear part: lambda {best:g} (validation {scores.get(best, float('nan')):.4f}), "
            f"{n} windows, residual std step 1 {np.round(scale[0], 4).tolist()}")
    return out
