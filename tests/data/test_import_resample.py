"""Resampling to the model's rate: accuracy on known signals, anti-aliasing, gaps split, report."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from exotraj.data.importer import import_file, load_map
from exotraj.data.importer.resample import check_time, resample, resample_segment, split_at_gaps, time_stats
from exotraj.errors import DataError


def irregular(rate: float, seconds: float, jitter: float, seed: int = 0) -> np.ndarray:
    """Time stamps at ``rate`` whose steps vary uniformly by +-``jitter`` of a period."""
    rng = np.random.default_rng(seed)
    n = int(rate * seconds)
    t = np.concatenate([[0.0], np.cumsum((1 + jitter * rng.uniform(-1, 1, n - 1)) / rate)])
    return t


@pytest.mark.parametrize("interpolant, tol", [("cubic", 2e-5), ("pchip", 5e-3)])
def test_sine_irregular_70hz_back_at_200hz(interpolant, tol):
    # Stated accuracy: a 1.3 Hz unit sine sampled at 70 Hz with +-40 % step jitter comes back
    # on the 200 Hz grid within 2e-5 (cubic spline) or 5e-3 (PCHIP) everywhere.
    t = irregular(70.0, 20.0, 0.4)
    x = np.sin(2 * np.pi * 1.3 * t)[:, None]
    grid, y = resample_segment(t, x, 200.0, interpolant)
    assert np.allclose(np.diff(grid), 1 / 200.0, rtol=0, atol=1e-12)
    assert grid[0] == t[0] and grid[-1] <= t[-1] and t[-1] - grid[-1] < 1 / 200.0
    assert len(grid) == int(np.floor((t[-1] - t[0]) * 200.0 + 1e-9)) + 1
    err = np.abs(y[:, 0] - np.sin(2 * np.pi * 1.3 * grid)).max()
    assert err < tol, err


def test_downsampling_removes_content_above_the_new_nyquist():
    # 500 Hz source with a 5 Hz signal and a 130 Hz component: at 200 Hz the 130 Hz part would
    # alias to 70 Hz if interpolated naively; the anti-alias filter removes it.
    t = np.arange(5000) / 500.0
    x = (np.sin(2 * np.pi * 5 * t) + 0.5 * np.sin(2 * np.pi * 130 * t))[:, None]
    grid, y = resample_segment(t, x, 200.0)
    err = np.abs(y[:, 0] - np.sin(2 * np.pi * 5 * grid))
    assert err.max() < 1e-3, err.max()
    naive = np.interp(grid, t, x[:, 0]) - np.sin(2 * np.pi * 5 * grid)
    assert np.abs(naive).max() > 0.2  # what plain interpolation would have kept (the alias)
    # The edges, where the filter would see padding, are dropped: 0.1 s each side at 200 Hz.
    assert grid[0] == pytest.approx(0.1) and grid[-1] == pytest.approx(t[-1] - 0.1, abs=1 / 200)


def test_gap_splits_into_segments():
    t1 = np.arange(0, 5, 1 / 70.0)
    t2 = np.arange(5.5, 9, 1 / 70.0)  # a 0.5 s gap
    t = np.concatenate([t1, t2])
    x = np.sin(t)[:, None]
    assert [(s.start, s.stop) for s in split_at_gaps(t, 0.1)] == [(0, len(t1)), (len(t1), len(t))]
    stats = time_stats(t, 0.1)
    assert len(stats.gaps) == 1 and stats.gaps[0][1] == pytest.approx(5.5 - t1[-1])
    segs = resample(t, x, 200.0, 0.1)
    assert len(segs) == 2
    assert segs[0].t[-1] <= t1[-1] and segs[1].t[0] == t2[0]  # nothing on the grid inside the gap
    assert np.abs(segs[1].values[:, 0] - np.sin(segs[1].t)).max() < 1e-5
    # A gap below the limit is bridged: one segment.
    assert len(resample(t, x, 200.0, 1.0)) == 1


def test_time_checks():
    with pytest.raises(DataError, match=r"f.csv: time goes backwards in column 't' at data row 3 \(0.02 -> 0.015 s"):
        check_time(np.array([0.0, 0.01, 0.02, 0.015, 0.03]), "f.csv", "t")
    with pytest.raises(DataError, match="repeats the time stamp"):
        check_time(np.array([0.0, 0.01, 0.01, 0.02]), "f.csv", "t")
    with pytest.raises(DataError, match="sample rate cannot be determined: every time stamp"):
        check_time(np.full(10, 3.0), "f.csv", "t")
    with pytest.raises(DataError, match=r"sample rate cannot be determined from 1 time stamp"):
        check_time(np.array([1.0]), "f.csv", "t")


def test_report_of_an_irregular_log(tmp_path):
    # A 70 Hz log with jitter and a 0.3 s gap: the report gives rate, jitter, the gap and the method.
    t = irregular(70.0, 12.0, 0.3, seed=3)
    t = np.where(t > 6.0, t + 0.3, t)
    (tmp_path / "logs" / "S1").mkdir(parents=True)
    pd.DataFrame({"time_ms": t * 1e3, "a": np.rad2deg(np.sin(t))}).to_csv(tmp_path / "logs" / "S1" / "w.csv", index=False)
    (tmp_path / "m.toml").write_text('''format = "exotraj-import-map"
version = 1
[resample]
max_gap_s = 0.1
[[layouts]]
time = {column = "time_ms", unit = "ms"}
channels = {hip_flexion_angle_l_rad = {column = "a", unit = "deg"}}
''')
    trials, rep = import_file(tmp_path / "logs" / "S1" / "w.csv", tmp_path / "logs", load_map(tmp_path / "m.toml"))
    assert [tr.name for tr in trials] == ["w_seg1", "w_seg2"]
    assert rep.stats.mean_rate_hz == pytest.approx(70.0, rel=0.05)
    # jitter: the spread of the log's own time steps, the 0.3 s gap left out
    steps = np.diff(t)
    assert rep.stats.jitter_ms == pytest.approx(np.std(steps[steps <= 0.1]) * 1e3, rel=1e-6)
    assert len(rep.stats.gaps) == 1 and rep.stats.gaps[0][1] == pytest.approx(0.3 + 1 / 70, abs=0.01)
    assert rep.done.startswith("upsampled") and "split at 1 gap(s) > 0.1 s" in rep.done
    for tr in trials:
        assert tr.sample_rate_hz == 200.0
        assert "w.csv [" in tr.source


def test_import_of_a_500hz_log_is_downsampled(tmp_path):
    t = irregular(500.0, 4.0, 0.1, seed=5)
    (tmp_path / "logs" / "S1").mkdir(parents=True)
    pd.DataFrame({"t_us": t * 1e6, "g": np.rad2deg(np.sin(2 * np.pi * 2 * t))}).to_csv(
        tmp_path / "logs" / "S1" / "fast.csv", index=False)
    (tmp_path / "m.toml").write_text('''format = "exotraj-import-map"
version = 1
[[layouts]]
time = {column = "t_us", unit = "us"}
channels = {hip_flexion_velocity_l_rad_s = {column = "g", unit = "deg/s"}}
''')
    (tr,), rep = import_file(tmp_path / "logs" / "S1" / "fast.csv", tmp_path / "logs", load_map(tmp_path / "m.toml"))
    # Mean source rate 500.8 Hz -> M = ceil(2 * 500.8 / 200) = 6.
    assert rep.done == "downsampled 500.8->200 Hz (cubic to 1200 Hz, FIR anti-alias, decimate 6)"
    grid = t[0] + 0.1 + np.arange(len(tr)) / 200.0  # edges of 0.1 s dropped
    assert np.abs(tr.channels["hip_flexion_velocity_l_rad_s"] - np.sin(2 * np.pi * 2 * grid)).max() < 1e-3
