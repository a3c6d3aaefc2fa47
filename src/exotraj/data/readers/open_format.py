"""The open exotraj trial format, for recordings from users' own devices (reader ``exotraj``).

Full specification: ``docs/formats.md``. In short, a dataset folder holds one file per trial::

    <root>/<subject>/<trial>.parquet   (or <trial>.csv)
    <root>/<subject>/<trial>.json      sidecar

* Columns: canonical channel names (:mod:`exotraj.data.channels`) in SI units, float64; the
  unit is the name's suffix (``_rad``, ``_rad_s``, ``_m_s2``, ``_Nm``; no suffix = dimensionless).
  Names ending in a non-SI unit (``_deg``, ``_deg_s``, ``_g``, ...) are refused.
* Side aliases (LocoHub): ``ipsi`` = left ``l`` and ``contra`` = right ``r``, as a whole
  ``_``-separated word, e.g. ``hip_flexion_angle_ipsi_rad`` -> ``hip_flexion_angle_l_rad``,
  ``thigh_contra_gyro_x_rad_s`` -> ``thigh_r_gyro_x_rad_s``. A file with both the alias and the
  canonical name of one channel is an error.
* Optional ``activity``: labels from :data:`~exotraj.data.channels.ACTIVITIES` or their integer
  codes; without it every sample is ``unknown``.
* Optional ``time_s``: seconds, strictly increasing; its mean rate must match the sidecar's
  ``sample_rate_hz`` within 2 %.
* Sidecar ``{"format": "exotraj-trial", "version": 1, "subject", "trial", "sample_rate_hz",
  "condition", "units": {column: unit}, "source"}``. ``subject``/``trial`` must match the folder
  and file stem; a unit listed for a column must equal the unit its suffix names.
* Optional sidecar ``recorded``: when the trial was recorded, ``{"date", "clock", "start",
  "source"}``. ``date`` and ``clock`` are the stamps as found (strings or null), ``start`` the
  local wall-clock time they give as ISO 8601 without an offset (``2024-10-10T10:21:54``) or
  null when they give none, ``source`` where the stamps came from (``"file name"`` for
  ``exotraj data import``). :func:`read_recorded` returns it; the recording order of
  ``exotraj transfer`` uses ``start``.

Missing sidecar (decision): the trial is still read when the file has a ``time_s`` column; the
rate is then ``1 / median(diff(time_s))`` (rounded to 1e-6 Hz), subject = folder, trial = stem,
condition and source empty. Without ``time_s`` a missing sidecar is an error, since nothing
would give the rate.

NaN/Inf runs of up to :data:`~exotraj.data.readers.checks.MAX_NAN_GAP` samples are linearly
interpolated; longer runs are an error. ``Trial.source`` of a read trial is the data file's path
(so errors name it); the sidecar's ``source`` records provenance (``write_trial`` stores the
written trial's ``source`` there).

:func:`write_trial` / :func:`write_dataset` write this format; reading back gives the same
subject, name, rate, condition, units, activity codes and float64 channels, bit for bit.
"""

from __future__ import annotations

import datetime
import json
import math
import re
from pathlib import Path
from typing import Iterable

import numpy as np
import pandas as pd

from exotraj.data.channels import ACTIVITIES, ACTIVITY_CODE, unit_of
from exotraj.data.readers import check_subjects, register_reader
from exotraj.data.readers.checks import check_time_column, fill_short_nan_gaps
from exotraj.data.trial import Trial
from exotraj.errors import DataError

FORMAT = "exotraj-trial"
VERSION = 1
FORMATS = ("parquet", "csv")
TIME_COLUMN = "time_s"
ACTIVITY_COLUMN = "activity"
RATE_TOLERANCE = 0.02  # time_s mean rate vs sidecar rate
SIDECAR_KEYS = ("format", "version", "subject", "trial", "sample_rate_hz", "condition", "units", "source",
                "recorded")
RECORDED_KEYS = ("date", "clock", "start", "source")
SIDE_ALIASES = {"ipsi": "l", "contra": "r"}
_ALIAS_RE = re.compile(r"(?<![^_])(ipsi|contra)(?![^_])")
_NON_SI_SUFFIXES = ("_deg", "_deg_s", "_dps", "_g", "_mm", "_cm", "_ms", "_ms2", "_rpm", "_kNm", "_Nmm")
_UNIT_SUFFIX = {"_rad_s": "rad/s", "_m_s2": "m/s^2", "_rad": "rad", "_Nm": "N m"}


def canonical_name(column: str) -> str:
    """Map LocoHub side aliases to this project's sides: ``ipsi`` -> ``l``, ``contra`` -> ``r``."""
    return _ALIAS_RE.sub(lambda m: SIDE_ALIASES[m.group(1)], column)


