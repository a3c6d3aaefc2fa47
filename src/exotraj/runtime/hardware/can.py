"""AK-series hip motors on a CAN bus as a runtime device (``--device can:INTERFACE:CHANNEL``).

One bus (``python-can``: ``socketcan`` on Linux hardware, ``virtual`` in tests, ``udp_multicast``
to reach ``exotraj motor-sim`` in another process), one motor per hip in MIT mode
(:mod:`.ak_codec`). ``open`` enters motor mode (and zeros, if asked), each tick ``write`` sends a
torque-only command (Kp = Kd = 0) to both motors, and the next tick's ``read`` collects both
replies: motor position (unwrapped across the code range) and velocity become hip flexion angle
and velocity through a sign and an offset per side; reply torque, temperature and error code are
channels too. ``close`` sends zero torque and exits motor mode (the loop calls it on a stop and
in its ``finally``, so on a crash too).

Faults, reported through :meth:`CanDevice.pop_fault` to the safety layer (which fades torque to
zero and logs the reason): a motor silent for more than ``reply_timeout_ticks`` ticks (late),
replies that stay behind the commands for more than ``lost_after_ticks`` ticks (lost), a non-zero
error code, a temperature above ``temperature_limit_c``, and bus errors (error frames, a failed
send or receive). While a reply is missing the tick gets no new frame (the loop holds the last
sample). Replies are counted per motor against commands sent, since the MIT reply carries no
sequence number: ``k`` replies arriving together answer ``k`` commands, ``k - 1`` of them late.

Frames that are no reply of this device are counted and never decoded: ``other_frames`` (our
own commands echoed back, addressed to a motor), ``unknown_id_frames`` (an identifier that is
neither the host nor a motor, or a reply naming a motor id this device does not have) and
``wrong_length_frames`` (a frame to the host that is not 8 bytes). None of them is a fault: a
foreign node on the bus does not make the motors' state unknown.
"""

from __future__ import annotations

import atexit
import ipaddress
import time
import zlib
from dataclasses import asdict, dataclass, field

import numpy as np

from exotraj.data.channels import HIP_ANGLE, HIP_TORQUE, HIP_VELOCITY, HIP_VELOCITY_RAW
from exotraj.errors import ConfigError, ExotrajError
from exotraj.runtime.hardware import ak_codec as ak
from exotraj.runtime.devices.base import SensorFrame
from exotraj.timing import Timing
from exotraj.validation import check_finite, int_min, nonnegative, positive, validate_fields

SIDE_NAMES = {"l": "left", "r": "right"}
UDP_PORT = 43113


def motor_channels() -> tuple[str, ...]:
    """The channels a motor pair gives, in frame order. The reply's velocity is the motor's own,
    unfiltered estimate: it is both the hip velocity and the raw hip velocity
    (``hip_flexion_velocity_raw_*``, a ``kang-1imu-v2`` input), so that a model asking for the
    raw velocity gets it from the motors, never from a second (IMU) source."""
    return (HIP_ANGLE["l"], HIP_ANGLE["r"], HIP_VELOCITY["l"], HIP_VELOCITY["r"], HIP_TORQUE["l"], HIP_TORQUE["r"],
            "motor_temperature_l_degC", "motor_temperature_r_degC", "motor_error_l", "motor_error_r",
            HIP_VELOCITY_RAW["l"], HIP_VELOCITY_RAW["r"])


def require_python_can():
    try:
        import can
    except ModuleNotFoundError:
        raise ExotrajError("the CAN device needs python-can: pip install 'exotraj[can]'") from None
    return can


def resolve_channel(interface: str, channel: str) -> str:
    """``udp_multicast`` wants a multicast group address; a plain name (``exo``) is mapped to a
    stable address in 239.255.0.0/16 (administratively scoped) so both processes agree on it."""
    if interface != "udp_multicast":
        return channel
    try:
        ipaddress.ip_address(channel)
        return channel
    except ValueError:
        h = zlib.crc32(channel.encode())
        return f"239.255.{(h >> 8) & 0xFF}.{max(1, h & 0xFF)}"


def udp_port(channel: str) -> int:
    """The UDP port of a ``udp_multicast`` channel: one per channel name (buses of different names
    on one host do not hear each other), the default port for an explicit group address."""
    try:
        ipaddress.ip_address(channel)
        return UDP_PORT
    except ValueError:
        return 40000 + (zlib.crc32(channel.encode()) >> 16) % 20000


