"""The 200 Hz run-time loop (SPEC section 6).

One I/O tick every ``dt`` on absolute deadlines: read sensors -> sensor safety checks ->
observation update -> prediction schedule (collect finished predictions, request a new one,
take the reference aligned to now) -> controller step (in the tick thread: one solve per tick)
-> safety filter -> write torque -> log row. Inference runs in its own thread (on the real
clock) and the tick only touches non-blocking queues, so it never waits on inference. On the
virtual clock everything is deterministic (see :mod:`exotraj.runtime.inference`).

Faults follow the policy of :mod:`exotraj.runtime.faults` (the safety layer decides): a
transient fault clears once its cause has been absent for ``safety.clear_s``; the loop then
drops the old prediction and asks for a fresh one, and assistance ramps back in. A latched fault
waits for :meth:`RuntimeLoop.request_rearm` (thread- and signal-safe; handled at the next tick).
"""

from __future__ import annotations

import gc
import os
import sys
import time

import numpy as np

from exotraj.control.controller import PATH_CODE
from exotraj.data.channels import HIP_ANGLE
from exotraj.errors import ConfigError
from exotraj.runtime import faults as F
from exotraj.runtime.clock import Clock, Deadlines, FakeClock, MonotonicClock
from exotraj.runtime.config import RuntimeConfig
from exotraj.runtime.inference import (InferenceResult, PredictorLike, ThreadedInference, VirtualInference,
                                       ProcessInference, preprocess_of, set_torch_threads)
from exotraj.runtime.telemetry.log import LogWriter, TickRecorder
from exotraj.runtime.observation import ObservationBuffer
from exotraj.runtime.safety import SafetyLayer
from exotraj.runtime.schedule import PredictionScheduler

STAGES = ("read", "check", "obs", "sched", "mpc", "safety", "write")


def _columns(channels: tuple[str, ...]) -> list[str]:
    return ["tick", "t_s", "wake_late_us", "seq", "session", "new_sample", *channels,
            "state_angle_l", "state_angle_r", "state_vel_l", "state_vel_r",
            "ref_angle_l", "ref_angle_r", "ref_vel_l", "ref_vel_r", "pred_id", "pred_age",
            "torque_cmd_l", "torque_cmd_r", "torque_l", "torque_r",
            *[f"{s}_us" for s in STAGES], "tick_us", "infer_sync_us", "safety_state", "deadline_miss",
            *EXTRA_COLUMNS]


#: per tick: the controller's solver path (code in exotraj.control.controller.SOLVER_PATHS),
#: its iterations and own solve time, and the tick thread's CPU time (to tell a tick whose own
#: work overran from one the machine delayed)
EXTRA_COLUMNS = ("solver_path", "solver_iters", "solve_us", "tick_cpu_us")