def _has_unit_suffix(name: str) -> bool:
    return any(name.endswith(s) for s in _UNIT_SUFFIX)


def check_recorded(recorded: object, where: str) -> dict:
    """``recorded`` validated (see the module docstring); errors name ``where`` and the key."""
    if not isinstance(recorded, dict):
        raise DataError(f"{where}: 'recorded' must be an object {{{', '.join(map(repr, RECORDED_KEYS))}}}, "
                        f"got {type(recorded).__name__} {recorded!r}")
    missing = [k for k in RECORDED_KEYS if k not in recorded]
    unknown = [k for k in recorded if k not in RECORDED_KEYS]
    if missing or unknown:
        raise DataError(f"{where}: 'recorded' has " + "; ".join(
            ([f"missing key(s) {missing}"] if missing else []) + ([f"unknown key(s) {unknown}"] if unknown else []))
            + f"; it has {list(RECORDED_KEYS)}")
    for k in ("date", "clock", "start"):
        v = recorded[k]
        if v is not None and not isinstance(v, str):
            raise DataError(f"{where}: 'recorded.{k}' must be a string or null, got {type(v).__name__} {v!r}")
    if not isinstance(recorded["source"], str) or not recorded["source"]:
        raise DataError(f"{where}: 'recorded.source' must be a non-empty string, got {recorded['source']!r}")
    start = recorded["start"]
    if start is not None:
        try:
            t = datetime.datetime.fromisoformat(start)
        except ValueError:
            t = None
        # Local wall-clock time: an offset would make some stamps comparable and others not.
        if t is None or t.tzinfo is not None:
            raise DataError(f"{where}: 'recorded.start' must be an ISO 8601 local time without an offset "
                            f"(e.g. '2024-10-10T10:21:54') or null, got {start!r}")
    return dict(recorded)


# ---------------------------------------------------------------- writing


def write_trial(trial: Trial, out_dir: str | Path, fmt: str = "parquet", recorded: dict | None = None) -> Path:
    """Write ``trial`` as ``out_dir/<subject>/<name>.<fmt>`` plus its JSON sidecar; return the data path.

    ``recorded`` (optional): the sidecar's ``recorded`` object, when the trial was recorded."""
    if fmt not in FORMATS:
        raise DataError(f"unknown trial format {fmt!r}; use one of {FORMATS}")
    if recorded is not None:
        # Checked before writing, so that no sidecar is written that the reader refuses.
        recorded = check_recorded(recorded, f"{trial.key}")
    for what, value in (("subject", trial.subject), ("trial name", trial.name)):
        if not value or "/" in value or "\\" in value or value in (".", ".."):
            raise DataError(f"{trial.key}: {what} {value!r} cannot be used as a file or folder name")
    reserved = [c for c in trial.channels if c in (TIME_COLUMN, ACTIVITY_COLUMN)]
    if reserved:
        raise DataError(f"{trial.key}: channel name(s) {reserved} are reserved columns of the open format")
    folder = Path(out_dir) / trial.subject
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{trial.name}.{fmt}"
    n = len(trial)
    data: dict[str, object] = {TIME_COLUMN: np.arange(n, dtype=np.float64) / trial.sample_rate_hz}
    data.update({k: np.asarray(v, dtype=np.float64) for k, v in trial.channels.items()})
    data[ACTIVITY_COLUMN] = np.asarray(ACTIVITIES, dtype=object)[trial.activity.astype(np.int64)]
    df = pd.DataFrame(data)
    if fmt == "parquet":
        df.to_parquet(path, index=False)
    else:
        df.to_csv(path, index=False)  # shortest round-trip repr of each float64
    units = {TIME_COLUMN: "s"}
    units.update({k: trial.units.get(k, unit_of(k)) for k in trial.channels})
    sidecar = {
        "format": FORMAT,
        "version": VERSION,
        "subject": trial.subject,
        "trial": trial.name,
        "sample_rate_hz": float(trial.sample_rate_hz),
        "condition": trial.condition,
        "units": units,
        "source": trial.source,
    }
    if recorded is not None:
        sidecar["recorded"] = recorded
    path.with_suffix(".json").write_text(json.dumps(sidecar, indent=2) + "\n")
    return path


def write_dataset(trials: Iterable[Trial], out_dir: str | Path, fmt: str = "parquet",
                  recorded: dict[str, dict] | None = None) -> list[Path]:
    """Write every trial with :func:`write_trial`; two trials with one ``subject/name`` are an error.

    ``recorded``: trial key -> its sidecar's ``recorded`` object (trials not named get none)."""
    trials = list(trials)
    seen: set[str] = set()
    for t in trials:
        if t.key in seen:
            raise DataError(f"{out_dir}: two trials share the key {t.key!r}; trial names must be unique per subject")
        seen.add(t.key)
    recorded = recorded or {}
    return [write_trial(t, out_dir, fmt, recorded.get(t.key)) for t in trials]


