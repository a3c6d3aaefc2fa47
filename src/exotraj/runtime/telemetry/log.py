"""Per-tick log: sensors, reference (first step), torque, stage timings and safety state.

The tick thread fills one row of a preallocated one-second chunk (no per-tick allocation);
each full chunk goes through a non-blocking queue to a writer thread, which appends it and
flushes, so a crash loses at most the last second:

- ``.csv``: rows appended and flushed.
- ``.parquet``: a Parquet file has its footer written only at close, so during the run the
  chunks go to an Arrow IPC stream journal beside it (``OUT.parquet.journal.arrows``), each
  flushed; a clean close converts it to ``OUT.parquet`` and removes the journal.
  :func:`read_log` reads either, recovering every complete chunk of a journal left by a crash.
- ``.mcap``: each chunk becomes MCAP messages on named topics, then the MCAP chunk is flushed
  (:mod:`exotraj.runtime.telemetry.mcap_log`); :func:`read_log` joins the topics back into the table.

:func:`parquet_to_mcap` converts a finished (or crashed) Parquet / CSV log to MCAP
(``exotraj log convert``). This module imports :mod:`.mcap_log`, never the other way round.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np

from exotraj.runtime.slots import BoundedQueue
from exotraj.runtime.telemetry.mcap_log import INT_FIELDS, McapProcessWriter, McapTickWriter, read_mcap_log
from exotraj.timing import Timing

#: the integer columns of the log table (-1 where the tick has no value)
INT_COLUMNS = tuple(sorted(INT_FIELDS))


def journal_path(path: str | Path) -> Path:
    return Path(str(path) + ".journal.arrows")


class LogWriter:
    """Writer thread for chunks of rows (float64 [rows, columns])."""

    def __init__(self, path: str | Path, columns: list[str]) -> None:
        self.path = Path(path)
        self.columns = list(columns)
        self.kind = {".csv": "csv", ".mcap": "mcap"}.get(self.path.suffix, "parquet")
        self._q: BoundedQueue = BoundedQueue(4096, drop="oldest")
        self._stop = False
        self.rows_written = 0
        self.error: str | None = None
        self.metadata: dict = {}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.kind == "csv":
            self._f = open(self.path, "w", buffering=1 << 16)
            self._f.write(",".join(self.columns) + "\n")
            self._f.flush()
        elif self.kind == "mcap":
            self._mcap = McapProcessWriter(self.path, self.columns)
        else:
            import pyarrow as pa

            self._schema = pa.schema([(c, pa.float64()) for c in self.columns])
            self._sink = pa.OSFile(str(journal_path(self.path)), "wb")
            self._w = pa.ipc.new_stream(self._sink, self._schema)
        # Warm the write path now: first calls import and initialise lazily, holding the interpreter
        # lock for tens of ms, which must not happen while the loop runs.
        self._warm()
        self._thread = threading.Thread(target=self._work, name="exotraj-log", daemon=True)
        self._thread.start()

    def _warm(self) -> None:
        import io

        one = np.zeros((1, len(self.columns)))
        if self.kind == "mcap":
            self._mcap.topics.messages(one[0])  # (json and the topic tables, without writing)
            return
        if self.kind == "csv":
            np.savetxt(io.StringIO(), one, fmt="%.9g", delimiter=",")
        else:
            import pyarrow as pa

            self._w.write_batch(pa.RecordBatch.from_arrays([pa.array(one[:0, j]) for j in range(one.shape[1])],
                                                           schema=self._schema))
            self._sink.flush()

    def attach(self, loop) -> None:
        """The loop that feeds this log (the MCAP log records its predictions and safety events)."""
        if self.kind == "mcap":
            self._mcap.attach(loop)

    def put(self, chunk: np.ndarray) -> None:
        self._q.put_nowait(chunk)

    def _write(self, chunk: np.ndarray) -> None:
        if len(chunk) == 0:
            return
        if self.kind == "csv":
            np.savetxt(self._f, chunk, fmt="%.9g", delimiter=",")
            self._f.flush()
        elif self.kind == "mcap":
            self._mcap.write_rows(chunk)
        else:
            import pyarrow as pa

            batch = pa.RecordBatch.from_arrays([pa.array(chunk[:, j]) for j in range(chunk.shape[1])],
                                               schema=self._schema)
            self._w.write_batch(batch)
            self._sink.flush()
        self.rows_written += len(chunk)

    def _work(self) -> None:
        while True:
            item = self._q.get(timeout=0.2)
            if item is None:
                if self._stop and len(self._q) == 0:
                    break
                continue
            try:
                self._write(item)
            except Exception as e:  # keep the loop alive; the summary reports it
                self.error = f"{type(e).__name__}: {e}"

    def close(self) -> None:
        self._stop = True
        self._q._event.set()
        self._thread.join(30)
        if self.kind == "csv":
            self._f.close()
            return
        if self.kind == "mcap":
            self._mcap.close(self.metadata)
            return
        import pyarrow.parquet as pq

        self._w.close()
        self._sink.close()
        table = _read_journal(journal_path(self.path))
        table = _typed(table).replace_schema_metadata({"exotraj": json.dumps(self.metadata, default=str)})
        pq.write_table(table, self.path)
        journal_path(self.path).unlink()


def _read_journal(path: Path):
    import pyarrow as pa

    batches, schema = [], None
    with pa.OSFile(str(path), "rb") as f:
        try:
            reader = pa.ipc.open_stream(f)
        except pa.ArrowInvalid:
            return pa.table({})
        schema = reader.schema
        while True:
            try:
                batches.append(reader.read_next_batch())
            except StopIteration:
                break
            except (pa.ArrowInvalid, OSError):  # a chunk cut short by a crash
                break
    return pa.Table.from_batches(batches, schema=schema)


def _typed(table):
    import pyarrow as pa
    import pyarrow.compute as pc

    for c in INT_COLUMNS:
        if c in table.column_names:
            i = table.column_names.index(c)
            col = pc.fill_null(pc.if_else(pc.is_nan(table[c]), -1.0, table[c]), -1.0)
            table = table.set_column(i, c, pc.cast(col, pa.int64()))
    return table


def read_log(path: str | Path):
    """The log as a pandas DataFrame (``.csv``, ``.parquet``, ``.mcap``, or a crashed run's journal)."""
    import pandas as pd

    path = Path(path)
    if path.suffix == ".csv":
        return pd.read_csv(path)
    if path.suffix == ".mcap":
        return read_mcap_log(path)
    if path.exists():
        return pd.read_parquet(path)
    j = journal_path(path)
    if j.exists():
        return _typed(_read_journal(j)).to_pandas()
    raise FileNotFoundError(path)


class TickRecorder:
    """Rows of the run in one-second chunks, sent whole to the log and kept in memory for the
    summary: every column, or only ``keep`` (the log holds the rest).

    ``col``: a column's index in the row being written (``cur``); ``table_col``: its index in
    :meth:`table`, which has the kept columns only. ``last_chunk``: the last whole chunk, every
    column (what a live viewer reads between two chunks)."""

    def __init__(self, columns: list[str], chunk_rows: int, writer: LogWriter | None = None,
                 keep: list[str] | None = None) -> None:
        self.columns = list(columns)
        self.col = {c: i for i, c in enumerate(self.columns)}
        unknown = sorted(set(keep or ()) - set(self.col))
        if unknown:
            raise ValueError(f"columns to keep {unknown} are not in the row")
        self.kept = [c for c in self.columns if c in set(keep)] if keep is not None else list(self.columns)
        self.table_col = {c: i for i, c in enumerate(self.kept)}
        self._keep_idx = np.array([self.col[c] for c in self.kept]) if keep is not None else None
        self.chunk_rows = int(chunk_rows)
        self.writer = writer
        self.chunks: list[np.ndarray] = []
        self.last_chunk: np.ndarray | None = None
        self.cur = np.full((self.chunk_rows, len(self.columns)), np.nan)
        self.r = 0

    def _kept(self, rows: np.ndarray) -> np.ndarray:
        return rows if self._keep_idx is None else rows[:, self._keep_idx]

    def _close_chunk(self, rows: np.ndarray) -> None:
        self.last_chunk = rows
        self.chunks.append(self._kept(rows))
        if self.writer is not None:
            self.writer.put(rows)
        self.cur = np.full((self.chunk_rows, len(self.columns)), np.nan)
        self.r = 0

    def commit(self) -> None:
        self.r += 1
        if self.r == self.chunk_rows:
            self._close_chunk(self.cur)

    def finish(self) -> None:
        if self.r:
            self._close_chunk(self.cur[: self.r].copy())

    def table(self) -> np.ndarray:
        """The kept columns of every row so far (``table_col`` indexes it)."""
        parts = self.chunks + ([self._kept(self.cur[: self.r])] if self.r else [])
        return np.concatenate(parts, axis=0) if parts else np.empty((0, len(self.kept)))

    def column(self, name: str) -> np.ndarray:
        return self.table()[:, self.table_col[name]]


def parquet_to_mcap(src: str | Path, dst: str | Path, dt: float | None = None) -> int:
    """Convert a Parquet (or CSV, or crashed-run journal) log to MCAP; the messages written.
    ``dt``: the loop period the log was taken at (default :class:`exotraj.timing.Timing`'s)."""
    dt = Timing().dt if dt is None else dt
    df = read_log(src)
    table = df.to_numpy(dtype=np.float64, na_value=np.nan)
    w = McapTickWriter(dst, list(df.columns), dt=dt)
    step = max(1, int(round(1.0 / dt)))
    for i in range(0, len(table), step):
        w.write_rows(table[i:i + step])
    meta = {}
    try:
        import pyarrow.parquet as pq

        raw = (pq.read_schema(src).metadata or {}).get(b"exotraj")
        if raw:
            meta = json.loads(raw)
    except Exception:
        meta = {}
    w.close(meta or None)
    return w.messages_written
