"""The CAN device in the loop against the simulated motors on a python-can virtual bus.

Virtual clock; the simulator answers in its own thread and the device waits (``reply_wait_s``)
for outstanding replies, so the runs are deterministic: every fault comes from injection.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rt_helpers import BigPD

can = pytest.importorskip("can", reason="python-can not installed (pip install 'exotraj[can]')")

from exotraj.data.channels import HIP_ANGLE, HIP_VELOCITY, imu_channels  # noqa: E402
from exotraj.errors import ConfigError, ExotrajError  # noqa: E402
from exotraj.runtime.config import RuntimeConfig  # noqa: E402
from exotraj.runtime.hardware import ak_codec as ak  # noqa: E402
from exotraj.runtime.devices import open_device  # noqa: E402
from exotraj.runtime.hardware.can import CanDevice, CanDeviceConfig, MotorSide, parse_motors  # noqa: E402
from exotraj.runtime.hardware.imu_merge import ImuMerge  # noqa: E402
from exotraj.runtime.devices.replay import ReplayDevice  # noqa: E402
from exotraj.runtime.fakes import ExtrapolatingPredictor  # noqa: E402
from exotraj.runtime.loop import RuntimeLoop  # noqa: E402
from exotraj.runtime.hardware.motor_sim import MotorSimulator, SimFault  # noqa: E402
from exotraj.timing import Timing  # noqa: E402

LIM = ak.limits_for("ak80-9")
HIPS = (HIP_ANGLE["l"], HIP_ANGLE["r"], HIP_VELOCITY["l"], HIP_VELOCITY["r"])
FAULT_TICK = 600
HALF_CODE_T = (LIM.t_max - LIM.t_min) / 4095 / 2


def _traj(trial):
    return trial.matrix(list(HIPS))


class Rig:
    """Host bus + simulator bus on one virtual channel, the simulator in a thread."""

    def __init__(self, name, trial, faults=None, signs=(1.0, 1.0), schedule=None, **dev_kw):
        self.host = can.Bus(interface="virtual", channel=name)
        self.motor_bus = can.Bus(interface="virtual", channel=name)
        self.sim = MotorSimulator(self.motor_bus, [1, 2], LIM, trajectory=_traj(trial), faults=faults,
                                  signs=list(signs), schedule=schedule).start()
        kw = {"reply_wait_s": 0.5, **dev_kw}
        self.dev = CanDevice(CanDeviceConfig(**kw), bus=self.host)

    def cmds(self, mid):
        return np.array([t for k, t in self.sim.motors[mid].log if k == "cmd"])

    def events(self, mid):
        return [k for k, _ in self.sim.motors[mid].log]

    def close(self):
        self.sim.stop()
        self.host.shutdown()
        self.motor_bus.shutdown()


@pytest.fixture
def rig(request, gait_trial):
    made = []

    def make(**kw):
        r = Rig(f"can-{request.node.name}-{len(made)}", gait_trial, **kw)
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()


def _loop(dev, duration_s=5.0, predictor=None, **cfg_kw):
    timing = Timing()
    pred = predictor or ExtrapolatingPredictor(timing, feature_names=HIPS, latency_s=0.004)
    lp = RuntimeLoop(pred, BigPD(timing), dev, RuntimeConfig(timing=timing, duration_s=duration_s, **cfg_kw))
    return lp.run(), lp


def _torque(lp):
    t = lp.recorder.table()
    return t[:, [lp.recorder.col["torque_l"], lp.recorder.col["torque_r"]]]


def _check_sent_torque(r, lp):
    """Every command on the wire within the limit (plus half a code) and equal to the loop's output."""
    lim = lp.cfg.safety.torque_limit_nm
    tq = _torque(lp)
    for mid, j in ((1, 0), (2, 1)):
        c = r.cmds(mid)
        assert len(c) == lp.ticks + 1  # one per tick, close's zero command
        assert np.abs(c).max() <= lim + HALF_CODE_T + 1e-12
        sign = r.dev.cfg.ordered()[j].sign  # motor torque = sign * hip torque
        np.testing.assert_allclose(c[:-1], sign * tq[:, j], atol=HALF_CODE_T + 1e-12)


