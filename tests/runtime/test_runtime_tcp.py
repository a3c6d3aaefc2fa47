"""TCP link: the frame decoder against malformed input, and the link end to end on loopback."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from exotraj.runtime.devices.tcp import (DEFAULT_CHANNELS, HEADER, MAGIC, SENSOR, STOP, TORQUE, FrameDecoder,
                                         TcpDevice, TcpSimulator, encode)

C = len(DEFAULT_CHANNELS)


def _dec():
    return FrameDecoder({SENSOR: 4 * (1 + C), TORQUE: 8, STOP: 0})


def _sensor(seq, x=0.0):
    return encode(SENSOR, seq, np.full(1 + C, x))


def test_encode_layout():
    f = encode(TORQUE, 7, (1.5, -2.0))
    assert f[:4] == MAGIC and len(f) == HEADER.size + 8 + 4
    magic, ver, typ, n, seq = HEADER.unpack_from(f)
    assert (ver, typ, n, seq) == (1, TORQUE, 8, 7)
    assert int.from_bytes(f[-4:], "little") == zlib.crc32(f[:-4])
    np.testing.assert_array_equal(np.frombuffer(f[12:20], "<f4"), [1.5, -2.0])


def test_decoder_accepts_split_stream():
    d = _dec()
    data = b"".join(_sensor(i, i) for i in range(1, 6))
    out = []
    for i in range(0, len(data), 7):  # arbitrary TCP segmentation
        out += d.feed(data[i:i + 7])
    assert [s for _, s, _ in out] == [1, 2, 3, 4, 5]
    assert d.counts["accepted"] == 5 and sum(v for k, v in d.counts.items() if k != "accepted") == 0


def test_decoder_rejects_malformed_without_stopping():
    d = _dec()
    good = [_sensor(i, i) for i in range(1, 12)]
    corrupted = bytearray(good[2])
    corrupted[HEADER.size + 3] ^= 0x10
    bad_len = encode(SENSOR, 100, np.zeros(3))  # wrong payload length for SENSOR
    bad_ver = bytearray(good[6])
    bad_ver[4] = 9
    stream = (good[0] + good[1][: len(good[1]) // 2]  # truncated
              + bytes(corrupted)  # bad CRC
              + b"\x00garbage!" + good[3]  # bad magic bytes before a good frame
              + good[5] + good[4]  # out of order: 4 after 5
              + good[5]  # duplicate
              + bytes(bad_ver) + bad_len + good[7] + good[8])
    out = d.feed(stream)
    assert [s for _, s, _ in out] == [1, 4, 6, 8, 9]
    c = d.counts
    assert c["truncated"] == 1 and c["bad_crc"] == 1 and c["bad_seq"] == 2
    assert c["bad_magic"] >= 1 and c["bad_version"] == 1 and c["bad_length"] == 1
    # and it keeps going
    assert [s for _, s, _ in d.feed(good[9] + good[10])] == [10, 11]


def _run_link(gait_trial, faults=None, duration_s=2.5):
    from exotraj.runtime.config import RuntimeConfig
    from exotraj.runtime.controllers import get_controller
    from exotraj.runtime.fakes import ExtrapolatingPredictor
    from exotraj.runtime.loop import RuntimeLoop
    from exotraj.timing import Timing

    timing = Timing()
    dev = TcpDevice("127.0.0.1", 0, accept_timeout_s=10)
    sim = TcpSimulator(gait_trial.matrix(DEFAULT_CHANNELS), port=dev.port, faults=faults, loop=True,
                       duration_s=duration_s + 2.0).start()
    cfg = RuntimeConfig(timing=timing, realtime=True, duration_s=duration_s, pin_cpus=False,
                        safety=__import__("exotraj.runtime.config", fromlist=["SafetyConfig"]).SafetyConfig(
                            stale_timeout_s=0.05))
    lp = RuntimeLoop(ExtrapolatingPredictor(timing), get_controller("mpc", timing)[0], dev, cfg)
    summary = lp.run()
    st = sim.join(5)
    return summary, st, lp


def test_tcp_end_to_end_loopback(gait_trial):
    s, st, lp = _run_link(gait_trial)
    assert st["error"] is None
    assert s["stop_reason"] == "duration"
    assert s["device"]["rx"]["accepted"] >= s["ticks"] - 50
    assert sum(v for k, v in s["device"]["rx"].items() if k != "accepted") == 0
    assert st["torque_frames"] >= s["ticks"] - 5  # one torque frame per tick reached the "microcontroller"
    assert st["stopped_by_host"]
    assert s["predictions"] > 0
    assert s["max_abs_torque_nm"] <= lp.cfg.safety.torque_limit_nm
    assert st["max_abs_torque_nm"] <= lp.cfg.safety.torque_limit_nm + 1e-5


def test_tcp_malformed_frames_are_counted_and_loop_keeps_running(gait_trial):
    faults = {100: "truncate", 150: "corrupt", 200: "reorder", 250: "duplicate", 300: "garbage"}
    s, st, lp = _run_link(gait_trial, faults=faults, duration_s=2.0)
    rx = s["device"]["rx"]
    assert s["stop_reason"] == "duration" and s["ticks"] == 400
    assert rx["truncated"] >= 1 and rx["bad_crc"] + rx["truncated"] >= 2
    assert rx["bad_seq"] >= 2 and rx["bad_magic"] >= 1
    assert s["fault"] is None, s["safety_events"]
    tq = lp.recorder.table()[:, [lp.recorder.col["torque_l"], lp.recorder.col["torque_r"]]]
    assert np.abs(tq).max() <= lp.cfg.safety.torque_limit_nm
    assert np.abs(np.diff(tq, axis=0)).max() <= lp.cfg.safety.rate_limit_nm_s * lp.timing.dt + 1e-9


def test_tcp_binds_loopback_by_default():
    dev = TcpDevice(port=0)
    try:
        assert dev._srv.getsockname()[0] == "127.0.0.1"
    finally:
        dev.close()


@pytest.mark.parametrize("spec", ["tcp:nohost", "bogus:1", "replay:"])
def test_bad_device_specs(spec):
    from exotraj.errors import ExotrajError
    from exotraj.runtime.devices import open_device

    with pytest.raises(ExotrajError):
        open_device(spec)


class _ResetSocket:
    """recv hands out ``chunks`` in turn, then raises a connection reset."""

    def __init__(self, chunks):
        self.chunks = list(chunks)

    def recv(self, n):
        if self.chunks:
            return self.chunks.pop(0)
        raise ConnectionResetError(104, "Connection reset by peer")


def test_sim_reset_after_the_hosts_stop_is_a_clean_end_and_before_it_an_error():
    from exotraj.runtime.devices.tcp import TcpSimulator, encode

    data = np.zeros((10, len(DEFAULT_CHANNELS)))
    after = TcpSimulator(data)
    after._recv(_ResetSocket([encode(STOP, 1, np.zeros(0))]))  # STOP read, then the reset
    after._recv(_ResetSocket([]))
    assert after.stopped_by_host and after._stop and after.error is None
    before = TcpSimulator(data)
    before._recv(_ResetSocket([]))
    assert before._stop and not before.stopped_by_host and "ConnectionResetError" in before.error
