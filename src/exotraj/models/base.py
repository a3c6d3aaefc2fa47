"""The Predictor interface: observation window -> trajectory ``[T_p, 4]``.

Every predictor is a :class:`torch.nn.Module` carrying its :class:`~exotraj.timing.Timing`, its
feature list, its typed config and its normalisation (as buffers, saved with the weights):

- ``forward(obs_norm, noise=None)``: normalised in, normalised out, ``[B, T_o, F] -> [B, T_p, 4]``;
  flow models integrate ``self.nfe`` Euler steps from ``x = noise`` (zeros if ``None``).
  ONNX-exportable. It is ``from_residual(obs_norm, residual(obs_norm, noise))``: subclasses
  implement ``residual``, the network's output in the head's space (:mod:`.head`; with
  ``head="absolute"`` that space is the globally normalised trajectory itself).
- ``predict(obs, nfe=None, noise="zero"|"sample", k=1, generator=None)``: physical units,
  numpy in and out, under ``torch.inference_mode``; ``[B, k, T_p, 4]`` when ``k > 1``.
- ``loss(obs_norm, y_norm, generator=None) -> (loss, logs)``: the training objective (used by
  :mod:`exotraj.models.train`).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from exotraj.data.normalize import Normalizer
from exotraj.errors import ConfigError, ExotrajError
from exotraj.models.flow import sq_norm
from exotraj.models.head import AnchoredHead, angle_pairs, consistency_penalty
from exotraj.timing import Timing

NOISE_MODES = ("zero", "sample")


class Predictor(nn.Module):
    name: str = "base"
    is_flow: bool = False

    def __init__(self, config, timing: Timing, feature_names: tuple[str, ...] | list[str], normalizer: Normalizer):
        super().__init__()
        self.config = config
        self.timing = timing
        self.feature_names = tuple(feature_names)
        self.normalizer = normalizer
        self.preset: str | None = None
        self.nfe: int = 1
        F = len(self.feature_names)
        for key, n in (("feat_mean", F), ("feat_std", F), ("targ_mean", 4), ("targ_std", 4)):
            v = np.asarray(getattr(normalizer, key), dtype=np.float32).reshape(-1)
            if v.shape != (n,):
                raise ConfigError(f"normalizer.{key} has {v.shape[0]} values, expected {n} "
                                  f"({'features' if n == F else 'targets'})")
            self.register_buffer(key, torch.from_numpy(v.copy()))
        # per-channel factor on the sampled spread, fitted on validation (evaluate.calibrate_spread)
        self.register_buffer("spread_scale", torch.ones(4))
        anchored = getattr(config, "head", "absolute") == "anchored"
        self.anchor_head = AnchoredHead(self.feature_names, timing.obs_steps, timing.pred_steps,
                                 config.lin_lags) if anchored else None
        # the network also sees the hip angles relative to the last observation
        self.rel_idx = [fi for fi, _ in angle_pairs(self.feature_names)] if getattr(config, "rel_inputs", False) else []

    # -- sizes -------------------------------------------------------------------------------
    @property
    def n_features(self) -> int:
        return len(self.feature_names)

    @property
    def obs_steps(self) -> int:
        return self.timing.obs_steps

    @property
    def pred_steps(self) -> int:
        return self.timing.pred_steps

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    # -- normalisation -----------------------------------------------------------------------
    def normalize_obs(self, obs: Tensor) -> Tensor:
        return (obs - self.feat_mean) / self.feat_std

    def normalize_target(self, y: Tensor) -> Tensor:
        return (y - self.targ_mean) / self.targ_std

    def denormalize_target(self, y_norm: Tensor) -> Tensor:
        return y_norm * self.targ_std + self.targ_mean

    # -- the head and the network's input view ------------------------------------------------
    @property
    def n_net_inputs(self) -> int:
        """Channels the network reads: the features, then the relative angles."""
        return self.n_features + len(self.rel_idx)

    def net_input(self, obs_norm: Tensor) -> Tensor:
        if not self.rel_idx:
            return obs_norm
        a = obs_norm[:, :, self.rel_idx]
        return torch.cat([obs_norm, a - a[:, -1:, :]], dim=2)

    def to_residual(self, obs_norm: Tensor, y_norm: Tensor) -> Tensor:
        """Normalised target -> the network's output space."""
        if self.anchor_head is None:
            return y_norm
        return self.anchor_head.decompose(obs_norm, self.denormalize_target(y_norm), self.feat_mean, self.feat_std)

    def from_residual(self, obs_norm: Tensor, r: Tensor) -> Tensor:
        """The network's output -> normalised target (identity for the absolute head)."""
        if self.anchor_head is None:
            return r
        return self.normalize_target(self.anchor_head.compose(obs_norm, r, self.feat_mean, self.feat_std))

    def consistency(self, obs_norm: Tensor, r: Tensor) -> Tensor:
        """Mean angle-velocity mismatch of the trajectories that ``r`` stands for (scalar)."""
        y = self.denormalize_target(self.from_residual(obs_norm, r))
        return consistency_penalty(y, self.timing.dt, self.targ_std[2:]).mean()

    def loss_weights(self) -> Tensor | None:
        """Weights ``[T_p, 4]`` (mean 1) of the squared error in the head's space, or None for equal
        weights. ``loss_weight="label"`` with the anchored head: ``(s[k] / sigma_c)^2``, which
        makes the loss the squared error in globally normalised label units (what validation
        scores); the absolute head is in those units already."""
        if self.anchor_head is None or getattr(self.config, "loss_weight", "step") != "label":
            return None
        w = (self.anchor_head.scale / self.targ_std).pow(2)
        return w / w.mean()

    # -- interface ---------------------------------------------------------------------------
    def residual(self, obs_norm: Tensor, noise: Tensor | None = None) -> Tensor:  # pragma: no cover
        raise NotImplementedError

    def forward(self, obs_norm: Tensor, noise: Tensor | None = None) -> Tensor:
        return self.from_residual(obs_norm, self.residual(obs_norm, noise))

    def loss(self, obs_norm: Tensor, y_norm: Tensor, generator: torch.Generator | None = None):
        """Regression: mean squared error in the head's space (per-step normalised when anchored,
        weighed by :meth:`loss_weights`), plus the angle-velocity consistency term."""
        r = self.residual(obs_norm)
        mse = sq_norm(r - self.to_residual(obs_norm, y_norm), self.loss_weights()).mean()
        w = float(getattr(self.config, "consistency", 0.0))
        cons = self.consistency(obs_norm, r) if w > 0 else torch.zeros((), device=r.device)
        return mse + w * cons, {"mse": mse.detach(), "consistency": cons.detach()}

    def _check_obs(self, obs) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim == 2:
            obs = obs[None]
        want = (self.obs_steps, self.n_features)
        if obs.ndim != 3 or obs.shape[1:] != want:
            raise ExotrajError(f"{self.name}: observation must have shape [B, {want[0]}, {want[1]}] "
                               f"(T_o, features), got {list(obs.shape)}")
        return obs

    def predict(self, obs: np.ndarray, nfe: int | None = None, noise: str = "zero", k: int = 1,
                generator: torch.Generator | None = None) -> np.ndarray:
        """Physical-unit trajectories ``[B, T_p, 4]`` (``[B, k, T_p, 4]`` when ``k > 1``)."""
        if noise not in NOISE_MODES:
            raise ConfigError(f"noise must be one of {NOISE_MODES}, got {noise!r}")
        if k < 1:
            raise ConfigError(f"k must be >= 1, got {k}")
        if nfe is not None and (not isinstance(nfe, int) or nfe < 1):
            raise ConfigError(f"nfe must be a positive integer, got {nfe!r}")
        obs = self._check_obs(obs)
        B = obs.shape[0]
        dev = self.feat_mean.device
        was_training = self.training
        self.eval()
        old_nfe = self.nfe
        try:
            if nfe is not None:
                self.nfe = nfe
            with torch.inference_mode():
                x = self.normalize_obs(torch.from_numpy(obs).to(dev))
                if k > 1:
                    x = x.repeat_interleave(k, dim=0)
                z = None
                if self.is_flow and noise == "sample":
                    z = torch.randn((x.shape[0], self.pred_steps, 4), generator=generator,
                                    device="cpu").to(dev) * float(getattr(self.config, "temperature", 1.0))
                y = self.denormalize_target(self(x, z)).cpu().numpy()
        finally:
            self.nfe = old_nfe
            self.train(was_training)
        if k > 1:
            y = y.reshape(B, k, self.pred_steps, 4)
        return y