def test_nominal_run_maps_angles_and_closes(rig, gait_trial):
    r = rig(signs=(1.0, -1.0), motors=(MotorSide("l", 1), MotorSide("r", 2, sign=-1.0, offset_rad=0.1)))
    s, lp = _loop(r.dev)
    assert s["safety_events"] == [] and s["ticks"] == 1000
    assert s["max_abs_torque_nm"] > 5.0
    c = s["can"]
    assert c["replies"] == 2 * (1 + 1000 + 2)  # enter, one per tick, close's two frames
    assert c["lost_replies"] == c["late_replies"] == c["bus_errors"] == 0 and c["error_codes"] == {}
    assert c["read_ms"]["p50"] is not None and c["write_ms"]["p50"] is not None
    assert c["closed_with"] == ["zero_torque", "exit_motor_mode"]
    table = lp.recorder.table()
    col = lp.recorder.col
    traj = _traj(gait_trial)[:999]  # tick k reads the reply to tick k - 1's command (none at tick 0)
    assert np.isnan(table[0, col[HIP_ANGLE["l"]]])
    np.testing.assert_allclose(table[1:, col[HIP_ANGLE["l"]]], traj[:, 0], atol=25 / 65535)
    np.testing.assert_allclose(table[1:, col[HIP_ANGLE["r"]]], traj[:, 1] + 0.1, atol=25 / 65535)
    np.testing.assert_allclose(table[1:, col[HIP_VELOCITY["r"]]], traj[:, 3], atol=100 / 4095)
    _check_sent_torque(r, lp)
    # the measured torque (the motors' reply) is the command of the tick before, quantised twice
    np.testing.assert_allclose(table[1:, col["hip_flexion_torque_l_Nm"]], _torque(lp)[:-1, 0], atol=2 * HALF_CODE_T)
    np.testing.assert_allclose(table[1:, col["hip_flexion_torque_r_Nm"]], _torque(lp)[:-1, 1], atol=2 * HALF_CODE_T)
    for mid in (1, 2):
        ev = r.events(mid)
        assert ev[0] == "enter" and ev[-1] == "exit" and ev[-2] == "cmd"
        assert abs(r.cmds(mid)[-1]) <= HALF_CODE_T  # zero torque (0 N m has no exact code) before exit


FAULTS = [
    (SimFault("lost", FAULT_TICK, count=1, motor_id=1), "can_reply_lost", 6),  # behind for > 4 ticks
    (SimFault("late", FAULT_TICK, count=None, motor_id=2, delay=3), "can_reply_late", 2),
    (SimFault("error", FAULT_TICK, count=None, motor_id=1, code=2), "can_motor_error", 0),
    (SimFault("over_temperature", FAULT_TICK, count=None, motor_id=2, value=85.0), "can_over_temperature", 0),
    (SimFault("bus_error", FAULT_TICK, count=1, motor_id=1), "can_bus_error", 0),
]


