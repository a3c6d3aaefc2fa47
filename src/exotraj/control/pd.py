"""PD baseline (paper Section 5.3, "Comfort"): torque from the error between the reference
``L`` steps ahead (L = usage steps, 20 = 100 ms) and the current measured state.

``u = Kp (y_ref,L - y) + Kd (y'_ref,L - y')`` per joint, clipped to the actuator's torque bounds.
The paper's derivative term acts on the error's rate; with a state that holds the velocity,
that rate is the velocity error used here.
"""

from __future__ import annotations

import numpy as np

from exotraj.control.config import PDConfig
from exotraj.errors import ConfigError
from exotraj.timing import Timing


class PDLaw:
    """``torque(state, reference) -> (2,)``; stateless."""

    def __init__(self, config: PDConfig | None = None, timing: Timing | None = None) -> None:
        self.config = config or PDConfig()
        self.timing = timing or Timing()
        self.lookahead = self.config.lookahead if self.config.lookahead is not None else self.timing.usage_steps
        self.ref_steps = self.lookahead + 1  # row 0 is now

    def torque(self, state: np.ndarray, reference: np.ndarray) -> np.ndarray:
        if reference.shape[0] < self.ref_steps:
            raise ConfigError(f"PD needs a reference of >= {self.ref_steps} rows (lookahead {self.lookahead}), "
                              f"got {reference.shape[0]}")
        e = reference[self.lookahead] - state  # [e_y_l, e_y_r, e_v_l, e_v_r]
        u = self.config.kp * e[:2] + self.config.kd * e[2:]
        lo, hi = self.config.torque_bounds
        return np.clip(u, lo, hi)
