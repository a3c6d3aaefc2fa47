"""Human-exoskeleton co-simulation: conservation, zero-torque tracking, metrics, reproducibility."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exotraj.control.config import MPCConfig
from exotraj.errors import ExotrajError
from exotraj.evaluation.cosim import (
    CosimConfig,
    PlantConfig,
    extra_crossings_per_cycle,
    hf_power_ratio,
    inverse_dynamics,
    simulate,
    verlet_tick,
    zero_crossings,
)
from exotraj.timing import Timing

TIMING = Timing()


def gait(seconds: float = 4.0, f: float = 0.9, dt: float = TIMING.dt) -> np.ndarray:
    """A smooth bilateral hip trajectory (T, 4), right = left half a cycle later."""
    t = np.arange(int(seconds / dt)) * dt
    w = 2 * np.pi * f

    def side(phase):
        a = 0.1 + 0.4 * np.sin(w * t + phase) + 0.06 * np.sin(2 * w * t + 2 * phase)
        v = 0.4 * w * np.cos(w * t + phase) + 0.12 * w * np.cos(2 * w * t + 2 * phase)
        return a, v

    (al, vl), (ar, vr) = side(0.0), side(np.pi)
    return np.stack([al, ar, vl, vr], axis=1)


def test_plant_parameters_come_from_the_control_config():
    m = MPCConfig()
    p = PlantConfig.preset("rigid")
    assert (p.inertia, p.damping, p.gravity) == (m.inertia, m.damping, m.gravity)
    q = PlantConfig.preset("interaction")
    assert (q.load_T0, q.load_K0, q.load_K1) == (m.T0, m.K0, m.K1)
    with pytest.raises(ExotrajError, match="unknown plant"):
        PlantConfig.preset("jelly")


@pytest.mark.parametrize("substeps,tol", [(10, 1e-5), (1, 2e-3)])
def test_free_pendulum_conserves_energy(substeps, tol):
    """u = 0, no human: Stoermer-Verlet keeps the pendulum energy up to O(h^2), with no drift."""
    p = PlantConfig.preset("rigid")
    y, v = np.array([0.5, -0.3]), np.array([0.0, 2.0])
    e0 = p.energy(y, v)
    worst = 0.0
    for _ in range(int(3.0 / TIMING.dt)):  # 3 s, ~3.6 oscillations
        y, v = verlet_tick(p, y, v, np.zeros(2), TIMING.dt, substeps)
        worst = max(worst, float(np.max(np.abs(p.energy(y, v) - e0) / e0)))
    assert worst < tol


def test_inverse_dynamics_drives_the_plant_along_the_recording():
    rec = gait(2.0)
    p = PlantConfig.preset("rigid")
    u = inverse_dynamics(p, rec, TIMING.dt)
    acc = np.gradient(rec[:, 2:], TIMING.dt, axis=0)
    np.testing.assert_allclose(p.accel(rec[:, :2], rec[:, 2:], u), acc, atol=1e-9)


@pytest.mark.parametrize("plant", ["rigid", "interaction"])
def test_zero_exo_torque_leaves_the_human_tracking_the_recording(plant):
    rec = gait(4.0)
    r = simulate(rec, "zero", TIMING, CosimConfig(plant=plant))
    assert np.all(r.u_exo == 0)
    assert r.metrics["angle_rmse_rad"] < 0.01  # rad
    assert r.metrics["velocity_rmse_rad_s"] < 0.1
    # the human then supplies (almost exactly) the recording's inverse dynamics
    ff = inverse_dynamics(PlantConfig.preset(plant), rec, TIMING.dt)
    assert np.sqrt(np.mean((r.u_human - ff) ** 2)) < 0.05 * np.sqrt(np.mean(ff ** 2)) + 0.02


def test_oscillation_metrics_on_hand_made_signals():
    fs, f = 200.0, 1.0
    t = np.arange(int(5 * fs)) / fs
    clean = np.sin(2 * np.pi * f * t + 0.3)  # 2 zero crossings per cycle
    cycles = np.array([[int(k * fs), int((k + 1) * fs)] for k in range(5)])
    assert extra_crossings_per_cycle(clean, cycles) == 0.0
    # ripple that only matters near the zero crossings: 20 Hz, amplitude 0.2
    ripple = clean + 0.2 * np.sin(2 * np.pi * 20 * t)
    assert extra_crossings_per_cycle(ripple, cycles) >= 2.0
    assert zero_crossings(np.array([1.0, 0.0, -1.0, 0.0, 1.0])) == 2  # zeros do not count twice
    assert hf_power_ratio(clean, fs) < 1e-3
    assert hf_power_ratio(np.sin(2 * np.pi * f * t) + np.sin(2 * np.pi * 20 * t), fs) == pytest.approx(0.5, abs=0.01)


def test_seeded_reproducibility():
    rec = gait(1.5)
    a = simulate(rec, "pd", TIMING, CosimConfig(plant="interaction", seed=3))
    b = simulate(rec, "pd", TIMING, CosimConfig(plant="interaction", seed=3))
    c = simulate(rec, "pd", TIMING, CosimConfig(plant="interaction", seed=4))
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_array_equal(a.u_exo, b.u_exo)
    assert a.metrics == b.metrics
    assert not np.array_equal(a.u_exo, c.u_exo)


def test_mpc_and_pd_run_coupled_and_metrics_are_finite():
    rec = gait(3.0)
    cfg = CosimConfig(plant="interaction")
    runs = {c: simulate(rec, c, TIMING, cfg, predictor=p) for c, p in (("pd", "cv"), ("mpc", "oracle"))}
    for r in runs.values():
        assert r.state.shape == rec.shape and r.u_exo.shape == (len(rec), 2)
        for k in ("angle_rmse_rad", "exo_s_rms", "exo_hf_power_ratio", "human_rms_Nm"):
            assert math.isfinite(r.metrics[k])
        assert np.all(np.abs(r.u_exo) <= 15.0 + 1e-9)  # actuator bounds
    with pytest.raises(ExotrajError, match="unknown controller"):
        simulate(rec, "bangbang", TIMING, cfg)


def test_model_predictor_sees_simulated_hips_and_recorded_imu():
    from exotraj.data.channels import FEATURE_PRESETS
    from exotraj.evaluation.cosim import model_predictor

    names = FEATURE_PRESETS["kang-1imu"]  # hip angles, hip velocities, 6 pelvis IMU channels
    seen = []

    class Fake:
        feature_names = names
        timing = TIMING

        def predict(self, obs):
            seen.append(obs.copy())
            last = obs[0, -1]
            return np.repeat(np.r_[last[:2], last[2:4]][None, None], TIMING.pred_steps, axis=1)

    rec = gait(1.5)  # 300 ticks > T_o = 250
    feats = np.tile(np.arange(len(names), dtype=np.float32) + 100.0, (len(rec), 1))
    r = simulate(rec, "pd", TIMING, CosimConfig(plant="interaction", seed=1),
                 predictor=model_predictor(Fake(), feats, names), predictor_name="model")
    assert r.predictor == "model" and seen
    obs = seen[-1][0]
    assert obs.shape == (TIMING.obs_steps, len(names))
    np.testing.assert_array_equal(obs[:, 4:], feats[: TIMING.obs_steps, 4:])  # IMU from the recording
    assert np.all(np.abs(obs[-1, :4]) < 50)  # hips from the simulated sensors, not the recording's 100+