@pytest.mark.parametrize("fault,reason,delay", FAULTS, ids=[f[1] for f in FAULTS])
def test_faults_fade_within_100ms_and_are_logged(rig, fault, reason, delay):
    r = rig(faults=[fault], temperature_limit_c=70.0)
    s, lp = _loop(r.dev)
    ev = s["safety_events"]
    assert ev and ev[0]["reason"].startswith(reason), ev
    ft = ev[0]["tick"]
    # reported at the tick that reads the faulty reply (or finds it missing past the tolerance)
    assert FAULT_TICK <= ft <= FAULT_TICK + 1 + delay
    tq = _torque(lp)
    assert np.abs(tq[ft - 1]).max() > 0.5  # it was assisting
    n = int(np.ceil(lp.cfg.safety.fade_s / lp.timing.dt - 1e-9))  # 100 ms
    f0 = s["faults"][0]
    if reason in ("can_reply_lost", "can_reply_late"):
        # transient: the device says when the replies are back; the fault clears clear_s after
        # that and assistance ramps back in
        assert f0["class"] == "transient" and f0["cleared_tick"] is not None, s["faults"]
        ct = f0["cleared_tick"]
        assert ct - ft >= int(round(lp.cfg.safety.clear_s / lp.timing.dt))
        assert np.all(tq[ft + n:ct] == 0.0)
        assert np.abs(tq[ct:]).max() > 0.5  # assisting again
    else:
        assert f0["class"] == "latching" and f0["cleared_tick"] is None
        assert np.all(tq[ft + n:] == 0.0)
    assert np.all(np.diff(np.abs(tq[ft - 1:ft + n + 1]), axis=0) <= 1e-12)
    assert s["ticks"] == 1000  # kept reading and logging with zero torque
    _check_sent_torque(r, lp)
    c = s["can"]
    key = {"can_reply_lost": "lost_replies", "can_reply_late": "missing_ticks", "can_bus_error": "bus_errors",
           "can_over_temperature": "over_temperature"}.get(reason)
    if key:
        assert c[key] >= 1
    else:
        assert c["error_codes"] == {"2:over_current": 1001 - FAULT_TICK}  # commands 600..1000 (close's last)


def test_late_reply_within_tolerance_is_counted_not_a_fault(rig):
    r = rig(faults=[SimFault("late", FAULT_TICK, count=1, motor_id=1, delay=1)], reply_timeout_ticks=1)
    s, lp = _loop(r.dev)
    assert s["safety_events"] == []
    assert s["can"]["late_replies"] == 1 and s["can"]["missing_ticks"] == 1 and s["can"]["lost_replies"] == 0
    assert s["repeated_samples"] >= 1  # the loop held the last sample for that tick


def test_zero_torque_and_exit_on_crash(rig):
    r = rig()

    class Crashing:
        def __init__(self, dev):
            self.dev, self.n = dev, 0
            self.channel_names, self.sample_rate_hz = dev.channel_names, dev.sample_rate_hz

        def __getattr__(self, name):
            return getattr(self.dev, name)

        def read(self):
            self.n += 1
            if self.n == 700:
                raise RuntimeError("injected crash")
            return self.dev.read()

    crash = Crashing(r.dev)
    with pytest.raises(RuntimeError, match="injected crash"):
        _loop(crash)
    assert r.dev.closed_with == ["zero_torque", "exit_motor_mode"]
    for mid in (1, 2):
        assert r.events(mid)[-1] == "exit" and abs(r.cmds(mid)[-1]) <= HALF_CODE_T
        assert np.abs(r.cmds(mid)[-20:-1]).max() > 0.5  # it was assisting when it crashed


def test_unwrap_across_the_position_limit(request):
    name = f"can-{request.node.name}"
    host, mb = can.Bus(interface="virtual", channel=name), can.Bus(interface="virtual", channel=name)
    traj = np.zeros((200, 4))
    traj[:, 0] = np.linspace(11.0, 15.0, 200)  # through +12.5: the code range wraps to -12.5
    sim = MotorSimulator(mb, [1, 2], LIM, trajectory=traj).start()
    dev = CanDevice(CanDeviceConfig(reply_wait_s=0.5), bus=host)
    try:
        dev.open()
        got = []
        assert dev.read() is None  # no command sent yet
        for _ in range(150):
            dev.write(np.zeros(2))
            got.append(dev.read().values[0])
        np.testing.assert_allclose(got, traj[:150, 0], atol=25 / 65535)
        assert dev.pop_fault() is None
    finally:
        dev.close()
        sim.stop()
        host.shutdown()
        mb.shutdown()


