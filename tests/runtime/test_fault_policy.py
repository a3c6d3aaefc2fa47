"""The fault policy (runtime/faults.py, runtime/safety.py): transient faults clear once their cause
has been absent for clear_s, at most max_rearms_per_minute times a minute; latching faults wait
for an operator's re-arm; a stop request is never re-armed; latch_all restores latch-everything.

All on the virtual clock (replay device, stand-in predictor, the big PD of rt_helpers so the
clamp and rate limit are exercised): tick numbers are exact.
"""

from __future__ import annotations

import json
import os
import re
import signal
from pathlib import Path

import numpy as np
import pytest
from rt_helpers import RuntimeConfig, SafetyConfig, check_cleared, check_fade, check_torque_invariants, latch_all, run

from exotraj.runtime import faults as F
from exotraj.runtime.devices.replay import ReplayDevice, ReplayFault
from exotraj.runtime.safety import HOLD, OK, SafetyLayer

FAULT_TICK = 600  # assisting by then (window ready at tick 249)
DT = 0.005
SRC = Path(__file__).resolve().parents[2] / "src" / "exotraj"


def _clear_ticks(lp_or_cfg) -> int:
    cfg = getattr(getattr(lp_or_cfg, "cfg", None), "safety", lp_or_cfg)
    return round(cfg.clear_s / DT)


@pytest.fixture(scope="module")
def long_trial():
    from exotraj.runtime.fakes import synthetic_gait_trial

    return synthetic_gait_trial(duration_s=20.0, seed=3, name="long")


# -- the classification -----------------------------------------------------------------------------
EXPECTED = {
    "sensor_stale": "transient", "sensor_nan": "transient", "sensor_range": "transient", "sensor_jump": "transient",
    "imu_stale": "transient", "can_reply_late": "transient", "can_reply_lost": "transient",
    "inference_late": "transient", "trajectory_exhausted": "transient",
    "controller_nan": "transient", "controller_error": "transient", "inference_error": "transient",  # once
    "can_motor_error": "latching", "can_over_temperature": "latching", "can_bus_error": "latching",
    "can_protocol": "latching", "inference_worker_dead": "latching", "device_error": "latching",
    "stop_requested": "latching",
}


@pytest.mark.parametrize("kind,cls", sorted(EXPECTED.items()))
def test_each_kind_is_classified_as_the_table_says(kind, cls):
    assert F.classify(kind) == cls
    assert F.classify(f"{kind}: some detail: with colons") == cls
    assert F.fault_kind(kind).repeat_latches == (kind in ("controller_nan", "controller_error", "inference_error"))
    assert f"``{kind}``" in F.__doc__  # documented in the module's table


def test_unknown_kinds_latch_and_reasons_parse():
    assert set(F.KINDS) == set(EXPECTED)
    for r in ("test", "something odd happened", "", "weird: x"):
        assert F.classify(r) == "latching"
    assert F.kind_of("sensor_nan: hip_flexion_angle_l_rad") == "sensor_nan"
    assert F.reason(F.SENSOR_JUMP, "x moved 0.5 rad") == "sensor_jump: x moved 0.5 rad"
    assert F.reason(F.INFERENCE_WORKER_DEAD) == "inference_worker_dead"
    assert {r["kind"]: r["class"] for r in F.table()}["unknown"] == "latching"


