"""The fault schedule (TOML by time) and what each simulator does with it."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from exotraj.errors import ConfigError
from exotraj.runtime.devices.tcp import DEFAULT_CHANNELS, SENSOR, FrameDecoder, TcpSimulator
from exotraj.runtime.hardware.fault_schedule import (IMU_KINDS, KINDS, MOTOR_KINDS, FaultSchedule, ScheduledFault,
                                                     load_schedule, soak_schedule)


def test_soak_schedule_every_kind_twice_and_round_trip(tmp_path):
    s = soak_schedule(cycles=2, spacing_s=90.0, first_s=60.0)
    kinds = [f.kind for f in s.faults]
    assert sorted(set(kinds)) == sorted(KINDS) and all(kinds.count(k) == 2 for k in KINDS)
    starts = [f.at_s for f in s.faults]
    assert starts[0] == 60.0 and np.allclose(np.diff(starts), 90.0) and s.faults[-1].end_s < 1800.0
    # the two motors take turns for each motor kind, IMU kinds name none
    for k in MOTOR_KINDS:
        assert sorted(f.motor for f in s.faults if f.kind == k) == [1, 2]
    assert all(f.motor is None for f in s.faults if f.kind in IMU_KINDS)
    p = tmp_path / "s.toml"
    p.write_text(s.to_toml("a header"))
    assert load_schedule(p) == s
    assert [f.target for f in s.faults].count("imu") == 4 and len(s.of("motor")) == 16
    half = s.scaled(0.5)
    assert [f.at_s for f in half.faults] == [f.at_s * 0.5 for f in s.faults]
    assert [f.duration_s for f in half.faults] == [f.duration_s for f in s.faults]


@pytest.mark.parametrize("text, words", [
    ('[[fault]]\nat_s = 1.0\nkind = "meteor"\n', ["fault 1", "meteor", "lost"]),
    ('[[fault]]\nkind = "lost"\n', ["fault 1", "at_s"]),
    ('[[fault]]\nat_s = 1.0\nkind = "lost"\nmotr = 1\n', ["fault 1", "motr"]),
    ('[[fault]]\nat_s = 1.0\nkind = "lost"\nduration_s = 0\n', ["fault 1", "duration_s"]),
    ('[[fault]]\nat_s = 1.0\nkind = "late"\ndelay = 0\n', ["fault 1", "delay"]),
    ('at_s = 1.0\n', ["[[fault]]"]),
    ('[[fault]\n', ["not valid TOML"]),
])
def test_bad_schedule_names_the_fault_and_key(tmp_path, text, words):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_schedule(p)
    assert str(p) in str(e.value) and all(w in str(e.value) for w in words), e.value


def test_missing_schedule_file_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_schedule(tmp_path / "none.toml")


def test_active_window_and_motor():
    f = ScheduledFault(at_s=2.0, kind="lost", duration_s=0.5, motor=2)
    assert not f.active(1.99, 2) and f.active(2.0, 2) and f.active(2.49, 2) and not f.active(2.5, 2)
    assert not f.active(2.2, 1) and f.active(2.2, None)
    assert ScheduledFault(0.0, "imu_jump").amount() == 200.0 and ScheduledFault(0.0, "over_temperature").amount() == 90.0


def _stream(schedule, n=200):
    """Frames a TcpSimulator sends (virtual clock) with this schedule: [(seq, values)]."""
    data = np.tile(np.arange(len(DEFAULT_CHANNELS), dtype=np.float64) * 0.01, (n, 1))
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    sim = TcpSimulator(data, port=srv.getsockname()[1], realtime=False, schedule=schedule).start()
    conn, _ = srv.accept()
    conn.settimeout(5.0)
    dec = FrameDecoder({SENSOR: 4 * (1 + len(DEFAULT_CHANNELS))})
    out = []
    while True:
        try:
            b = conn.recv(65536)
        except socket.timeout:
            break
        if not b:
            break
        out += [(s, v) for t, s, v in dec.feed(b) if t == SENSOR]
    conn.close()
    srv.close()
    return out, sim.join(5)


def test_tcp_sim_goes_silent_and_jumps_on_schedule():
    sched = FaultSchedule((ScheduledFault(at_s=0.25, kind="imu_silent", duration_s=0.1),
                           ScheduledFault(at_s=0.5, kind="imu_jump", duration_s=0.05, value=100.0),
                           ScheduledFault(at_s=0.1, kind="lost", duration_s=1.0)))  # a motor kind: not the IMU's
    frames, st = _stream(sched)
    assert st["silent_frames"] == 20 and st["jumped_frames"] == 10 and len(frames) == 180
    t = np.array([v[0] for _, v in frames])  # the stream time of each frame sent
    assert not ((t >= 0.25 - 1e-6) & (t < 0.35 - 1e-6)).any()  # 100 ms without a frame
    imu = [i + 1 for i, c in enumerate(DEFAULT_CHANNELS) if "accel" in c or "gyro" in c]
    other = [i + 1 for i, c in enumerate(DEFAULT_CHANNELS) if not ("accel" in c or "gyro" in c)]
    base = np.arange(len(DEFAULT_CHANNELS)) * 0.01
    for (seq, v), tt in zip(frames, t):
        jumped = 0.5 - 1e-6 <= tt < 0.55 - 1e-6
        np.testing.assert_allclose(v[imu], base[np.array(imu) - 1] + (100.0 if jumped else 0.0), atol=1e-4)
        np.testing.assert_allclose(v[other], base[np.array(other) - 1], atol=1e-6)
    assert [s for s, _ in frames] == list(range(1, 181))  # no sequence gap: silence is not loss
