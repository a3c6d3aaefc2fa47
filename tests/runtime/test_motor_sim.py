"""The simulated AK motor firmware, driven frame by frame on a python-can virtual bus."""

from __future__ import annotations

import numpy as np
import pytest

can = pytest.importorskip("can", reason="python-can not installed (pip install 'exotraj[can]')")

from exotraj.errors import ConfigError  # noqa: E402
from exotraj.runtime.hardware import ak_codec as ak  # noqa: E402
from exotraj.runtime.hardware.motor_sim import MotorSimulator, SimFault, parse_fault  # noqa: E402

LIM = ak.limits_for("ak80-9")


@pytest.fixture
def buses(request):
    ch = f"sim-{request.node.name}"
    host, motor = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    yield host, motor
    host.shutdown()
    motor.shutdown()


def _traj(n=400):
    t = np.arange(n) * 0.005
    a = np.c_[0.3 * np.sin(6 * t), -0.3 * np.sin(6 * t)]
    return np.c_[a, np.gradient(a, 0.005, axis=0)]


def _send(bus, mid, data):
    bus.send(can.Message(arbitration_id=mid, data=data, is_extended_id=False))


def _replies(bus):
    out = []
    while (m := bus.recv(0.0)) is not None:
        out.append(m)
    return out


def test_enter_command_reply_quantised_and_follows_recording(buses):
    host, bus = buses
    traj = _traj()
    sim = MotorSimulator(bus, [1, 2], LIM, trajectory=traj, signs=[1, -1])
    for mid in (1, 2):
        _send(host, mid, ak.ENTER_MOTOR_MODE)
    sim.process()
    assert len(_replies(host)) == 2
    for k in range(5):
        _send(host, 1, ak.encode_command(LIM, t=2.0))
        _send(host, 2, ak.encode_command(LIM, t=-1.0))
        sim.process()
        rs = {r.motor_id: r for r in (ak.decode_reply(LIM, m.data) for m in _replies(host))}
        assert set(rs) == {1, 2}
        assert abs(rs[1].position - traj[k, 0]) <= 25 / 65535 / 2 + 1e-12
        assert abs(rs[2].position + traj[k, 1]) <= 25 / 65535 / 2 + 1e-12  # sign -1
        assert abs(rs[1].torque - 2.0) <= 36 / 4095 / 2 + 1e-12  # torque-only MIT law, quantised
        assert abs(rs[2].torque + 1.0) <= 36 / 4095 / 2 + 1e-12


def test_disabled_motor_applies_no_torque_and_zero_sets_origin(buses):
    host, bus = buses
    sim = MotorSimulator(bus, [1], LIM, trajectory=_traj())
    _send(host, 1, ak.encode_command(LIM, t=5.0))  # before enter: replied, not applied
    sim.process()
    (m,) = _replies(host)
    assert ak.decode_reply(LIM, m.data).torque == pytest.approx(0.0, abs=0.01)
    _send(host, 1, ak.ENTER_MOTOR_MODE)
    _send(host, 1, ak.SET_ZERO)
    sim.process()
    r = ak.decode_reply(LIM, _replies(host)[-1].data)
    assert abs(r.position) <= 25 / 65535
    assert [k for k, _ in sim.motors[1].log if k != "cmd"] == ["enter", "zero"]


def test_position_wraps_into_the_code_range(buses):
    host, bus = buses
    traj = np.zeros((50, 4))
    traj[:, 0] = np.linspace(12.0, 13.0, 50)
    sim = MotorSimulator(bus, [1], LIM, trajectory=traj, sides=[0])
    _send(host, 1, ak.ENTER_MOTOR_MODE)
    sim.process()
    _replies(host)
    got = []
    for _ in range(50):
        _send(host, 1, ak.encode_command(LIM))
        sim.process()
        got.append(ak.decode_reply(LIM, _replies(host)[0].data).position)
    got = np.array(got)
    assert got.max() <= 12.5 and got.min() < -11.9  # 13.0 shows as -12.0
    u = ak.Unwrapper(LIM.p_min, LIM.p_max)
    np.testing.assert_allclose([u(p) for p in got], traj[:, 0], atol=25 / 65535)


@pytest.mark.parametrize("kind", ["lost", "late", "error", "over_temperature", "bus_error"])
def test_injected_faults(buses, kind):
    host, bus = buses
    sim = MotorSimulator(bus, [1], LIM, trajectory=_traj(),
                         faults=[SimFault(kind, at=3, count=1, delay=2, code=5, value=95.0)])
    _send(host, 1, ak.ENTER_MOTOR_MODE)
    sim.process()
    _replies(host)
    per_cmd = []
    for _ in range(8):
        _send(host, 1, ak.encode_command(LIM))
        sim.process()
        per_cmd.append(_replies(host))
    counts = [len(r) for r in per_cmd]
    if kind == "lost":
        assert counts == [1, 1, 1, 0, 1, 1, 1, 1]
    elif kind == "late":
        assert counts == [1, 1, 1, 0, 1, 2, 1, 1]  # held back 2 commands, then sent before the 6th reply
    elif kind == "bus_error":
        assert counts == [1] * 8 and per_cmd[3][0].is_error_frame
    else:
        assert counts == [1] * 8
        rs = [ak.decode_reply(LIM, r[0].data) for r in per_cmd]
        if kind == "error":
            assert [r.error for r in rs] == [0, 0, 0, 5, 0, 0, 0, 0] and rs[3].error_name == "encoder_fault"
        else:
            assert rs[3].temperature_c == 95.0 and rs[2].temperature_c < 30.0


