"""The run's in-memory table: every column, or only the summary's (the log keeps every column)."""

from __future__ import annotations

import numpy as np
import pytest
from rt_helpers import run

from exotraj.errors import ConfigError
from exotraj.runtime.config import RuntimeConfig
from exotraj.runtime.telemetry.log import LogWriter, TickRecorder, read_log

#: summary entries that depend on the wall clock or the process, not on what the loop computed
VOLATILE = {"wall_s", "loop_hz", "speed_x_realtime", "resident_memory_mb", "t0_unix", "log", "stage_ms", "tick_ms",
            "inference_ms", "inference_latency_ms", "deadline_miss_causes", "deadline_misses", "max_wake_late_ms",
            "solver"}


def test_recorder_keeps_the_named_columns_and_logs_every_one(tmp_path):
    cols = ["tick", "a", "b", "c"]
    w = LogWriter(tmp_path / "log.parquet", cols)
    rec = TickRecorder(cols, 4, w, keep=["c", "a"])
    for k in range(10):
        rec.cur[rec.r] = (k, 10 * k, 100 * k, 1000 * k)
        rec.commit()
    assert rec.kept == ["a", "c"] and rec.table_col == {"a": 0, "c": 1}  # in the row's order
    np.testing.assert_array_equal(rec.table(), np.c_[10 * np.arange(10), 1000 * np.arange(10)])
    np.testing.assert_array_equal(rec.column("c"), 1000 * np.arange(10))
    assert rec.last_chunk.shape == (4, 4) and rec.last_chunk[-1, 0] == 7  # whole rows for a live reader
    rec.finish()
    w.close()
    df = read_log(tmp_path / "log.parquet")
    assert list(df.columns) == cols and len(df) == 10 and (df["b"].to_numpy() == 100 * np.arange(10)).all()
    with pytest.raises(ValueError, match=r"\['z'\] are not in the row"):
        TickRecorder(cols, 4, None, keep=["z"])
    with pytest.raises(ConfigError, match="table_columns must be 'all' or 'summary'"):
        RuntimeConfig(table_columns="some")


def test_a_run_keeping_the_summary_columns_summarises_as_one_keeping_all(gait_trial, tmp_path):
    s_all, lp_all, _ = run([gait_trial], duration_s=5.0)
    s_sum, lp_sum, _ = run([gait_trial], duration_s=5.0, table_columns="summary", log=tmp_path / "log.parquet")
    assert lp_sum.recorder.table().shape[1] < lp_all.recorder.table().shape[1] / 2  # the point of it
    for k, v in s_all.items():
        if k not in VOLATILE:
            assert s_sum[k] == v, k
    assert s_sum["online_ade"]["predictions"] > 0 and s_sum["online_ade"] == s_all["online_ade"]
    for k in ("p50", "p99", "max"):  # timings are measured anew, but from the kept columns
        assert s_sum["tick_ms"][k] is not None
    assert set(s_sum["stage_ms"]) == set(s_all["stage_ms"])
    # the log still holds every column of every tick
    df = read_log(tmp_path / "log.parquet")
    assert list(df.columns) == lp_sum.columns and len(df) == s_sum["ticks"]