def test_every_reason_the_code_emits_is_in_the_table():
    """The kinds the CAN device and the IMU merger report (they build their own strings) and the
    loop's and the safety layer's constants are all classified: none falls to 'unknown'."""
    hw = (SRC / "runtime" / "hardware" / "can.py").read_text() + (SRC / "runtime" / "hardware" /
                                                                   "imu_merge.py").read_text()
    device_kinds = set(re.findall(r'_fault\("([a-z_]+)"', hw)) | set(re.findall(r'_faults\.append\(f"([a-z_]+):', hw))
    assert {"can_bus_error", "can_motor_error", "can_reply_late", "imu_stale"} <= device_kinds
    assert device_kinds <= set(F.KINDS)
    for name in ("loop.py", "safety.py"):
        text = (SRC / "runtime" / name).read_text()
        used = set(re.findall(r"F\.([A-Z_]+)", text)) - {"reason", "WINDOW_S", "LATCHING", "TRANSIENT"}
        assert used and all(getattr(F, u) in F.KINDS for u in used), used
        assert not re.search(r'fault\(tick, f?"[a-z_]+:', text), f"{name}: a reason not built from faults.py"


# -- the safety layer on its own --------------------------------------------------------------------
def _layer(**kw):
    ch = ("hip_flexion_angle_l_rad", "hip_flexion_angle_r_rad")
    return SafetyLayer(SafetyConfig(thermal_tau_s=0.0, **kw), DT, ch)


def _tick(sl, k, values, u=(6.0, -6.0)):
    """One tick as the loop does it: sensor check, clearing, filter (u only when usable)."""
    ok = sl.check_frame(np.asarray(values, dtype=float), k, True)
    cleared = sl.try_clear(k)  # the loop asks for a fresh prediction then: no reference this tick
    out = sl.filter(np.array(u) if (ok and not sl.faulted and not cleared) else None, k).copy()
    return ok, cleared, out


def test_layer_transient_clears_only_after_clear_s_of_good_frames():
    sl = _layer()
    n_clear, n_fade = _clear_ticks(sl.cfg), int(np.ceil(sl.cfg.fade_s / DT))
    good = (0.1, 0.1)
    outs = [_tick(sl, k, good)[2] for k in range(100)]
    assert sl.state == OK and outs[-1][0] == 6.0
    bad_ticks = [100, 101, 102, 140]  # a NaN burst, then one more bad sample later
    cleared_at = None
    for k in range(100, 400):
        ok, cleared, out = _tick(sl, k, (np.nan, 0.1) if k in bad_ticks else good)
        outs.append(out)
        if cleared:
            cleared_at = k
            break
        assert sl.faulted and not sl.latched
    assert cleared_at == 140 + n_clear  # clear_s after the last bad sample, not before
    tq = np.array(outs)
    assert np.all(tq[100 + n_fade:cleared_at] == 0) and abs(tq[100, 0]) < 6.0
    assert sl.state == HOLD and sl.faults[0]["cleared_tick"] == cleared_at and sl.faults[0]["class"] == "transient"
    ev = [(t["tick"], t["event"]) for t in sl.transitions]
    assert ev == [(100, "fault"), (cleared_at, "cleared"), (cleared_at, "auto_rearm")]
    ramp = [_tick(sl, k, good)[2][0] for k in range(cleared_at + 1, cleared_at + 60)]
    assert ramp[0] == pytest.approx(6.0 / sl.ramp_ticks) and ramp[-1] == 6.0  # the ramp-in
    assert np.all(np.diff(ramp) >= 0)


def _fault_and_clear(sl, k, reason="sensor_nan: x"):
    """A fault at tick k, ticks until it clears; the tick it cleared."""
    sl.fault(k, reason)
    while not sl.try_clear(k):
        sl.filter(None, k)
        k += 1
    return k


