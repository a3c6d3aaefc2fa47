"""Every bad input of ``exotraj data import`` is an error naming the file, column or value."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from exotraj.data.importer import TrialTooShort, import_file, import_folder, load_map
from exotraj.errors import ConfigError, DataError

MAP = '''format = "exotraj-import-map"
version = 1
[resample]
max_gap_s = 0.1
[[layouts]]
name = "v1"
time = {column = "t", unit = "s"}
[layouts.channels]
hip_flexion_angle_l_rad = {column = "hipL", unit = "deg"}
hip_flexion_angle_r_rad = {column = "hipR", unit = "UNIT"}
'''


def setup(tmp_path: Path, df: pd.DataFrame | None = None, unit: str = "deg", name: str = "w.csv",
          text: str | None = None):
    (tmp_path / "m.toml").write_text(MAP.replace("UNIT", unit))
    folder = tmp_path / "logs" / "S1"
    folder.mkdir(parents=True, exist_ok=True)
    if text is not None:
        (folder / name).write_text(text)
    else:
        df.to_csv(folder / name, index=False)
    return folder / name, tmp_path / "logs", tmp_path / "m.toml"


def log(n: int = 1000, rate: float = 100.0) -> pd.DataFrame:
    t = np.arange(n) / rate
    return pd.DataFrame({"t": t, "hipL": 20 * np.sin(t), "hipR": 20 * np.cos(t)})


def test_mapped_column_absent(tmp_path):
    path, root, m = setup(tmp_path, log().rename(columns={"hipR": "hip_R"}))
    with pytest.raises(DataError, match=r"w.csv: mapped column\(s\) absent from the file, layout 'v1': 'hipR' "
                                        r"\(channel 'hip_flexion_angle_r_rad'\); the file has: t, hipL, hip_R"):
        import_file(path, root, load_map(m))


def test_unknown_unit(tmp_path):
    path, root, m = setup(tmp_path, log(), unit="gradians")
    with pytest.raises(ConfigError, match=r"m.toml: layouts\[0\].channels.hip_flexion_angle_r_rad.unit: unknown unit "
                                          r"'gradians'; known units: .*deg"):
        load_map(m)


def test_time_going_backwards(tmp_path):
    df = log()
    df.loc[500, "t"] = df.loc[498, "t"]
    path, root, m = setup(tmp_path, df)
    with pytest.raises(DataError, match=r"w.csv: time goes backwards in column 't' at data row 500 "
                                        r"\(4.99 -> 4.98 s; 1 such step\(s\)\)"):
        import_file(path, root, load_map(m))


def test_rate_undeterminable(tmp_path):
    df = log()
    df["t"] = 7.0  # a logger that wrote a constant time stamp
    path, root, m = setup(tmp_path, df)
    with pytest.raises(DataError, match=r"w.csv: the sample rate cannot be determined: every time stamp in column "
                                        r"'t' is 7.0"):
        import_file(path, root, load_map(m))
    df = log()
    df["t"] = np.nan  # no usable time stamp at all
    path, root, m = setup(tmp_path, df)
    with pytest.raises(TrialTooShort, match=r"w.csv: only 0 row\(s\) with finite time and channel values"):
        import_file(path, root, load_map(m))


def test_trial_shorter_than_one_window(tmp_path):
    path, root, m = setup(tmp_path, log(n=120))  # 1.19 s at 100 Hz; a window is 290 samples at 200 Hz
    with pytest.raises(TrialTooShort, match=r"w.csv: 1.19 s recorded; after resampling to 200 Hz and splitting at "
                                            r"gaps > 0.1 s the part\(s\) last 1.20 s, each shorter than one window "
                                            r"of 290 samples \(1.45 s, T_o \+ T_p\)"):
        import_file(path, root, load_map(m))
    # In a folder import it is reported and skipped; with nothing else there the import fails.
    with pytest.raises(DataError, match=r"no trial imported from 1 file\(s\) \(S1/w.csv: too short: 1.19 s"):
        import_folder(root, load_map(m))


def test_non_numeric_cell(tmp_path):
    df = log().astype(object)
    df.loc[7, "hipL"] = "ERR"
    path, root, m = setup(tmp_path, df)
    with pytest.raises(DataError, match=r"w.csv: column 'hipL' has a non-numeric value 'ERR' at data row 7"):
        import_file(path, root, load_map(m))


def test_headerless_file_without_headerless_layout(tmp_path):
    path, root, m = setup(tmp_path, text="0.0,1.0,2.0\n0.01,1.0,2.0\n")
    with pytest.raises(DataError, match=r"w.csv: the file is headerless but no layout of .*m.toml is header = false"):
        import_file(path, root, load_map(m))


def test_no_file_matches(tmp_path):
    _, root, m = setup(tmp_path, log(), name="w.txt")
    text = Path(m).read_text().replace("[resample]", '[files]\ninclude = ["**/*.csv"]\n[resample]')
    Path(m).write_text(text)
    with pytest.raises(DataError, match=r"logs: no file matches the map's files.include \['\*\*/\*.csv'\]"):
        import_folder(root, load_map(m))


def test_two_files_one_trial_name(tmp_path):
    path, root, m = setup(tmp_path, log())
    (root / "S1" / "w.parquet").parent.mkdir(exist_ok=True)
    df = log()
    df["hipL"] += 1.0
    df.to_parquet(root / "S1" / "w.parquet", index=False)
    with pytest.raises(DataError, match=r"w.parquet: gives trial 'S1/w', which S1/w.csv gave too"):
        import_folder(root, load_map(m))


def test_nan_rows_are_missing_samples(tmp_path):
    df = log()
    df.loc[300:302, "hipL"] = np.nan  # 3 rows at 100 Hz: a 40 ms step, bridged
    df.loc[600:640, "hipR"] = np.nan  # 0.42 s: a gap, split
    path, root, m = setup(tmp_path, df)
    trials, rep = import_file(path, root, load_map(m))
    assert rep.rows_dropped == 3 + 41 and len(trials) == 2 and len(rep.stats.gaps) == 1


def test_byte_order_mark_and_crlf_are_read(tmp_path):
    df = log()
    text = "\ufeff" + df.to_csv(index=False).replace("\n", "\r\n")
    path, root, m = setup(tmp_path, text=text)
    (t,), rep = import_file(path, root, load_map(m))
    assert rep.layout == "v1" and len(t) == 2 * len(df) - 1
