"""Metrics against hand-computed values."""

import numpy as np
import pytest

from exotraj.control.metrics import (PROFILE_POINTS, comfort, cycle_metrics, phase_shift, robustness,
                                     segment_gait_cycles, smoothness_rms, time_normalise)


def test_srms_of_a_sinusoid_is_its_third_difference_amplitude():
    # third difference of sin(w i) = (2 sin(w/2))^3 * sin(w i + 3w/2 - 3pi/2 ...): amplitude 8 sin^3(w/2)
    w, A = 0.05, 10.0
    u = A * np.sin(w * np.arange(20000))
    expected = A * 8 * np.sin(w / 2) ** 3 / np.sqrt(2)  # RMS of a sinusoid of that amplitude
    assert smoothness_rms(u) == pytest.approx(expected, rel=1e-3)


def test_srms_of_polynomials():
    i = np.arange(50.0)
    assert smoothness_rms(3 * i**2 - i + 4) == pytest.approx(0.0, abs=1e-9)  # quadratics: zero jerk
    assert smoothness_rms(i**3) == pytest.approx(6.0)  # third difference of i^3 is 3! = 6
    two = np.c_[i**3, 2 * i**3]
    assert smoothness_rms(two) == pytest.approx(np.sqrt(36 + 144))


def test_comfort_and_robustness_formulas():
    assert comfort(0.0, 0.0) == pytest.approx(1.0)
    # the paper's numbers: MPC 8.38 / 0.02 -> 0.95, PD 15.76 / 0.09 -> 0.88
    assert comfort(8.38, 0.02) == pytest.approx(0.95, abs=0.005)
    assert comfort(15.76, 0.09) == pytest.approx(0.88, abs=0.005)
    a = np.zeros(PROFILE_POINTS)
    assert robustness(a, a, 0.9, 0.9) == pytest.approx(1.0)
    b = a.copy()
    b[0] = 10.0
    assert robustness(b, a, 0.9, 0.8) == pytest.approx(0.6 * np.exp(-0.1) + 0.4 * np.exp(-0.1))


def _gait(n_cycles=6, period=200, offset=0):
    t = np.arange(n_cycles * period)
    return np.cos(2 * np.pi * (t - offset) / period), period  # flexion peaks at offset + k period


def test_segmentation_finds_the_cycles():
    y, period = _gait(offset=50)
    cyc = segment_gait_cycles(y, dt=0.005)
    np.testing.assert_array_equal(cyc, [[50 + k * period, 50 + (k + 1) * period] for k in range(5)])


def test_phase_shift_of_a_known_lag():
    y, period = _gait(2)
    # torque ~ velocity, zero at the extension peak (phase 0.5); delayed by 10 samples = 0.05 cycle
    t = np.arange(len(y))
    u = -np.sin(2 * np.pi * (t - 10) / period)
    assert phase_shift(y[:period], u[:period]) == pytest.approx(10 / period, abs=1e-3)
    assert phase_shift(y[:period], -np.sin(2 * np.pi * t[:period] / period)) == pytest.approx(0.0, abs=1e-3)
    assert phase_shift(y[:period], np.ones(period)) == 1.0  # no zero crossing: worst


def test_cycle_metrics_and_profiles():
    y, period = _gait(offset=50)
    u = 5 * -np.sin(2 * np.pi * (np.arange(len(y)) - 50) / period)
    cyc = segment_gait_cycles(y, 0.005)
    m = cycle_metrics(y, u, cyc)
    assert m.torque_profiles.shape == (5, PROFILE_POINTS)
    np.testing.assert_allclose(m.t_shift, 0.0, atol=1e-3)
    np.testing.assert_allclose(m.torque_profiles[0], 5 * -np.sin(2 * np.pi * np.linspace(0, 1, PROFILE_POINTS)),
                               atol=2e-3)
    assert time_normalise(np.arange(11.0), 0, 10, 3).tolist() == [0.0, 5.0, 10.0]
