"""LSTM regressor: patch embedding (``patch`` steps per LSTM step), stacked LSTM, last hidden
state -> MLP -> ``[T_p, 4]``."""

from __future__ import annotations

from torch import Tensor, nn

from exotraj.models.base import Predictor
from exotraj.models.configs import LSTMConfig
from exotraj.models.nets.layers import PatchEmbed


class LSTMPredictor(Predictor):
    name = "lstm"

    def __init__(self, config: LSTMConfig, timing, feature_names, normalizer):
        super().__init__(config, timing, feature_names, normalizer)
        c = config
        self.embed = PatchEmbed(self.n_net_inputs, timing.obs_steps, c.patch, c.hidden)
        self.lstm = nn.LSTM(c.hidden, c.hidden, num_layers=c.layers, batch_first=True,
                            dropout=c.dropout if c.layers > 1 else 0.0)
        self.head = nn.Sequential(nn.Linear(c.hidden, c.head_hidden), nn.GELU(),
                                  nn.Linear(c.head_hidden, timing.pred_steps * 4))

    def residual(self, obs_norm: Tensor, noise: Tensor | None = None) -> Tensor:
        h, _ = self.lstm(self.embed(self.net_input(obs_norm)))
        return self.head(h[:, -1]).reshape(-1, self.pred_steps, 4)