def test_imu_from_a_second_source_merged(rig, gait_trial):
    r = rig()
    imu = ReplayDevice([gait_trial], loop=True)
    dev = ImuMerge(r.dev, imu, channels=imu_channels("pelvis"))
    s, lp = _loop(dev, duration_s=3.0, predictor=ExtrapolatingPredictor(Timing(), latency_s=0.004))
    assert _routing_ok(s) and s["predictions"] > 50
    table = lp.recorder.table()
    col = lp.recorder.col
    want = gait_trial.matrix(imu_channels("pelvis"))[:600]
    # the IMU is read every tick; tick 0 has no motor frame yet (no command sent before it)
    np.testing.assert_allclose(table[1:, [col[c] for c in imu_channels("pelvis")]], want[1:])
    assert s["device"]["imu"]["samples"] == 600 and s["device"]["imu"]["stale_frames"] == 0


def test_imu_source_going_silent_is_a_fault(rig, gait_trial):
    r = rig()
    replay = ReplayDevice([gait_trial], loop=True)

    class Silent:  # an IMU link that stops sending at read 800
        channel_names = replay.channel_names
        finished = False
        n = 0

        def open(self):
            pass

        def close(self):
            pass

        def stats(self):
            return {}

        def read(self):
            self.n += 1
            return replay.read() if self.n < 800 else None

    dev = ImuMerge(r.dev, Silent(), channels=imu_channels("pelvis"))
    s, lp = _loop(dev, duration_s=5.0, predictor=ExtrapolatingPredictor(Timing(), latency_s=0.004))
    ev = s["safety_events"]
    assert ev and ev[0]["reason"].startswith("imu_stale")
    assert 800 <= ev[0]["tick"] <= 800 + 5  # 20 ms of ticks
    tq = _torque(lp)
    assert np.abs(tq[ev[0]["tick"] - 1]).max() > 0.5 and np.all(tq[ev[0]["tick"] + 20:] == 0.0)


def test_open_without_motors_and_bad_config(request):
    bus = can.Bus(interface="virtual", channel=f"can-{request.node.name}")
    dev = CanDevice(CanDeviceConfig(open_timeout_s=0.2), bus=bus)
    with pytest.raises(ExotrajError, match="no reply to enter motor mode from motor 1 \\(left\\), motor 2"):
        dev.open()
    dev.close()
    bus.shutdown()
    with pytest.raises(ExotrajError, match="V3"):
        CanDeviceConfig(firmware="v3")
    with pytest.raises(ConfigError, match="left=ID,right=ID"):
        parse_motors("left=1,right")
    with pytest.raises(ConfigError, match="different ids"):
        parse_motors("left=1,right=1")
    assert [m.motor_id for m in parse_motors("right=5,left=4")] == [4, 5]
    with pytest.raises(ExotrajError, match="can:INTERFACE:CHANNEL"):
        open_device("can:virtual")
    d = open_device("can:virtual:x", motors=parse_motors("left=3,right=4"), model="ak60-6")
    assert d.lim.t_max == 15.0 and d.channel_names[:2] == (HIP_ANGLE["l"], HIP_ANGLE["r"])


def test_zero_torque_and_exit_on_stop_request(rig):
    r = rig()

    class Stopping:
        def __init__(self, dev):
            self.dev, self.n, self.loop = dev, 0, None
            self.channel_names, self.sample_rate_hz = dev.channel_names, dev.sample_rate_hz

        def __getattr__(self, name):
            return getattr(self.dev, name)

        def read(self):
            self.n += 1
            if self.n == 700:
                self.loop.request_stop()
            return self.dev.read()

    dev = Stopping(r.dev)
    timing = Timing()
    lp = RuntimeLoop(ExtrapolatingPredictor(timing, feature_names=HIPS, latency_s=0.004), BigPD(timing), dev,
                     RuntimeConfig(timing=timing, duration_s=10.0))
    dev.loop = lp
    s = lp.run()
    assert s["stop_reason"] == "stop_requested" and s["ticks"] < 2000
    tq = _torque(lp)
    assert np.abs(tq[690]).max() > 0.5 and np.all(tq[-1] == 0.0)
    assert r.dev.closed_with == ["zero_torque", "exit_motor_mode"]
    for mid in (1, 2):
        assert r.events(mid)[-1] == "exit" and abs(r.cmds(mid)[-1]) <= HALF_CODE_T


