"""The always-on safety layer between the controller and the device (SPEC section 6).

Every torque that reaches a device passes :meth:`SafetyLayer.filter`, whose output is, at every
tick, within ``[-limit, limit]`` and within ``rate_limit * dt`` of the previous output, whatever
the controller returned (NaN included). A fault (bad or stale sensor, crashed or late worker,
controller NaN, stop request) latches: torque fades from its value at the fault to exactly zero
within ``fade_s`` and stays there; the reason is kept in ``events`` as ``{tick, reason}``.
A *hold* (no reference yet, new session) fades the same way but does not latch: assistance
resumes, ramped in over ``ramp_in_s``, when the controller has a reference again.
"""

from __future__ import annotations

import math

import numpy as np

from exotraj.data.channels import HIP_ANGLE
from exotraj.runtime.config import SafetyConfig

OK, HOLD, FADING, FAULT = 0, 1, 2, 3
STATE_NAMES = {OK: "ok", HOLD: "hold", FADING: "fading", FAULT: "fault"}


def _range_for(name: str, cfg: SafetyConfig) -> float | None:
    if name.endswith("_rad") and "angle" in name:
        return cfg.angle_range_rad
    if "gyro" in name:
        return cfg.gyro_range_rad_s
    if "velocity" in name:
        return cfg.velocity_range_rad_s
    if name.endswith("_m_s2"):
        return cfg.accel_range_m_s2
    return None


