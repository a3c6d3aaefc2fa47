"""TCN regressor: causal dilated residual convolution blocks over patch embeddings; the last
step's features -> MLP -> ``[T_p, 4]``."""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

from exotraj.models.base import Predictor
from exotraj.models.configs import TCNConfig
from exotraj.models.nets.layers import PatchEmbed


class CausalBlock(nn.Module):
    def __init__(self, ch: int, kernel: int, dilation: int, dropout: float):
        super().__init__()
        self.pad = (kernel - 1) * dilation
        self.c1 = nn.Conv1d(ch, ch, kernel, dilation=dilation)
        self.c2 = nn.Conv1d(ch, ch, kernel, dilation=dilation)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        h = self.drop(F.gelu(self.c1(F.pad(x, (self.pad, 0)))))
        h = self.drop(F.gelu(self.c2(F.pad(h, (self.pad, 0)))))
        return x + h


class TCNPredictor(Predictor):
    name = "tcn"

    def __init__(self, config: TCNConfig, timing, feature_names, normalizer):
        super().__init__(config, timing, feature_names, normalizer)
        c = config
        self.embed = PatchEmbed(self.n_net_inputs, timing.obs_steps, c.patch, c.channels)
        self.blocks = nn.Sequential(*(CausalBlock(c.channels, c.kernel, 2 ** i, c.dropout) for i in range(c.levels)))
        self.head = nn.Sequential(nn.Linear(c.channels, c.head_hidden), nn.GELU(),
                                  nn.Linear(c.head_hidden, timing.pred_steps * 4))

    def residual(self, obs_norm: Tensor, noise: Tensor | None = None) -> Tensor:
        h = self.blocks(self.embed(self.net_input(obs_norm)).transpose(1, 2))
        return self.head(h[:, :, -1]).reshape(-1, self.pred_steps, 4)
