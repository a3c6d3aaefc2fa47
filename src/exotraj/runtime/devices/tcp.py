"""TCP link to the microcontroller that reads the IMUs and motors every 5 ms (SPEC section 6).

The host (``exotraj run --device tcp:HOST:PORT``) listens on HOST:PORT (127.0.0.1 unless told
otherwise) and accepts one microcontroller connection; :class:`TcpSimulator`
(``exotraj tcp-sim``) is a stand-in for the microcontroller that streams a recorded trial.

Frame format (all little-endian; one frame per message, back to back on the stream)::

    offset  size  field
    0       4     magic  b"EXOT"
    4       1     version  1
    5       1     type  1 = SENSOR (controller <- device), 2 = TORQUE (controller -> device),
                        3 = STOP (either way: stop, torque to zero; empty payload)
    6       2     payload length in bytes (uint16), a multiple of 4
    8       4     sequence number (uint32), strictly increasing per direction
    12      n     payload: float32 values
    12 + n  4     CRC32 (zlib.crc32) of bytes 0 .. 12 + n - 1 (uint32)

SENSOR payload: ``[timestamp_s, v_1, ..., v_C]`` with the C channel values in the agreed order
(:data:`DEFAULT_CHANNELS` unless both sides are told otherwise), so n = 4 (1 + C).
TORQUE payload: ``[torque_left_Nm, torque_right_Nm]`` (n = 8).

The receiver never stops on a malformed frame: bad magic (bytes skipped to the next magic),
unknown version or type, wrong length for the type, bad CRC, a frame cut short (the next magic
appears inside its declared length: counted as truncated) and an out-of-order or duplicate
sequence number are each counted and dropped.
"""

from __future__ import annotations

import errno
import socket
import struct
import threading
import time
import zlib
from collections import deque

import numpy as np

from exotraj.data.channels import FEATURE_PRESETS
from exotraj.errors import ExotrajError
from exotraj.runtime.devices.base import SensorFrame

MAGIC = b"EXOT"
VERSION = 1
SENSOR, TORQUE, STOP = 1, 2, 3
HEADER = struct.Struct("<4sBBHI")
CRC = struct.Struct("<I")
MAX_PAYLOAD = 4 * 256
DEFAULT_CHANNELS: tuple[str, ...] = tuple(FEATURE_PRESETS["kang-1imu"])
COUNTERS = ("accepted", "bad_magic", "bad_version", "bad_type", "bad_length", "bad_crc", "truncated", "bad_seq")


def encode(ftype: int, seq: int, values=()) -> bytes:
    payload = np.asarray(values, dtype="<f4").tobytes()
    head = HEADER.pack(MAGIC, VERSION, ftype, len(payload), seq & 0xFFFFFFFF)
    body = head + payload
    return body + CRC.pack(zlib.crc32(body) & 0xFFFFFFFF)


class FrameDecoder:
    """Incremental decoder of a byte stream; ``feed`` returns the accepted frames."""

    def __init__(self, expected_len: dict[int, int]) -> None:
        self.expected_len = dict(expected_len)
        self.buf = bytearray()
        self.last_seq: dict[int, int] = {}
        self.counts = {c: 0 for c in COUNTERS}

    def feed(self, data: bytes) -> list[tuple[int, int, np.ndarray]]:
        self.buf += data
        out = []
        buf = self.buf
        while True:
            i = buf.find(MAGIC)
            if i < 0:
                if len(buf) > 3:
                    self.counts["bad_magic"] += 1
                    del buf[:len(buf) - 3]  # keep a possible partial magic
                break
            if i > 0:
                self.counts["bad_magic"] += 1
                del buf[:i]
            if len(buf) < HEADER.size:
                break
            _, ver, ftype, n, seq = HEADER.unpack_from(buf)
            if ver != VERSION:
                self.counts["bad_version"] += 1
                del buf[:1]
                continue
            if ftype not in self.expected_len:
                self.counts["bad_type"] += 1
                del buf[:1]
                continue
            if n != self.expected_len[ftype] or n > MAX_PAYLOAD:
                self.counts["bad_length"] += 1
                del buf[:1]
                continue
            total = HEADER.size + n + CRC.size
            if len(buf) < total:
                nxt = buf.find(MAGIC, 1)
                if nxt < 0:
                    break  # wait for the rest
                self.counts["truncated"] += 1
                del buf[:nxt]
                continue
            (crc,) = CRC.unpack_from(buf, HEADER.size + n)
            if crc != zlib.crc32(memoryview(buf)[:HEADER.size + n]) & 0xFFFFFFFF:
                nxt = buf.find(MAGIC, 1, total)
                self.counts["truncated" if nxt > 0 else "bad_crc"] += 1
                del buf[:nxt if nxt > 0 else 1]
                continue
            last = self.last_seq.get(ftype)
            if last is not None and seq <= last:
                self.counts["bad_seq"] += 1
                del buf[:total]
                continue
            self.last_seq[ftype] = seq
            values = np.frombuffer(bytes(buf[HEADER.size:HEADER.size + n]), dtype="<f4")
            del buf[:total]
            self.counts["accepted"] += 1
            out.append((ftype, seq, values))
        return out


