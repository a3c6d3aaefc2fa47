"""The timing parameters of the whole pipeline, named once (SPEC section 1, paper Fig. 3).

Every module that needs dt, T_o, T_p, L, N or the latency compensation takes a
:class:`Timing` instead of repeating literals.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from exotraj.errors import ConfigError


@dataclass(frozen=True)
class Timing:
    """Control period and window lengths, in steps of ``dt`` seconds.

    - ``dt``: control period (5 ms, 200 Hz).
    - ``obs_steps`` (T_o): past steps the predictor observes.
    - ``pred_steps`` (T_p): future steps it predicts.
    - ``usage_steps`` (L): predicted steps the controller may use.
    - ``horizon`` (N): MPC horizon.
    - ``latency_steps`` (i): inference latency compensation.
    """

    dt: float = 0.005
    obs_steps: int = 250
    pred_steps: int = 40
    usage_steps: int = 20
    horizon: int = 15
    latency_steps: int = 1

    def __post_init__(self) -> None:
        if not (self.dt > 0):
            raise ConfigError(f"timing.dt must be > 0 seconds, got {self.dt!r}")
        for name in ("obs_steps", "pred_steps", "usage_steps", "horizon"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ConfigError(f"timing.{name} must be a positive integer, got {v!r}")
        if not isinstance(self.latency_steps, int) or self.latency_steps < 0:
            raise ConfigError(f"timing.latency_steps must be an integer >= 0, got {self.latency_steps!r}")
        if self.usage_steps > self.pred_steps:
            raise ConfigError(
                f"timing.usage_steps (L={self.usage_steps}) must not exceed pred_steps (T_p={self.pred_steps})"
            )
        if self.horizon >= self.usage_steps:
            raise ConfigError(
                f"timing.horizon (N={self.horizon}) must be below usage_steps (L={self.usage_steps}): "
                "a prediction serves L - N control steps"
            )
        if self.latency_steps >= self.usage_steps - self.horizon:
            raise ConfigError(
                f"timing.latency_steps (i={self.latency_steps}) must be below L - N = "
                f"{self.usage_steps - self.horizon}"
            )

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.dt

    @property
    def steps_per_prediction(self) -> int:
        """Control steps one prediction serves: L - N (paper Fig. 3)."""
        return self.usage_steps - self.horizon

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Timing":
        return cls(**d)
