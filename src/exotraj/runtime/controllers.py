"""Controller lookup for the loop: :func:`exotraj.control.controller.make_controller` when it is
installed, otherwise a minimal PD (SPEC section 4's baseline) so the runtime can be exercised."""

from __future__ import annotations

import numpy as np

from exotraj.timing import Timing


class SimplePD:
    """u = Kp (y_ref - y) + Kd (y_dot_ref - y_dot) on the reference's last row (the look-ahead)."""

    name = "pd-fallback"

    def __init__(self, timing: Timing, kp: float = 20.0, kd: float = 0.005) -> None:
        self.kp, self.kd = kp, kd
        self.ref_steps = timing.horizon + 1
        self._u = np.zeros(2)

    def reset(self) -> None:
        self._u[:] = 0.0

    def step(self, state: np.ndarray, reference: np.ndarray) -> np.ndarray:
        r = reference[-1]
        self._u[0] = self.kp * (r[0] - state[0]) + self.kd * (r[2] - state[2])
        self._u[1] = self.kp * (r[1] - state[1]) + self.kd * (r[3] - state[3])
        return self._u


def get_controller(name: str, timing: Timing, config: dict | None = None):
    """``(controller, name)``; falls back to :class:`SimplePD` only while exotraj.control lacks it."""
    try:
        from exotraj.control.controller import make_controller
    except ModuleNotFoundError as e:
        if e.name not in ("exotraj.control.controller",):
            raise
        return SimplePD(timing, **(config or {})), "pd-fallback"
    if name == "mpc" and config is None:
        from exotraj.control.config import MPCConfig

        # bounded work per 5 ms tick: at most 1 ms in the active-set path, no DAQP fallback
        config = MPCConfig(qp_fallback=False, time_budget_ms=1.0)
    return make_controller(name, timing, config), name
