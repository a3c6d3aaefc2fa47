"""Per-tick telemetry in MCAP (``exotraj run --log run.mcap``), readable by Foxglove, Lichtblick
and PlotJuggler, and back into the same table as the Parquet log.

Topics (JSON messages with JSON schemas, zstd-compressed chunks; a value the tick does not have,
NaN in the table, is null); every per-tick topic has one message per tick, stamped with the
tick's loop time (the run's start in Unix time + ``t_s``):

- ``/exo/sensors``: tick, t_s, seq, session, new_sample and the device channels;
- ``/exo/state``: the controller's state (calibrated angles, velocities);
- ``/exo/reference``: the reference row in use (first step), its prediction id and age;
- ``/exo/torque``: torque commanded by the controller, sent after the safety layer, and measured
  (where the device reports it);
- ``/exo/timing``: stage durations (us), tick duration, wake-up lateness, deadline miss;
- ``/exo/solver``: the controller's solver path of the tick (code and name) and its time;
- ``/exo/safety``: the safety state of the tick;
- ``/exo/prediction``: each predicted trajectory (T_p steps x [angle l, r, velocity l, r]);
- ``/exo/events``: safety faults and notes (holds, derating) with their reasons.

The loop's log writer thread (:class:`exotraj.runtime.telemetry.log.LogWriter`, bounded queue, the tick
never waits) hands one chunk of rows at a time to :class:`McapProcessWriter`, which passes it
to a writer process; there each chunk becomes MCAP messages and the MCAP chunk is closed and
flushed, so a crash loses at most the rows not yet handed over and :func:`read_mcap` still
reads every chunk written (it stops at a record cut short). A run killed outright leaves the
writer process to finish the file itself.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from exotraj.errors import ExotrajError
from exotraj.timing import Timing

SAFETY_NAMES = ("ok", "hold", "fading", "fault")
INT_FIELDS = {"tick", "seq", "session", "new_sample", "pred_id", "pred_age", "safety_state", "deadline_miss",
              "solver_path", "solver_iters"}
_TOPIC_PREFIX = "/exo/"

try:  # the names of the loop's solver_path codes
    from exotraj.control.controller import SOLVER_PATHS as _SOLVER_PATHS
except ImportError:  # an older controller module: codes without names
    _SOLVER_PATHS = ()


def require_mcap():
    try:
        import mcap  # noqa: F401
    except ModuleNotFoundError:
        raise ExotrajError("MCAP logs need the mcap package: pip install 'exotraj'  (mcap==1.6.0)") from None


def _topic_of(col: str) -> str:
    if col in ("tick", "t_s", "seq", "session", "new_sample"):
        return "sensors"
    if col.startswith("state_"):
        return "state"
    if col.startswith("ref_") or col in ("pred_id", "pred_age"):
        return "reference"
    if col.startswith("torque_"):
        return "torque"
    if col in ("solver_path", "solver_iters", "solve_us", "mpc_us"):
        return "solver"
    if col == "safety_state":
        return "safety"
    if col.endswith("_us") or col == "deadline_miss":
        return "timing"
    return "sensors"  # device channels


class TickTopics:
    """Which log columns go on which per-tick topic, and the JSON message of a row per topic."""

    def __init__(self, columns: list[str]) -> None:
        self.columns = list(columns)
        ti = self.columns.index("tick")
        topics: dict[str, list[int]] = {}
        for j, c in enumerate(self.columns):
            t = _topic_of(c)
            topics.setdefault(t, [] if t == "sensors" else [ti])
            if j not in topics[t]:
                topics[t].append(j)
        self.topics = {f"{_TOPIC_PREFIX}{t}": idx for t, idx in topics.items()}
        self.names = {t: [self.columns[j] for j in idx] for t, idx in self.topics.items()}
        self.measured = [self.columns.index(c) for c in ("hip_flexion_torque_l_Nm", "hip_flexion_torque_r_Nm")
                         if c in self.columns]

    def schema(self, topic: str) -> dict:
        props = {}
        for c in self.names[topic]:
            # one type per field (viewers derive their field types from it); a missing value is null
            props[c] = {"type": "integer" if c in INT_FIELDS else "number"}
        if topic == "/exo/torque" and len(self.measured) == 2:
            props["torque_measured_l"] = props["torque_measured_r"] = {"type": "number"}
        if topic == "/exo/solver":
            props["solver_path_name"] = {"type": "string"}
        if topic == "/exo/safety":
            props["safety_state_name"] = {"type": "string"}
        return {"type": "object", "title": topic, "properties": props}

    def messages(self, row) -> list[tuple[str, dict]]:
        vals = [None if v != v else v for v in row.tolist()]  # NaN -> null (JSON has no NaN)
        out = []
        for topic, idx in self.topics.items():
            msg = {}
            for j in idx:
                c, v = self.columns[j], vals[j]
                msg[c] = int(v) if (v is not None and c in INT_FIELDS) else v
            if topic == "/exo/torque" and len(self.measured) == 2:
                msg["torque_measured_l"], msg["torque_measured_r"] = vals[self.measured[0]], vals[self.measured[1]]
            elif topic == "/exo/solver":
                p = msg.get("solver_path")
                msg["solver_path_name"] = _SOLVER_PATHS[p] if p is not None and 0 <= p < len(_SOLVER_PATHS) else ""
            elif topic == "/exo/safety":
                s = msg.get("safety_state")
                msg["safety_state_name"] = SAFETY_NAMES[s] if s is not None and 0 <= s < len(SAFETY_NAMES) else ""
            out.append((topic, msg))
        return out


PREDICTION_SCHEMA = {"type": "object", "title": "/exo/prediction", "properties": {
    "base_tick": {"type": "integer"}, "session": {"type": "integer"}, "dt_s": {"type": "number"},
    **{k: {"type": "array", "items": {"type": "number"}} for k in ("angle_l", "angle_r", "velocity_l", "velocity_r")}}}
EVENT_SCHEMA = {"type": "object", "title": "/exo/events", "properties": {
    "tick": {"type": "integer"}, "kind": {"type": "string"}, "reason": {"type": "string"}}}


def prediction_message(base: int, session, pred: np.ndarray, dt: float) -> dict:
    p = np.asarray(pred, dtype=np.float64)
    return {"base_tick": int(base), "session": int(session) if session is not None else -1, "dt_s": dt,
            "angle_l": p[:, 0].tolist(), "angle_r": p[:, 1].tolist(),
            "velocity_l": p[:, 2].tolist(), "velocity_r": p[:, 3].tolist()}


class McapTickWriter:
    """Writes row chunks as messages (see the module doc). Not thread-safe: one writer thread."""

    def __init__(self, path: str | Path, columns: list[str], dt: float | None = None,
                 start_time_ns: int | None = None) -> None:
        require_mcap()
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.topics = TickTopics(columns)
        self.dt = Timing().dt if dt is None else dt
        self.t0_ns = time.time_ns() if start_time_ns is None else int(start_time_ns)
        self._f = open(self.path, "wb")
        # Chunks are closed by flush() after each hand-over; the size bound only caps memory.
        self._w = Writer(self._f, chunk_size=4 << 20, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="exotraj")
        self._w.add_metadata("exotraj_columns", {"columns": json.dumps(self.topics.columns)})
        self._ch: dict[str, int] = {}
        for topic in self.topics.topics:
            self._ch[topic] = self._channel(topic, self.topics.schema(topic))
        self._ch["/exo/prediction"] = self._channel("/exo/prediction", PREDICTION_SCHEMA)
        self._ch["/exo/events"] = self._channel("/exo/events", EVENT_SCHEMA)
        self._w.flush()
        self.extras: LoopExtras | None = None
        self.messages_written = 0
        self._seq = 0

    def _channel(self, topic: str, schema: dict) -> int:
        sid = self._w.register_schema(name=topic.strip("/").replace("/", "."), encoding="jsonschema",
                                      data=json.dumps(schema).encode())
        return self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)

    def attach(self, loop) -> None:
        """Record the loop's predictions and safety events too (read from the writer thread)."""
        self.extras = LoopExtras(loop)
        self.dt = loop.timing.dt

    def _add(self, topic: str, t_s: float, msg: dict) -> None:
        t = self.t0_ns + int(round(t_s * 1e9))
        self._w.add_message(channel_id=self._ch[topic], log_time=t, publish_time=t, sequence=self._seq,
                            data=json.dumps(msg, separators=(",", ":")).encode())
        self._seq += 1
        self.messages_written += 1

    def write_rows(self, chunk: np.ndarray, predictions=(), events=()) -> None:
        """One chunk of rows (then the MCAP chunk is closed and flushed), with the predictions
        ``(base, session, pred)`` and events ``(kind, tick, reason)`` that came with it."""
        ti = self.topics.columns.index("t_s")
        tick_i = self.topics.columns.index("tick")
        for row in chunk:
            t_s = row[ti] if row[ti] == row[ti] else row[tick_i] * self.dt
            for topic, msg in self.topics.messages(row):
                self._add(topic, t_s, msg)
        if self.extras is not None and len(chunk):
            predictions, events = self.extras.take(int(chunk[-1, tick_i]))
        self._write_extras(predictions, events)
        self._w.flush()

    def _write_extras(self, predictions, events) -> None:
        for base, session, pred in predictions:
            self._add("/exo/prediction", base * self.dt, prediction_message(base, session, pred, self.dt))
        for kind, tick, reason in events:
            self._add("/exo/events", tick * self.dt, {"tick": int(tick), "kind": kind, "reason": str(reason)})

    def close(self, metadata: dict | None = None, predictions=(), events=()) -> None:
        if self.extras is not None:
            predictions, events = self.extras.take(None)
        self._write_extras(predictions, events)
        if metadata:
            self._w.add_metadata("exotraj", {k: v if isinstance(v, str) else json.dumps(v, default=str)
                                             for k, v in metadata.items()})
        self._w.finish()
        self._f.close()


