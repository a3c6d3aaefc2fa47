"""The paper's encoder-decoder network (SPEC section 2) and the two flow predictors.

Observation tokens (one per ``patch`` steps) by a shared MLP -> d_model, plus learned positions;
t by a sinusoidal embedding + MLP, added to the encoder tokens (``t_in="encoder"``, paper Eq. 10)
or to the decoder tokens (``t_in="decoder"``); a transformer encoder gives the condition c; the
decoder embeds the noisy trajectory (T_p tokens) with positions, applies causal self-attention
and cross-attention to c, and outputs ``[T_p, 4]``: the velocity field (``pred="v"``, the paper)
or the clean trajectory (``pred="x"``, the field derived from it). The flow lives in the
output head's space (:mod:`exotraj.models.head`): with the anchored head it carries the
per-step-normalised remainder of the linear prediction.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from exotraj.models import flow
from exotraj.models.base import Predictor
from exotraj.models.configs import FlowConfig
from exotraj.models.nets.layers import DecoderLayer, EncoderLayer, PatchEmbed, TimeEmbed, causal_mask


class EncoderDecoderNet(nn.Module):
    """``encode(obs, t) -> c``; ``decode(x, t, c) -> [B, T_p, 4]``.

    ``t_in`` in {"encoder", "decoder", None}: where t enters (None: no t and no trajectory
    input, the decoder runs on learned query tokens -- the transformer regressor).
    """

    def __init__(self, n_features: int, obs_steps: int, pred_steps: int, d_model: int, n_heads: int,
                 enc_layers: int, dec_layers: int, d_ff: int, dropout: float, patch: int,
                 t_in: str | None, traj_patch: int = 1, recent: int = 0, traj_gate: bool = False,
                 encoder: str = "transformer", enc_kernel: int = 3,
                 decoder: str = "transformer", head_hidden: int = 256):
        super().__init__()
        if pred_steps % traj_patch:
            from exotraj.errors import ConfigError

            raise ConfigError(f"traj_patch ({traj_patch}) must divide T_p ({pred_steps})")
        self.t_in = t_in
        self.pred_steps = pred_steps
        self.q = traj_patch
        n_dec = pred_steps // traj_patch
        self.embed = PatchEmbed(n_features, obs_steps, patch, d_model, recent=recent)
        self.t_embed = TimeEmbed(d_model) if t_in else None
        # the condition encoder: self-attention over the tokens (the paper) or causal dilated
        # convolutions over them (dilations 1, 2, 4, ...: a TCN trunk), same token interface
        self.encoder_kind = encoder
        if encoder == "tcn":
            from exotraj.models.nets.tcn import CausalBlock

            self.enc = nn.ModuleList(CausalBlock(d_model, enc_kernel, 2 ** i, dropout) for i in range(enc_layers))
        else:
            self.enc = nn.ModuleList(EncoderLayer(d_model, n_heads, d_ff, dropout) for _ in range(enc_layers))
        self.enc_norm = nn.LayerNorm(d_model)
        use_mlp = decoder == "mlp" and t_in is not None
        self.traj_in = nn.Linear(4 * traj_patch, d_model) if (t_in and not use_mlp) else None
        # a learned gate on the trajectory embedding, started small, so the step position
        # embedding is not drowned by unit-variance noise at initialisation
        self.traj_gate = nn.Parameter(torch.tensor(0.05)) if (t_in and traj_gate) else None
        self.dec_pos = None if use_mlp else nn.Parameter(torch.randn(1, n_dec, d_model) * 0.02)
        self.dec = nn.ModuleList(DecoderLayer(d_model, n_heads, d_ff, dropout)
                                 for _ in range(0 if use_mlp else dec_layers))
        self.out_norm = nn.LayerNorm(d_model)
        self.out = None if use_mlp else nn.Linear(d_model, 4 * traj_patch)
        self.register_buffer("mask", causal_mask(n_dec), persistent=False)
        # decoder "mlp": the field from the newest condition token, t and the (gated) trajectory
        # by one MLP (a TCN-style head); "transformer": the paper's decoder above
        self.decoder_kind = decoder
        if decoder == "mlp" and t_in:
            self.mlp_head = nn.Sequential(nn.Linear(d_model + 4 * pred_steps, head_hidden), nn.GELU(),
                                          nn.Linear(head_hidden, 4 * pred_steps))

    def encode(self, obs: Tensor, t: Tensor | None = None) -> Tensor:
        h = self.embed(obs)
        if self.t_in == "encoder":
            h = h + self.t_embed(t)[:, None, :]
        if self.encoder_kind == "tcn":
            h = h.transpose(1, 2)
            for layer in self.enc:
                h = layer(h)
            h = h.transpose(1, 2)
        else:
            for layer in self.enc:
                h = layer(h)
        return self.enc_norm(h)

    def decode(self, x: Tensor | None, t: Tensor | None, c: Tensor) -> Tensor:
        if self.decoder_kind == "mlp" and self.t_in is not None:
            xin = x.reshape(x.shape[0], -1)
            if self.traj_gate is not None:
                xin = xin * self.traj_gate
            h = self.out_norm(c[:, -1])
            if self.t_in == "decoder":
                h = h + self.t_embed(t)
            return self.mlp_head(torch.cat([h, xin], dim=1)).reshape(x.shape[0], self.pred_steps, 4)
        if self.t_in is None:
            h = self.dec_pos.expand(c.shape[0], -1, -1)
            mask = None
        else:
            h = self.traj_in(x.reshape(x.shape[0], -1, 4 * self.q))
            if self.traj_gate is not None:
                h = h * self.traj_gate
            h = h + self.dec_pos
            mask = self.mask
            if self.t_in == "decoder":
                h = h + self.t_embed(t)[:, None, :]
        for layer in self.dec:
            h = layer(h, c, mask)
        return self.out(self.out_norm(h)).reshape(h.shape[0], self.pred_steps, 4)


class FlowPredictor(Predictor):
    """Conditional flow matching over the trajectory; ``forward`` = Euler with ``self.nfe`` steps."""

    is_flow = True

    def __init__(self, config: FlowConfig, timing, feature_names, normalizer):
        super().__init__(config, timing, feature_names, normalizer)
        c = config
        self.net = EncoderDecoderNet(self.n_net_inputs, timing.obs_steps, timing.pred_steps, c.d_model, c.n_heads,
                                     c.enc_layers, c.dec_layers, c.d_ff, c.dropout, c.patch, c.t_in,
                                     c.traj_patch, recent=c.recent, traj_gate=c.traj_gate, encoder=c.encoder,
                                     enc_kernel=c.enc_kernel, decoder=c.decoder,
                                     head_hidden=c.head_hidden)
        self.nfe = c.nfe

    def _field(self, out: Tensor, x: Tensor, t: Tensor) -> Tensor:
        """The velocity field from the network's output: itself (v-prediction) or, for
        x-prediction, ``(x_hat - x_t) / (1 - t)`` (the straight path's velocity to ``x_hat``)."""
        if self.config.pred == "v":
            return out
        return (out - x) / (1.0 - t).clamp_min(1e-3).view(-1, 1, 1)

    def velocity_fn(self, obs_norm: Tensor) -> flow.VelocityFn:
        """The field ``v(x, t | c)`` for these observations (encoder cached when t is in the decoder)."""
        inp = self.net_input(obs_norm)
        if self.config.t_in == "decoder":
            c = self.net.encode(inp)
            return lambda x, t: self._field(self.net.decode(x, t, c), x, t)
        return lambda x, t: self._field(self.net.decode(x, t, self.net.encode(inp, t)), x, t)

    def residual(self, obs_norm: Tensor, noise: Tensor | None = None) -> Tensor:
        x = noise if noise is not None else obs_norm.new_zeros((obs_norm.shape[0], self.pred_steps, 4))
        return flow.euler(self.velocity_fn(obs_norm), x, self.nfe)

    def _out_pair(self, inp: Tensor):
        """Both loss evaluations of the network in one batched pass (encoder once when t is in
        the decoder); returns the raw network outputs."""
        net = self.net

        def out_pair(xt, t, x0, t0):
            B = xt.shape[0]
            if self.config.t_in == "decoder":
                c = net.encode(inp)
                if t0 is None:
                    return net.decode(xt, t, c), None
                o = net.decode(torch.cat([xt, x0]), torch.cat([t, t0]), torch.cat([c, c]))
            else:
                if t0 is None:
                    return net.decode(xt, t, net.encode(inp, t)), None
                tt = torch.cat([t, t0])
                o = net.decode(torch.cat([xt, x0]), tt, net.encode(torch.cat([inp, inp]), tt))
            return o[:B], o[B:]

        return out_pair

    def loss(self, obs_norm: Tensor, y_norm: Tensor, generator: torch.Generator | None = None):
        y = self.to_residual(obs_norm, y_norm)
        B = y.shape[0]
        x = torch.randn(y.shape, generator=generator, device=y.device, dtype=y.dtype)
        t = flow.sample_t(B, generator, y.device, self.config.t_loc, self.config.t_scale).to(y.dtype)
        alpha = float(self.config.alpha)
        lw = self.loss_weights()
        if self.config.pred == "v":
            loss, fm, os_ = flow.fastfm_loss(self._out_pair(self.net_input(obs_norm)), x, y, t, alpha, lw)
            y_hat = None
        else:
            loss, fm, os_, y_hat = flow.fastfm_loss_x(self._out_pair(self.net_input(obs_norm)), x, y, t, alpha, lw)
        logs = {"fm": fm.detach(), "onestep": os_.detach()}
        w = float(self.config.consistency)
        if w > 0 and y_hat is not None:
            cons = self.consistency(obs_norm, y_hat)
            loss = loss + w * cons
            logs["consistency"] = cons.detach()
        return loss, logs


class FastFMPredictor(FlowPredictor):
    """One-step ("fast") conditional flow matching: FM loss + alpha * one-step loss; NFE 1 default."""

    name = "fastfm"


class FMPredictor(FlowPredictor):
    """Plain conditional flow matching (alpha = 0), any NFE."""

    name = "fm"

    def __init__(self, config: FlowConfig, timing, feature_names, normalizer):
        from exotraj.errors import ConfigError

        if config.alpha != 0:
            raise ConfigError(f"fm is plain flow matching (alpha = 0), got alpha = {config.alpha}; use fastfm")
        super().__init__(config, timing, feature_names, normalizer)
