"""trq-estimation reader: the real shared files and every bad-input error."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from exotraj.data.channels import ACTIVITY_CODE, FEATURE_PRESETS, HIP_ANGLE, HIP_VELOCITY, imu_channels
from exotraj.data.readers import load_dataset
from exotraj.data.readers.trq_estimation import read_file
from exotraj.errors import DataError

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
ROOT = SHARED / "datasets" / "trq-estimation"
DATA = ROOT / "models" / "data"
FILES = ["LG_BT_1_3_r_1.csv", "btest_step.csv", "orig_exo_1.txt", "pilot01_zi_2.txt", "pilot02_custom_2.txt",
         "pilot02_gems_1.txt", "test9_step.csv"]
WALKING = ["LG_BT_1_3_r_1", "orig_exo_1", "pilot01_zi_2", "pilot02_custom_2", "pilot02_gems_1"]

needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"shared trq-estimation data not found at {DATA}")


@pytest.fixture(scope="module")
def trials():
    if not DATA.is_dir():
        pytest.skip(f"shared trq-estimation data not found at {DATA}")
    return {t.name: t for t in load_dataset("trq-estimation", ROOT)}


@needs_data
def test_all_files_subjects_and_roots(trials):
    assert sorted(trials) == sorted(Path(f).stem for f in FILES)
    assert {t.subject for t in trials.values()} == {"orig", "pilot01", "pilot02", "LG", "btest", "test9"}
    assert trials["pilot02_gems_1"].condition == "gems"
    for root in (ROOT / "models", DATA):
        assert len(load_dataset("trq-estimation", root, ["test9"])) == 1
    total_min = sum(t.duration_s for t in trials.values()) / 60
    assert 2.2 < total_min < 2.6  # README: about 2.4 minutes


@needs_data
@pytest.mark.parametrize("stem", [Path(f).stem for f in FILES])
def test_paper_features_sane(trials, stem):
    t = trials[stem]
    assert t.sample_rate_hz == 200.0
    x = t.matrix(FEATURE_PRESETS["paper-3imu"])
    assert x.shape == (len(t), 20) and x.dtype == np.float64 and np.isfinite(x).all()
    for seg in ("pelvis", "thigh_l", "thigh_r"):
        names = imu_channels(seg)
        acc = np.stack([t.channels[c] for c in names[:3]], axis=1)
        assert 9.0 < np.linalg.norm(acc, axis=1).mean() < 12.5, seg
        gyr = np.stack([t.channels[c] for c in names[3:]], axis=1)
        assert np.abs(gyr).max() < 20.0, seg
        assert t.units[names[0]] == "m/s^2" and t.units[names[3]] == "rad/s"
    for s in "lr":
        assert np.abs(t.channels[HIP_ANGLE[s]]).max() < 1.5
        assert np.abs(t.channels[HIP_VELOCITY[s]]).max() < 10.0
    assert (t.activity == ACTIVITY_CODE["level"]).all()


@needs_data
@pytest.mark.parametrize("stem", WALKING)
def test_flexion_positive_in_level_walking(trials, stem):
    t = trials[stem]
    for s in "lr":
        a = t.channels[HIP_ANGLE[s]]
        lo, hi = np.percentile(a, [1, 99])
        assert hi > 0.3 and hi > abs(lo) + 0.1, (s, lo, hi)  # flexion peak ~+0.5, extension ~-0.2


@needs_data
@pytest.mark.parametrize("stem", [Path(f).stem for f in FILES])
def test_velocity_sign_matches_angle(trials, stem):
    t = trials[stem]
    for s in "lr":
        g = np.gradient(t.channels[HIP_ANGLE[s]]) * t.sample_rate_hz
        assert np.corrcoef(g, t.channels[HIP_VELOCITY[s]])[0, 1] > 0.6


@needs_data
def test_thigh_units_converted(trials):
    # LG_BT stores thigh gyro in deg/s (peaks ~250): converted it is a few rad/s, like orig (rad/s).
    for stem in ("LG_BT_1_3_r_1", "orig_exo_1"):
        peak = np.abs(trials[stem].channels["thigh_l_gyro_y_rad_s"]).max()
        assert 1.0 < peak < 6.0, stem
    raw = pd.read_csv(DATA / "LG_BT_1_3_r_1.csv", usecols=["thigh_l_accel_x", "hip_sagittal_l"])
    np.testing.assert_allclose(trials["LG_BT_1_3_r_1"].channels["thigh_l_accel_x_m_s2"],
                               raw["thigh_l_accel_x"] * 9.80665)
    np.testing.assert_array_equal(trials["LG_BT_1_3_r_1"].channels[HIP_ANGLE["l"]], -raw["hip_sagittal_l"])


# ------------------------------------------------------------------ bad inputs (tmp_path copies)


def _copy(tmp_path: Path, name: str) -> Path:
    if not DATA.is_dir():
        pytest.skip(f"shared trq-estimation data not found at {DATA}")
    out = tmp_path / name
    shutil.copy(DATA / name, out)
    out.chmod(0o644)
    return out


def _edit(path: Path, fn) -> None:
    df = pd.read_csv(path)
    out = fn(df)
    (df if out is None else out).to_csv(path, index=False)


def test_missing_folder(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        load_dataset("trq-estimation", tmp_path / "nope")
    with pytest.raises(DataError, match="no trq-estimation files found"):
        load_dataset("trq-estimation", tmp_path)


def test_missing_column_names_file_and_column(tmp_path):
    p = _copy(tmp_path, "test9_step.csv")
    _edit(p, lambda df: df.drop(columns=["thigh_r_gyro_z"]))
    with pytest.raises(DataError) as e:
        read_file(p)
    msg = str(e.value)
    assert str(p) in msg and "thigh_r_gyro_z" in msg and "missing column" in msg and "pelvis_accel_x" in msg


def test_missing_velocity_column(tmp_path):
    p = _copy(tmp_path, "test9_step.csv")
    _edit(p, lambda df: df.drop(columns=["d_hip_sagittal_l_filt"]))
    with pytest.raises(DataError, match=r"test9_step\.csv: missing column 'd_hip_sagittal_l_filt'"):
        read_file(p)


def _blank(column: str, rows: range):
    def edit(df):
        df.loc[rows.start:rows.stop - 1, column] = np.nan
    return edit


def test_nan_run_is_error_short_gap_interpolated(tmp_path):
    p = _copy(tmp_path, "test9_step.csv")
    _edit(p, _blank("pelvis_gyro_y", range(100, 103)))
    t = read_file(p)
    assert len(t) == 801 and np.isfinite(t.channels["pelvis_gyro_y_rad_s"]).all()
    _edit(p, _blank("pelvis_gyro_y", range(100, 140)))
    with pytest.raises(DataError) as e:
        read_file(p)
    msg = str(e.value)
    assert str(p) in msg and "'pelvis_gyro_y'" in msg and "run of 40 NaN" in msg


def test_nan_in_unused_columns_and_at_edges(tmp_path):
    p = _copy(tmp_path, "test9_step.csv")

    def edit(df):
        df["hip_flexion_r_moment"] = np.nan  # unused column: ignored entirely
        df.loc[:9, "thigh_l_accel_x"] = np.nan  # leading rows of a used column: dropped
        df.loc[len(df) - 3:, "hip_sagittal_l"] = np.nan  # trailing rows: dropped

    _edit(p, edit)
    t = read_file(p)
    assert len(t) == 801 - 10 - 3


def test_backwards_time(tmp_path):
    p = _copy(tmp_path, "test9_step.csv")
    _edit(p, lambda df: df.__setitem__("time", df["time"].to_numpy()[::-1]))
    with pytest.raises(DataError, match=r"test9_step\.csv: time stamps go backwards"):
        read_file(p)


def test_wrong_rate(tmp_path):
    p = _copy(tmp_path, "test9_step.csv")
    _edit(p, lambda df: df.__setitem__("time", df["time"] * 2))
    with pytest.raises(DataError, match=r"test9_step\.csv: sampling rate .* 100\.0 Hz, expected 200 Hz"):
        read_file(p)


def test_non_numeric_cell(tmp_path):
    p = _copy(tmp_path, "test9_step.csv")
    _edit(p, lambda df: df.__setitem__("hip_sagittal_r", df["hip_sagittal_r"].astype(object).where(
        df.index != 7, "oops")))
    msg = r"test9_step\.csv: column 'hip_sagittal_r' has a non-numeric value 'oops' at row 7"
    with pytest.raises(DataError, match=msg):
        read_file(p)


def test_wrong_units_caught(tmp_path):
    # A file claiming the orig family (thigh in m/s^2) but holding g: the plausibility check fires.
    p = _copy(tmp_path, "test9_step.csv")
    q = p.with_name("orig_fake_1.csv")
    p.rename(q)
    msg = r"orig_fake_1\.csv: thigh_l accelerometer has mean \|accel\| 1\.08 m/s\^2.*unit table"
    with pytest.raises(DataError, match=msg):
        read_file(q)


def test_unknown_family(tmp_path):
    p = _copy(tmp_path, "test9_step.csv")
    shutil.copy(p, tmp_path / "mystery_1.csv")
    with pytest.raises(DataError, match=r"unknown family \['mystery_1\.csv'\]"):
        load_dataset("trq-estimation", tmp_path)


def test_headerless_wrong_column_count(tmp_path):
    p = tmp_path / "pilot01_cut_1.txt"
    src = (DATA / "pilot01_zi_2.txt") if DATA.is_dir() else None
    if src is None:
        pytest.skip(f"shared trq-estimation data not found at {DATA}")
    lines = src.read_text().splitlines()[:400]
    p.write_text("\n".join(",".join(line.split(",")[:20]) for line in lines) + "\n")
    with pytest.raises(DataError, match=r"pilot01_cut_1\.txt: headerless file has 20 columns, expected 23"):
        read_file(p)


def test_unknown_subject(trials):
    with pytest.raises(DataError, match=r"unknown subject\(s\) \['nobody'\]"):
        load_dataset("trq-estimation", ROOT, ["nobody"])