class LoopExtras:
    """What the loop adds besides rows: new predictions and safety events since the last call."""

    def __init__(self, loop) -> None:
        self.loop = loop
        self._n_pred = self._n_events = self._n_notes = 0

    def take(self, upto_tick: int | None) -> tuple[list, list]:
        lp = self.loop
        preds, events = [], []
        src = lp.predictions
        while self._n_pred < len(src):
            base, session, pred = src[self._n_pred]
            if upto_tick is not None and base > upto_tick:
                break
            preds.append((int(base), session, np.array(pred, dtype=np.float64)))
            self._n_pred += 1
        for kind, items, attr in (("fault", lp.safety.events, "_n_events"), ("note", lp.safety.notes, "_n_notes")):
            n = getattr(self, attr)
            while n < len(items):
                events.append((kind, int(items[n]["tick"]), str(items[n]["reason"])))
                n += 1
            setattr(self, attr, n)
        return preds, events


def _writer_main(conn, path: str, columns: list, dt: float, t0_ns: int) -> None:
    """The MCAP writer process: rows in, messages out, until told to close (or the run dies:
    then it finishes the file, which is complete even after a crash of the run)."""
    try:
        w = McapTickWriter(path, columns, dt=dt, start_time_ns=t0_ns)
    except Exception as e:
        conn.send(("error", f"{type(e).__name__}: {e}"))
        return
    conn.send(("ready", None))
    metadata = None
    try:
        while True:
            msg = conn.recv()
            if msg[0] == "rows":
                w.write_rows(msg[1], msg[2], msg[3])
            elif msg[0] == "close":
                metadata = msg[1]
                w.close(metadata, msg[2], msg[3])
                conn.send(("closed", w.messages_written))
                return
    except (EOFError, OSError, KeyboardInterrupt):
        w.close(None)


