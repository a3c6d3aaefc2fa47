"""Simulated AK motor firmware on a CAN bus (``exotraj motor-sim``; in-process in tests).

Each simulated motor answers frames addressed to its id as MIT-mode firmware does: enter / exit
motor mode and set zero (each answered with a state reply), and a command answered with one
quantised reply (position wrapped into the code range, velocity, torque, temperature, error
code). In motor mode the torque is the MIT law ``Kp (p_des - p) + Kd (v_des - v) + t_ff``
clamped to the model's range; outside it, zero. The joint moves

- ``replay``: as a recorded trial's hip angle and velocity (``advance="command"``: one sample per
  command, deterministic; ``"time"``: by wall time since motor mode was entered), played forward
  then backward so that the joint never jumps when the recording ends, or
- ``plant``: as the co-simulation plant (:class:`exotraj.runtime.devices.cosim.CosimDevice`:
  the rigid-body hip of Eq. 11, with or without the wearer's limb load, driven by a simulated
  human tracking the recording plus the motors' torque), one tick per pair of commands: when
  every motor has its command of tick k, the plant takes their torques and moves to k + 1, and
  every motor replies with the new state.

Temperature follows a first-order model (heating with torque squared). :class:`SimFault` injects,
per motor and command index: ``lost`` (no reply), ``late`` (the reply held back ``delay``
commands), ``error`` (error ``code`` in the replies), ``over_temperature`` (temperature
``value``), ``bus_error`` (an error frame instead of the reply). A schedule by time
(:mod:`.fault_schedule`, ``exotraj motor-sim --faults FILE``; t = 0 at the host's first
enter-motor-mode frame) injects those and ``wrong_length`` (a 6-byte frame to the host besides
each reply), ``unknown_id`` (a frame from an identifier that is no node, and a reply naming a
motor id the host does not have, besides each reply) and ``silent`` (nothing answered, special
frames included). Injected extra frames are counted in ``injected_frames``.

Non-finite samples of a replayed trajectory (NaN, inf: gaps in a recording) hold the last finite
value of their channel, with one ``RuntimeWarning`` naming the first such sample; a trajectory
that starts with one is refused (:func:`hold_last_finite`): there is no value to hold, and
turning it into 0 rad would make the joint jump.

python-can's ``virtual`` interface does not cross processes: between processes use
``udp_multicast`` (both sides map a channel name such as ``exo`` to the same group address).
"""

from __future__ import annotations

import gc
import threading
import time
import warnings
from dataclasses import dataclass

import numpy as np

from exotraj.data.channels import HIP_ANGLE, HIP_VELOCITY
from exotraj.errors import ConfigError, ExotrajError
from exotraj.runtime.hardware import ak_codec as ak
from exotraj.runtime.hardware.can import require_python_can
from exotraj.runtime.hardware.fault_schedule import FaultSchedule, ScheduledFault
from exotraj.timing import Timing

FAULT_KINDS = ("lost", "late", "error", "over_temperature", "bus_error")
#: the identifier of the foreign node that ``unknown_id`` makes talk (no AK motor or host uses it)
FOREIGN_NODE_ID = 0x6A5
#: the motor id named by an ``unknown_id`` reply to the host
UNKNOWN_MOTOR_ID = 0x7E


@dataclass(frozen=True)
class SimFault:
    kind: str
    at: int  # the motor's command index (commands since motor mode was entered) it starts at; -1:
    # from the replies to the special frames on (enter / exit / zero: an error present at power-up)
    count: int | None = 1  # commands affected (None: to the end)
    motor_id: int | None = None  # None: every motor
    delay: int = 1  # late: replies held back this many commands
    code: int = 2  # error: the error code
    value: float = 90.0  # over_temperature: the temperature (deg C)

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ConfigError(f"motor-sim fault kind must be one of {FAULT_KINDS}, got {self.kind!r}")
        if self.delay < 1:
            raise ConfigError(f"motor-sim late fault delay must be >= 1 command, got {self.delay}")

    def active(self, motor_id: int, k: int) -> bool:
        return ((self.motor_id is None or self.motor_id == motor_id) and k >= self.at
                and (self.count is None or k < self.at + self.count))


