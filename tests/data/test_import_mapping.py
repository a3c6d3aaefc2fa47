"""Import maps: units, signs, offsets, scale, path patterns, activity labels, map validation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from exotraj.data.channels import ACTIVITY_CODE
from exotraj.data.importer import import_file, load_map, parse_map
from exotraj.data.importer.units import DEG, G, parse_unit
from exotraj.errors import ConfigError, DataError

HEAD = '''format = "exotraj-import-map"
version = 1
'''


def write_map(tmp_path: Path, body: str, name: str = "m.toml") -> Path:
    p = tmp_path / name
    p.write_text(HEAD + body)
    return p


def uniform_log(path: Path, n: int = 600, rate: float = 100.0, **cols) -> pd.DataFrame:
    t = np.arange(n) / rate
    df = pd.DataFrame({"t": t, **{k: v(t) for k, v in cols.items()}})
    path.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(path, index=False)
    return df


SIMPLE = '''
[resample]
target_rate_hz = 100.0
[meta]
pattern = '(?P<subject>S\\d+)/(?P<task>walk|run)_(?P<speed_m>\\d)p(?P<speed_cm>\\d\\d)\\.csv'
subject = "{subject}"
trial = "{task}-{stem}"
condition = "{speed_m}.{speed_cm} m/s"
activity = "{task}"
[meta.values.activity]
walk = "level"
[[layouts]]
name = "v1"
time = {column = "t", unit = "s"}
[layouts.channels]
hip_flexion_angle_l_rad = {column = "hipL", unit = "deg", sign = -1, offset = 10.0}
hip_flexion_velocity_l_rad_s = {column = "dhipL", unit = "deg/s"}
pelvis_accel_x_m_s2 = {column = "ax", unit = "g"}
pelvis_gyro_x_rad_s = {column = "gx", unit = "rad/s", scale = 0.5}
'''


def test_units_signs_offsets_scale_and_patterns(tmp_path):
    src = tmp_path / "logs"
    df = uniform_log(src / "S07" / "run_2p00.csv", hipL=lambda t: 10 + 20 * np.sin(t), dhipL=lambda t: 20 * np.cos(t),
                     ax=lambda t: 1 + 0 * t, gx=lambda t: 4 * np.sin(3 * t))
    imap = load_map(write_map(tmp_path, SIMPLE))
    trials, rep = import_file(src / "S07" / "run_2p00.csv", src, imap)
    (t,) = trials
    assert (t.subject, t.name, t.condition, t.sample_rate_hz) == ("S07", "run-run_2p00", "2.00 m/s", 100.0)
    assert set(t.activity.tolist()) == {ACTIVITY_CODE["run"]}
    # canonical = sign * scale * unit factor * (raw - offset)
    np.testing.assert_allclose(t.channels["hip_flexion_angle_l_rad"], -DEG * (df.hipL - 10.0), atol=1e-9)
    np.testing.assert_allclose(t.channels["hip_flexion_velocity_l_rad_s"], DEG * df.dhipL, atol=1e-9)
    np.testing.assert_allclose(t.channels["pelvis_accel_x_m_s2"], G * df.ax, atol=1e-9)
    np.testing.assert_allclose(t.channels["pelvis_gyro_x_rad_s"], 0.5 * df.gx, atol=1e-9)
    assert rep.layout == "v1" and rep.status == "imported" and rep.trials == ["S07/run-run_2p00"]
    assert t.units["hip_flexion_angle_l_rad"] == "rad"


def test_activity_value_mapping_and_label_column(tmp_path):
    src = tmp_path / "logs"
    uniform_log(src / "S01" / "walk_0p75.csv", hipL=np.sin, dhipL=np.cos, ax=lambda t: 1 + 0 * t, gx=np.sin)
    imap = load_map(write_map(tmp_path, SIMPLE))
    (t,), _ = import_file(src / "S01" / "walk_0p75.csv", src, imap)
    assert set(t.activity.tolist()) == {ACTIVITY_CODE["level"]}  # walk -> level through meta.values

    # Per-sample labels from a column, with codes mapped to labels.
    n = 600
    df = pd.DataFrame({"t": np.arange(n) / 100.0, "hip": np.zeros(n), "mode": np.repeat([0, 1, 4], n // 3)})
    (src / "S02").mkdir()
    df.to_csv(src / "S02" / "x.csv", index=False)
    body = '''
[resample]
target_rate_hz = 200.0
[meta]
activity = {column = "mode", values = {"0" = "stand", "1" = "level", "4" = "stair_ascent"}}
[[layouts]]
time = {column = "t", unit = "s"}
channels = {hip_flexion_angle_l_rad = {column = "hip", unit = "rad"}}
'''
    imap = load_map(write_map(tmp_path, body, "col.toml"))
    (t,), _ = import_file(src / "S02" / "x.csv", src, imap)
    assert t.subject == "S02" and t.name == "x"  # defaults: subject = parent folder, trial = stem
    codes = t.activity
    assert codes[0] == ACTIVITY_CODE["stand"] and codes[-1] == ACTIVITY_CODE["stair_ascent"]
    # Zero-order hold: the label switches at the source row's time (2.00 s -> grid sample 400).
    assert codes[399] == ACTIVITY_CODE["stand"] and codes[400] == ACTIVITY_CODE["level"]


def test_unit_table():
    assert parse_unit("deg/s", "x").factor == parse_unit("dps", "x").factor == pytest.approx(math.pi / 180)
    assert parse_unit("ms", "x").factor == 1e-3 and parse_unit("us", "x").dimension == "time"
    assert parse_unit("g", "x").factor == 9.80665
    with pytest.raises(ConfigError, match=r"x: unknown unit 'furlong'"):
        parse_unit("furlong", "x")


@pytest.mark.parametrize("body, match", [
    ('[[layouts]]\ntime = {column = "t", unit = "s"}\nchannels = {hip_flexion_angle_l_rad = {column = "a", unit = "degs"}}',
     r"unknown unit 'degs'"),
    ('[[layouts]]\ntime = {column = "t", unit = "s"}\nchannels = {hip_flexion_angle_l_rad = {column = "a", unit = "deg/s"}}',
     r"unit 'deg/s' is an angular_velocity but channel 'hip_flexion_angle_l_rad' holds angle"),
    ('[[layouts]]\ntime = {column = "t", unit = "deg"}\nchannels = {hip_flexion_angle_l_rad = {column = "a", unit = "deg"}}',
     r"must be a time unit"),
    ('[[layouts]]\ntime = {column = "t", unit = "s"}\nchannels = {hip_flexion_angle_l_deg = {column = "a", unit = "deg"}}',
     r"names a non-SI unit"),
    ('[[layouts]]\ntime = {column = "t", unit = "s"}\nchannels = {hip_flexion_angle_l_rad = {column = "a", unit = "deg", sign = 2}}',
     r"sign must be 1 or -1"),
    ('[[layouts]]\ntime = {column = "t", unit = "s", rate_hz = 100}\nchannels = {hip_flexion_angle_l_rad = {column = "a", unit = "deg"}}',
     r"exactly one of 'column'"),
    ('[[layouts]]\nheader = false\ntime = {column = "t", unit = "s"}\nchannels = {hip_flexion_angle_l_rad = {column = "a", unit = "deg"}}',
     r"needs 'columns'"),
    ('[[layouts]]\ntime = {column = "t", unit = "s"}\ntypo = 1\nchannels = {hip_flexion_angle_l_rad = {column = "a", unit = "deg"}}',
     r"unknown key\(s\) \['layouts\[0\].typo'\]"),
    ('[meta]\ntrial = "{nope}"\n[[layouts]]\ntime = {column = "t", unit = "s"}\nchannels = {hip_flexion_angle_l_rad = {column = "a", unit = "deg"}}',
     r"uses \['nope'\], which the pattern does not define"),
    ('[meta]\nactivity = "{stem}"\n[meta.values.activity]\nw = "walking"\n[[layouts]]\ntime = {column = "t", unit = "s"}\n'
     'channels = {hip_flexion_angle_l_rad = {column = "a", unit = "deg"}}', r"unknown activity label\(s\) \['walking'\]"),
    ('[meta]\npattern = "(unclosed"\n[[layouts]]\ntime = {column = "t", unit = "s"}\n'
     'channels = {hip_flexion_angle_l_rad = {column = "a", unit = "deg"}}', r"meta.pattern is not a valid regular expression"),
    ('', r"at least one \[\[layouts\]\]"),
])
def test_bad_maps_name_the_key(tmp_path, body, match):
    with pytest.raises(ConfigError, match=match) as e:
        load_map(write_map(tmp_path, body))
    assert str(tmp_path / "m.toml") in str(e.value)


def test_map_header_checks(tmp_path):
    with pytest.raises(ConfigError, match="'format' must be 'exotraj-import-map'"):
        parse_map({"format": "other", "version": 1}, "x.toml")
    with pytest.raises(ConfigError, match="'version' is 2"):
        parse_map({"format": "exotraj-import-map", "version": 2}, "x.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("format = ")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_map(bad)
    with pytest.raises(ConfigError, match="does not exist"):
        load_map(tmp_path / "none.toml")


def test_pattern_must_match_path(tmp_path):
    src = tmp_path / "logs"
    uniform_log(src / "S07" / "jog_2p00.csv", hipL=np.sin, dhipL=np.cos, ax=np.cos, gx=np.sin)
    imap = load_map(write_map(tmp_path, SIMPLE))
    with pytest.raises(DataError, match=r"jog_2p00.csv: its path 'S07/jog_2p00.csv' does not match meta.pattern"):
        import_file(src / "S07" / "jog_2p00.csv", src, imap)


def test_layout_match_alternatives_trailing_comma_and_row_rate(tmp_path):
    src = tmp_path / "logs"
    (src / "A").mkdir(parents=True)
    n = 400
    x = np.sin(np.arange(n) / 200.0 * 2 * np.pi)
    # v1 files: headered, velocity only as "vel_raw"; v2 files: headerless with a trailing comma.
    pd.DataFrame({"ang": x, "vel_raw": 2 * x}).to_csv(src / "A" / "v1_a.csv", index=False)
    (src / "A" / "v2_b.txt").write_text("".join(f"{float(v)!r},{float(3 * v)!r},\n" for v in x))
    body = '''
[files]
include = ["**/*.csv", "**/*.txt"]
[meta]
subject = {column = "who"}
[[layouts]]
name = "v1"
match = ["**/v1_*"]
time = {rate_hz = 200.0}
[layouts.channels]
hip_flexion_angle_l_rad = {column = "ang", unit = "rad"}
hip_flexion_velocity_l_rad_s = {column = ["vel_filt", "vel_raw"], unit = "rad/s"}
[[layouts]]
name = "v2"
header = false
match = ["**/v2_*"]
columns = ["ang", "vel"]
time = {rate_hz = 100.0}
[layouts.channels]
hip_flexion_angle_l_rad = {column = "ang", unit = "rad"}
hip_flexion_velocity_l_rad_s = {column = "vel", unit = "rad/s"}
'''
    imap = load_map(write_map(tmp_path, body))
    # A subject column must exist in the file: v1_a.csv has none.
    with pytest.raises(DataError, match=r"v1_a.csv: mapped column\(s\) absent .* 'who' \(the subject\)"):
        import_file(src / "A" / "v1_a.csv", src, imap)
    df = pd.read_csv(src / "A" / "v1_a.csv")
    df["who"] = "P9"
    df.to_csv(src / "A" / "v1_a.csv", index=False)
    (t,), rep = import_file(src / "A" / "v1_a.csv", src, imap)
    assert t.subject == "P9" and rep.layout == "v1" and rep.done.startswith("kept as recorded")
    # Uniform rows at the target rate are kept bit for bit; the second column alternative is used.
    assert np.array_equal(t.channels["hip_flexion_angle_l_rad"], x)
    assert np.array_equal(t.channels["hip_flexion_velocity_l_rad_s"], 2 * x)
    df["who"] = ["P9", "P8"] * (n // 2)
    df.to_csv(src / "A" / "v1_a.csv", index=False)
    with pytest.raises(DataError, match=r"column 'who' gives the subject and must hold one value per file"):
        import_file(src / "A" / "v1_a.csv", src, imap)

    body2 = body.replace('subject = {column = "who"}', 'subject = "{parent}"')
    imap = load_map(write_map(tmp_path, body2, "m2.toml"))
    (t,), rep = import_file(src / "A" / "v2_b.txt", src, imap)
    # 100 Hz rows (no stamps) -> 200 Hz: every other grid sample is a source row.
    assert rep.layout == "v2" and t.subject == "A" and t.name == "v2_b" and len(t) == 2 * n - 1
    np.testing.assert_allclose(t.channels["hip_flexion_velocity_l_rad_s"][::2], 3 * x, rtol=0, atol=1e-15)