def test_cli_run_against_motor_sim_in_another_process(tmp_path):
    """``exotraj motor-sim`` and ``exotraj run --device can:udp_multicast:...`` as two processes."""
    exe = [sys.executable, "-m", "exotraj.cli"] if not (Path(sys.executable).parent / "exotraj").exists() else \
        [str(Path(sys.executable).parent / "exotraj")]
    chan = f"exo-test-{os.getpid()}"
    sim = subprocess.Popen([*exe, "motor-sim", "--interface", "udp_multicast", "--channel", chan, "--motors", "1,2",
                            "--replay", "synthetic", "--duration", "60", "--json"], stdout=subprocess.PIPE, text=True)
    try:
        out = subprocess.run([*exe, "run", "--model", "fake:extrapolate", "--device", f"can:udp_multicast:{chan}",
                              "--motors", "left=1,right=2", "--motor-model", "ak80-9", "--imu", "replay:synthetic",
                              "--controller", "pd", "--duration", "2", "--log", str(tmp_path / "run.mcap"), "--json"],
                             capture_output=True, text=True, timeout=300)
    finally:
        sim.terminate()
        sim_out, _ = sim.communicate(timeout=30)
    assert out.returncode == 0, out.stderr[-2000:]
    s = json.loads(out.stdout)
    assert s["ticks"] == 400 and s["clock"] == "realtime"
    c = s["can"]
    assert c["interface"] == "udp_multicast" and c["replies"] >= 2 * 390
    assert c["closed_with"] == ["zero_torque", "exit_motor_mode"]
    assert c["read_ms"]["p99"] is not None and c["write_ms"]["p99"] is not None
    stats = json.loads(sim_out)
    assert stats["motors"]["1"]["events"][0] == "enter" and stats["motors"]["1"]["events"][-1] == "exit"
    from exotraj.runtime.telemetry.log import read_log

    assert len(read_log(tmp_path / "run.mcap")) == 400


def test_a_fault_in_the_enter_reply_survives_open(rig):
    """An error code present when motor mode is entered (the enter reply) is reported at the loop's
    first tick, not cleared by open()."""
    r = rig(faults=[SimFault("error", -1, count=None, motor_id=1, code=2)])
    summary, lp = _loop(r.dev, duration_s=0.5)
    ev = summary["safety_events"]
    assert ev and ev[0]["tick"] == 0 and ev[0]["reason"].startswith("can_motor_error")
    assert np.all(_torque(lp) == 0.0)  # no torque was ever sent


# -- which channels the IMU source is asked for (exotraj run --device can:... --imu ...) --------
class _InputsSeen(ExtrapolatingPredictor):
    """The stand-in predictor on any feature list whose columns 0-3 are the hip angles and a hip
    velocity (``hips-only``: the backward differences; ``kang-1imu-v2``: the raw velocity);
    records every observation it is given."""

    def __init__(self, features):
        super().__init__(Timing(), feature_names=HIPS, latency_s=0.004)
        from exotraj.data.preprocess import PreprocessConfig

        self.feature_names = tuple(features)
        self.preprocess = PreprocessConfig(features=self.feature_names)
        self.seen = []

    def predict(self, obs, nfe=None, noise="zero"):
        self.seen.append(np.array(obs, copy=True))
        return super().predict(obs, nfe=nfe, noise=noise)