def _plant_run(host, bus, torque, n=40):
    from exotraj.runtime.devices.cosim import CosimConfig, CosimDevice

    plant = CosimDevice.from_path("synthetic", dataset="synthetic", cfg=CosimConfig(plant="rigid"))
    sim = MotorSimulator(bus, [1, 2], LIM, mode="plant", plant=plant)
    for mid in (1, 2):
        _send(host, mid, ak.ENTER_MOTOR_MODE)
    sim.process()
    _replies(host)
    pos = []
    for _ in range(n):
        _send(host, 1, ak.encode_command(LIM, t=torque))
        sim.process()
        assert _replies(host) == []  # the plant waits for both motors' commands of the tick
        _send(host, 2, ak.encode_command(LIM, t=0.0))
        sim.process()
        rs = {r.motor_id: r for r in (ak.decode_reply(LIM, m.data) for m in _replies(host))}
        assert set(rs) == {1, 2}
        pos.append(rs[1].position)
    return np.array(pos), plant


def test_plant_mode_moves_the_cosim_plant_with_the_torque(buses, request):
    host, bus = buses
    p0, plant0 = _plant_run(host, bus, 0.0)
    ch = f"sim2-{request.node.name}"
    h2, b2 = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    try:
        p1, plant1 = _plant_run(h2, b2, 3.0)
    finally:
        h2.shutdown()
        b2.shutdown()
    assert plant0.n == plant1.n == 40  # one plant tick per pair of commands
    np.testing.assert_allclose(plant1.u_exo[:40, 0], 3.0, atol=36 / 4095)  # the motor's torque reached it
    d = p1 - p0
    assert d[-1] > 0.005 and np.all(np.diff(d[5:]) > -1e-3)  # a flexion torque flexes the hip more


def test_parse_fault_and_bad_input():
    f = parse_fault("error@400x10:motor=1:code=2")
    assert (f.kind, f.at, f.count, f.motor_id, f.code) == ("error", 400, 10, 1, 2)
    assert parse_fault("late@5:delay=3").delay == 3
    with pytest.raises(ConfigError):
        parse_fault("melt@5")
    with pytest.raises(ConfigError):
        parse_fault("lost@x")
    with pytest.raises(ConfigError, match="trajectory"):
        MotorSimulator(None, [1], LIM, trajectory=None)
    with pytest.raises(ConfigError, match="plant"):
        MotorSimulator(None, [1, 2], LIM, mode="plant")


# -- non-finite samples in a replayed recording ----------------------------------------------------
def _nan_trial(subject, angle_l_nan=(), vel=True, n=200):
    from exotraj.data.channels import HIP_ANGLE, HIP_VELOCITY
    from exotraj.data.trial import Trial

    t = np.arange(n) * 0.005
    a = np.c_[0.3 * np.sin(6 * t), -0.2 * np.sin(6 * t)]
    ch = {HIP_ANGLE["l"]: a[:, 0].copy(), HIP_ANGLE["r"]: a[:, 1].copy()}
    if vel:
        ch[HIP_VELOCITY["l"]] = np.gradient(a[:, 0], 0.005)
        ch[HIP_VELOCITY["r"]] = np.gradient(a[:, 1], 0.005)
    for k in angle_l_nan:
        ch[HIP_ANGLE["l"]][k] = np.nan
    return Trial(subject, "walk", 200.0, ch, np.zeros(n, dtype=np.int32))


def _from_trials(monkeypatch, buses, trials):
    import exotraj.runtime.devices.replay as replay

    monkeypatch.setattr(replay, "load_trials", lambda path, dataset=None: trials)
    return MotorSimulator.from_recording(buses[1], [1, 2], ak.limits_for("ak80-9"), "REC")


@pytest.mark.parametrize("vel", [True, False])
def test_replay_nan_holds_the_last_value_with_one_warning(monkeypatch, buses, vel):
    tr = _nan_trial("S1", angle_l_nan=(50, 51, 52, 120), vel=vel)
    with pytest.warns(RuntimeWarning) as rec:
        sim = _from_trials(monkeypatch, buses, [tr])
    msgs = [str(w.message) for w in rec if issubclass(w.category, RuntimeWarning)]
    assert len(msgs) == 1 and "sample 50" in msgs[0] and "S1/walk" in msgs[0] and "hip_flexion_angle_l_rad" in msgs[0]
    a = tr.channels["hip_flexion_angle_l_rad"]
    assert np.isfinite(sim.traj).all()
    np.testing.assert_array_equal(sim.traj[50:53, 0], [a[49]] * 3)  # held, not 0 rad
    assert sim.traj[120, 0] == a[119] and sim.traj[53, 0] == a[53]
    np.testing.assert_array_equal(sim.traj[:, 1], tr.channels["hip_flexion_angle_r_rad"])
    # the simulated joint never jumps to zero: every step is a gait step
    assert np.abs(np.diff(sim.traj[:, 0])).max() < 0.05