def test_layer_rearm_limit_latches_and_the_window_slides():
    sl = _layer(max_rearms_per_minute=2, clear_s=0.1)
    assert _fault_and_clear(sl, 0) == 20  # fade done at 19, clear_s after the fault
    k = _fault_and_clear(sl, 100) + 100
    assert sl.n_rearms == {"auto": 2}
    sl.fault(k, "sensor_jump: x")  # the third within 60 s: latches
    assert sl.latched and sl.faults[-1]["latched_by"] == "rearm_limit" and sl.faults[-1]["class"] == "latching"
    assert sl.transitions[-1]["event"] == "latched"
    for j in range(k, k + 13000):  # 65 s of good frames: a latched fault never clears by itself
        sl.filter(None, j)
        assert not sl.try_clear(j)
    assert sl.operator_rearm(k + 13000)
    assert sl.faults[-1]["cleared_tick"] == k + 13000 and sl.faults[-1]["cleared_by"] == "operator"
    # the operator's re-arm starts the window afresh: the next transient fault is transient again
    sl.fault(k + 13001, "sensor_nan: x")
    assert not sl.latched
    # the window slides: a re-arm more than 60 s back no longer counts
    sl2 = _layer(max_rearms_per_minute=1, clear_s=0.1)
    k2 = _fault_and_clear(sl2, 0)
    sl2.fault(k2 + 11999, "sensor_nan: x")  # 59.995 s after the re-arm: inside the last 60 s
    assert sl2.latched
    sl3 = _layer(max_rearms_per_minute=1, clear_s=0.1)
    k3 = _fault_and_clear(sl3, 0)
    sl3.fault(k3 + 12000, "sensor_nan: x")  # 60 s after: outside
    assert not sl3.latched


def test_layer_latching_kinds_repeat_and_stop():
    sl = _layer()
    sl.fault(0, "can_over_temperature: motor 1 (left): 85 C")
    for k in range(1, 400):
        sl.filter(None, k)
        assert not sl.try_clear(k)
    assert sl.latched and sl.faults[0]["class"] == "latching" and sl.faults[0]["cleared_tick"] is None
    # controller NaN: transient once, a repeat within 60 s latches
    sl = _layer(clear_s=0.1)
    sl.filter(np.array([1.0, 1.0]), 0)
    sl.filter(np.array([np.nan, 1.0]), 1)
    assert sl.fault_kind == "controller_nan" and not sl.latched
    k = 2
    while not sl.try_clear(k):
        sl.filter(None, k)
        k += 1
    sl.filter(np.array([1.0, 1.0]), k + 1)
    sl.filter(np.array([1.0, np.nan]), k + 2)
    assert sl.latched and sl.faults[-1]["latched_by"] == "repeat"
    # a transient fault during which a latching one arrives: latched, with the latching reason
    sl = _layer()
    sl.fault(0, "sensor_stale: no new sample for 20 ms")
    sl.fault(3, "can_bus_error: bus can0: error frame on the bus")
    assert sl.latched and sl.fault_reason.startswith("can_bus_error")
    assert [e["event"] for e in sl.transitions] == ["fault", "fault", "latched"]
    # a stop is never re-armed: not by the clear, not by the operator, not by a new session
    sl = _layer(clear_s=0.1)
    sl.fault(0, "sensor_nan: x")
    sl.stop(2)
    for k in range(3, 200):
        sl.filter(None, k)
        assert not sl.try_clear(k)
    assert not sl.operator_rearm(200) and not sl.rearm(201, "session 1")
    assert sl.stopped and sl.fault_reason == "stop_requested" and sl.transitions[-1]["event"] == "rearm_refused"


def test_layer_latch_all_and_unconfirmed_device_faults_latch():
    sl = _layer(latch_all=True)
    sl.fault(0, "sensor_nan: x")
    for k in range(1, 300):
        sl.filter(None, k)
        assert not sl.try_clear(k)
    assert sl.faults[0]["class"] == "latching" and sl.faults[0]["latched_by"] == "latch_all"
    sl = _layer()
    sl.fault(0, "can_reply_lost: motor 1 (left): 1 command(s) got no reply within 25 ms", confirmable=False)
    assert sl.latched and sl.faults[0]["latched_by"] == "unconfirmed"


def test_config_validation_of_the_policy():
    from exotraj.errors import ConfigError

    for bad in ({"clear_s": 0}, {"clear_s": -1.0}, {"max_rearms_per_minute": -1}, {"max_rearms_per_minute": 1.5},
                {"latch_all": "yes"}):
        with pytest.raises(ConfigError):
            SafetyConfig(**bad)
    assert SafetyConfig(max_rearms_per_minute=0).max_rearms_per_minute == 0


