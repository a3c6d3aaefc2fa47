"""The ``linear`` predictor: closed-form ridge regression, the anchored head with no network.

It predicts the change from the last observed hip angle as a linear function of the newest
``lin_lags`` input steps (relative to the last one, plus the last one), fitted in closed form
with the strength chosen on the validation block (:func:`exotraj.models.head.fit_head`). It is
the floor that every learned model must beat, and a fallback for a weak computer.
"""

from __future__ import annotations

from torch import Tensor

from exotraj.models.base import Predictor
from exotraj.models.configs import LinearConfig


class LinearPredictor(Predictor):
    name = "linear"
    closed_form = True

    def __init__(self, config: LinearConfig, timing, feature_names, normalizer):
        super().__init__(config, timing, feature_names, normalizer)

    def residual(self, obs_norm: Tensor, noise: Tensor | None = None) -> Tensor:
        return obs_norm.new_zeros((obs_norm.shape[0], self.pred_steps, 4))