def parse_fault(spec: str) -> SimFault:
    """``KIND@AT[xCOUNT][:motor=ID][:code=N][:value=C][:delay=N]``, e.g. ``error@400:code=2:motor=1``."""
    head, *opts = spec.split(":")
    kind, _, rest = head.partition("@")
    at, _, count = rest.partition("x")
    try:
        kw = {"kind": kind, "at": int(at), "count": int(count) if count else 1}
        for o in opts:
            k, _, v = o.partition("=")
            k = {"motor": "motor_id"}.get(k, k)
            if k not in ("motor_id", "code", "delay", "value"):
                raise ValueError(k)
            kw[k] = float(v) if k == "value" else int(v)
    except ValueError:
        raise ConfigError(f"--fault {spec!r}: expected KIND@AT[xCOUNT][:motor=ID][:code=N][:value=C][:delay=N]"
                          ) from None
    return SimFault(**kw)


class SimMotor:
    """One motor's firmware state."""

    def __init__(self, motor_id: int, lim: ak.MotorLimits, side: int, ambient_c: float = 25.0) -> None:
        self.id, self.lim, self.side = motor_id, lim, side
        self.enabled = False
        self.zero = 0.0
        self.p_raw = 0.0  # joint position (motor side, before zeroing), rad
        self.v = 0.0
        self.tau = 0.0
        self.temperature = ambient_c
        self.commands = 0  # commands since motor mode was entered
        self.t_enter = time.monotonic()
        self.held: list[tuple[int, bytes]] = []  # late replies: (release at command index, data)
        self.log: list[tuple[str, float]] = []  # ("cmd", torque) / ("enter"|"exit"|"zero", 0)

    @property
    def position(self) -> float:
        """The reported position: relative to the zero, wrapped into the code range."""
        lo, span = self.lim.p_min, self.lim.p_max - self.lim.p_min
        return (self.p_raw - self.zero - lo) % span + lo


TRAJ_COLUMNS = (HIP_ANGLE["l"], HIP_ANGLE["r"], HIP_VELOCITY["l"], HIP_VELOCITY["r"])


def hold_last_finite(traj: np.ndarray, source: str = "trajectory", where=None) -> np.ndarray:
    """``traj`` [T, C] with every non-finite sample replaced by its column's last finite value and
    one ``RuntimeWarning`` naming the first one; refused (``ExotrajError``) if a column's first
    sample is not finite. ``where(k)``: extra words naming sample ``k`` (a trial and its own index)."""
    a = np.array(traj, dtype=np.float64)
    bad = ~np.isfinite(a)
    if not bad.any():
        return a
    names = TRAJ_COLUMNS if a.shape[1] == len(TRAJ_COLUMNS) else tuple(f"column {j}" for j in range(a.shape[1]))
    rows, cols = np.nonzero(bad)
    k = int(rows.min())
    j = int(cols[rows == k][0])
    at = f"sample {k}" + (f" ({where(k)})" if where is not None else "")
    if k == 0:
        raise ExotrajError(f"motor-sim {source}: {names[j]} is {a[0, j]} at {at}, the first sample: there is no "
                           "earlier value to hold; trim the recording to start at a finite sample")
    idx = np.where(bad, 0, np.arange(len(a))[:, None])
    np.maximum.accumulate(idx, axis=0, out=idx)
    a = np.take_along_axis(a, idx, axis=0)
    warnings.warn(f"motor-sim {source}: {int(bad.sum())} non-finite sample(s), the first {names[j]} = "
                  f"{traj[k][j]} at {at}; each holds its channel's last finite value", RuntimeWarning, stacklevel=3)
    return a