class SafetyLayer:
    def __init__(self, cfg: SafetyConfig, dt: float, channels: tuple[str, ...] | list[str] = ()) -> None:
        self.cfg = cfg
        self.dt = float(dt)
        self.limit = cfg.torque_limit_nm
        self.max_step = cfg.rate_limit_nm_s * self.dt
        self.fade_ticks = max(1, int(math.ceil(cfg.fade_s / self.dt - 1e-9)))
        self.ramp_ticks = int(round(cfg.ramp_in_s / self.dt))
        self.stale_ticks = max(1, int(round(cfg.stale_timeout_s / self.dt)))
        self.events: list[dict] = []  # faults: {tick, reason}
        self.notes: list[dict] = []  # holds (new session, no reference) and derating, not faults
        self.fault_reason: str | None = None
        self._out = np.zeros(2)
        self._u = np.zeros(2)
        self._fade_from = np.zeros(2)
        self._fade_k = 0
        self._fading = False
        self._hold = True
        self._ramp_k = 0
        self._bound = self.limit
        self._rms2 = 0.0
        self._derated = False
        self._alpha = self.dt / cfg.thermal_tau_s if cfg.thermal_tau_s > 0 else 0.0
        self.set_channels(channels)

    # -- sensors ---------------------------------------------------------------------------------
    def set_channels(self, channels) -> None:
        self.channels = tuple(channels)
        ranges = [_range_for(c, self.cfg) for c in self.channels]
        self._range_idx = np.array([i for i, r in enumerate(ranges) if r is not None], dtype=np.int64)
        self._range_val = np.array([r for r in ranges if r is not None], dtype=np.float64)
        self._angle_idx = np.array([self.channels.index(c) for c in HIP_ANGLE.values() if c in self.channels],
                                   dtype=np.int64)
        self._prev_angle = np.full(len(self._angle_idx), np.nan)
        self._last_new_tick: int | None = None

    def reset_sensor_history(self) -> None:
        """Forget the previous sample (a new session: no jump check across the boundary)."""
        self._prev_angle[:] = np.nan

    def check_frame(self, values: np.ndarray | None, tick: int, new: bool) -> bool:
        """Check one tick's sensor values; ``new`` False when no new sample arrived. True if usable."""
        if not new or values is None:
            if self._last_new_tick is not None and tick - self._last_new_tick >= self.stale_ticks:
                self.fault(tick, f"sensor_stale: no new sample for {(tick - self._last_new_tick) * self.dt * 1e3:.0f} ms")
            elif self._last_new_tick is None and tick >= self.stale_ticks * 50:
                self.fault(tick, "sensor_stale: no sample received")
            return False
        self._last_new_tick = tick
        if not np.isfinite(values).all():
            bad = [self.channels[i] for i in np.flatnonzero(~np.isfinite(values))] if self.channels else []
            self.fault(tick, f"sensor_nan: {','.join(bad[:4]) or 'value'}")
            return False
        if len(self._range_idx):
            v = values[self._range_idx]
            over = np.abs(v) > self._range_val
            if over.any():
                j = int(np.flatnonzero(over)[0])
                self.fault(tick, f"sensor_range: {self.channels[self._range_idx[j]]}={v[j]:.3g}")
                return False
        if len(self._angle_idx):
            a = values[self._angle_idx]
            d = np.abs(a - self._prev_angle)
            self._prev_angle[:] = a
            if (d > self.cfg.angle_jump_rad).any():  # NaN (first sample) compares False
                j = int(np.nanargmax(d))
                self.fault(tick, f"sensor_jump: {self.channels[self._angle_idx[j]]} moved {d[j]:.3g} rad in one step")
                return False
        return True

    # -- faults and holds ------------------------------------------------------------------------
    @property
    def faulted(self) -> bool:
        return self.fault_reason is not None

    @property
    def state(self) -> int:
        if self.fault_reason is not None:
            return FAULT if not self._fading else FADING
        if self._hold:
            return HOLD
        return OK

    @property
    def faded_out(self) -> bool:
        """True once a latched fault has brought the output to exactly zero."""
        return self.faulted and not self._fading

    def _start_fade(self) -> None:
        if not self._fading:
            self._fading = True
            self._fade_from[:] = self._out
            self._fade_k = 0

    def fault(self, tick: int, reason: str) -> None:
        """Latch a fault (the first reason is kept; later ones are recorded too)."""
        if self.fault_reason is None:
            self.fault_reason = reason
            self._start_fade()
            self.events.append({"tick": int(tick), "reason": reason})
        elif len(self.events) < 100 and self.events[-1]["reason"].split(":")[0] != reason.split(":")[0]:
            self.events.append({"tick": int(tick), "reason": reason})

    def rearm(self, tick: int, reason: str) -> bool:
        """Clear a latched fault once it has faded out (a replay's next trial, if configured)."""
        if self.fault_reason is None or self._fading or self.fault_reason.startswith("stop_requested"):
            return False
        self.event(tick, f"rearm after {self.fault_reason.split(':')[0]}: {reason}")
        self.fault_reason = None
        self._hold = True
        self._prev_angle[:] = np.nan
        self._last_new_tick = tick
        return True

    def stop(self, tick: int, reason: str = "stop_requested") -> None:
        self.fault(tick, reason)

    def hold(self, tick: int, reason: str | None = None) -> None:
        """No valid command (no reference yet): fade to zero, resume later with a ramp-in."""
        if not self._hold:
            self._hold = True
            self._start_fade()
            if reason:
                self.event(tick, f"hold: {reason}")

    def event(self, tick: int, reason: str) -> None:
        if len(self.notes) < 1000:
            self.notes.append({"tick": int(tick), "reason": reason})

    # -- torque ----------------------------------------------------------------------------------
    def filter(self, u: np.ndarray | None, tick: int) -> np.ndarray:
        """The torque to send this tick (a view valid until the next call)."""
        out = self._out
        prev0, prev1 = float(out[0]), float(out[1])
        if u is not None and self.fault_reason is None:
            u0, u1 = float(u[0]), float(u[1])
            if not (math.isfinite(u0) and math.isfinite(u1)):
                self.fault(tick, "controller_nan: non-finite torque")
                u = None
        active = u is not None and self.fault_reason is None
        if active and self._hold:
            self._hold = False
            self._fading = False
            self._ramp_k = 0
        if self._fading:
            self._fade_k += 1
            s = min(1.0, self._fade_k / self.fade_ticks)
            w = (1.0 - s) if self.cfg.fade_shape == "linear" else 0.5 * (1.0 + math.cos(math.pi * s))
            t0, t1 = self._fade_from[0] * w, self._fade_from[1] * w
            if s >= 1.0:
                t0 = t1 = 0.0
                self._fading = False
        elif active:
            g = 1.0
            if self._ramp_k < self.ramp_ticks:
                self._ramp_k += 1
                g = self._ramp_k / self.ramp_ticks
            t0, t1 = u0 * g, u1 * g
        else:
            t0 = t1 = 0.0
        # Continuous rating: derate the clamp while the moving RMS exceeds it.
        if self._alpha:
            self._rms2 += self._alpha * (0.5 * (prev0 * prev0 + prev1 * prev1) - self._rms2)
            rms = math.sqrt(self._rms2)
            if not self._derated and rms > self.cfg.continuous_torque_nm:
                self._derated = True
                self.event(tick, f"derate: torque RMS {rms:.2f} N m above continuous rating")
            elif self._derated and rms < 0.9 * self.cfg.continuous_torque_nm:
                self._derated = False
        target = min(self.cfg.continuous_torque_nm, self.limit) if self._derated else self.limit
        b = self._bound
        b = max(target, b - self.max_step) if target < b else target
        self._bound = b
        # Rate limit, then clamp (a clamp never increases the step from a value inside the bounds).
        ms = self.max_step
        t0 = min(max(t0, prev0 - ms), prev0 + ms)
        t1 = min(max(t1, prev1 - ms), prev1 + ms)
        out[0] = min(max(t0, -b), b)
        out[1] = min(max(t1, -b), b)
        self._u[:] = out
        return out

    @property
    def output(self) -> np.ndarray:
        return self._out