# -- in the loop ------------------------------------------------------------------------------------
def _state(lp):
    t = lp.recorder.table()
    return t[:, lp.recorder.col["safety_state"]]


def test_nan_sample_fades_within_100ms_and_rearms_after_clear_s(gait_trial):
    s, lp, dev = run([gait_trial], faults=[ReplayFault("nan", FAULT_TICK, ticks=5)])
    check_torque_invariants(lp, dev)
    tq = dev.torques
    assert np.abs(tq[FAULT_TICK - 1]).max() > 0.5
    assert np.all(tq[FAULT_TICK + 20:FAULT_TICK + 20 + 5] == 0)  # zero within 100 ms (20 ticks)
    f = check_cleared(s, lp, dev, "sensor_nan", FAULT_TICK + 4)  # the last NaN sample
    st = _state(lp)
    assert np.all(st[FAULT_TICK:f["cleared_tick"]] != OK)  # not before clear_s
    assert st[f["cleared_tick"]] == HOLD and (st[f["cleared_tick"]:] == OK).any()
    events = [(e["tick"], e["event"]) for e in s["fault_events"]]
    assert events == [(FAULT_TICK, "fault"), (f["cleared_tick"], "cleared"), (f["cleared_tick"], "auto_rearm")]
    assert s["fault"] is None and s["rearms"] == {"count": 1, "by": {"auto": 1},
                                                   "list": [{"tick": f["cleared_tick"], "how": "auto",
                                                             "kind": "sensor_nan"}]}
    assert s["fault_policy"] == {"clear_s": 0.5, "fade_s": 0.1, "max_rearms_per_minute": 6, "latch_all": False,
                                 "latched": False}
    # the ramp-in starts from zero: the first torque after the re-arm is at most one rate-limit step
    first = int(np.flatnonzero(np.abs(tq[f["cleared_tick"]:]).max(axis=1) > 0)[0]) + f["cleared_tick"]
    assert np.abs(tq[first]).max() <= lp.cfg.safety.rate_limit_nm_s * DT + 1e-12
    assert 0 < s["assisted_fraction"] < 1


def test_stale_sensor_clears_only_once_samples_flow(gait_trial):
    s, lp, dev = run([gait_trial], faults=[ReplayFault("stale", FAULT_TICK, ticks=60)])
    check_torque_invariants(lp, dev)
    stale_ticks = round(lp.cfg.safety.stale_timeout_s / DT)
    assert s["faults"][0]["kind"] == "sensor_stale" and s["faults"][0]["tick"] == FAULT_TICK + stale_ticks - 1
    # samples resume at FAULT_TICK + 60 (a jump there may join the fault): clear_s after the last bad tick
    last_bad = max([FAULT_TICK + 59] + [e["tick"] for e in s["safety_events"]])
    check_cleared(s, lp, dev, "sensor_stale", last_bad)


def test_rearm_limit_latches_in_the_loop(long_trial):
    # a one-sample NaN every 1.5 s: with at most 3 re-arms a minute, the fourth fault latches
    ticks = [600 + 300 * i for i in range(6)]
    s, lp, dev = run([long_trial], faults=[ReplayFault("nan", t) for t in ticks],
                     safety=SafetyConfig(max_rearms_per_minute=3))
    check_torque_invariants(lp, dev)
    f = s["faults"]
    assert [e["tick"] for e in f] == ticks[:4]  # after the latch the later NaNs are the same fault
    assert [e["class"] for e in f] == ["transient"] * 3 + ["latching"] and f[3]["latched_by"] == "rearm_limit"
    assert [e["cleared_tick"] for e in f] == [t + _clear_ticks(lp) for t in ticks[:3]] + [None]
    assert s["rearms"]["by"] == {"auto": 3} and s["fault"].startswith("sensor_nan")
    assert s["fault_policy"]["latched"] is True
    assert [e["event"] for e in s["fault_events"]][-2:] == ["fault", "latched"]
    check_fade(lp, dev, ticks[3])  # zero to the end
    for t in ticks[:3]:
        assert np.abs(dev.torques[t + _clear_ticks(lp):ticks[ticks.index(t) + 1]]).max() > 0.5


