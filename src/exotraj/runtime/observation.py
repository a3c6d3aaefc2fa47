"""Rolling causal observation window [T_o, F] built from sensor frames (SPEC section 1).

Samples are kept raw in a double-length ring (each written twice, so the latest ``T_o`` are
always one contiguous slice: no per-tick allocation). The standing calibration offset of each
hip angle is the median over the first ``calibration_s`` seconds of the session, restricted to
``stand`` samples when the device labels them, exactly as
:func:`exotraj.data.preprocess.calibration_offsets` does offline; it is subtracted from the
whole window when the window is read (offline subtracts it from the whole trial too). An input
low-pass, when the predictor was trained with one, runs causally sample by sample from the
first sample's steady state, as :func:`exotraj.data.preprocess.causal_lowpass`.
"""

from __future__ import annotations

import numpy as np

from exotraj.data.channels import ACTIVITY_CODE, DERIVED_CHANNELS, HIP_ANGLE, HIP_VELOCITY
from exotraj.data.preprocess import PreprocessConfig
from exotraj.errors import ExotrajError
from exotraj.timing import Timing

STAND = ACTIVITY_CODE["stand"]


class ObservationBuffer:
    def __init__(self, feature_names: tuple[str, ...], frame_channels: tuple[str, ...], timing: Timing,
                 preprocess: PreprocessConfig | None = None, sample_rate_hz: float | None = None) -> None:
        self.features = tuple(feature_names)
        self.frame_channels = tuple(frame_channels)
        missing = [c for c in (*self.features, HIP_ANGLE["l"], HIP_ANGLE["r"])
                   if c not in self.frame_channels and c not in DERIVED_CHANNELS]
        if missing:
            raise ExotrajError(f"the device does not provide channel(s) {sorted(set(missing))} that the "
                               f"predictor or controller needs; device channels: {list(self.frame_channels)}")
        self.cfg = preprocess or PreprocessConfig()
        self.timing = timing
        fs = sample_rate_hz or timing.rate_hz
        self.T = timing.obs_steps
        F = len(self.features)
        # derived channels (backward differences of a hip angle) are computed here sample by
        # sample, exactly as data.preprocess.feature_matrix does offline
        self.derived_cols = [(j, "lr".index(DERIVED_CHANNELS[c][1][-5])) for j, c in enumerate(self.features)
                             if c in DERIVED_CHANNELS and c not in self.frame_channels]
        self.feat_idx = np.array([self.frame_channels.index(DERIVED_CHANNELS[c][1])
                                  if c in DERIVED_CHANNELS and c not in self.frame_channels
                                  else self.frame_channels.index(c) for c in self.features], dtype=np.int64)
        self.angle_frame_idx = np.array([self.frame_channels.index(HIP_ANGLE[s]) for s in "lr"], dtype=np.int64)
        self.vel_frame_idx = (np.array([self.frame_channels.index(HIP_VELOCITY[s]) for s in "lr"], dtype=np.int64)
                              if all(HIP_VELOCITY[s] in self.frame_channels for s in "lr") else None)
        # feature columns that are hip angles get the calibration offset subtracted
        self.angle_feat_cols = [(j, 0 if c == HIP_ANGLE["l"] else 1) for j, c in enumerate(self.features)
                                if c in (HIP_ANGLE["l"], HIP_ANGLE["r"])]
        self.n_cal = max(1, int(round(self.cfg.calibration_s * fs))) if self.cfg.calibrate else 0
        self.dt = 1.0 / fs
        self._ring = np.zeros((2 * self.T, F))
        self._cal = np.zeros((max(self.n_cal, 1), 2))
        self._cal_act = np.zeros(max(self.n_cal, 1), dtype=np.int32)
        self._x = np.empty(F)
        self._sos = None
        if self.cfg.input_cutoff_hz is not None:
            from scipy import signal

            self._sos = signal.butter(self.cfg.input_order, self.cfg.input_cutoff_hz, fs=fs, output="sos")
            self._zi_unit = signal.sosfilt_zi(self._sos)
        self.state = np.zeros(4)
        self._prev_angle = np.zeros(2)
        self.reset()

    def reset(self) -> None:
        self.count = 0
        self.offsets = np.zeros(2)
        self.calibrated = not self.cfg.calibrate
        self._zi = None
        self._ring[:] = 0.0

    @property
    def ready(self) -> bool:
        return self.calibrated and self.count >= self.T

    def push(self, values: np.ndarray, activity: int = -1) -> None:
        """Append one sample (frame values in ``frame_channels`` order)."""
        x = self._x
        np.take(values, self.feat_idx, out=x)
        a = values[self.angle_frame_idx]
        for j, side in self.derived_cols:
            x[j] = (a[side] - self._prev_angle[side]) / self.dt if self.count > 0 else 0.0
        if self._sos is not None:
            from scipy import signal

            if self._zi is None:
                self._zi = self._zi_unit[:, :, None] * x[None, None, :]
            y, self._zi = signal.sosfilt(self._sos, x[None, :], axis=0, zi=self._zi)
            x[:] = y[0]
        i = self.count % self.T
        self._ring[i] = x
        self._ring[i + self.T] = x
        if not self.calibrated and self.count < self.n_cal:
            self._cal[self.count] = a
            self._cal_act[self.count] = activity
            if self.count + 1 == self.n_cal:
                stand = self._cal_act == STAND
                src = self._cal[stand] if stand.any() else self._cal
                self.offsets[:] = np.median(src, axis=0)
                self.calibrated = True
        self.count += 1
        # the controller's state: calibrated angle, device velocity (or a backward difference)
        st = self.state
        st[0] = a[0] - self.offsets[0]
        st[1] = a[1] - self.offsets[1]
        if self.vel_frame_idx is not None:
            st[2] = values[self.vel_frame_idx[0]]
            st[3] = values[self.vel_frame_idx[1]]
        else:
            st[2] = (a[0] - self._prev_angle[0]) / self.dt if self.count > 1 else 0.0
            st[3] = (a[1] - self._prev_angle[1]) / self.dt if self.count > 1 else 0.0
        self._prev_angle[:] = a

    def window_into(self, out: np.ndarray) -> np.ndarray:
        """Copy the latest T_o samples, calibrated, into ``out`` [T_o, F] (oldest first)."""
        if not self.ready:
            raise RuntimeError("observation window not ready")
        start = self.count % self.T  # the oldest sample of the latest T
        np.copyto(out, self._ring[start:start + self.T], casting="same_kind")
        for j, s in self.angle_feat_cols:
            out[:, j] -= self.offsets[s]
        return out
