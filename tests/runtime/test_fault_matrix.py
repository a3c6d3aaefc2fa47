"""Faults of the fault matrix (docs/hardware.md) not covered elsewhere: the device's write raising,
the inference worker dying, a frame of an unsupported CAN protocol."""

from __future__ import annotations

import numpy as np
import pytest
from rt_helpers import check_torque_invariants, run

from exotraj.runtime.devices.replay import ReplayDevice
from exotraj.runtime.fakes import ExtrapolatingPredictor
from exotraj.timing import Timing


def test_device_write_error_latches_and_ends_the_run(gait_trial):
    class Failing(ReplayDevice):
        calls = 0

        def write(self, torque):
            Failing.calls += 1
            if Failing.calls == 700:
                raise OSError("motor driver gone")
            super().write(torque)

    from exotraj.runtime.config import RuntimeConfig
    from exotraj.runtime.loop import RuntimeLoop
    from rt_helpers import BigPD

    timing = Timing()
    dev = Failing([gait_trial])
    lp = RuntimeLoop(ExtrapolatingPredictor(timing, latency_s=0.004), BigPD(timing), dev, RuntimeConfig(timing=timing))
    s = lp.run()
    assert s["stop_reason"] == "device_error"
    f = [e for e in s["faults"] if e["kind"] == "device_error"]
    assert f and f[0]["class"] == "latching" and f[0]["cleared_tick"] is None and f[0]["tick"] == 699
    assert "motor driver gone" in f[0]["reason"]
    assert np.abs(np.asarray(dev.torques)).max() <= lp.cfg.safety.torque_limit_nm


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")  # the worker's own death
def test_inference_worker_dying_latches(gait_trial):
    class Dies(ExtrapolatingPredictor):
        def predict(self, obs, nfe=None, noise="zero"):
            if self.calls >= 3:
                raise SystemExit("worker killed")  # not an Exception: it ends the worker thread
            return super().predict(obs, nfe, noise)

    s, lp, dev = run([gait_trial], predictor=Dies(Timing()), realtime=True, duration_s=2.0, pin_cpus=False)
    f = [e for e in s["faults"] if e["kind"] == "inference_worker_dead"]
    assert f and f[0]["class"] == "latching" and f[0]["cleared_tick"] is None, s["faults"]
    check_torque_invariants(lp, dev)
    n = int(np.ceil(lp.cfg.safety.fade_s / lp.timing.dt - 1e-9))
    assert np.all(dev.torques[f[0]["tick"] + n:] == 0.0)


def test_an_extended_id_frame_is_a_latching_protocol_fault(request):
    can = pytest.importorskip("can", reason="python-can not installed (pip install 'exotraj[can]')")
    from exotraj.runtime import faults as F
    from exotraj.runtime.hardware.can import CanDevice, CanDeviceConfig

    ch = f"proto-{request.node.name}"
    host, other = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    try:
        dev = CanDevice(CanDeviceConfig(channel=ch), bus=host)
        other.send(can.Message(arbitration_id=0x1234, data=bytes(8), is_extended_id=True))
        dev._drain(0.5)
        r = dev.pop_fault()
        assert r.startswith("can_protocol") and "extended-id frame 0x1234" in r
        assert F.classify(r) == "latching" and dev.counts["extended_frames"] == 1
    finally:
        host.shutdown()
        other.shutdown()