# ---------------------------------------------------------------- reading


def read_sidecar(path: Path) -> dict | None:
    """The sidecar of data file ``path`` (validated), or None if it does not exist."""
    side = path.with_suffix(".json")
    if not side.exists():
        return None
    try:
        meta = json.loads(side.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DataError(f"{side}: cannot read as JSON ({e})") from None
    if not isinstance(meta, dict):
        raise DataError(f"{side}: expected a JSON object, got {type(meta).__name__}")
    if meta.get("format") != FORMAT:
        raise DataError(f"{side}: 'format' is {meta.get('format')!r}, expected {FORMAT!r}")
    version = meta.get("version")
    if isinstance(version, bool) or version != VERSION:
        raise DataError(f"{side}: 'version' is {version!r}; this exotraj reads version {VERSION}")
    missing = [k for k in ("subject", "trial", "sample_rate_hz") if k not in meta]
    if missing:
        raise DataError(f"{side}: missing key(s) {missing}; a sidecar has {list(SIDECAR_KEYS)}")
    unknown = [k for k in meta if k not in SIDECAR_KEYS]
    if unknown:
        raise DataError(f"{side}: unknown key(s) {unknown}; a sidecar has {list(SIDECAR_KEYS)}")
    for k in ("subject", "trial", "condition", "source"):
        if k in meta and not isinstance(meta[k], str):
            raise DataError(f"{side}: {k!r} must be a string, got {meta[k]!r}")
    rate = meta["sample_rate_hz"]
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate <= 0:
        raise DataError(f"{side}: 'sample_rate_hz' must be a number > 0, got {rate!r}")
    units = meta.get("units", {})
    if not isinstance(units, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in units.items()):
        raise DataError(f"{side}: 'units' must map column names to unit strings")
    if meta["subject"] != path.parent.name:
        raise DataError(f"{side}: 'subject' is {meta['subject']!r} but the file lies in folder {path.parent.name!r}")
    if meta["trial"] != path.stem:
        raise DataError(f"{side}: 'trial' is {meta['trial']!r} but the data file is {path.name!r}")
    if "recorded" in meta:
        meta["recorded"] = check_recorded(meta["recorded"], str(side))
    return meta


def read_recorded(path: str | Path) -> dict | None:
    """The sidecar's ``recorded`` object of data file ``path`` (validated), or None without one."""
    meta = read_sidecar(Path(path))
    return None if meta is None else meta.get("recorded")


def _load_table(path: Path) -> pd.DataFrame:
    try:
        if path.suffix == ".parquet":
            return pd.read_parquet(path)
        return pd.read_csv(path)  # pandas 3 parses floats exactly (round trip) by default
    except Exception as e:  # pyarrow/pandas raise many types for unreadable files
        raise DataError(f"{path}: cannot read as {path.suffix[1:]} ({type(e).__name__}: {e})") from None


def _activity_codes(col: pd.Series, where: str) -> np.ndarray:
    if col.isna().any():
        i = int(np.flatnonzero(col.isna().to_numpy())[0])
        raise DataError(f"{where}: column 'activity' is empty at row {i}")
    if pd.api.types.is_numeric_dtype(col.dtype) and not pd.api.types.is_bool_dtype(col.dtype):
        v = col.to_numpy(dtype=np.float64)
        bad = (v != np.round(v)) | (v < 0) | (v >= len(ACTIVITIES))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DataError(
                f"{where}: column 'activity' has code {v[i]:g} at row {i}; codes are 0..{len(ACTIVITIES) - 1} "
                f"({', '.join(f'{k}={n}' for k, n in enumerate(ACTIVITIES))})"
            )
        return v.astype(np.int8)
    labels = col.astype(str).to_numpy()
    codes = np.array([ACTIVITY_CODE.get(s, -1) for s in labels], dtype=np.int16)
    if (codes < 0).any():
        unknown = sorted(set(labels[codes < 0]))
        raise DataError(f"{where}: column 'activity' has unknown label(s) {unknown}; known: {list(ACTIVITIES)}")
    return codes.astype(np.int8)


def read_trial(path: str | Path) -> Trial:
    """Read one trial file of the open format (with its sidecar)."""
    path = Path(path)
    where = str(path)
    if not path.is_file():
        raise DataError(f"{path}: trial file does not exist")
    meta = read_sidecar(path)
    df = _load_table(path)
    if len(df) < 2:
        raise DataError(f"{where}: only {len(df)} rows")

    # Column names: aliases -> canonical, no duplicates, SI only.
    names: dict[str, str] = {}
    for col in df.columns:
        if not isinstance(col, str):
            raise DataError(f"{where}: column name {col!r} is not a string")
        canon = canonical_name(col)
        if canon in names:
            raise DataError(f"{where}: columns {names[canon]!r} and {col!r} both give channel {canon!r}")
        names[canon] = col
    non_si = [c for c in names.values() if c.endswith(_NON_SI_SUFFIXES)]
    if non_si:
        raise DataError(f"{where}: column(s) {non_si} are not in SI units; store rad, rad/s, m/s^2, N m "
                        "with the suffixes _rad, _rad_s, _m_s2, _Nm")

    # Sidecar units vs column suffixes.
    units: dict[str, str] = {}
    side = path.with_suffix(".json")
    for col, unit in (meta or {}).get("units", {}).items():
        canon = canonical_name(col)
        if canon not in names:
            raise DataError(f"{side}: 'units' names column {col!r}, which {path.name} does not have; "
                            f"it has {list(df.columns)}")
        if canon == TIME_COLUMN:
            if unit != "s":
                raise DataError(f"{side}: column 'time_s' must be in 's', sidecar says {unit!r}")
            continue
        if canon == ACTIVITY_COLUMN:
            continue
        expected = unit_of(canon)
        if _has_unit_suffix(canon) and unit != expected:
            raise DataError(f"{side}: column {col!r} is named for unit {expected!r} but the sidecar says {unit!r}")
        units[canon] = unit

    channels: dict[str, np.ndarray] = {}
    for canon, col in names.items():
        if canon in (TIME_COLUMN, ACTIVITY_COLUMN):
            continue
        s = df[col]
        if not pd.api.types.is_numeric_dtype(s.dtype) or pd.api.types.is_bool_dtype(s.dtype):
            bad = pd.to_numeric(s, errors="coerce").isna() & s.notna()
            i = int(np.flatnonzero(bad.to_numpy())[0]) if bad.any() else 0
            raise DataError(f"{where}: column {col!r} is not numeric (value {s.iloc[i]!r} at row {i})")
        channels[canon] = fill_short_nan_gaps(s.to_numpy(dtype=np.float64), where, col)
    if not channels:
        raise DataError(f"{where}: no channel columns (only {list(df.columns)})")

    rate: float | None = float(meta["sample_rate_hz"]) if meta else None
    if TIME_COLUMN in names:
        t = fill_short_nan_gaps(pd.to_numeric(df[names[TIME_COLUMN]], errors="coerce").to_numpy(np.float64),
                                where, TIME_COLUMN)
        d = np.diff(t)
        back = np.flatnonzero(d <= 0)
        if len(back):
            raise DataError(f"{where}: column 'time_s' is not strictly increasing at row {back[0] + 1} "
                            f"({t[back[0]]!r} -> {t[back[0] + 1]!r}), {len(back)} such row(s)")
        if rate is None:
            rate = round(1.0 / float(np.median(d)), 6)
        check_time_column(t, rate, where, tolerance=RATE_TOLERANCE)
    elif rate is None:
        raise DataError(f"{where}: sidecar {side.name} is missing and the file has no 'time_s' column, "
                        "so the sample rate is unknown; write the sidecar (see docs/formats.md)")

    if ACTIVITY_COLUMN in names:
        activity = _activity_codes(df[names[ACTIVITY_COLUMN]], where)
    else:
        activity = np.full(len(df), ACTIVITY_CODE["unknown"], dtype=np.int8)

    for k in channels:
        units.setdefault(k, unit_of(k))
    return Trial(
        subject=meta["subject"] if meta else path.parent.name,
        name=meta["trial"] if meta else path.stem,
        sample_rate_hz=rate,
        channels=channels,
        activity=activity,
        condition=(meta or {}).get("condition", ""),
        source=where,
        units=units,
    )


def trial_files(folder: Path) -> list[Path]:
    """Data files of one subject folder; a trial stored as both .parquet and .csv is an error."""
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix in (".parquet", ".csv"))
    stems: dict[str, Path] = {}
    for p in files:
        if p.stem in stems:
            raise DataError(f"{folder}: trial {p.stem!r} is stored twice ({stems[p.stem].name} and {p.name}); keep one")
        stems[p.stem] = p
    return files


@register_reader("exotraj")
def read_open_format(root: Path, subjects: list[str] | None = None) -> list[Trial]:
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: dataset folder does not exist")
    folders = {p.name: p for p in sorted(root.iterdir()) if p.is_dir() and not p.name.startswith(".")}
    available = [name for name, p in folders.items() if trial_files(p)]
    if not available:
        raise DataError(f"{root}: no trial files found (expected {root}/<subject>/<trial>.parquet or .csv)")
    check_subjects(subjects, available, str(root))
    return [read_trial(p) for s in (subjects or available) for p in trial_files(folders[s])]
