"""Transformer regressor (TF baseline): the flow network's encoder, and a decoder over T_p learned
query tokens cross-attending to the condition; no noise, no t."""

from __future__ import annotations

from torch import Tensor

from exotraj.models.base import Predictor
from exotraj.models.configs import TransformerConfig
from exotraj.models.nets.fm_transformer import EncoderDecoderNet


class TransformerPredictor(Predictor):
    name = "transformer"

    def __init__(self, config: TransformerConfig, timing, feature_names, normalizer):
        super().__init__(config, timing, feature_names, normalizer)
        c = config
        self.net = EncoderDecoderNet(self.n_net_inputs, timing.obs_steps, timing.pred_steps, c.d_model, c.n_heads,
                                     c.enc_layers, c.dec_layers, c.d_ff, c.dropout, c.patch, None, recent=c.recent)

    def residual(self, obs_norm: Tensor, noise: Tensor | None = None) -> Tensor:
        return self.net.decode(None, None, self.net.encode(self.net_input(obs_norm)))