class HookedReplay(ReplayDevice):
    """A replay whose ``read`` runs a hook (the loop, the read count) first: operator actions and
    device faults at exact ticks."""

    def __init__(self, trials, hook, **kw):
        super().__init__(trials, loop=False, **kw)
        self.hook, self.lp, self._faults = hook, None, []

    def read(self):
        self.hook(self, self._reads)
        return super().read()

    def pop_fault(self):
        return self._faults.pop(0) if self._faults else None


def _hooked_run(trials, hook, safety=None, fault_active=None, controller=None):
    from rt_helpers import BigPD

    from exotraj.runtime.fakes import ExtrapolatingPredictor
    from exotraj.runtime.loop import RuntimeLoop
    from exotraj.timing import Timing

    dev = HookedReplay(list(trials), hook)
    if fault_active is not None:
        dev.fault_active = lambda: fault_active(dev._reads - 1)
    timing = Timing()
    cfg = RuntimeConfig(timing=timing, safety=safety or SafetyConfig())
    lp = RuntimeLoop(ExtrapolatingPredictor(timing, latency_s=0.004), controller or BigPD(timing), dev, cfg)
    dev.lp = lp
    return lp.run(), lp, dev


def test_operator_rearm_clears_a_latched_fault_in_a_running_loop(gait_trial):
    def hook(dev, k):
        if k == FAULT_TICK:
            dev._faults.append("can_motor_error: motor 1 (left): over_current (code 2)")
        if k == 700:
            dev.lp.request_rearm()  # as SIGUSR1 would, from outside the tick

    s, lp, dev = _hooked_run([gait_trial], hook)
    check_torque_invariants(lp, dev)
    f = s["faults"][0]
    assert f["kind"] == "can_motor_error" and f["class"] == "latching"
    assert f["cleared_tick"] == 700 and f["cleared_by"] == "operator"
    check_fade(lp, dev, FAULT_TICK, until=701)  # latched: zero until the operator re-armed
    assert np.abs(dev.torques[700:]).max() > 0.5  # assisting again, with a fresh prediction
    assert s["rearms"]["by"] == {"operator": 1} and s["fault"] is None
    assert ("operator_rearm", 700) in [(e["event"], e["tick"]) for e in s["fault_events"]]


def test_operator_rearm_from_another_thread_waits_for_the_fade(gait_trial):
    import threading

    def hook(dev, k):
        if k == FAULT_TICK:
            dev._faults.append("inference_worker_dead")
        if k == FAULT_TICK + 3:  # mid-fade: the request waits until the fade is done
            t = threading.Thread(target=dev.lp.request_rearm)
            t.start()
            t.join()

    s, lp, dev = _hooked_run([gait_trial], hook)
    check_torque_invariants(lp, dev)
    n_fade = int(np.ceil(lp.cfg.safety.fade_s / DT))
    f = s["faults"][0]
    assert f["class"] == "latching" and f["cleared_by"] == "operator"
    assert f["cleared_tick"] == FAULT_TICK + n_fade  # the first tick after the fade finished
    assert not any(e["event"] == "rearm_refused" for e in s["fault_events"])