class McapProcessWriter:
    """:class:`McapTickWriter` in its own process. The run's log writer thread only pickles each
    chunk of rows through a pipe: the JSON encoding and compression (about 30 ms a second of
    run) would otherwise hold this process's interpreter lock, and a writer thread preempted by
    the OS while holding it delays the tick thread (measured: 100 of 108 deadline misses of a
    60 s run fell within 75 ms after a chunk hand-over)."""

    def __init__(self, path: str | Path, columns: list[str], dt: float | None = None,
                 start_timeout_s: float = 60.0) -> None:
        import multiprocessing as mp

        require_mcap()
        self.path = Path(path)
        self.topics = TickTopics(columns)
        self.dt = Timing().dt if dt is None else dt
        self.extras: LoopExtras | None = None
        self.messages_written = 0
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_writer_main, name="exotraj-mcap", daemon=False,
                                 args=(child, str(self.path), list(columns), self.dt, time.time_ns()))
        self._proc.start()
        child.close()
        if not self._conn.poll(start_timeout_s):
            self._proc.kill()
            raise ExotrajError(f"{self.path}: the MCAP writer process did not start within {start_timeout_s:.0f} s")
        try:
            status, err = self._conn.recv()
        except EOFError:
            self._proc.join(5)
            raise ExotrajError(f"{self.path}: the MCAP writer process exited at start (exit code {self._proc.exitcode}; "
                          "a script that starts the run needs an `if __name__ == '__main__':` guard, since the "
                          "writer process is spawned)") from None
        if status != "ready":
            self._proc.join(5)
            raise ExotrajError(f"{self.path}: cannot write the MCAP log ({err})")

    def attach(self, loop) -> None:
        self.extras = LoopExtras(loop)
        self.dt = loop.timing.dt

    def _take(self, upto):
        return self.extras.take(upto) if self.extras is not None else ([], [])

    def write_rows(self, chunk: np.ndarray) -> None:
        if len(chunk) == 0:
            return
        preds, events = self._take(int(chunk[-1, self.topics.columns.index("tick")]))
        self._conn.send(("rows", np.ascontiguousarray(chunk), preds, events))

    def close(self, metadata: dict | None = None) -> None:
        preds, events = self._take(None)
        meta = {k: json.dumps(v, default=str) for k, v in (metadata or {}).items()} or None
        try:
            self._conn.send(("close", meta, preds, events))
            if self._conn.poll(120):
                _, self.messages_written = self._conn.recv()
        finally:
            self._conn.close()
            self._proc.join(30)