def _imu_only_source(trial, extra=None):
    """An IMU source with the pelvis IMU channels only (plus ``extra``: name -> constant): asking
    it for anything else (a derived bd channel) is refused by ImuMerge."""
    from exotraj.data.trial import Trial

    ch = {c: trial.channels[c] for c in imu_channels("pelvis")}
    for c, v in (extra or {}).items():
        ch[c] = np.full(len(trial), float(v))
    return ReplayDevice([Trial(trial.subject, trial.name, trial.sample_rate_hz, ch, trial.activity)], loop=True)


def _args(imu="replay:IMU"):
    import argparse

    return argparse.Namespace(device="can:virtual:exo", motors="left=1,right=2", motor_signs=None, motor_offsets=None,
                              can_config=None, motor_model="ak80-9", motor_firmware="v1", zero_motors=False,
                              motor_temp_limit=70.0, imu=imu, accept_timeout=5.0, dataset=None)


def _make_can_device(monkeypatch, can_dev, imu_dev, predictor, imu="replay:IMU"):
    import exotraj.runtime.devices as devices
    from exotraj.commands.hardware import make_can_device

    monkeypatch.setattr(devices, "open_device", lambda spec, **kw: can_dev if spec.startswith("can:") else imu_dev)
    return make_can_device(_args(imu), predictor)


def _routing_ok(summary) -> bool:
    """No fault but, at most, a late or lost reply (the threaded simulator on a loaded machine):
    these tests are about which channel comes from where, not about timing."""
    return all(e["reason"].startswith(("can_reply_late", "can_reply_lost")) for e in summary["safety_events"])


def test_imu_source_is_asked_only_for_channels_a_device_sends():
    from exotraj.data.channels import FEATURE_PRESETS, HIP_VELOCITY_BD, HIP_VELOCITY_RAW
    from exotraj.runtime.hardware.can import motor_channels
    from exotraj.runtime.hardware.imu_merge import imu_channels_needed

    m = motor_channels()
    assert HIP_VELOCITY_RAW["l"] in m and HIP_VELOCITY_RAW["r"] in m
    assert imu_channels_needed(FEATURE_PRESETS["hips-only"], m) == []
    assert imu_channels_needed(FEATURE_PRESETS["kang-1imu-v2"], m) == imu_channels("pelvis")
    assert imu_channels_needed(FEATURE_PRESETS["paper-3imu"], m) == [
        *imu_channels("pelvis"), *imu_channels("thigh_l"), *imu_channels("thigh_r")]
    # even motor-side / derived channels that motors lack are never taken from the IMU
    assert imu_channels_needed([HIP_VELOCITY_BD["l"], HIP_VELOCITY_RAW["r"], HIP_ANGLE["l"], "pelvis_gyro_x_rad_s"],
                               ()) == ["pelvis_gyro_x_rad_s"]


@pytest.mark.parametrize("with_imu", [True, False])
def test_hips_only_model_runs_over_can_with_or_without_imu(rig, gait_trial, monkeypatch, with_imu):
    from exotraj.data.channels import FEATURE_PRESETS, HIP_VELOCITY_BD

    r = rig()
    pred = _InputsSeen(FEATURE_PRESETS["hips-only"])
    imu = _imu_only_source(gait_trial)
    dev = _make_can_device(monkeypatch, r.dev, imu, pred, imu="replay:IMU" if with_imu else None)
    if with_imu:
        assert isinstance(dev, ImuMerge) and dev.extra == ()
    else:
        assert dev is r.dev
    assert not any(c in dev.channel_names for c in HIP_VELOCITY_BD.values())  # no device sends them
    s, lp = _loop(dev, duration_s=3.0, predictor=pred)
    assert _routing_ok(s) and s["predictions"] > 50 and pred.seen
    # the bd inputs are the loop's backward differences of the motors' angles: finite, gait-sized
    obs = np.concatenate([o.reshape(-1, 4) for o in pred.seen])
    assert np.isfinite(obs).all() and 0.1 < np.abs(obs[:, 2:4]).max() < 20.0