def test_stop_request_is_never_rearmed(gait_trial):
    def hook(dev, k):
        if k == FAULT_TICK:
            dev.lp.request_stop()
        if k == FAULT_TICK + 2:
            dev.lp.request_rearm()  # waits for the fade; the loop ends when it is done

    s, lp, dev = _hooked_run([gait_trial], hook)
    check_torque_invariants(lp, dev)
    assert s["stop_reason"] == "stop_requested" and s["fault"] == "stop_requested"
    assert s["rearms"]["count"] == 0 and s["faults"][0]["class"] == "latching"
    check_fade(lp, dev, FAULT_TICK)
    # a stop during a transient fault: the stop latches, nothing re-arms, the loop ends
    def hook2(dev, k):
        if k == FAULT_TICK:
            dev._faults.append("sensor_range: x=99")
        if k == FAULT_TICK + 2:
            dev.lp.request_stop()

    s2, lp2, dev2 = _hooked_run([gait_trial], hook2, fault_active=lambda k: False)
    assert s2["stop_reason"] == "stop_requested" and s2["fault"] == "stop_requested"
    assert s2["rearms"]["count"] == 0 and s2["ticks"] < FAULT_TICK + 30


def test_device_faults_clear_only_when_the_device_says_so(gait_trial):
    def hook(dev, k):
        if k == FAULT_TICK:
            dev._faults.append("can_reply_late: motor 2 (right): no reply for 2 ticks (10 ms)")

    # the device reports the condition active until read 700
    s, lp, dev = _hooked_run([gait_trial], hook, fault_active=lambda k: FAULT_TICK <= k < 700)
    check_torque_invariants(lp, dev)
    check_cleared(s, lp, dev, "can_reply_late", 699)
    # a device without fault_active cannot say when it is over: the fault latches
    s2, lp2, dev2 = _hooked_run([gait_trial], hook)
    assert s2["faults"][0]["class"] == "latching" and s2["faults"][0]["latched_by"] == "unconfirmed"
    check_fade(lp2, dev2, FAULT_TICK)


def test_latch_all_restores_the_old_behaviour(gait_trial):
    faults = [ReplayFault("nan", FAULT_TICK), ReplayFault("jump", 900, value=0.6)]
    s, lp, dev = run([gait_trial], faults=faults, safety=latch_all())
    check_torque_invariants(lp, dev)
    check_fade(lp, dev, FAULT_TICK)
    assert s["fault"].startswith("sensor_nan") and s["rearms"]["count"] == 0
    # as before the policy: the first reason is kept, a later fault of another kind is recorded
    assert [(e["tick"], e["reason"].split(":")[0]) for e in s["safety_events"]] == [(FAULT_TICK, "sensor_nan"),
                                                                                   (900, "sensor_jump")]
    assert [f["class"] for f in s["faults"]] == ["latching", "latching"]
    assert all(f["cleared_tick"] is None for f in s["faults"])
    # without a fault the policy and latch-all run the same loop, tick for tick
    a = run([gait_trial])[2].torques
    b = run([gait_trial], safety=latch_all())[2].torques
    np.testing.assert_array_equal(a, b)


def test_sigusr1_maps_to_request_rearm():
    from exotraj.commands.runtime import _on_rearm_signal, _restore_rearm_signal

    if not hasattr(signal, "SIGUSR1"):
        pytest.skip("no SIGUSR1 on this platform")
    got = []
    before = signal.getsignal(signal.SIGUSR1)
    old = _on_rearm_signal(lambda: got.append(1))
    try:
        os.kill(os.getpid(), signal.SIGUSR1)  # the handler runs in this (the main) thread right away
    finally:
        _restore_rearm_signal(old)
    assert got == [1] and signal.getsignal(signal.SIGUSR1) == before


@pytest.fixture
def glitch_file():
    p = SRC.parents[2] / "shared" / "datasets" / "hipexo-kang" / "data" / "AB02" / "CCW_BT_3.npy.gz"
    if not p.exists():
        pytest.skip(f"shared recording not found at {p}")
    return p


