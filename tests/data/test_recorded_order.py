"""When a trial was recorded: the file name's date and clock -> the sidecar's ``recorded`` -> the
open-format reader -> the recording order of ``exotraj transfer``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_import_tmech import H13, MAP, row13, stamps, write_csv

from exotraj.data.importer import import_folder, load_map, write_import
from exotraj.data.importer.recorded import parse_clock, recorded_from_fields
from exotraj.data.preprocess import PreprocessConfig, prepare_all
from exotraj.data.readers import load_dataset
from exotraj.data.readers.open_format import read_recorded, read_sidecar, read_trial, write_trial
from exotraj.errors import DataError
from exotraj.evaluation.transfer import recording_order

# Ava's stamps: sorted as strings, or as numbers (the natural key order), or by the time they
# give, the four files come in three different orders.
AVA = {  # clock -> (speed token, start)
    "1015": ("Walk-S0x75", "2024-10-10T10:15:00"),      # HHMM
    "100500": ("Walk-S1x25", "2024-10-10T10:05:00"),    # HHMMSS
    "945": ("Walk-S1x75", "2024-10-10T09:45:00"),       # HMM
    "93015": ("Run-S2x00", "2024-10-10T09:30:15"),      # HMMSS
}
BY_CLOCK = ["93015", "945", "100500", "1015"]


def _name(clock: str, speed: str, who: str = "Ava", date: str = "20241010") -> str:
    return f"{date}-{clock}-{who}-{speed}-Trail01.csv"


@pytest.fixture()
def stamped(tmp_path) -> Path:
    root = tmp_path / "logs"
    for k, (clock, (speed, _)) in enumerate(AVA.items()):
        write_csv(root / "With_IMU/Ava" / _name(clock, speed), H13, row13(stamps(65, 11, k)))
    # Bo: one clock that is no time of day when padded (10:94), one date that is not YYYYMMDD.
    write_csv(root / "Without_IMU/Bo" / _name("101156", "Walk-S1x25", "Bo"), H13, row13(stamps(65, 11, 7)))
    write_csv(root / "Without_IMU/Bo" / _name("1094", "Walk-S0x75", "Bo"), H13, row13(stamps(65, 11, 8)))
    write_csv(root / "Without_IMU/Bo" / _name("172611", "Walk-S1x75", "Bo", date="2024"), H13,
              row13(stamps(65, 11, 9)))
    return root


@pytest.mark.parametrize(("clock", "want"), [
    ("102154", (10, 21, 54)), ("1015", (10, 15, 0)), ("945", (9, 45, 0)), ("93015", (9, 30, 15)),
    ("0000", (0, 0, 0)), ("235959", (23, 59, 59)),
])
def test_clock_is_read_left_padded(clock, want):
    assert parse_clock(clock) == (want, "")


@pytest.mark.parametrize(("clock", "why"), [
    ("1094", "clock '1094' read as HHMM is 10:94, not a time of day"),
    ("10266", "clock '10266' read as HMMSS is 01:02:66, not a time of day"),
    ("2400", "read as HHMM is 24:00"),
    ("12", "clock '12' has 2 digit(s); it needs HHMMSS, HHMM, HMMSS or HMM"),
    ("1234567", "has 7 digit(s)"),
])
def test_clock_that_gives_no_time(clock, why):
    hms, reason = parse_clock(clock)
    assert hms is None and why in reason


def test_recorded_from_fields():
    assert recorded_from_fields({"date": "20241010", "clock": "945"}) == (
        {"date": "20241010", "clock": "945", "start": "2024-10-10T09:45:00", "source": "file name"}, "")
    rec, why = recorded_from_fields({"date": "2024", "clock": "172611"})
    assert rec == {"date": "2024", "clock": "172611", "start": None, "source": "file name"}
    assert why == "date '2024' is not YYYYMMDD"
    rec, why = recorded_from_fields({"date": "20241010", "clock": ""})  # the optional group did not match
    assert rec["clock"] is None and rec["start"] is None and why == "no clock in the file name"
    assert recorded_from_fields({"date": "", "clock": ""}) == (None, "")
    assert recorded_from_fields({"subject": "Ava"}) == (None, "")  # a pattern without the groups


def test_import_writes_recorded_and_the_reader_returns_it(stamped, tmp_path):
    imap = load_map(MAP)
    trials, reports = import_folder(stamped, imap)
    by_clock = {r.recorded["clock"]: r for r in reports}
    for clock, (_, start) in AVA.items():
        assert by_clock[clock].recorded == {"date": "20241010", "clock": clock, "start": start, "source": "file name"}
        assert "recording start unknown" not in by_clock[clock].done
    assert by_clock["1094"].recorded["start"] is None
    assert "recording start unknown (clock '1094' read as HHMM is 10:94, not a time of day)" in by_clock["1094"].done
    assert by_clock["172611"].recorded == {"date": "2024", "clock": "172611", "start": None, "source": "file name"}

    out = tmp_path / "imported"
    write_import(trials, reports, imap, stamped, out)
    report = json.loads((out / "import_report.json").read_text())
    assert {f["recorded"]["clock"] for f in report["files"]} == set(AVA) | {"101156", "1094", "172611"}
    for clock, (speed, start) in AVA.items():
        path = out / "Ava" / (_name(clock, speed)[:-4] + "-With_IMU.parquet")
        assert read_recorded(path)["start"] == start
        assert read_sidecar(path)["recorded"]["clock"] == clock
        read_trial(path)  # the reader accepts the key
    assert read_recorded(out / "Bo" / (_name("1094", "Walk-S0x75", "Bo")[:-4] + "-Without_IMU.parquet")) == {
        "date": "20241010", "clock": "1094", "start": None, "source": "file name"}
    assert len(load_dataset("exotraj", out)) == 7

    # The recording order follows the clock where every trial has a start ...
    P = prepare_all(load_dataset("exotraj", out), PreprocessConfig(features="hips-only"))
    order = recording_order(P, "Ava")
    assert [o["recorded"]["clock"] for o in order] == BY_CLOCK
    assert {o["source"] for o in order} == {"recorded-start"}
    assert [o["start"] for o in order] == sorted(o["start"] for o in order)
    # ... and falls back (to the trial names) for a subject where one has none, saying which.
    order = recording_order(P, "Bo")
    assert {o["source"] for o in order} == {"trial-key"}
    # (natural key order: the date 2024 before 20241010, then the clock 1094 before 101156)
    assert [o["recorded"]["clock"] for o in order] == ["172611", "1094", "101156"]
    assert [o["recorded"]["start"] for o in order] == [None, None, "2024-10-10T10:11:56"]


def _trial():
    import numpy as np

    from exotraj.data.trial import Trial

    n = 400
    ch = {"hip_flexion_angle_l_rad": np.zeros(n), "hip_flexion_angle_r_rad": np.zeros(n)}
    return Trial("S01", "t1", 200.0, ch, np.zeros(n, np.int8))


def test_recorded_round_trips_and_is_optional(tmp_path):
    rec = {"date": "20241010", "clock": "93015", "start": "2024-10-10T09:30:15", "source": "file name"}
    path = write_trial(_trial(), tmp_path, recorded=rec)
    assert read_recorded(path) == rec and json.loads(path.with_suffix(".json").read_text())["recorded"] == rec
    plain = write_trial(_trial(), tmp_path / "plain")
    assert read_recorded(plain) is None and "recorded" not in json.loads(plain.with_suffix(".json").read_text())


GOOD = {"date": "20241010", "clock": "1015", "start": "2024-10-10T10:15:00", "source": "file name"}


@pytest.mark.parametrize(("recorded", "message"), [
    ("2024-10-10T10:15:00", r"'recorded' must be an object .* got str '2024-10-10T10:15:00'"),
    ({k: v for k, v in GOOD.items() if k != "start"}, r"'recorded' has missing key\(s\) \['start'\]"),
    (dict(GOOD, zone="CET"), r"'recorded' has unknown key\(s\) \['zone'\]"),
    (dict(GOOD, clock=1015), r"'recorded\.clock' must be a string or null, got int 1015"),
    (dict(GOOD, start="10:94"), r"'recorded\.start' must be an ISO 8601 local time .* got '10:94'"),
    (dict(GOOD, start="2024-10-10T10:15:00+02:00"), r"'recorded\.start' must be an ISO 8601 local time"),
    (dict(GOOD, source=""), r"'recorded\.source' must be a non-empty string"),
])
def test_malformed_recorded_is_refused(tmp_path, recorded, message):
    path = write_trial(_trial(), tmp_path)
    side = path.with_suffix(".json")
    side.write_text(json.dumps(dict(json.loads(side.read_text()), recorded=recorded)))
    with pytest.raises(DataError, match=message) as e:
        read_trial(path)
    assert str(e.value).startswith(f"{side}: ")  # names the file
    with pytest.raises(DataError, match=message):
        write_trial(_trial(), tmp_path / "w", recorded=recorded)  # nothing unreadable is written
