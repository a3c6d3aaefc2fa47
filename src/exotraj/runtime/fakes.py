"""Stand-ins for tests and dry runs: a predictor without a model, a synthetic gait trial.

``exotraj run --model fake:extrapolate`` uses :class:`ExtrapolatingPredictor` (for exercising
the loop before a trained model exists; its trajectory is no prediction worth the name).
"""

from __future__ import annotations

import numpy as np

from exotraj.data.channels import ACTIVITY_CODE, FEATURE_PRESETS, HIP_ANGLE, HIP_VELOCITY, imu_channels
from exotraj.data.trial import Trial
from exotraj.errors import ExotrajError
from exotraj.timing import Timing


class ExtrapolatingPredictor:
    """Extrapolates the last observed angle with the last observed velocity, damped.

    Test hooks: ``latency_s`` (float, or a callable of the call index) sets
    ``simulated_latency_s`` for the virtual clock; ``raise_at`` raises on that call index;
    ``nan_at`` returns NaN on that call index.
    """

    needs_warmup = False  # call indices of the test hooks count from the loop's first request

    def __init__(self, timing: Timing | None = None, feature_names=None, latency_s=None,
                 raise_at: int | None = None, nan_at: int | None = None, damping_s: float = 0.1) -> None:
        self.timing = timing or Timing()
        self.feature_names = tuple(feature_names or FEATURE_PRESETS["kang-1imu"])
        self.latency_s = latency_s
        self.raise_at, self.nan_at = raise_at, nan_at
        self.calls = 0
        self.simulated_latency_s = None
        # a stand-in has no training recipe of its own: it reads the default pre-processing
        from exotraj.data.preprocess import PreprocessConfig

        self.preprocess = PreprocessConfig(features=self.feature_names)
        f = self.feature_names
        try:
            self._ia = [f.index(HIP_ANGLE["l"]), f.index(HIP_ANGLE["r"])]
            self._iv = [f.index(HIP_VELOCITY["l"]), f.index(HIP_VELOCITY["r"])]
        except ValueError:
            raise ExotrajError("ExtrapolatingPredictor needs hip angles and velocities among the features") from None
        dt = self.timing.dt
        m = np.arange(1, self.timing.pred_steps + 1) * dt
        self._tau = damping_s * (1 - np.exp(-m / damping_s))  # integral of exp(-t / damping)
        self._decay = np.exp(-m / damping_s)

    def predict(self, obs: np.ndarray, nfe=None, noise: str = "zero") -> np.ndarray:
        k = self.calls
        self.calls += 1
        lat = self.latency_s(k) if callable(self.latency_s) else self.latency_s
        self.simulated_latency_s = lat
        if self.raise_at is not None and k == self.raise_at:
            raise RuntimeError(f"injected inference failure at call {k}")
        obs = np.asarray(obs, dtype=np.float64)
        a = obs[:, -1, self._ia]  # [B, 2]
        v = obs[:, -1, self._iv]
        out = np.empty((obs.shape[0], self.timing.pred_steps, 4))
        out[:, :, :2] = a[:, None, :] + v[:, None, :] * self._tau[None, :, None]
        out[:, :, 2:] = v[:, None, :] * self._decay[None, :, None]
        if self.nan_at is not None and k == self.nan_at:
            out[:] = np.nan
        return out


def synthetic_gait_trial(duration_s: float = 6.0, fs: float = 200.0, stand_s: float = 1.0, freq_hz: float = 1.0,
                         offset_rad: tuple[float, float] = (0.05, -0.03), seed: int = 0, name: str = "synthetic",
                         subject: str = "S00") -> Trial:
    """Standing for ``stand_s`` then sinusoidal hip flexion (left/right in anti-phase), with IMU noise."""
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * fs))
    t = np.arange(n) / fs
    ramp = np.clip((t - stand_s) / 0.5, 0, 1)
    ph = 2 * np.pi * freq_hz * np.clip(t - stand_s, 0, None)
    amp = 0.4
    al = offset_rad[0] + amp * ramp * np.sin(ph)
    ar = offset_rad[1] + amp * ramp * np.sin(ph + np.pi)
    vl = np.gradient(al, 1 / fs)
    vr = np.gradient(ar, 1 / fs)
    ch = {HIP_ANGLE["l"]: al, HIP_ANGLE["r"]: ar, HIP_VELOCITY["l"]: vl, HIP_VELOCITY["r"]: vr}
    for i, c in enumerate(imu_channels("pelvis")):
        base = -9.81 if c.endswith("accel_y_m_s2") else 0.0
        ch[c] = base + 0.3 * np.sin(ph + i) * ramp + 0.01 * rng.standard_normal(n)
    act = np.where(t < stand_s, ACTIVITY_CODE["stand"], ACTIVITY_CODE["level"])
    return Trial(subject=subject, name=name, sample_rate_hz=fs, channels=ch, activity=act, source=name)