def test_kang_v2_takes_the_raw_velocity_from_the_motors(rig, gait_trial, monkeypatch):
    from exotraj.data.channels import FEATURE_PRESETS, HIP_VELOCITY_RAW

    r = rig()
    feats = FEATURE_PRESETS["kang-1imu-v2"]
    pred = _InputsSeen(feats)
    # the IMU recording has a raw velocity too (99 rad/s): it must not be used
    imu = _imu_only_source(gait_trial, {HIP_VELOCITY_RAW["l"]: 99.0, HIP_VELOCITY_RAW["r"]: 99.0})
    dev = _make_can_device(monkeypatch, r.dev, imu, pred)
    assert dev.extra == tuple(imu_channels("pelvis"))
    n_m = len(r.dev.channel_names)
    assert all(dev.channel_names.index(HIP_VELOCITY_RAW[s]) < n_m for s in "lr")
    s, lp = _loop(dev, duration_s=3.0, predictor=pred)
    assert _routing_ok(s) and s["predictions"] > 50
    obs = np.concatenate([o.reshape(-1, len(feats)) for o in pred.seen])
    raw = obs[:, [feats.index(HIP_VELOCITY_RAW[s]) for s in "lr"]]
    assert np.abs(raw).max() < 20.0  # the motors' velocity, never the IMU source's 99
    table, col = lp.recorder.table(), lp.recorder.col
    if HIP_VELOCITY_RAW["l"] in col:
        np.testing.assert_array_equal(table[:, col[HIP_VELOCITY_RAW["l"]]], table[:, col[HIP_VELOCITY["l"]]])


def test_a_motor_that_stays_silent_keeps_the_fault(rig):
    """Replies lost for good: the device says the condition persists (fault_active), so the
    transient fault never clears and the torque stays at zero to the end."""
    # a short reply wait: every tick of a silent motor waits it out in real time
    r = rig(faults=[SimFault("lost", FAULT_TICK, count=None, motor_id=1)], reply_wait_s=0.02)
    s, lp = _loop(r.dev, duration_s=4.0)
    f0 = s["faults"][0]
    assert f0["kind"] in ("can_reply_late", "can_reply_lost") and f0["cleared_tick"] is None
    ft = f0["tick"]
    n = int(np.ceil(lp.cfg.safety.fade_s / lp.timing.dt - 1e-9))
    assert np.all(_torque(lp)[ft + n:] == 0.0)
    assert r.dev.fault_active()


def test_clear_faults_lets_a_kind_be_reported_again(rig):
    r = rig()
    dev = r.dev
    dev._fault("can_reply_late", 0, "test")
    dev._fault("can_reply_late", 0, "test again")  # once per kind and motor
    assert dev.pop_fault().startswith("can_reply_late") and dev.pop_fault() is None
    dev.clear_faults()
    dev._fault("can_reply_late", 0, "after the re-arm")
    assert "after the re-arm" in dev.pop_fault()


def test_wrong_length_and_unknown_id_frames_are_counted_and_ignored(rig):
    """Frames of a foreign node, replies naming a motor id the device does not have and frames of
    the wrong length are counted and never decoded: no fault, assistance goes on."""
    from exotraj.runtime.hardware.fault_schedule import FaultSchedule, ScheduledFault as F

    r = rig(schedule=FaultSchedule((F(0.0, "wrong_length", 600.0), F(0.0, "unknown_id", 600.0, motor=2))))
    s, lp = _loop(r.dev, duration_s=2.0)
    assert s["faults"] == [] and s["safety_events"] == []
    c = s["can"]
    # every command reply of both motors brings a 6-byte frame; motor 2's two unknown-id frames
    assert c["wrong_length_frames"] == r.sim.injected["wrong_length"] >= 2 * 390
    assert c["unknown_id_frames"] == r.sim.injected["unknown_id"] >= 2 * 390
    assert c["replies"] >= 2 * 395  # the real replies decoded as before
    assert np.abs(_torque(lp)[100:]).max() > 0.5
    _check_sent_torque(r, lp)