def test_replay_nan_sample_index_counts_across_trials(monkeypatch, buses):
    with pytest.warns(RuntimeWarning, match=r"sample 230 \(trial S2/walk, its sample 30\)"):
        _from_trials(monkeypatch, buses, [_nan_trial("S1"), _nan_trial("S2", angle_l_nan=(30,))])


def test_replay_starting_with_nan_is_refused_naming_the_sample(monkeypatch, buses):
    from exotraj.errors import ExotrajError

    with pytest.raises(ExotrajError, match=r"hip_flexion_angle_l_rad is nan at sample 0 .*first sample"):
        _from_trials(monkeypatch, buses, [_nan_trial("S1", angle_l_nan=(0, 1))])


def test_trajectory_given_directly_gets_the_same_rule(buses):
    from exotraj.errors import ExotrajError
    from exotraj.runtime.hardware.motor_sim import hold_last_finite

    traj = _traj()
    traj[10, 3] = np.inf
    with pytest.warns(RuntimeWarning, match="hip_flexion_velocity_r_rad_s = inf at sample 10"):
        sim = MotorSimulator(buses[1], [1, 2], ak.limits_for("ak80-9"), trajectory=traj)
    assert sim.traj[10, 3] == traj[9, 3]
    clean = _traj()
    np.testing.assert_array_equal(hold_last_finite(clean), clean)  # untouched, no warning
    bad = _traj()
    bad[0, 2] = np.nan
    with pytest.raises(ExotrajError, match="sample 0"):
        MotorSimulator(buses[1], [1, 2], ak.limits_for("ak80-9"), trajectory=bad)


def _sched(*faults):
    from exotraj.runtime.hardware.fault_schedule import FaultSchedule

    return FaultSchedule(tuple(faults))


def test_scheduled_faults_by_time_silent_extra_frames_error(buses):
    """A schedule by time (t = 0 at the first enter frame): silent answers nothing, special frames
    included; wrong_length and unknown_id add frames besides the reply; error sets the code."""
    from exotraj.runtime.hardware.fault_schedule import ScheduledFault as F
    from exotraj.runtime.hardware.motor_sim import FOREIGN_NODE_ID, UNKNOWN_MOTOR_ID

    host, bus = buses
    sim = MotorSimulator(bus, [1, 2], LIM, trajectory=_traj(), schedule=_sched(
        F(0.0, "silent", 60.0, motor=2), F(0.0, "wrong_length", 60.0, motor=1), F(0.0, "unknown_id", 60.0, motor=1),
        F(0.0, "error", 60.0, motor=1, code=3), F(0.0, "imu_jump", 60.0)))
    assert [f.kind for f in sim.schedule] == ["silent", "wrong_length", "unknown_id", "error"]  # no IMU kind
    for mid in (1, 2):
        _send(host, mid, ak.ENTER_MOTOR_MODE)
    sim.process()
    assert sim.t0_unix is not None
    for _ in range(3):
        _send(host, 1, ak.encode_command(LIM, t=1.0))
        _send(host, 2, ak.encode_command(LIM, t=1.0))
    sim.process()
    got = _replies(host)
    replies = [m for m in got if m.arbitration_id == 0 and len(m.data) == 8 and m.data[0] in (1, 2)]
    assert {m.data[0] for m in replies} == {1}  # motor 2 silent: not even the enter reply
    assert len(replies) == 4  # enter + 3 commands of motor 1
    assert all(ak.decode_reply(LIM, m.data).error == 3 for m in replies)
    short = [m for m in got if m.arbitration_id == 0 and len(m.data) == 6]
    foreign = [m for m in got if m.arbitration_id == FOREIGN_NODE_ID]
    unknown = [m for m in got if m.arbitration_id == 0 and len(m.data) == 8 and m.data[0] == UNKNOWN_MOTOR_ID]
    assert len(short) == len(foreign) == len(unknown) == 3  # one each per command reply (not the enter reply)
    st = sim.stats()
    assert st["silent"] == 4 and st["injected"] == {"wrong_length": 3, "unknown_id": 6}


def test_schedule_window_ends(buses):
    """A scheduled fault lasts its duration: replies come back after it."""
    import time

    from exotraj.runtime.hardware.fault_schedule import ScheduledFault as F

    host, bus = buses
    sim = MotorSimulator(bus, [1], LIM, trajectory=_traj(), schedule=_sched(F(0.0, "lost", 0.05)))
    _send(host, 1, ak.ENTER_MOTOR_MODE)
    sim.process()
    _replies(host)
    _send(host, 1, ak.encode_command(LIM, t=0.5))
    sim.process()
    assert _replies(host) == [] and sim.counts["lost"] == 1
    time.sleep(0.06)
    _send(host, 1, ak.encode_command(LIM, t=0.5))
    sim.process()
    assert len(_replies(host)) == 1
