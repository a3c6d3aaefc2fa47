"""Open exotraj trial format: exact round trip, aliases, and every bad-input error."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from exotraj.data.channels import ACTIVITIES, ACTIVITY_CODE, FEATURE_PRESETS, TARGET_CHANNELS, imu_channels
from exotraj.data.readers import load_dataset
from exotraj.data.readers.open_format import canonical_name, read_trial, write_dataset, write_trial
from exotraj.data.trial import Trial
from exotraj.errors import DataError

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
TRQ = SHARED / "datasets" / "trq-estimation"


def make_trial(n: int = 400, rate: float = 200.0, subject: str = "S01", name: str = "walk_1") -> Trial:
    rng = np.random.default_rng(1)
    names = [*TARGET_CHANNELS, *imu_channels("pelvis"), "gait_phase_l"]
    channels = {c: rng.standard_normal(n) * 10.0 ** rng.integers(-8, 8) for c in names}
    channels["gait_phase_l"] = np.linspace(0, 1, n)
    return Trial(subject=subject, name=name, sample_rate_hz=rate, channels=channels,
                 activity=np.arange(n) % len(ACTIVITIES), condition="zero torque", source="synthetic",
                 units={"gait_phase_l": "cycle"})


def assert_same(a: Trial, b: Trial) -> None:
    assert (a.subject, a.name, a.sample_rate_hz, a.condition) == (b.subject, b.name, b.sample_rate_hz, b.condition)
    assert a.units == b.units
    assert list(a.channels) == list(b.channels)
    for k in a.channels:
        assert b.channels[k].dtype == np.float64
        assert np.array_equal(a.channels[k].view(np.uint64), b.channels[k].view(np.uint64)), k
    assert b.activity.dtype == a.activity.dtype and np.array_equal(a.activity, b.activity)


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_round_trip_synthetic(tmp_path, fmt):
    t = make_trial()
    path = write_trial(t, tmp_path, fmt)
    assert path == tmp_path / "S01" / f"walk_1.{fmt}" and path.with_suffix(".json").is_file()
    back = load_dataset("exotraj", tmp_path)
    assert len(back) == 1
    assert_same(t, back[0])
    assert back[0].source == str(path)
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["format"] == "exotraj-trial" and meta["version"] == 1 and meta["source"] == "synthetic"
    assert meta["units"]["hip_flexion_angle_l_rad"] == "rad" and meta["units"]["time_s"] == "s"


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_round_trip_real_trq_estimation(tmp_path, fmt):
    if not TRQ.is_dir():
        pytest.skip(f"shared trq-estimation data not found at {TRQ}")
    trials = load_dataset("trq-estimation", TRQ, ["test9", "LG"])
    write_dataset(trials, tmp_path, fmt)
    back = {t.key: t for t in load_dataset("exotraj", tmp_path)}
    assert sorted(back) == sorted(t.key for t in trials)
    for t in trials:
        assert_same(t, back[t.key])
        assert back[t.key].matrix(FEATURE_PRESETS["paper-3imu"]).shape == (len(t), 20)
    assert len(load_dataset("exotraj", tmp_path, ["LG"])) == 1


def test_write_dataset_rejects_duplicate_keys(tmp_path):
    with pytest.raises(DataError, match="share the key 'S01/walk_1'"):
        write_dataset([make_trial(), make_trial()], tmp_path)
    with pytest.raises(DataError, match="unknown trial format 'xlsx'"):
        write_trial(make_trial(), tmp_path, "xlsx")


# ------------------------------------------------------------------ hand-written files


def _write(tmp_path: Path, df: pd.DataFrame, meta: dict | None = None, subject="S01", trial="t1", fmt="csv") -> Path:
    folder = tmp_path / subject
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{trial}.{fmt}"
    if fmt == "csv":
        df.to_csv(path, index=False)
    else:
        df.to_parquet(path, index=False)
    if meta is not None:
        full = {"format": "exotraj-trial", "version": 1, "subject": subject, "trial": trial,
                "sample_rate_hz": 100.0, "condition": "", "units": {}, "source": ""}
        full.update(meta)
        path.with_suffix(".json").write_text(json.dumps(full))
    return path


def _frame(n: int = 50, rate: float = 100.0, **cols) -> pd.DataFrame:
    t = np.arange(n) / rate
    base = {"time_s": t, "hip_flexion_angle_l_rad": np.sin(t), "hip_flexion_angle_r_rad": np.cos(t)}
    base.update(cols)
    return pd.DataFrame(base)


def test_ipsi_contra_aliases(tmp_path):
    n = 50
    df = pd.DataFrame({"hip_flexion_angle_ipsi_rad": np.zeros(n), "hip_flexion_angle_contra_rad": np.ones(n),
                       "thigh_ipsi_gyro_x_rad_s": np.full(n, 2.0), "thigh_contra_accel_z_m_s2": np.full(n, 9.8)})
    p = _write(tmp_path, df, {"units": {"hip_flexion_angle_ipsi_rad": "rad", "thigh_contra_accel_z_m_s2": "m/s^2"}})
    t = read_trial(p)
    assert set(t.channels) == {"hip_flexion_angle_l_rad", "hip_flexion_angle_r_rad", "thigh_l_gyro_x_rad_s",
                               "thigh_r_accel_z_m_s2"}
    assert (t.channels["hip_flexion_angle_r_rad"] == 1).all() and t.sample_rate_hz == 100.0
    assert (t.activity == ACTIVITY_CODE["unknown"]).all()
    assert canonical_name("contralateral_ipsi_x") == "contralateral_l_x"  # whole words only


def test_alias_and_canonical_together(tmp_path):
    p = _write(tmp_path, _frame(hip_flexion_angle_ipsi_rad=np.zeros(50)), {})
    with pytest.raises(DataError, match=r"t1\.csv: columns 'hip_flexion_angle_l_rad' and 'hip_flexion_angle_ipsi_rad'"):
        read_trial(p)


def test_activity_labels_and_codes(tmp_path):
    labels = np.array(["level", "stair_ascent"] * 25)
    t = read_trial(_write(tmp_path, _frame(activity=labels), {}))
    assert list(t.activity[:2]) == [ACTIVITY_CODE["level"], ACTIVITY_CODE["stair_ascent"]]
    t = read_trial(_write(tmp_path, _frame(activity=np.full(50, 3)), {}, trial="t2", fmt="parquet"))
    assert (t.activity == 3).all()
    with pytest.raises(DataError, match=r"t3\.csv: column 'activity' has unknown label\(s\) \['jog'\]"):
        read_trial(_write(tmp_path, _frame(activity=np.array(["level", "jog"] * 25)), {}, trial="t3"))
    with pytest.raises(DataError, match=r"t4\.csv: column 'activity' has code 9 at row 0"):
        read_trial(_write(tmp_path, _frame(activity=np.full(50, 9)), {}, trial="t4"))


def test_missing_sidecar(tmp_path):
    t = read_trial(_write(tmp_path, _frame(rate=250.0)))  # no sidecar, time_s present: rate from time_s
    assert t.sample_rate_hz == 250.0 and t.subject == "S01" and t.name == "t1"
    p = _write(tmp_path, _frame().drop(columns=["time_s"]), trial="t2")
    with pytest.raises(DataError) as e:
        read_trial(p)
    assert str(p) in str(e.value) and "sidecar t2.json is missing" in str(e.value) and "no 'time_s'" in str(e.value)


@pytest.mark.parametrize(
    ("meta", "message"),
    [
        ({"format": "locohub"}, r"'format' is 'locohub', expected 'exotraj-trial'"),
        ({"version": 2}, r"'version' is 2; this exotraj reads version 1"),
        ({"sample_rate_hz": -5}, r"'sample_rate_hz' must be a number > 0"),
        ({"subject": "S99"}, r"'subject' is 'S99' but the file lies in folder 'S01'"),
        ({"trial": "other"}, r"'trial' is 'other' but the data file is 't1.csv'"),
        ({"colour": "red"}, r"unknown key\(s\) \['colour'\]"),
        ({"units": {"hip_flexion_angle_l_rad": "deg"}},
         r"column 'hip_flexion_angle_l_rad' is named for unit 'rad' but the sidecar says 'deg'"),
        ({"units": {"knee_angle_l_rad": "rad"}}, r"'units' names column 'knee_angle_l_rad', which t1\.csv does not"),
        ({"units": {"time_s": "ms"}}, r"column 'time_s' must be in 's'"),
        ({"sample_rate_hz": 200.0}, r"sampling rate from time stamps is 100\.0 Hz, expected 200 Hz"),
    ],
)
def test_bad_sidecar(tmp_path, meta, message):
    p = _write(tmp_path, _frame(), meta)
    with pytest.raises(DataError, match=message) as e:
        read_trial(p)
    assert "t1." in str(e.value)  # names the data file or its sidecar


def test_bad_json(tmp_path):
    p = _write(tmp_path, _frame(), {})
    p.with_suffix(".json").write_text("{not json")
    with pytest.raises(DataError, match=r"t1\.json: cannot read as JSON"):
        read_trial(p)


def test_nan_runs(tmp_path):
    a = np.sin(np.arange(50) / 10.0)
    a[10:13] = np.nan
    t = read_trial(_write(tmp_path, _frame(hip_flexion_angle_l_rad=a), {}))
    assert np.isfinite(t.channels["hip_flexion_angle_l_rad"]).all()
    a[10:30] = np.nan
    with pytest.raises(DataError, match=r"t2\.csv: column 'hip_flexion_angle_l_rad' has a run of 20 NaN"):
        read_trial(_write(tmp_path, _frame(hip_flexion_angle_l_rad=a), {}, trial="t2"))


def test_time_not_increasing(tmp_path):
    df = _frame()
    df.loc[20, "time_s"] = df.loc[18, "time_s"]
    with pytest.raises(DataError, match=r"t1\.csv: column 'time_s' is not strictly increasing at row 20"):
        read_trial(_write(tmp_path, df, {}))


def test_bad_columns(tmp_path):
    with pytest.raises(DataError, match=r"t1\.csv: column\(s\) \['hip_flexion_angle_l_deg'\] are not in SI units"):
        read_trial(_write(tmp_path, _frame(hip_flexion_angle_l_deg=np.zeros(50)), {}))
    with pytest.raises(DataError, match=r"t2\.csv: column 'pelvis_gyro_x_rad_s' is not numeric \(value 'x' at row 0\)"):
        read_trial(_write(tmp_path, _frame(pelvis_gyro_x_rad_s=["x"] * 50), {}, trial="t2"))


def test_dataset_folder_errors(tmp_path):
    with pytest.raises(DataError, match="nope: dataset folder does not exist"):
        load_dataset("exotraj", tmp_path / "nope")
    with pytest.raises(DataError, match="no trial files found"):
        load_dataset("exotraj", tmp_path)
    _write(tmp_path, _frame(), {})
    _write(tmp_path, _frame(), {}, fmt="parquet")
    with pytest.raises(DataError, match=r"S01: trial 't1' is stored twice \(t1\.csv and t1\.parquet\)"):
        load_dataset("exotraj", tmp_path)
    with pytest.raises(DataError, match=r"t9\.csv: trial file does not exist"):
        read_trial(tmp_path / "S01" / "t9.csv")