def open_bus(interface: str, channel: str, **kw):
    can = require_python_can()
    ch = resolve_channel(interface, channel)
    if interface == "udp_multicast":
        kw.setdefault("port", udp_port(channel))
    try:
        return can.Bus(interface=interface, channel=ch, **kw)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as e:
        raise ExotrajError(f"can:{interface}:{channel}: cannot open the bus ({type(e).__name__}: {e})") from None


@dataclass(frozen=True)
class MotorSide:
    """One hip's motor: hip angle = sign * motor position + offset; motor torque = sign * hip torque."""

    side: str
    motor_id: int
    sign: float = 1.0
    offset_rad: float = 0.0

    def __post_init__(self) -> None:
        if self.side not in SIDE_NAMES:
            raise ConfigError(f"motor side must be 'l' or 'r', got {self.side!r}")
        if not isinstance(self.motor_id, int) or not 1 <= self.motor_id <= 0x7FF:
            raise ConfigError(f"motor id of the {SIDE_NAMES[self.side]} hip must be an integer in 1..2047, "
                              f"got {self.motor_id!r}")
        if self.sign not in (1, -1, 1.0, -1.0):
            raise ConfigError(f"motor sign of the {SIDE_NAMES[self.side]} hip must be +1 or -1, got {self.sign!r}")
        check_finite(self.offset_rad, f"motor offset of the {SIDE_NAMES[self.side]} hip")

    @property
    def label(self) -> str:
        return f"motor {self.motor_id} ({SIDE_NAMES[self.side]})"


def parse_motors(spec: str) -> tuple[MotorSide, MotorSide]:
    """``left=1,right=2`` (``l=``/``r=`` too) -> the two sides."""
    ids: dict[str, int] = {}
    for part in filter(None, (p.strip() for p in str(spec).split(","))):
        k, sep, v = part.partition("=")
        side = {"left": "l", "l": "l", "right": "r", "r": "r"}.get(k.strip().lower())
        if not sep or side is None or not v.strip().lstrip("+").isdigit():
            raise ConfigError(f"--motors {spec!r}: expected left=ID,right=ID (e.g. left=1,right=2)")
        ids[side] = int(v)
    if set(ids) != {"l", "r"}:
        raise ConfigError(f"--motors {spec!r}: give both sides, e.g. left=1,right=2")
    if ids["l"] == ids["r"]:
        raise ConfigError(f"--motors {spec!r}: the two motors need different ids")
    return MotorSide("l", ids["l"]), MotorSide("r", ids["r"])


def parse_side_values(spec: str, what: str) -> dict[str, float]:
    out = {}
    for part in filter(None, (p.strip() for p in str(spec).split(","))):
        k, _, v = part.partition("=")
        side = {"left": "l", "l": "l", "right": "r", "r": "r"}.get(k.strip().lower())
        try:
            out[side] = float(v)
        except ValueError:
            side = None
        if side is None:
            raise ConfigError(f"{what} {spec!r}: expected left=VALUE,right=VALUE")
    return out


