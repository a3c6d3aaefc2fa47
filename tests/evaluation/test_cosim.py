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
    """A trained model in the loop reads the device's frames: hips simulated, IMU recorded."""
    from exotraj.data.channels import FEATURE_PRESETS
    from exotraj.evaluation.cosim import trial_from_recording

    names = FEATURE_PRESETS["kang-1imu"]  # hip angles, hip velocities, 6 pelvis IMU channels
    seen = []

    class Fake:
        feature_names = names
        timing = TIMING
        needs_warmup = False

        def __init__(self):
            from exotraj.data.preprocess import PreprocessConfig

            self.preprocess = PreprocessConfig(calibrate=False)  # the bare recording is calibrated

        def predict(self, obs, nfe=None, noise="zero"):
            seen.append(np.array(obs))
            last = obs[0, -1]
            return np.repeat(np.r_[last[:2], last[2:4]][None, None], TIMING.pred_steps, axis=1)

    rec = gait(1.5)  # 300 ticks > T_o = 250
    tr = trial_from_recording(rec, TIMING)
    for j, c in enumerate(names[4:]):
        tr.channels[c] = np.full(len(rec), 3.0 + j)  # marked values, within the sensors' ranges
    r = simulate(rec, "pd", TIMING, CosimConfig(plant="interaction", seed=1, velocity_noise_model="gaussian"),
                 predictor=Fake(), predictor_name="model", trial=tr)
    assert r.predictor == "model" and seen
    obs = seen[-1][0]
    assert obs.shape == (TIMING.obs_steps, len(names))
    np.testing.assert_array_equal(obs[:, 4:], np.tile(3.0 + np.arange(6), (TIMING.obs_steps, 1)))
    k = len(seen) - 1  # hips from the simulated sensors (angle + noise), not the recording
    assert np.abs(obs[:, :2] - rec[:TIMING.obs_steps + 5 * k, :2][-TIMING.obs_steps:]).max() < 0.1


# ---------------------------------------------------------------------------- the device


@pytest.mark.parametrize("plant", ["rigid", "interaction"])
def test_device_in_the_loop_matches_the_stand_alone_cosim_without_torque(plant):
    """Zero exoskeleton torque through the loop: the device reproduces the stand-alone
    co-simulation, and the human tracks the recording within 0.01 rad."""
    from exotraj.evaluation.cosim import simulate_reference_zero

    rec = gait(4.0)
    cfg = CosimConfig(plant=plant)
    r = simulate(rec, "zero", TIMING, cfg)
    ref = simulate_reference_zero(rec, TIMING, cfg)
    assert len(r.state) == len(rec)
    np.testing.assert_allclose(r.state, ref, atol=1e-12)
    assert np.abs(r.state[:, :2] - rec[:, :2]).max() < 0.01


def test_device_conserves_energy_without_human_or_exo_torque():
    from exotraj.evaluation.cosim import trial_from_recording
    from exotraj.runtime.devices.cosim import CosimDevice, HumanConfig

    rec = gait(3.0)
    rec[0] = [0.5, -0.3, 0.0, 2.0]  # the initial state; the human is off, so the rest is unused
    cfg = CosimConfig(plant="rigid", human=HumanConfig(enabled=False), velocity_noise_model="gaussian")
    dev = CosimDevice(trial_from_recording(rec, TIMING), rec, (0.0, 0.0), cfg, dt=TIMING.dt)
    while not dev.finished:
        dev.read()
        dev.write(np.zeros(2))
    p = dev.plant
    e = p.energy(dev.state[:, :2], dev.state[:, 2:])
    assert np.max(np.abs(e - e[0]) / e[0]) < 1e-5
    assert np.all(dev.u_human == 0)


def test_device_reports_raw_angles_with_offset_and_recorded_velocity_error():
    from exotraj.evaluation.cosim import trial_from_recording
    from exotraj.runtime.devices.cosim import CosimDevice

    rec = gait(1.0)
    tr = trial_from_recording(rec, TIMING)
    tr.channels["hip_flexion_velocity_l_rad_s"] = rec[:, 2] + 0.25  # a device error of +0.25 rad/s
    dev = CosimDevice(tr, rec, (0.1, -0.2), CosimConfig(angle_noise=0.0), dt=TIMING.dt)
    fr = dev.read()
    assert fr.get("hip_flexion_angle_l_rad") == pytest.approx(rec[0, 0] + 0.1)
    assert fr.get("hip_flexion_angle_r_rad") == pytest.approx(rec[0, 1] - 0.2)
    assert fr.get("hip_flexion_velocity_l_rad_s") == pytest.approx(rec[0, 2] + 0.25)
    assert fr.get("hip_flexion_velocity_r_rad_s") == pytest.approx(rec[0, 3])


def test_one_scheduler_for_the_loop_control_eval_and_cosim():
    """The same recording and predictor: the age of the reference at every tick is the same in
    `exotraj run` (replay device), control-eval's loop inputs and the co-simulation device."""
    from exotraj.data.preprocess import PreprocessConfig, prepare_trial
    from exotraj.evaluation.loop_references import loop_inputs
    from exotraj.runtime.config import RuntimeConfig
    from exotraj.runtime.controllers import get_controller
    from exotraj.runtime.devices.cosim import CosimDevice
    from exotraj.runtime.devices.replay import ReplayDevice
    from exotraj.runtime.fakes import ExtrapolatingPredictor, synthetic_gait_trial
    from exotraj.runtime.loop import RuntimeLoop

    tr = synthetic_gait_trial(duration_s=5.0)
    cfg = RuntimeConfig(timing=TIMING, inference_latency_s=TIMING.latency_steps * TIMING.dt)
    ages = {}
    lp = RuntimeLoop(ExtrapolatingPredictor(TIMING), get_controller("pd", TIMING)[0],
                     ReplayDevice([tr], loop=False), cfg)
    lp.run()
    t = lp.recorder.table()
    ages["run"] = t[:, lp.recorder.col["pred_age"]]
    prep = prepare_trial(tr, PreprocessConfig())
    dev = CosimDevice(tr, prep.targets, [prep.offsets["hip_flexion_angle_l_rad"], prep.offsets["hip_flexion_angle_r_rad"]],
                      CosimConfig(plant="interaction"), dt=TIMING.dt)
    lc = RuntimeLoop(ExtrapolatingPredictor(TIMING), get_controller("pd", TIMING)[0], dev, cfg)
    lc.run()
    ages["cosim"] = lc.recorder.table()[:, lc.recorder.col["pred_age"]]
    li = loop_inputs(tr, ExtrapolatingPredictor(TIMING), TIMING)
    ages["control-eval"] = np.full(len(ages["run"]), np.nan)
    ages["control-eval"][li.ticks] = li.ages
    used = np.isfinite(ages["run"])
    assert used.sum() > 500
    for k in ("cosim", "control-eval"):
        np.testing.assert_array_equal(np.isfinite(ages[k]), used, err_msg=k)
        np.testing.assert_array_equal(ages[k][used], ages["run"][used], err_msg=k)
    assert set(np.unique(ages["run"][used])) == set(range(1, TIMING.steps_per_prediction + 1))