def _records(path: Path):
    """Every record that can be read, stopping quietly at one cut short (a crash)."""
    import struct

    from mcap.exceptions import McapError
    from mcap.stream_reader import StreamReader
    from zstandard import ZstdError as zstd_error

    with open(path, "rb") as f:
        it = StreamReader(f).records
        while True:
            try:
                rec = next(it)
            except StopIteration:
                return
            except (McapError, EOFError, ValueError, OSError, struct.error, zstd_error):  # a truncated tail
                return
            yield rec


def iter_mcap(path: str | Path):
    """Every record of a run's MCAP file that can be read (a crashed run's file too), one at a time,
    as ``("channel", topic, (message_encoding, schema_encoding, schema dict or None))``,
    ``("message", topic, (log_time_ns, raw bytes))`` or ``("metadata", name, dict)``: long runs are
    read without holding every message."""
    from mcap.records import Channel, Message, Metadata, Schema

    require_mcap()
    schemas, channels = {}, {}
    for rec in _records(Path(path)):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
            s = schemas.get(rec.schema_id)
            yield ("channel", rec.topic, (rec.message_encoding, s.encoding if s is not None else None,
                                          json.loads(s.data) if s is not None and s.data else None))
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is not None:
                yield ("message", ch.topic, (rec.log_time, rec.data))
        elif isinstance(rec, Metadata):
            yield ("metadata", rec.name, dict(rec.metadata))


def read_mcap(path: str | Path) -> dict:
    """``{"topics": {topic: [messages]}, "log_times": {topic: [ns]}, "metadata": {name: dict},
    "schemas": {topic: dict}}`` of every message that can be read (a crashed run's file too)."""
    out = {"topics": {}, "log_times": {}, "metadata": {}, "schemas": {}, "encodings": {}}
    for what, name, val in iter_mcap(path):
        if what == "channel":
            out["schemas"][name] = val[2]
            out["encodings"][name] = val[:2]
            out["topics"].setdefault(name, [])
            out["log_times"].setdefault(name, [])
        elif what == "message":
            out["topics"][name].append(json.loads(val[1]))
            out["log_times"][name].append(val[0])
        else:
            out["metadata"][name] = val
    return out


def read_mcap_log(path: str | Path):
    """The per-tick topics joined back into the log table (a pandas DataFrame, the Parquet log's
    columns, integer columns as int64), up to the last tick present on every topic."""
    import pandas as pd

    data = read_mcap(path)
    meta = data["metadata"].get("exotraj_columns")
    if meta is None:
        from exotraj.errors import DataError

        raise DataError(f"{path}: not an exotraj MCAP log (no exotraj_columns metadata)")
    columns = json.loads(meta["columns"])
    tt = TickTopics(columns)
    n = min((len(data["topics"].get(t, [])) for t in tt.topics), default=0)
    table = np.full((n, len(columns)), np.nan)
    for topic, idx in tt.topics.items():
        msgs = data["topics"][topic][:n]
        for j in idx:
            c = columns[j]
            table[:, j] = [math.nan if m.get(c) is None else m[c] for m in msgs]
    df = pd.DataFrame(table, columns=columns)
    for c in columns:
        if c in INT_FIELDS:
            df[c] = df[c].fillna(-1).astype("int64")
    return df