@dataclass(frozen=True)
class CanDeviceConfig:
    """The CAN device. ``limits``: overrides of the model's MIT ranges (:class:`ak_codec.MotorLimits`
    fields), checked. ``torque_limit_nm``: an extra clamp on the command below the code range
    (the safety layer clamps first; this guards the wire). ``reply_timeout_ticks``: ticks a motor
    may give no reply (the last sample is held) before it is a fault (late). ``lost_after_ticks``:
    ticks the replies may stay behind the commands (late ones catch up) before the missing ones
    count as lost, a fault. ``reply_grace_s``: a reply is not missing before this long after its
    command (a tick that starts late may read right after the previous write). ``reply_wait_s``: how long
    ``read`` may wait for outstanding replies (0 on real time: the reply to the previous tick's
    command had a whole tick to arrive; > 0 makes virtual-clock tests with a threaded simulator
    deterministic)."""

    interface: str = "virtual"
    channel: str = "exo"
    motors: tuple[MotorSide, MotorSide] = (MotorSide("l", 1), MotorSide("r", 2))
    model: str = "ak80-9"
    firmware: str = "v1"
    manual: str = ak.DEFAULT_MANUAL  # which manual's error table / temperature encoding (ak_codec)
    limits: dict = field(default_factory=dict)
    host_id: int = 0
    zero_on_start: bool = False
    temperature_limit_c: float = positive(70.0, finite=True)
    reply_timeout_ticks: int = int_min(1, minimum=0)
    lost_after_ticks: int = int_min(4, minimum=0)
    reply_grace_s: float = nonnegative(0.001, finite=True)
    reply_wait_s: float = nonnegative(0.0, finite=True)
    open_timeout_s: float = positive(2.0, finite=True)
    torque_limit_nm: float | None = positive(None, finite=True, allow_none=True)
    sample_rate_hz: float | None = positive(None, finite=True)  # None: the loop's rate (exotraj.timing.Timing)
    bus_kwargs: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.motors) != 2 or {m.side for m in self.motors} != {"l", "r"}:
            raise ConfigError("the CAN device needs one motor per side (l and r)")
        if len({m.motor_id for m in self.motors} | {self.host_id}) != 3:
            raise ConfigError(f"motor ids {[m.motor_id for m in self.motors]} and host id {self.host_id} must differ")
        ak.limits_for(self.model, self.firmware, **self.limits)  # refuses V3, checks overrides
        object.__setattr__(self, "manual", ak.check_manual(self.manual))
        if self.sample_rate_hz is None:
            object.__setattr__(self, "sample_rate_hz", Timing().rate_hz)
        validate_fields(self, "can")

    @property
    def motor_limits(self) -> ak.MotorLimits:
        return ak.limits_for(self.model, self.firmware, **self.limits)

    def ordered(self) -> tuple[MotorSide, MotorSide]:
        return tuple(sorted(self.motors, key=lambda m: m.side))  # (l, r)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["motors"] = [asdict(m) for m in self.ordered()]
        return d


class _Samples:
    """Per-tick durations (us) in preallocated chunks (no allocation on the tick)."""

    def __init__(self, chunk: int = 4096) -> None:
        self._chunks = [np.empty(chunk)]
        self._n = 0

    def add(self, us: float) -> None:
        c = self._chunks[-1]
        i = self._n % len(c)
        if i == 0 and self._n:
            c = np.empty(len(c))
            self._chunks.append(c)
        c[i] = us
        self._n += 1

    def values(self) -> np.ndarray:
        return np.concatenate(self._chunks)[: self._n]

    def pct_ms(self) -> dict:
        x = self.values() * 1e-3
        if len(x) == 0:
            return {"p50": None, "p99": None, "max": None}
        p50, p99 = np.percentile(x, [50, 99])
        return {"p50": round(float(p50), 4), "p99": round(float(p99), 4), "max": round(float(x.max()), 4)}


