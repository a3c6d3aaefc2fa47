"""Comfort and robustness metrics of torque profiles (paper Eqs. 22-25, SPEC section 5).

- ``smoothness_rms``: S_rms, the RMS of the torque's third difference
  ``u_{i+3} - 3 u_{i+2} + 3 u_{i+1} - u_i`` (Eq. 22; the paper prints "- 3 u_i", a typo).
- ``segment_gait_cycles``: cycles between successive flexion peaks of the hip angle.
- ``phase_shift``: T_shift = |Phi_y - Phi_a| (Eq. 23), gait-cycle fractions of the angle peak at
  the stance-to-swing transition (maximum extension, the angle MINIMUM with flexion positive)
  and of the torque zero crossing nearest to it.
- ``comfort``: C_mpc = 0.5 exp(-0.01 S_rms) + 0.5 exp(-T_shift) (Eq. 24).
- ``robustness``: R_mpc = 0.6 exp(-0.01 ||a_d - a_p||_2) + 0.4 exp(-|C_d - C_p|) (Eq. 25), a_*
  being torque profiles of one gait cycle time-normalised to ``PROFILE_POINTS`` samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import find_peaks

PROFILE_POINTS = 101  # 0..100 % of the gait cycle

# Eq. 24-25 coefficients (paper: lambda_r = lambda_t = 0.5, omega_r = 0.01, omega_t = 1;
# lambda_a = 0.6, lambda_c = 0.4, omega_a = 0.01, omega_c = 1)
LAMBDA_R, OMEGA_R, LAMBDA_T, OMEGA_T = 0.5, 0.01, 0.5, 1.0
LAMBDA_A, OMEGA_A, LAMBDA_C, OMEGA_C = 0.6, 0.01, 0.4, 1.0


def smoothness_rms(u: np.ndarray) -> float:
    """S_rms (Eq. 22) of torques ``u`` (T,) or (T, joints): sqrt(mean_i ||third difference_i||^2)."""
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    if len(u) < 4:
        raise ValueError(f"S_rms needs at least 4 torque samples, got {len(u)}")
    s = u[3:] - 3.0 * u[2:-1] + 3.0 * u[1:-2] - u[:-3]
    return float(np.sqrt(np.mean(np.sum(s * s, axis=1))))


def comfort(s_rms, t_shift):
    """C_mpc (Eq. 24)."""
    return LAMBDA_R * np.exp(-OMEGA_R * np.asarray(s_rms)) + LAMBDA_T * np.exp(-OMEGA_T * np.asarray(t_shift))


def robustness(a_d: np.ndarray, a_p: np.ndarray, c_d, c_p):
    """R_mpc (Eq. 25) from disturbed / clean profiles (..., PROFILE_POINTS) and comforts."""
    dist = np.linalg.norm(np.asarray(a_d) - np.asarray(a_p), axis=-1)
    return LAMBDA_A * np.exp(-OMEGA_A * dist) + LAMBDA_C * np.exp(-OMEGA_C * np.abs(np.asarray(c_d) - np.asarray(c_p)))


def segment_gait_cycles(angle: np.ndarray, dt: float, *, min_period_s: float = 0.6,
                        max_period_s: float = 2.5, min_range: float | None = None) -> np.ndarray:
    """Gait cycles ``(start, end)`` (n, 2), end exclusive, between successive flexion peaks.

    A peak must stand out by ``min_range`` rad (default: 40 % of the trial's 5-95 % angle range,
    at least 0.1 rad), peaks are at least ``min_period_s`` apart, cycles longer than
    ``max_period_s`` (pauses, turns) are dropped.
    """
    angle = np.asarray(angle, dtype=float)
    if min_range is None:
        lo, hi = np.percentile(angle, [5, 95])
        min_range = max(0.1, 0.4 * (hi - lo))
    peaks, _ = find_peaks(angle, distance=max(1, int(min_period_s / dt)), prominence=min_range)
    if len(peaks) < 2:
        return np.zeros((0, 2), dtype=int)
    cyc = np.c_[peaks[:-1], peaks[1:]]
    length = (cyc[:, 1] - cyc[:, 0]) * dt
    keep = (length >= min_period_s) & (length <= max_period_s)
    cyc = cyc[keep]
    # a valid cycle has one clear extension trough between its flexion peaks
    ok = [angle[s:e].max() - angle[s:e].min() >= min_range for s, e in cyc]
    return cyc[np.asarray(ok, dtype=bool)] if len(cyc) else cyc


def phase_shift(angle_cycle: np.ndarray, torque_cycle: np.ndarray) -> float:
    """T_shift (Eq. 23) of one cycle: |phase of max extension - phase of the nearest torque zero crossing|.

    Zero crossings are located by linear interpolation; a cycle without one scores 1 (the worst).
    """
    n = len(angle_cycle)
    k = int(np.argmin(angle_cycle))
    u = np.asarray(torque_cycle, dtype=float)
    sgn = np.signbit(u)
    idx = np.nonzero(sgn[1:] != sgn[:-1])[0]
    if len(idx) == 0:
        return 1.0
    frac = u[idx] / (u[idx] - u[idx + 1])  # crossing between idx and idx + 1
    zc = idx + np.where(np.isfinite(frac), frac, 0.0)
    zc_near = zc[np.argmin(np.abs(zc - k))]
    return float(abs(k - zc_near) / n)


def time_normalise(x: np.ndarray, start: int, end: int, points: int = PROFILE_POINTS) -> np.ndarray:
    """Samples ``x[start:end+1]`` (the cycle and its closing sample) resampled to 0..100 %."""
    seg = np.asarray(x[start : end + 1], dtype=float)
    return np.interp(np.linspace(0, len(seg) - 1, points), np.arange(len(seg)), seg)


@dataclass(frozen=True)
class CycleMetrics:
    """Per-cycle metrics of one joint's torque: arrays of length n_cycles (profiles (n, 101))."""

    s_rms: np.ndarray
    t_shift: np.ndarray
    comfort: np.ndarray
    torque_profiles: np.ndarray
    angle_profiles: np.ndarray


def cycle_metrics(angle: np.ndarray, torque: np.ndarray, cycles: np.ndarray) -> CycleMetrics:
    """S_rms, T_shift, C_mpc and time-normalised profiles for each gait cycle of one joint."""
    s, t, a, y = [], [], [], []
    for st, en in cycles:
        s.append(smoothness_rms(torque[st:en]))
        t.append(phase_shift(angle[st:en], torque[st:en]))
        a.append(time_normalise(torque, st, en))
        y.append(time_normalise(angle, st, en))
    s_arr, t_arr = np.asarray(s), np.asarray(t)
    shape = (0, PROFILE_POINTS)
    return CycleMetrics(s_arr, t_arr, comfort(s_arr, t_arr) if len(s) else np.zeros(0),
                        np.asarray(a) if a else np.zeros(shape), np.asarray(y) if y else np.zeros(shape))