def test_cli_flags_on_a_recorded_glitch(glitch_file, capsys):
    """AB02/CCW_BT_3 has a recorded 0.448 rad one-step angle jump at sample 1277: the default
    policy clears it; --latch-all keeps it latched; the flags reach the summary."""
    from exotraj import cli

    base = ["run", "--model", "fake:extrapolate", "--device", f"replay:{glitch_file}", "--duration", "9",
            "--controller", "pd", "--latency", "0.004", "--json"]
    assert cli.main(base + ["--clear-ms", "250", "--max-rearms-per-minute", "2"]) == 0
    s = json.loads(capsys.readouterr().out)
    for key in ("ticks", "safety_events", "fault", "stop_reason", "faults", "rearms", "fault_events"):
        assert key in s
    assert s["fault_policy"] == {"clear_s": 0.25, "fade_s": 0.1, "max_rearms_per_minute": 2, "latch_all": False,
                                 "latched": False}
    f = s["faults"][0]
    assert (f["tick"], f["kind"], f["class"], f["cleared_tick"]) == (1277, "sensor_jump", "transient", 1277 + 50)
    assert set(f) >= {"tick", "kind", "class", "cleared_tick"} and s["rearms"]["count"] == 1
    assert s["fault"] is None
    assert cli.main(base + ["--latch-all"]) == 0
    s2 = json.loads(capsys.readouterr().out)
    assert s2["faults"][0]["class"] == "latching" and s2["faults"][0]["cleared_tick"] is None
    assert s2["fault"].startswith("sensor_jump") and s2["rearms"]["count"] == 0
    assert s2["assisted_fraction"] < s["assisted_fraction"]


def test_fault_replay_reports_assisted_share_and_names_latched_glitches():
    from exotraj.data.channels import HIP_ANGLE
    from exotraj.evaluation.fault_replay import fault_replay, pick_clear, sweep_clear, to_markdown
    from exotraj.runtime.fakes import synthetic_gait_trial

    clean = synthetic_gait_trial(duration_s=6.0, seed=4, name="clean", subject="S01")
    glitch = synthetic_gait_trial(duration_s=6.0, seed=5, name="glitch", subject="S02")
    glitch.channels[HIP_ANGLE["l"]][800:] += 0.5  # a recorded step: one jump
    res = fault_replay([clean, glitch], controller="pd")
    v = res["variants"]
    assert set(v) == {"latch_all", "latch_all_rearm_each_trial", "policy"}
    assert v["latch_all"]["latched"][0]["trial"] == "S02/glitch" and v["latch_all"]["latched"][0]["trial_tick"] == 800
    assert v["policy"]["latched"] == [] and v["policy"]["rearms"] == 1
    assert v["policy"]["faults"][0]["cleared_tick"] - v["policy"]["faults"][0]["tick"] == 100  # 0.5 s
    pt = {p["trial"]: p for p in v["policy"]["per_trial"]}
    pl = {p["trial"]: p for p in v["latch_all"]["per_trial"]}
    assert pt["S01/clean"] == pl["S01/clean"]  # no fault: the same run
    assert pl["S02/glitch"]["assisted_fraction"] < pt["S02/glitch"]["assisted_fraction"] - 0.2
    assert v["latch_all"]["assisted_fraction"] < v["policy"]["assisted_fraction"]
    assert v["policy"]["rearms_per_trial"] == {"mean": 0.5, "max": 1, "trials_with_rearms": 1}
    rows = sweep_clear([glitch], [0.25, 0.5], controller="pd")
    assert [r["variant"] for r in rows] == ["latch_all", "clear_0.25", "clear_0.5"]
    assert rows[1]["assisted_fraction"] > rows[2]["assisted_fraction"] > rows[0]["assisted_fraction"]
    assert pick_clear(rows, ratio_ok=100.0)[0] == 0.25
    md = to_markdown(res, rows)
    assert "S02/glitch tick 800" in md and "still latch under the policy: none" in md