class TcpDevice:
    """The host end: listens, accepts one microcontroller, one SENSOR frame per ``read``."""

    def __init__(self, host: str = "127.0.0.1", port: int = 5555, channels: tuple[str, ...] | None = None,
                 accept_timeout_s: float = 30.0, max_backlog: int = 2, sample_rate_hz: float = 200.0) -> None:
        self.channel_names = tuple(channels or DEFAULT_CHANNELS)
        self.sample_rate_hz = sample_rate_hz
        self.host, self.accept_timeout_s = host, accept_timeout_s
        self.max_backlog = max_backlog
        self.decoder = FrameDecoder({SENSOR: 4 * (1 + len(self.channel_names)), STOP: 0, TORQUE: 8})
        self._srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._srv.bind((host, port))
        except OSError as e:
            self._srv.close()
            raise ExotrajError(f"tcp:{host}:{port}: cannot listen ({e})") from None
        self._srv.listen(1)
        self.port = self._srv.getsockname()[1]
        self._conn: socket.socket | None = None
        self._queue: deque = deque()
        self._tx_seq = 0
        self._finished = False
        self.stop_requested = False
        self.dropped_backlog = 0
        self.tx_dropped = 0
        self.rx_frames = 0

    def open(self) -> None:
        self._srv.settimeout(self.accept_timeout_s)
        try:
            conn, _ = self._srv.accept()
        except socket.timeout:
            raise ExotrajError(f"tcp:{self.host}:{self.port}: no microcontroller connected within "
                               f"{self.accept_timeout_s:.0f} s") from None
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(False)
        self._conn = conn

    @property
    def finished(self) -> bool:
        return self._finished and not self._queue

    def read(self) -> SensorFrame | None:
        conn = self._conn
        if conn is not None and not self._finished:
            while True:
                try:
                    data = conn.recv(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self._finished = True
                    break
                if not data:
                    self._finished = True
                    break
                for ftype, seq, vals in self.decoder.feed(data):
                    if ftype == SENSOR:
                        if len(self._queue) >= self.max_backlog:
                            self._queue.popleft()
                            self.dropped_backlog += 1
                        self._queue.append((seq, vals))
                    elif ftype == STOP:
                        self.stop_requested = True
                if len(data) < 65536:
                    break
        if not self._queue:
            return None
        seq, vals = self._queue.popleft()
        self.rx_frames += 1
        return SensorFrame(seq=seq, timestamp=float(vals[0]), values=vals[1:].astype(np.float64),
                           names=self.channel_names)

    def _send(self, frame: bytes) -> None:
        if self._conn is None or self._finished:
            return
        try:
            self._conn.send(frame)
        except (BlockingIOError, InterruptedError):
            self.tx_dropped += 1
        except OSError as e:
            if e.errno in (errno.EPIPE, errno.ECONNRESET):
                self._finished = True
                return
            raise

    def write(self, torque: np.ndarray) -> None:
        self._tx_seq += 1
        self._send(encode(TORQUE, self._tx_seq, (torque[0], torque[1])))

    def close(self) -> None:
        if self._conn is not None:
            self._tx_seq += 1
            self._send(encode(STOP, self._tx_seq))
            try:
                self._conn.close()
            except OSError:
                pass
            self._conn = None
        self._srv.close()

    def stats(self) -> dict:
        return {"kind": "tcp", "host": self.host, "port": self.port, "rx_frames": self.rx_frames,
                "dropped_backlog": self.dropped_backlog, "tx_dropped": self.tx_dropped,
                "rx": dict(self.decoder.counts)}


class TcpSimulator:
    """The microcontroller's end, for tests and bench runs: connects to the host and streams a
    recorded trial (one SENSOR frame every ``dt``), receiving and recording TORQUE frames.

    ``faults`` maps a frame index to ``truncate`` (send half the frame), ``corrupt`` (flip a payload
    byte), ``reorder`` (send it after the next one), ``duplicate`` (send it twice) or ``garbage``
    (random bytes before it). ``schedule`` (:class:`exotraj.runtime.hardware.fault_schedule.FaultSchedule`,
    its IMU kinds; t = 0 at frame 0, on the simulator's clock) makes the link ``imu_silent`` (no frame) or
    ``imu_jump`` (accelerometer and gyroscope channels offset by the fault's value) for a while.
    """

    def __init__(self, data: np.ndarray, host: str = "127.0.0.1", port: int = 5555, dt: float = 0.005,
                 channels: tuple[str, ...] | None = None, duration_s: float | None = None, loop: bool = False,
                 faults: dict[int, str] | None = None, realtime: bool = True, connect_timeout_s: float = 10.0,
                 schedule=None) -> None:
        self.data = np.asarray(data, dtype=np.float64)
        self.channel_names = tuple(channels or DEFAULT_CHANNELS)
        if self.data.ndim != 2 or self.data.shape[1] != len(self.channel_names):
            raise ExotrajError(f"tcp-sim: data has shape {self.data.shape}, expected (T, {len(self.channel_names)})")
        self.host, self.port, self.dt = host, port, dt
        self.duration_s, self.loop, self.realtime = duration_s, loop, realtime
        self.faults = dict(faults or {})
        self.schedule = tuple(schedule.of("imu")) if schedule is not None else ()
        self._imu_cols = np.array([i for i, c in enumerate(self.channel_names) if "accel" in c or "gyro" in c],
                                  dtype=np.int64)
        self.silent_frames = 0
        self.t0_unix: float | None = None  # frame 0 (the schedule's t = 0) in Unix time
        self.on_stream = None  # called once with t0_unix when frame 0 is due
        self.jumped_frames = 0
        self.connect_timeout_s = connect_timeout_s
        self.decoder = FrameDecoder({TORQUE: 8, STOP: 0})
        self.torques: list[tuple[int, float, float]] = []
        self.sent = 0
        self.stopped_by_host = False
        self.error: str | None = None
        self._thread: threading.Thread | None = None
        self._stop = False

    @classmethod
    def from_replay(cls, path: str, dataset: str | None = None, **kw) -> "TcpSimulator":
        from exotraj.runtime.devices.replay import ReplayDevice

        channels = kw.pop("channels", None) or DEFAULT_CHANNELS
        dev = ReplayDevice.from_path(path, dataset=dataset, loop=False, channels=list(channels))
        return cls(dev.data, channels=tuple(channels), **kw)

    def _connect(self) -> socket.socket:
        t_end = time.monotonic() + self.connect_timeout_s
        while True:
            try:
                s = socket.create_connection((self.host, self.port), timeout=1.0)
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                return s
            except OSError:
                if time.monotonic() > t_end:
                    raise ExotrajError(f"tcp-sim: cannot connect to {self.host}:{self.port}") from None
                time.sleep(0.05)

    def _recv(self, s: socket.socket) -> None:
        while True:
            try:
                data = s.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionResetError as e:
                # after the host's STOP a reset is just its close (unread frames discarded);
                # before it, the host went away: an error
                self._stop = True
                if not self.stopped_by_host:
                    self.error = f"{type(e).__name__}: {e}"
                return
            if not data:
                self._stop = True
                return
            for ftype, seq, vals in self.decoder.feed(data):
                if ftype == TORQUE:
                    self.torques.append((seq, float(vals[0]), float(vals[1])))
                elif ftype == STOP:
                    self.stopped_by_host = True
                    self._stop = True

    def run(self) -> dict:
        from exotraj.runtime.clock import Deadlines, FakeClock, MonotonicClock

        rng = np.random.default_rng(0)
        s = self._connect()
        s.setblocking(False)
        n = len(self.data)
        total = n if self.duration_s is None else int(round(self.duration_s / self.dt))
        if not self.loop:
            total = min(total, n)
        clock = MonotonicClock() if self.realtime else FakeClock()
        dl = Deadlines(clock, self.dt)
        held: bytes | None = None
        seq = 0
        try:
            for k in range(total):
                if self._stop:
                    break
                dl.wait()
                if k == 0:
                    self.t0_unix, t0_ns = time.time(), clock.now_ns()
                    if self.on_stream is not None:
                        self.on_stream(self.t0_unix)
                row = self.data[k % n]
                # the schedule runs on the clock, not the frame count: a loaded host skips releases
                t_s = (clock.now_ns() - t0_ns) * 1e-9
                sched = [f for f in self.schedule if f.active(t_s)] if self.schedule else ()
                if any(f.kind == "imu_silent" for f in sched):
                    self.silent_frames += 1
                    self._recv(s)
                    dl.end()
                    continue
                for f in sched:  # imu_jump
                    row = row.copy()
                    row[self._imu_cols] += f.amount()
                    self.jumped_frames += 1
                seq += 1
                frame = encode(SENSOR, seq, np.concatenate([[k * self.dt], row]))
                kind = self.faults.get(k)
                chunks = [frame]
                if kind == "truncate":
                    chunks = [frame[: len(frame) // 2]]
                elif kind == "corrupt":
                    b = bytearray(frame)
                    b[HEADER.size + 2] ^= 0xFF
                    chunks = [bytes(b)]
                elif kind == "duplicate":
                    chunks = [frame, frame]
                elif kind == "garbage":
                    chunks = [rng.integers(0, 256, 23, dtype=np.uint8).tobytes(), frame]
                elif kind == "reorder":
                    held = frame
                    chunks = []
                elif held is not None:
                    chunks = [frame, held]
                    held = None
                for c in chunks:
                    try:
                        s.send(c)
                    except (BlockingIOError, InterruptedError):
                        pass
                    except OSError:
                        self._stop = True
                        break
                self.sent += 1
                self._recv(s)
                dl.end()
            t_end = time.monotonic() + 0.2
            while not self._stop and time.monotonic() < t_end:
                self._recv(s)
                time.sleep(0.005)
        except OSError as e:
            self.error = f"{type(e).__name__}: {e}"
        finally:
            s.close()
        return self.stats()

    def start(self) -> "TcpSimulator":
        def target():
            try:
                self.run()
            except Exception as e:  # reported through stats()
                self.error = f"{type(e).__name__}: {e}"

        self._thread = threading.Thread(target=target, name="exotraj-tcp-sim", daemon=True)
        self._thread.start()
        return self

    def join(self, timeout: float | None = None) -> dict:
        if self._thread is not None:
            self._thread.join(timeout)
        return self.stats()

    def stats(self) -> dict:
        tq = np.array([(a, b) for _, a, b in self.torques]) if self.torques else np.zeros((0, 2))
        return {"sent": self.sent, "torque_frames": len(self.torques), "stopped_by_host": self.stopped_by_host,
                "max_abs_torque_nm": float(np.abs(tq).max()) if len(tq) else 0.0,
                "rx": dict(self.decoder.counts), "silent_frames": self.silent_frames,
                "jumped_frames": self.jumped_frames, "t0_unix": self.t0_unix, "error": self.error}