class MotorSimulator:
    """The simulated motors on one bus (see the module doc).

    ``trajectory``: [T, 4] hip angle l, r and velocity l, r (rad, rad/s) for ``replay``; motor i
    follows side ``sides[i]`` (0 left, 1 right) times ``signs[i]``. ``plant``: a co-simulation
    device (``read`` / ``write`` of both hips per tick) for ``mode="plant"``.
    """

    def __init__(self, bus, motor_ids: list[int], lim: ak.MotorLimits, *, trajectory: np.ndarray | None = None,
                 mode: str = "replay", advance: str = "command", sides: list[int] | None = None,
                 signs: list[float] | None = None, host_id: int = 0, faults: list[SimFault] | None = None,
                 timing: Timing | None = None, ambient_c: float = 25.0, heat_c_per_nm2: float = 0.05,
                 thermal_tau_s: float = 60.0, plant=None, source: str = "trajectory",
                 schedule: FaultSchedule | None = None) -> None:
        require_python_can()
        import can

        if mode not in ("replay", "plant"):
            raise ConfigError(f"motor-sim mode must be replay or plant, got {mode!r}")
        if advance not in ("command", "time"):
            raise ConfigError(f"motor-sim advance must be command or time, got {advance!r}")
        if mode == "plant" and (plant is None or len(motor_ids) != 2):
            raise ConfigError("motor-sim plant mode needs a co-simulation plant and two motors (left, right)")
        if mode == "replay" and (trajectory is None or np.asarray(trajectory).ndim != 2
                                 or np.asarray(trajectory).shape[1] != 4 or len(trajectory) < 2):
            raise ConfigError("motor-sim replay needs a trajectory [T >= 2, 4] (angle l, r, velocity l, r)")
        self.can = can
        self.bus = bus
        self.lim = lim
        self.mode, self.advance = mode, advance
        self.timing = timing or Timing()
        self.dt = self.timing.dt
        self.traj = None if trajectory is None else hold_last_finite(trajectory, source)
        sides = sides if sides is not None else list(range(len(motor_ids)))
        self.signs = [float(s) for s in (signs or [1.0] * len(motor_ids))]
        self.motors = {mid: SimMotor(mid, lim, sides[i] % 2, ambient_c) for i, mid in enumerate(motor_ids)}
        self._sign_of = {mid: self.signs[i] for i, mid in enumerate(motor_ids)}
        self.host_id = host_id
        self.faults = list(faults or [])
        self.schedule: tuple[ScheduledFault, ...] = (schedule or FaultSchedule()).of("motor")
        self._t0: float | None = None  # the schedule's t = 0: the first enter-motor-mode frame
        self.t0_unix: float | None = None  # the same instant in Unix time (aligns the schedule with a run)
        self.on_motor_mode = None
        self.injected: dict[str, int] = {}  # extra frames sent per scheduled kind  # called once with t0_unix at the first enter-motor-mode frame
        self.ambient_c, self.heat, self.tau_th = ambient_c, heat_c_per_nm2, thermal_tau_s
        self.counts = {"received": 0, "replies": 0, "lost": 0, "late": 0, "error_frames": 0, "ignored": 0,
                       "injected_frames": 0, "silent": 0, "handled_over_1ms": 0}
        self.max_lag_s = 0.0
        self.max_gc_s = 0.0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.error: str | None = None
        self.plant = plant
        if plant is not None:
            names = plant.channel_names
            self._plant_idx = [names.index(HIP_ANGLE[c]) for c in "lr"]
            self._plant_state(plant.read())
        self.plant_ticks = 0  # plant mode: ticks simulated since motor mode was entered

    @classmethod
    def from_recording(cls, bus, motor_ids, lim, path: str, dataset: str | None = None, **kw) -> "MotorSimulator":
        from exotraj.runtime.devices.replay import load_trials

        trials = load_trials(path, dataset)
        ang = [t.matrix([HIP_ANGLE["l"], HIP_ANGLE["r"]]) for t in trials]
        rec = [all(HIP_VELOCITY[s] in t.channels for s in "lr") for t in trials]
        vel = [t.matrix([HIP_VELOCITY["l"], HIP_VELOCITY["r"]]) if r else np.zeros_like(a)
               for t, r, a in zip(trials, rec, ang)]
        starts = np.cumsum([0] + [len(a) for a in ang])

        def where(k):
            i = int(np.searchsorted(starts, k, side="right") - 1)
            return f"trial {trials[i].key}, its sample {k - starts[i]}"

        # gaps hold the last finite value (NaN would otherwise become 0 rad: a jump)
        held = hold_last_finite(np.c_[np.concatenate(ang), np.concatenate(vel)], f"--replay {path}", where)
        for i, (t, r) in enumerate(zip(trials, rec)):
            if not r:  # no recorded velocity: the derivative of the (held) angle
                a, b = starts[i], starts[i + 1]
                held[a:b, 2:] = np.gradient(held[a:b, :2], 1.0 / t.sample_rate_hz, axis=0)
        return cls(bus, motor_ids, lim, trajectory=held, source=f"--replay {path}", **kw)

    # -- motion -------------------------------------------------------------------------------------
    def _plant_state(self, frame) -> None:
        """Every motor's position and velocity from the plant (motor = sign * hip): the angle as its
        sensors report it (standing offset, noise), the velocity its true one (an encoder's, not
        the recording's device filter)."""
        v = self.plant.state[self.plant.last_read_index, 2:]
        for m in self.motors.values():
            s = self._sign_of[m.id]
            m.p_raw, m.v = s * float(frame.values[self._plant_idx[m.side]]), s * float(v[m.side])

    def _move(self, m: SimMotor) -> None:
        s = self._sign_of[m.id]
        if self.mode == "replay":
            if self.advance == "command":
                k = m.commands
            else:
                k = int((time.monotonic() - m.t_enter) / self.dt)
            n = len(self.traj)
            j = k % (2 * n - 2)  # forward, then backward: the joint never jumps at the end
            row = self.traj[j if j < n else 2 * n - 2 - j]
            m.p_raw = s * row[m.side]
            m.v = s * row[2 + m.side] * (1.0 if j < n else -1.0)
        m.temperature += self.dt * (self.heat * m.tau * m.tau - (m.temperature - self.ambient_c) / self.tau_th)

    # -- frames -------------------------------------------------------------------------------------
    def scheduled(self, motor_id: int) -> list[ScheduledFault]:
        """The scheduled faults of this motor active now."""
        if not self.schedule or self._t0 is None:
            return []
        t = time.monotonic() - self._t0
        return [f for f in self.schedule if f.active(t, motor_id)]

    def _reply_data(self, m: SimMotor, k: int | None = None, sched=()) -> bytes:
        """The reply to command ``k`` (None: to a special frame)."""
        temp, err = m.temperature, 0
        for f in self.faults:
            if f.active(m.id, -1 if k is None else k):
                if f.kind == "error":
                    err = f.code
                elif f.kind == "over_temperature":
                    temp = f.value
        for f in sched:
            if f.kind == "error":
                err = f.code
            elif f.kind == "over_temperature":
                temp = f.amount()
        return ak.encode_reply(self.lim, m.id, m.position, m.v, m.tau, temp, err)

    def _send_extra(self, m: SimMotor, data: bytes, sched) -> None:
        """The frames ``wrong_length`` / ``unknown_id`` add besides a reply."""
        for f in sched:
            if f.kind == "wrong_length":
                frames = [(self.host_id, data[:6])]
            elif f.kind == "unknown_id":
                frames = [(FOREIGN_NODE_ID, data), (self.host_id, bytes([UNKNOWN_MOTOR_ID]) + data[1:])]
            else:
                continue
            for arb, d in frames:
                try:
                    self.bus.send(self.can.Message(arbitration_id=arb, data=d, is_extended_id=False))
                    self.counts["injected_frames"] += 1
                    self.injected[f.kind] = self.injected.get(f.kind, 0) + 1
                except self.can.CanError as e:
                    self.error = f"send failed: {e}"

    def _send(self, data: bytes | None, error_frame: bool = False) -> None:
        if error_frame:
            msg = self.can.Message(arbitration_id=0, is_error_frame=True, data=bytes(8), is_extended_id=False)
            self.counts["error_frames"] += 1
        else:
            msg = self.can.Message(arbitration_id=self.host_id, data=data, is_extended_id=False)
            self.counts["replies"] += 1
        try:
            self.bus.send(msg)
        except self.can.CanError as e:
            self.error = f"send failed: {e}"

    def handle(self, msg) -> None:
        """Answer one frame as the firmware would."""
        if msg.is_error_frame or msg.is_extended_id or msg.arbitration_id not in self.motors or len(msg.data) != 8:
            self.counts["ignored"] += 1  # our own replies echoed, other nodes
            return
        self.counts["received"] += 1
        if msg.timestamp:  # how long the frame waited in this process (kernel receive -> now)
            lag = time.time() - msg.timestamp
            if lag > self.max_lag_s:
                self.max_lag_s = lag
            if lag > 0.001:
                self.counts["handled_over_1ms"] += 1
        m = self.motors[msg.arbitration_id]
        data = bytes(msg.data)
        kind = ak.special_kind(data)
        if kind is not None:
            m.log.append((kind, 0.0))
            if kind == "enter":
                m.enabled, m.commands, m.t_enter = True, 0, time.monotonic()
                self.plant_ticks = 0
                if self._t0 is None:
                    self._t0, self.t0_unix = m.t_enter, time.time()
                    if self.on_motor_mode is not None:
                        self.on_motor_mode(self.t0_unix)
            elif kind == "exit":
                m.enabled, m.tau = False, 0.0
            else:
                m.zero = m.p_raw
            sched = self.scheduled(m.id)
            if any(f.kind == "silent" for f in sched):
                self.counts["silent"] += 1
                return
            self._send(self._reply_data(m, sched=sched))
            return
        p_des, v_des, kp, kd, t_ff = ak.decode_command(self.lim, data)
        pos = m.position
        tau = kp * (p_des - pos) + kd * (v_des - m.v) + t_ff if m.enabled else 0.0
        m.tau = min(max(tau, self.lim.t_min), self.lim.t_max)
        m.log.append(("cmd", m.tau))
        k = m.commands
        if self.mode == "plant":
            m.commands += 1
            self._step_plant()
            return
        self._move(m)  # (at command index k)
        m.commands += 1
        self._reply(m, k)

    def _step_plant(self) -> None:
        """Once every motor has the command of the tick: the plant moves, every motor replies."""
        ks = [m.commands for m in self.motors.values()]
        if min(ks) != max(ks) or not self.plant_ticks < ks[0]:
            return
        u = np.zeros(2)
        for m in self.motors.values():
            u[m.side] = self._sign_of[m.id] * m.tau
        if self.plant.finished:
            self.plant.reset()  # the recording ran out: the wearer starts it again
        self.plant.write(u)
        fr = self.plant.read()
        if fr is not None:
            self._plant_state(fr)
        self.plant_ticks += 1
        for m in self.motors.values():
            m.temperature += self.dt * (self.heat * m.tau * m.tau - (m.temperature - self.ambient_c) / self.tau_th)
            self._reply(m, m.commands - 1)

    def _reply(self, m: SimMotor, k: int) -> None:
        """The reply to the motor's command ``k``, as the injected faults make it."""
        while m.held and m.held[0][0] <= k:  # late replies due now go first
            self._send(m.held.pop(0)[1])
        sched = self.scheduled(m.id)
        active = [f for f in self.faults if f.active(m.id, k)] + sched
        if any(f.kind == "silent" for f in active):
            self.counts["silent"] += 1
            return
        if any(f.kind == "lost" for f in active):
            self.counts["lost"] += 1
            return
        if any(f.kind == "bus_error" for f in active):
            self._send(None, error_frame=True)
            return
        data = self._reply_data(m, k, sched)
        late = [f for f in active if f.kind == "late"]
        if late:
            self.counts["late"] += 1
            m.held.append((k + late[0].delay, data))
        else:
            self._send(data)
        self._send_extra(m, data, sched)

    def process(self, timeout: float = 0.0) -> int:
        """Handle every frame waiting on the bus (the first wait up to ``timeout``); frames handled."""
        n = 0
        while True:
            msg = self.bus.recv(timeout)
            if msg is None:
                return n
            timeout = 0.0
            self.handle(msg)
            n += 1

    def serve(self, duration_s: float | None = None) -> dict:
        """Answer frames until ``stop()`` or ``duration_s`` (blocking)."""
        t_end = None if duration_s is None else time.monotonic() + duration_s
        gc_t0 = [0.0]

        def gc_probe(phase, info):
            if phase == "start":
                gc_t0[0] = time.perf_counter()
            else:
                self.max_gc_s = max(self.max_gc_s, time.perf_counter() - gc_t0[0])
        # Firmware answers within a fraction of a ms: a full collection of the start-up objects
        # (measured: 71 ms) must not fall on a frame, so they are frozen out of it.
        gc.collect()
        gc.freeze()
        gc.callbacks.append(gc_probe)
        try:
            while not self._stop.is_set() and (t_end is None or time.monotonic() < t_end):
                self.process(0.05)
        except Exception as e:  # reported through stats()
            self.error = f"{type(e).__name__}: {e}"
        finally:
            gc.callbacks.remove(gc_probe)
            gc.unfreeze()
        return self.stats()

    def start(self) -> "MotorSimulator":
        self._thread = threading.Thread(target=self.serve, name="exotraj-motor-sim", daemon=True)
        self._thread.start()
        return self

    def request_stop(self) -> None:
        """End ``serve`` after the frame in hand (thread- and signal-safe)."""
        self._stop.set()

    def stop(self) -> dict:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
        return self.stats()

    def stats(self) -> dict:
        per = {}
        for mid, m in self.motors.items():
            cmds = [t for k, t in m.log if k == "cmd"]
            per[str(mid)] = {"commands": m.commands, "enabled": m.enabled,
                             "events": [k for k, _ in m.log if k != "cmd"],
                             "max_abs_torque_nm": round(max((abs(t) for t in cmds), default=0.0), 6),
                             "last_torque_nm": cmds[-1] if cmds else None,
                             "temperature_c": round(m.temperature, 2)}
        return {**self.counts, "t0_unix": self.t0_unix, "injected": dict(self.injected), "max_handling_lag_ms": round(self.max_lag_s * 1e3, 3),
                "max_gc_pause_ms": round(self.max_gc_s * 1e3, 3), "motors": per,
                "error": self.error}