class RuntimeLoop:
    def __init__(self, predictor: PredictorLike, controller, device, cfg: RuntimeConfig | None = None,
                 clock: Clock | None = None, inference=None, controller_name: str = "") -> None:
        self.cfg = cfg = cfg or RuntimeConfig()
        pt = predictor.timing
        t = cfg.timing
        if (pt.obs_steps, pt.pred_steps) != (t.obs_steps, t.pred_steps) or abs(pt.dt - t.dt) > 1e-12:
            raise ConfigError(f"runtime timing (dt={t.dt}, T_o={t.obs_steps}, T_p={t.pred_steps}) does not match "
                              f"the predictor's (dt={pt.dt}, T_o={pt.obs_steps}, T_p={pt.pred_steps})")
        self.timing = t
        self.predictor = predictor
        self.controller = controller
        self.controller_name = controller_name or getattr(controller, "name", type(controller).__name__)
        self.device = device
        self.clock = clock or (MonotonicClock() if cfg.realtime else FakeClock())
        self.channels = tuple(device.channel_names)
        self.safety = SafetyLayer(cfg.safety, t.dt, self.channels)
        self.preprocess = preprocess_of(predictor)
        fs = getattr(device, "sample_rate_hz", None) or t.rate_hz
        if abs(fs - t.rate_hz) > 1e-6:
            raise ConfigError(f"device samples at {fs} Hz but the loop runs at {t.rate_hz} Hz")
        self.obs = ObservationBuffer(predictor.feature_names, self.channels, t, self.preprocess, fs)
        self.sched = PredictionScheduler(t, getattr(controller, "ref_steps", None), cfg.blend_rows,
                                         cfg.blend_ticks)
        cpus_infer = None
        self._tick_cpus = None
        if cfg.realtime and cfg.pin_cpus and hasattr(os, "sched_getaffinity"):
            cpus = sorted(os.sched_getaffinity(0))
            if len(cpus) >= 2:
                self._tick_cpus, cpus_infer = {cpus[0]}, set(cpus[1:])
        if inference is None:
            if self.clock.virtual:
                inference = VirtualInference(predictor, self.clock, cfg.inference_latency_s, cfg.nfe, cfg.noise)
            elif cfg.inference_process and getattr(predictor, "exotraj_source", None):
                inference = ProcessInference(predictor, self.clock, predictor.exotraj_source, cfg.nfe, cfg.noise,
                                             cfg.inference_threads, cpus_infer)
            else:
                inference = ThreadedInference(predictor, self.clock, cfg.nfe, cfg.noise, cfg.inference_threads,
                                              cpus_infer)
        self.inference = inference
        self.columns = _columns(self.channels)
        self.writer = LogWriter(cfg.log_path, self.columns) if cfg.log_path else None
        from exotraj.runtime.summary import summary_columns

        keep = summary_columns(self.columns) if cfg.table_columns == "summary" else None
        self.recorder = TickRecorder(self.columns, max(1, int(round(cfg.log_flush_s / t.dt))), self.writer, keep)
        if self.writer is not None:
            self.writer.attach(self)  # the MCAP log also records predictions and safety events
        self.predictions: list[tuple[int, int, np.ndarray]] = []  # (base tick, session, pred)
        self.inference_compute_ns: list[int] = []
        self.inference_latency_ns: list[int] = []
        self.session_offsets: dict[int, np.ndarray] = {}
        self.ticks = 0
        self.repeated_samples = 0
        self.stop_reason: str | None = None
        self._stop_flag = False
        self._rearm_flag = False
        self._obs_bufs = [np.empty((t.obs_steps, len(predictor.feature_names)), dtype=np.float32) for _ in range(2)]
        self._req_id = 0
        self._pending_since = 0
        self.wall_s = 0.0
        self.rss_mb: dict[str, float | None] = {}
        self.t0_unix: float | None = None
        self.rt_priority_applied: bool | None = None
        self.deadlines: Deadlines | None = None

    def request_stop(self) -> None:
        """Ask the loop to stop: torque fades to zero, then the loop ends (thread-safe)."""
        self._stop_flag = True

    def request_rearm(self) -> None:
        """An operator's re-arm (thread- and signal-safe: sets a flag). At the next tick (once a
        fault's fade has finished) it clears the fault, latched or not, except a stop request;
        assistance then ramps back in with a fresh prediction. ``exotraj run`` maps SIGUSR1 here."""
        self._rearm_flag = True

    def _after_rearm(self) -> None:
        """A cleared fault: the old prediction is stale (the schedule did not run while faulted)."""
        self.sched.reset()
        if hasattr(self.controller, "reset"):
            self.controller.reset()

    # ---------------------------------------------------------------------------------------------
    def _warmup_controller(self) -> None:
        """A few solves outside the loop, one of them with bounds active: the first pass through a
        solver path (LAPACK calls, buffers) is several ms slower than the rest (measured: a 4.8 ms
        first bound-active solve in a 10 min real-time run)."""
        n_ref = getattr(self.controller, "ref_steps", self.timing.horizon + 1)
        t = np.arange(n_ref)[:, None] * self.timing.dt
        for amp, x0 in ((0.3, np.zeros(4)), (1.2, np.array([1.2, -1.2, 8.0, -8.0]))):
            ref = np.c_[amp * np.sin(9 * t + [0.0, np.pi]), 9 * amp * np.cos(9 * t + [0.0, np.pi])]
            for _ in range(3):
                try:
                    self.controller.step(x0, ref)
                except Exception:
                    return  # a controller that fails will fail in the loop and be reported there

    def _warmup(self, n: int = 3) -> None:
        obs = np.zeros((1, self.timing.obs_steps, len(self.predictor.feature_names)), dtype=np.float32)
        for _ in range(n):
            try:
                self.predictor.predict(obs, nfe=self.cfg.nfe, noise=self.cfg.noise)
            except Exception:
                break  # a predictor that fails will fail in the loop and be reported there

    def run(self) -> dict:
        from exotraj.runtime.summary import resident_mb, summarize

        cfg = self.cfg
        n_ticks = None if cfg.duration_s is None else int(round(cfg.duration_s / self.timing.dt))
        set_torch_threads(cfg.inference_threads)
        if getattr(self.predictor, "needs_warmup", True) and not isinstance(self.inference, ProcessInference):
            self._warmup()  # first calls of a torch model are slow: not inside the loop
        old_switch = sys.getswitchinterval()
        old_sched = None
        old_aff = os.sched_getaffinity(0) if self._tick_cpus else None
        try:
            if cfg.switch_interval_s is not None:
                sys.setswitchinterval(cfg.switch_interval_s)
            if self._tick_cpus:
                try:
                    os.sched_setaffinity(0, self._tick_cpus)
                except OSError:
                    pass
            if cfg.rt_priority and cfg.realtime and hasattr(os, "sched_setscheduler"):
                try:
                    old_sched = (os.sched_getscheduler(0), os.sched_getparam(0))
                    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.rt_priority))
                    self.rt_priority_applied = True
                except OSError:
                    self.rt_priority_applied = False
            self.inference.start()  # (a worker process loads and warms up the model here)
            self.device.open()
            self._warmup_controller()
            if hasattr(self.controller, "reset"):
                self.controller.reset()
            gc.collect()
            gc.freeze()
            w0 = time.perf_counter()
            self.rss_mb["start"] = resident_mb()  # after warm-up: what the loop itself then adds
            self.t0_unix = time.time()  # tick 0, to align what other processes saw with the ticks
            self.deadlines = Deadlines(self.clock, self.timing.dt)
            while True:
                try:
                    self._run_ticks(n_ticks)
                    break
                except KeyboardInterrupt:
                    self._stop_flag = True  # fade out, then stop
            self.wall_s = time.perf_counter() - w0
            self.rss_mb["end"] = resident_mb()
        finally:
            if old_sched is not None:
                try:
                    os.sched_setscheduler(0, old_sched[0], old_sched[1])
                except OSError:
                    pass
            gc.unfreeze()
            sys.setswitchinterval(old_switch)
            if old_aff:
                try:
                    os.sched_setaffinity(0, old_aff)
                except OSError:
                    pass
            self.inference.stop()
            self.recorder.finish()
            self.device.close()
        summary = summarize(self)
        if self.writer is not None:
            self.writer.metadata = {"summary": summary, "config": cfg.to_dict()}
            self.writer.close()
            if self.writer.error:
                summary["log_error"] = self.writer.error
        return summary

    # ---------------------------------------------------------------------------------------------
    def _run_ticks(self, n_ticks: int | None) -> None:
        pc = time.perf_counter_ns
        clock, dl, dev, safety, obs, sched, inf = (self.clock, self.deadlines, self.device, self.safety,
                                                   self.obs, self.sched, self.inference)
        rec = self.recorder
        col = rec.col
        c_sens0 = col[self.channels[0]] if self.channels else 0
        c_sens1 = c_sens0 + len(self.channels)
        c_state = col["state_angle_l"]
        c_ref = col["ref_angle_l"]
        c_cmd = col["torque_cmd_l"]
        c_stage = col["read_us"]
        c_tick = col["tick_us"]
        c_path = col["solver_path"]
        path_code = PATH_CODE
        cpu_ns = time.thread_time_ns
        inf_timeout_ns = int(self.cfg.safety.inference_timeout_s * 1e9)
        ctrl = self.controller
        ctrl_applied = getattr(ctrl, "applied", None)
        last_seq = None
        last_values = np.zeros(len(self.channels))
        session = None
        session_reset = self.cfg.session_reset
        stop_on_fault = self.cfg.stop_on_fault
        stages = np.zeros(len(STAGES))
        has_dev_stop = hasattr(dev, "stop_requested")
        dev_fault = getattr(dev, "pop_fault", None)  # devices that detect their own faults (CAN)
        # True while a condition the device reported persists: without it a transient device fault latches
        dev_fault_active = getattr(dev, "fault_active", None)
        while n_ticks is None or self.ticks < n_ticks:
            tick = self.ticks
            late = dl.wait()
            t0 = pc()
            c0 = cpu_ns()
            # -- read ------------------------------------------------------------------------------
            frame = dev.read()
            t1 = pc()
            new = frame is not None and frame.seq != last_seq
            ok = False
            if has_dev_stop and dev.stop_requested:
                self._stop_flag = True
            if self._stop_flag and not safety.stopped:
                safety.stop(tick, F.STOP_REQUESTED)
            if dev_fault is not None:
                reason = dev_fault()
                if reason is not None:
                    safety.fault(tick, reason, confirmable=dev_fault_active is not None)
                if dev_fault_active is not None and safety.faulted and dev_fault_active():
                    safety.mark_bad(tick)
            # -- sensor checks -----------------------------------------------------------------------
            if new:
                last_seq = frame.seq
                if frame.session != session:
                    if session is not None and self.cfg.rearm_on_session and safety.rearm(tick, f"session {frame.session}"):
                        sched.exhausted = False
                    if session is not None and session_reset:
                        obs.reset()
                        sched.reset()
                        safety.reset_sensor_history()
                        safety.hold(tick, f"new session {frame.session}")
                        if hasattr(ctrl, "reset"):
                            ctrl.reset()
                    session = frame.session
                ok = safety.check_frame(frame.values, tick, True)
            else:
                safety.check_frame(None, tick, False)
            # -- fault policy: a transient fault whose cause is gone clears; an operator's re-arm --------
            if self._rearm_flag and not safety.fading:
                self._rearm_flag = False
                if safety.operator_rearm(tick):
                    self._after_rearm()
                    clear_faults = getattr(dev, "clear_faults", None)
                    if clear_faults is not None:
                        clear_faults()  # a device reporting each fault once reports a persisting one again
            if safety.try_clear(tick):
                self._after_rearm()
            t2 = pc()
            # -- observation -------------------------------------------------------------------------
            if ok:
                last_values[:] = frame.values
                obs.push(frame.values, frame.activity)
                if obs.calibrated and session not in self.session_offsets:
                    self.session_offsets[session] = obs.offsets.copy()
            elif tick > 0 and not safety.latched and obs.count:
                # hold the last good sample in place of a missing one (within the stale timeout) or
                # of a rejected one during a transient fault, so the window keeps its timing
                obs.push(last_values, -1)
                self.repeated_samples += 1
            t3 = pc()
            # -- schedule ------------------------------------------------------------------------------
            r: InferenceResult | None = inf.poll()
            if r is not None:
                if r.error is not None:
                    safety.fault(tick, F.reason(F.INFERENCE_ERROR, str(r.error)))
                elif sched.offer(r.req_id, r.base_tick, r.pred):
                    self.predictions.append((r.base_tick, session, r.pred))
                    self.inference_compute_ns.append(r.compute_ns)
                    self.inference_latency_ns.append(r.ready_ns - r.submit_ns)
            if not inf.alive:
                safety.fault(tick, F.INFERENCE_WORKER_DEAD)
            t_sync = 0
            if not safety.faulted:
                if inf.busy and clock.now_ns() - self._pending_since > inf_timeout_ns:
                    safety.fault(tick, F.reason(F.INFERENCE_LATE, f"no result within {inf_timeout_ns / 1e6:.0f} ms"))
                elif obs.ready and not inf.busy and sched.wants_request(tick):
                    self._req_id += 1
                    buf = self._obs_bufs[self._req_id & 1]
                    obs.window_into(buf)
                    self._pending_since = clock.now_ns()
                    ts = pc()
                    if inf.submit(self._req_id, tick, buf):
                        sched.requested(tick, self._req_id)
                    t_sync = pc() - ts
            ref = sched.reference(tick) if not safety.faulted else None
            if sched.exhausted and not safety.faulted:
                safety.fault(tick, F.reason(F.TRAJECTORY_EXHAUSTED, "no new prediction before the old one ran out"))
            t4 = pc()
            # -- controller ----------------------------------------------------------------------------
            u = None
            if ref is not None and not safety.faulted:
                try:
                    u = ctrl.step(obs.state, ref)
                except Exception as e:
                    safety.fault(tick, F.reason(F.CONTROLLER_ERROR, f"{type(e).__name__}: {e}"))
                    u = None
            elif not safety.faulted:
                safety.hold(tick)
            t5 = pc()
            out = safety.filter(u, tick)
            if ctrl_applied is not None:
                ctrl_applied(out)  # the MPC's first move is weighed against what was sent
            t6 = pc()
            try:
                dev.write(out)
            except Exception as e:
                safety.fault(tick, F.reason(F.DEVICE_ERROR, f"{type(e).__name__}: {e}"))
                self.stop_reason = "device_error"
            t7 = pc()
            c7 = cpu_ns()
            # -- log row -----------------------------------------------------------------------------
            row = rec.cur[rec.r]
            row[0] = tick
            row[1] = (clock.now_ns() - dl.start_ns) * 1e-9
            row[2] = late * 1e-3
            if frame is not None:
                row[3] = frame.seq
                row[4] = frame.session
                row[c_sens0:c_sens1] = frame.values
            row[5] = 1.0 if new else 0.0
            row[c_state:c_state + 4] = obs.state
            if ref is not None:
                row[c_ref:c_ref + 4] = ref[0]
                row[c_ref + 4] = sched.active_id
                row[c_ref + 5] = tick - sched.active_base
            if u is not None:
                row[c_cmd] = u[0]
                row[c_cmd + 1] = u[1]
            row[c_cmd + 2] = out[0]
            row[c_cmd + 3] = out[1]
            stages[0] = t1 - t0
            stages[1] = t2 - t1
            stages[2] = t3 - t2
            stages[3] = t4 - t3 - t_sync
            stages[4] = t5 - t4
            stages[5] = t6 - t5
            stages[6] = t7 - t6
            row[c_stage:c_stage + 7] = stages
            row[c_stage:c_stage + 7] *= 1e-3
            row[c_tick] = (t7 - t0 - t_sync) * 1e-3
            row[c_tick + 1] = t_sync * 1e-3
            row[c_tick + 2] = safety.state
            row[c_tick + 3] = 1.0 if dl.end() else 0.0
            if u is not None:
                row[c_path] = path_code.get(getattr(ctrl, "last_path", "none"), 0)
                row[c_path + 1] = getattr(ctrl, "last_iterations", 0)
                row[c_path + 2] = getattr(ctrl, "last_solve_s", 0.0) * 1e6
            else:
                row[c_path] = 0
            row[c_path + 3] = (c7 - c0) * 1e-3
            rec.commit()
            self.ticks += 1
            # -- stop conditions -----------------------------------------------------------------------
            if self.stop_reason == "device_error" and safety.faded_out:
                break
            if safety.faded_out and (self._stop_flag or (stop_on_fault and safety.latched)):
                self.stop_reason = self.stop_reason or ("stop_requested" if self._stop_flag else "fault")
                break
            if dev.finished:
                self.stop_reason = self.stop_reason or "device_finished"
                break
        else:
            self.stop_reason = self.stop_reason or "duration"


def run_loop(predictor, controller, device, cfg: RuntimeConfig | None = None, clock: Clock | None = None,
             **kw) -> dict:
    return RuntimeLoop(predictor, controller, device, cfg, clock, **kw).run()