class CanDevice:
    """Two AK motors in MIT mode on one bus (see the module doc). ``bus``: an open python-can bus to
    use instead of opening ``cfg.interface``/``cfg.channel`` (tests)."""

    def __init__(self, cfg: CanDeviceConfig, bus=None) -> None:
        self.can = require_python_can()
        self.cfg = cfg
        self.lim = cfg.motor_limits
        self.sides = cfg.ordered()
        self.channel_names = motor_channels()
        self.sample_rate_hz = cfg.sample_rate_hz
        self._idx = {m.motor_id: i for i, m in enumerate(self.sides)}
        self._motor_ids = frozenset(self._idx)
        self._sign = np.array([float(m.sign) for m in self.sides])
        self._offset = np.array([m.offset_rad for m in self.sides])
        tmax = min(-self.lim.t_min, self.lim.t_max)
        self._tclamp = min(tmax, cfg.torque_limit_nm) if cfg.torque_limit_nm else tmax
        self._bus = bus
        self._own_bus = bus is None
        self._unwrap = [ak.Unwrapper(self.lim.p_min, self.lim.p_max) for _ in self.sides]
        self._msgs = [self.can.Message(arbitration_id=m.motor_id, data=bytearray(8), is_extended_id=False)
                      for m in self.sides]
        n = len(self.sides)
        self._pos = np.zeros(n)
        self._vel = np.zeros(n)
        self._tq = np.zeros(n)
        self._temp = np.zeros(n)
        self._err = np.zeros(n, dtype=np.int64)
        self._fresh = np.zeros(n, dtype=bool)
        self._got = np.zeros(n, dtype=np.int64)
        self._pending = np.zeros(n, dtype=np.int64)
        self._missing = np.zeros(n, dtype=np.int64)
        self._behind = np.zeros(n, dtype=np.int64)
        self._sent_at = 0.0
        self._sent_wall = 0.0
        self._values = np.zeros(len(self.channel_names))
        self._frame = SensorFrame(0, 0.0, self._values, self.channel_names)
        self._seq = 0
        self._t0 = 0.0
        self._faults: list[str] = []
        self._fault_kinds: set[tuple[str, int]] = set()
        self._open = False
        self._finished = False
        self.read_us = _Samples()
        self.write_us = _Samples()
        self.reply_us = _Samples()  # reply receive time after the tick's commands went out
        self.counts = {"frames_sent": 0, "frames_received": 0, "replies": 0, "lost_replies": 0, "late_replies": 0,
                       "missing_ticks": 0, "bus_errors": 0, "other_frames": 0, "extended_frames": 0,
                       "wrong_length_frames": 0, "unknown_id_frames": 0, "over_temperature": 0}
        self.error_codes: dict[str, int] = {}
        self.max_temperature_c = np.full(n, -np.inf)
        self.closed_with: list[str] = []

    # -- faults -------------------------------------------------------------------------------------
    def _fault(self, kind: str, i: int, detail: str) -> None:
        """Queue a fault for the safety layer; one report per kind and motor (counts keep counting)."""
        key = (kind, i)
        if key not in self._fault_kinds:
            self._fault_kinds.add(key)
            who = self.sides[i].label if i >= 0 else f"bus {self.cfg.interface}:{self.cfg.channel}"
            self._faults.append(f"{kind}: {who}: {detail}")

    def pop_fault(self) -> str | None:
        """The next fault not yet reported (the loop hands it to the safety layer), or None."""
        return self._faults.pop(0) if self._faults else None

    def fault_active(self) -> bool:
        """True while a condition this device reported persists (the fault policy keeps a transient
        fault from clearing until it is over): a motor behind on its replies or not replying, a
        motor reporting an error code or a temperature above the limit."""
        return bool((self._missing > 0).any() or (self._behind > 0).any() or (self._err != 0).any()
                    or (self._temp > self.cfg.temperature_limit_c).any())

    def clear_faults(self) -> None:
        """After an operator's re-arm: every kind may be reported again (a persisting one at once)."""
        self._faults.clear()
        self._fault_kinds.clear()

    def _condition_over(self, kind: str, i: int) -> None:
        """A transient condition of motor ``i`` ended: its kind may be reported again next time."""
        self._fault_kinds.discard((kind, i))

    # -- bus ----------------------------------------------------------------------------------------
    def _send(self, msg) -> bool:
        try:
            self._bus.send(msg, timeout=0.001)
        except self.can.CanError as e:
            self.counts["bus_errors"] += 1
            self._fault("can_bus_error", -1, f"send failed ({e})")
            return False
        self.counts["frames_sent"] += 1
        return True

    def _send_all(self, data: bytes) -> None:
        for msg in self._msgs:
            msg.data[:] = data
            self._send(msg)
        self._sent_wall = 0.0  # replies to these frames are not tick replies (no latency sample)

    def _drain(self, timeout: float = 0.0) -> None:
        """Take every frame waiting on the bus (the first wait up to ``timeout``)."""
        bus, lim, idx, got, host = self._bus, self.lim, self._idx, self._got, self.cfg.host_id
        while True:
            try:
                msg = bus.recv(timeout)
            except self.can.CanError as e:
                self.counts["bus_errors"] += 1
                self._fault("can_bus_error", -1, f"receive failed ({e})")
                return
            if msg is None:
                return
            timeout = 0.0
            self.counts["frames_received"] += 1
            if msg.is_error_frame:
                self.counts["bus_errors"] += 1
                self._fault("can_bus_error", -1, "error frame on the bus")
                continue
            if msg.is_extended_id:
                self.counts["extended_frames"] += 1
                self._fault("can_protocol", -1, f"extended-id frame 0x{msg.arbitration_id:x}: "
                            f"{ak.FIRMWARE_REFUSED['v3']}")
                continue
            data = msg.data
            if msg.arbitration_id != host:
                # our own commands echoed (udp_multicast, a loop-back socket) are addressed to a
                # motor; any other id is no node of this device: counted, never decoded
                self.counts["other_frames" if msg.arbitration_id in self._motor_ids else "unknown_id_frames"] += 1
                continue
            if len(data) != 8:  # a reply is 8 bytes (MIT mode, every firmware version): never decoded
                self.counts["wrong_length_frames"] += 1
                continue
            if data[0] not in idx:  # addressed to us from a motor id this device does not have
                self.counts["unknown_id_frames"] += 1
                continue
            i = idx[data[0]]
            if msg.timestamp and self._sent_wall:  # kernel receive time (socketcan, udp_multicast)
                self.reply_us.add((msg.timestamp - self._sent_wall) * 1e6)
            r = ak.decode_reply(lim, data, self.cfg.manual)
            got[i] += 1
            self.counts["replies"] += 1
            self._pos[i] = self._unwrap[i](r.position)
            self._vel[i] = r.velocity
            self._tq[i] = r.torque
            self._temp[i] = r.temperature_c
            self._err[i] = r.error
            if r.temperature_c > self.max_temperature_c[i]:
                self.max_temperature_c[i] = r.temperature_c
            if r.error:
                name = f"{r.error}:{r.error_name}"
                self.error_codes[name] = self.error_codes.get(name, 0) + 1
                self._fault("can_motor_error", i, f"{r.error_name} (code {r.error})")
            if r.temperature_c > self.cfg.temperature_limit_c:
                self.counts["over_temperature"] += 1
                self._fault("can_over_temperature", i,
                            f"{r.temperature_c:.0f} C above the limit {self.cfg.temperature_limit_c:.0f} C")

    def _wait_replies(self, what: str) -> None:
        t_end = time.monotonic() + self.cfg.open_timeout_s
        self._got[:] = 0
        while (self._got == 0).any():
            left = t_end - time.monotonic()
            if left <= 0:
                missing = [self.sides[i].label for i in np.flatnonzero(self._got == 0)]
                raise ExotrajError(f"can:{self.cfg.interface}:{self.cfg.channel}: no reply to {what} from "
                                   f"{', '.join(missing)} within {self.cfg.open_timeout_s:g} s (check power, "
                                   "motor ids, bitrate and termination)")
            self._drain(min(left, 0.05))

    # -- device protocol ----------------------------------------------------------------------------
    def open(self) -> None:
        if self._bus is None:
            self._bus = open_bus(self.cfg.interface, self.cfg.channel, **self.cfg.bus_kwargs)
        self._open = True
        atexit.register(self.close)
        self._send_all(ak.ENTER_MOTOR_MODE)
        self._wait_replies("enter motor mode")
        if self.cfg.zero_on_start:
            self._send_all(ak.SET_ZERO)
            self._wait_replies("set zero")
        for u in self._unwrap:
            u.reset()
        # a motor error or an over-temperature in the enter / zero replies is a real fault: it is
        # kept for the loop's first tick (it used to be cleared here and showed only if repeated)
        keep = ("can_motor_error", "can_over_temperature")
        self._faults[:] = [f for f in self._faults if f.startswith(keep)]
        self._fault_kinds = {k for k in self._fault_kinds if k[0] in keep}
        # No command until the first tick: the state replied now is stale by the time the loop
        # starts (warm-up), so the first frame is the reply to the first tick's command.
        self._drain()
        self._pending[:] = 0
        self._fresh[:] = False
        self._got[:] = 0
        self._t0 = time.monotonic()

    def read(self) -> SensorFrame | None:
        if not self._open:
            return None
        t0 = time.perf_counter_ns()
        got, pending = self._got, self._pending
        got[:] = 0
        self._drain()
        # A reply is not late before reply_grace_s has passed since its command (a tick that
        # starts late, right after the previous write, must not call it missing).
        t_end = self._sent_at + self.cfg.reply_grace_s
        if self.cfg.reply_wait_s > 0:
            t_end = max(t_end, time.monotonic() + self.cfg.reply_wait_s)
        while (got < pending).any() and time.monotonic() < t_end:
            self._drain(max(0.0, t_end - time.monotonic()))
        for i in range(len(self.sides)):
            g, p = int(got[i]), int(pending[i])
            if g == 0:
                if p:
                    self._missing[i] += 1
                    self.counts["missing_ticks"] += 1
                    if self._missing[i] > self.cfg.reply_timeout_ticks:
                        self._fault("can_reply_late", i, f"no reply for {self._missing[i]} ticks "
                                    f"({self._missing[i] * 1e3 / self.sample_rate_hz:.0f} ms)")
                continue
            if g > 1:
                self.counts["late_replies"] += g - 1
            pending[i] = max(0, p - g)
            if pending[i]:  # replies behind the commands: late ones catch up, lost ones never do
                self._behind[i] += 1
                if self._behind[i] > self.cfg.lost_after_ticks:
                    self.counts["lost_replies"] += int(pending[i])
                    self._fault("can_reply_lost", i, f"{int(pending[i])} command(s) got no reply within "
                                f"{self._behind[i] * 1e3 / self.sample_rate_hz:.0f} ms")
                    pending[i] = 0
                    self._behind[i] = 0
            else:
                if self._behind[i]:
                    self._condition_over("can_reply_lost", i)
                self._behind[i] = 0
            if self._missing[i]:
                self._condition_over("can_reply_late", i)
            self._missing[i] = 0
            self._fresh[i] = True
        frame = None
        if self._fresh.all():
            self._fresh[:] = False
            v = self._values
            v[0:2] = self._sign * self._pos + self._offset
            v[2:4] = self._sign * self._vel
            v[4:6] = self._sign * self._tq
            v[6:8] = self._temp
            v[8:10] = self._err
            v[10:12] = v[2:4]  # the raw hip velocity: the same motor velocity (motor_channels)
            fr = self._frame
            fr.seq = self._seq
            fr.timestamp = time.monotonic() - self._t0
            self._seq += 1
            frame = fr
        self.read_us.add((time.perf_counter_ns() - t0) * 1e-3)
        return frame

    def write(self, torque: np.ndarray) -> None:
        if not self._open:
            return
        t0 = time.perf_counter_ns()
        c = self._tclamp
        for i, msg in enumerate(self._msgs):
            tau = self._sign[i] * float(torque[i])
            tau = -c if tau < -c else c if tau > c else tau
            msg.data[:] = ak.encode_command(self.lim, t=tau)
            if self._send(msg):
                self._pending[i] += 1
        self._sent_at = time.monotonic()
        self._sent_wall = time.time()
        self.write_us.add((time.perf_counter_ns() - t0) * 1e-3)

    def close(self) -> None:
        """Zero torque, exit motor mode, release the bus (idempotent; also at interpreter exit)."""
        if not self._open:
            return
        self._open = False
        try:
            atexit.unregister(self.close)
        except Exception:
            pass
        try:
            self._send_all(ak.encode_command(self.lim))
            self.closed_with.append("zero_torque")
            self._got[:] = 0
            self._send_all(ak.EXIT_MOTOR_MODE)
            self.closed_with.append("exit_motor_mode")
            # the motors confirm (a reply each); bounded, so a dead bus cannot hang the stop
            t_end = time.monotonic() + 0.5
            while (self._got < 2).any() and time.monotonic() < t_end:
                self._drain(0.01)
        finally:
            if self._own_bus and self._bus is not None:
                self._bus.shutdown()
            self._finished = True

    @property
    def finished(self) -> bool:
        return self._finished

    def stats(self) -> dict:
        return {"kind": "can", **self.can_stats()}

    def can_stats(self) -> dict:
        """The summary's ``can`` block: frames, lost and late replies, error codes, bus errors, timings."""
        temps = {s.side: (None if not np.isfinite(t) else round(float(t), 1))
                 for s, t in zip(self.sides, self.max_temperature_c)}
        return {"interface": self.cfg.interface, "channel": self.cfg.channel, "model": self.cfg.model,
                "firmware": self.cfg.firmware, "motors": {s.side: s.motor_id for s in self.sides},
                **self.counts, "error_codes": dict(self.error_codes), "max_temperature_c": temps,
                "read_ms": self.read_us.pct_ms(), "write_ms": self.write_us.pct_ms(),
                "reply_latency_ms": self.reply_us.pct_ms(),
                "closed_with": list(self.closed_with)}
