"""Reader for the trq-estimation recordings (the paper's 3-IMU layout), ``models/data/*``.

Files (``datasets/README.md``, section trq-estimation): headered CSV/TXT files
(``orig_exo_1.txt``, ``pilot02_*.txt``, ``LG_BT_*.csv``, ``btest_*.csv``, ``test9_*.csv``) and the
headerless raw-count ``pilot01_zi_2.txt``. Every file gives both hip angles and velocities and
three IMUs (pelvis, left thigh, right thigh) at 200 Hz; all are stored under canonical names
(:mod:`exotraj.data.channels`) in SI units: the 20 features of the ``paper-3imu`` preset plus
``hip_flexion_velocity_{l,r}_rad_s``.

Units, per file family (the prefix before the first ``_``), fixed in :data:`FAMILIES` and
checked on the data: mean ``|accel|`` 9.9-11.8 m/s^2 after conversion for every IMU of every
file (the raw pelvis accel is ~9.9 m/s^2 in all headered files, not ~1 g); pelvis gyro values
are quantised like the rad/s ``orig`` file and stay below 1 rad/s; thigh gyro peaks are 1.3-3.8
in ``orig``/``pilot02`` vs 100-260 in ``LG``/``btest``/``test9``, i.e. rad/s vs deg/s, and thigh
accel ~10 vs ~1, i.e. m/s^2 vs g. Time stamps step by 0.005 (s) in the headered files and by 5
(ms) in ``pilot01``.

============  =========  =========  ============  ============  =====================
family        pelvis acc pelvis gyr thigh acc     thigh gyro    time column
============  =========  =========  ============  ============  =====================
orig          m/s^2      rad/s      m/s^2         rad/s         ``time`` (s)
pilot02       m/s^2      rad/s      m/s^2         rad/s         ``time`` (s)
LG            m/s^2      rad/s      g             deg/s         ``time`` (s)
btest         m/s^2      rad/s      g             deg/s         ``time`` (s)
test9         m/s^2      rad/s      g             deg/s         ``time`` (s)
pilot01       counts     counts     counts        counts        column 22 (ms)
============  =========  =========  ============  ============  =====================

``pilot01`` raw counts: accel x 4/2^15 g, gyro x 1000/2^15 deg/s (both pelvis and thighs). The
IMU axes differ between device versions and are kept as recorded (not harmonised).

Signs, checked on the data: the files encode hip **extension positive**; we negate angle and
velocity so that flexion is positive. Evidence: in ``orig``, ``pilot01``, ``pilot02_*`` and
``LG_BT`` the file's negative peaks are the large ones (about -0.5 to -0.7 rad vs +0.1 to +0.3
rad), and the rising half of each cycle (file-positive direction) lasts about twice as long as
the falling half (0.67-0.83 s vs 0.35-0.42 s) -- in level walking extension (stance) is the
slow half and flexion (swing) the fast one. ``btest_step`` and ``test9_step`` are "step"
trials whose cycles are symmetric in time (0.54-0.67 s each way), so shape alone does not
decide; they are the same device family as ``LG_BT`` (same columns, thigh gyro y correlates
+0.97 with the derivative of the file angle on both sides, as in ``LG_BT``), left and right
are in antiphase in the file (so both sides share one convention), and ``btest_step`` starts
zeroed at quiet standing and reaches -0.85 rad on the right: only as flexion (49 deg) is that
anatomically possible. The velocity columns correlate positively (0.70-0.99) with
``np.gradient`` of the file angle in every file, so they get the same sign.

Velocity: ``d_hip_sagittal_{l,r}_filt`` (filtered on the device); ``pilot02_custom_2`` only has
``d_hip_sagittal_{l,r}_raw``, which is used there (and columns 2-3 in ``pilot01``).

Activity: "level" for every sample. The mode columns are not usable: ``mode_*`` is constant 0
("stand" in the device's codes) through visibly walking data in ``orig``/``pilot02_gems``,
``nWalk``/``lWalk``/``rWalk`` are 0 throughout ``btest_step``, and in ``LG_BT`` ``mode_*`` is 0 for
the first 52-193 rows of walking (classifier warm-up) and 1 afterwards. Note: ``btest_step``
contains about 7 s of quiet standing before and 5 s after its steps; they are labelled "level"
too.

Subject = file-name prefix before the first ``_``; trial = file stem; condition = the stem
without the subject and a trailing ``_<digits>`` (e.g. ``pilot02_gems_1`` -> ``gems``).
Rows at the start or end where a used column is NaN are dropped; NaN runs inside are
interpolated up to :data:`~exotraj.data.readers.checks.MAX_NAN_GAP` samples, longer runs are an
error. Columns that are not used (moments, force plates, ...) are never looked at.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from exotraj.data.channels import ACTIVITY_CODE, HIP_ANGLE, HIP_VELOCITY, imu_channels
from exotraj.data.readers import check_subjects, register_reader
from exotraj.data.readers.checks import check_time_column, fill_short_nan_gaps
from exotraj.data.trial import Trial
from exotraj.errors import DataError

SAMPLE_RATE_HZ = 200.0
G = 9.80665  # m/s^2 per g
DEG = math.pi / 180.0  # rad per deg
_SUFFIXES = (".csv", ".txt")
_ANGLE_SIGN = -1.0  # files: extension positive -> canonical: flexion positive (angle and velocity)


@dataclass(frozen=True)
class Family:
    """How one file family stores its data (scale factors convert to m/s^2 and rad/s)."""

    header: bool
    pelvis_accel: float
    pelvis_gyro: float
    thigh_accel: float
    thigh_gyro: float
    time_column: str | int
    time_scale: float  # to seconds


_SI = dict(pelvis_accel=1.0, pelvis_gyro=1.0, thigh_accel=1.0, thigh_gyro=1.0)
_THIGH_G_DEG = dict(pelvis_accel=1.0, pelvis_gyro=1.0, thigh_accel=G, thigh_gyro=DEG)
_ACC_COUNT = 4.0 / 2**15 * G
_GYR_COUNT = 1000.0 / 2**15 * DEG

FAMILIES: dict[str, Family] = {
    "orig": Family(header=True, **_SI, time_column="time", time_scale=1.0),
    "pilot02": Family(header=True, **_SI, time_column="time", time_scale=1.0),
    "LG": Family(header=True, **_THIGH_G_DEG, time_column="time", time_scale=1.0),
    "btest": Family(header=True, **_THIGH_G_DEG, time_column="time", time_scale=1.0),
    "test9": Family(header=True, **_THIGH_G_DEG, time_column="time", time_scale=1.0),
    "pilot01": Family(header=False, pelvis_accel=_ACC_COUNT, pelvis_gyro=_GYR_COUNT, thigh_accel=_ACC_COUNT,
                      thigh_gyro=_GYR_COUNT, time_column=22, time_scale=1e-3),
}

# Headerless pilot01 layout: column index per source quantity.
_RAW_COLUMNS: dict[str, int] = {
    "hip_sagittal_l": 0, "hip_sagittal_r": 1, "d_hip_l": 2, "d_hip_r": 3,
    **{f"pelvis_gyro_{a}": 4 + i for i, a in enumerate("xyz")},
    **{f"pelvis_accel_{a}": 7 + i for i, a in enumerate("xyz")},
    **{f"thigh_r_accel_{a}": 10 + i for i, a in enumerate("xyz")},
    **{f"thigh_r_gyro_{a}": 13 + i for i, a in enumerate("xyz")},
    **{f"thigh_l_accel_{a}": 16 + i for i, a in enumerate("xyz")},
    **{f"thigh_l_gyro_{a}": 19 + i for i, a in enumerate("xyz")},
}
_RAW_N_COLUMNS = 23

# Plausibility limits after conversion (catch a wrong unit-table entry, not a guess).
_ACCEL_MEAN_RANGE = (7.0, 13.0)  # mean |accel| in m/s^2 (gravity ~9.8)
_GYRO_MAX = 35.0  # rad/s (2000 deg/s)


def family_of(path: Path) -> str:
    return path.stem.split("_", 1)[0]


def _data_dir(root: Path) -> Path:
    if not root.is_dir():
        raise DataError(f"{root}: dataset folder does not exist")
    for d in (root, root / "data", root / "models" / "data"):
        if d.is_dir() and any(p.suffix in _SUFFIXES and family_of(p) in FAMILIES for p in d.iterdir()):
            return d
    raise DataError(
        f"{root}: no trq-estimation files found (expected {root}[/models]/data/<family>_*.txt|.csv, "
        f"families {sorted(FAMILIES)})"
    )


def _numeric(series: pd.Series, where: str, label: str) -> np.ndarray:
    """A column as float64; a non-numeric cell is an error naming the column and row."""
    if pd.api.types.is_numeric_dtype(series.dtype):
        return series.to_numpy(dtype=np.float64)
    col = pd.to_numeric(series, errors="coerce")
    bad = (col.isna() & series.notna()).to_numpy()
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DataError(f"{where}: {label} has a non-numeric value {series.iloc[i]!r} at row {i}")
    return col.to_numpy(dtype=np.float64)


def _read_table(path: Path, fam: Family) -> tuple[dict[str, np.ndarray], str]:
    """Source columns by source name (``hip_sagittal_l``, ``pelvis_gyro_x``, ..., ``time``)."""
    where = str(path)
    try:
        df = pd.read_csv(path, header=0 if fam.header else None)
    except (OSError, ValueError, pd.errors.ParserError) as e:
        raise DataError(f"{where}: cannot read as CSV ({e})") from None
    if len(df) < 2:
        raise DataError(f"{where}: only {len(df)} data rows")
    if fam.header:
        heads = [str(c) for c in df.columns]
        if all(_is_number(h) for h in heads):
            raise DataError(f"{where}: expected a header row naming the columns, found numbers ({heads[:3]}...)")
        df.columns = heads
        vel = {}
        for s in "lr":
            for cand in (f"d_hip_sagittal_{s}_filt", f"d_hip_sagittal_{s}_raw"):
                if cand in df.columns:
                    vel[f"d_hip_{s}"] = _numeric(df[cand], where, f"column {cand!r}")
                    break
            else:
                raise DataError(
                    f"{where}: missing column 'd_hip_sagittal_{s}_filt' (or 'd_hip_sagittal_{s}_raw'); "
                    f"the file has: {', '.join(heads)}"
                )
        need = [c for c in _RAW_COLUMNS if not c.startswith("d_hip_")] + [str(fam.time_column)]
        missing = [c for c in need if c not in df.columns]
        if missing:
            raise DataError(f"{where}: missing column(s) {missing}; the file has: {', '.join(heads)}")
        out = {c: _numeric(df[c], where, f"column {c!r}") for c in need}
        out.update(vel)
        out["time"] = out.pop(str(fam.time_column))
        return out, where
    # pilot01 rows end with a trailing comma: drop all-empty trailing columns.
    while df.shape[1] > _RAW_N_COLUMNS and df.iloc[:, -1].isna().all():
        df = df.iloc[:, :-1]
    if df.shape[1] != _RAW_N_COLUMNS:
        raise DataError(f"{where}: headerless file has {df.shape[1]} columns, expected {_RAW_N_COLUMNS}")
    idx = dict(_RAW_COLUMNS, time=int(fam.time_column))
    out = {name: _numeric(df.iloc[:, i], where, f"column {i} ({name})") for name, i in idx.items()}
    return out, where


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _column_label(fam: Family, src: str) -> str:
    if fam.header:
        return src
    idx = int(fam.time_column) if src == "time" else _RAW_COLUMNS[src]
    return f"column {idx} ({src})"


def read_file(path: Path) -> Trial:
    """Read one trq-estimation file into a :class:`Trial` (canonical names, SI units)."""
    path = Path(path)
    fam_name = family_of(path)
    if fam_name not in FAMILIES:
        raise DataError(f"{path}: unknown file family {fam_name!r}; known: {sorted(FAMILIES)}")
    fam = FAMILIES[fam_name]
    src, where = _read_table(path, fam)

    # Drop leading/trailing rows where a used column is not finite; interpolate short gaps inside.
    finite = np.all([np.isfinite(v) for v in src.values()], axis=0)
    if not finite.any():
        raise DataError(f"{where}: no row has all used columns finite")
    first, last = int(np.argmax(finite)), len(finite) - int(np.argmax(finite[::-1]))
    if last - first < 0.5 * len(finite):
        raise DataError(f"{where}: only rows {first}..{last - 1} of {len(finite)} have all used columns finite")
    src = {k: fill_short_nan_gaps(v[first:last], where, _column_label(fam, k)) for k, v in src.items()}

    check_time_column(src["time"] * fam.time_scale, SAMPLE_RATE_HZ, where)

    channels: dict[str, np.ndarray] = {}
    for s in "lr":
        channels[HIP_ANGLE[s]] = _ANGLE_SIGN * src[f"hip_sagittal_{s}"]
        channels[HIP_VELOCITY[s]] = _ANGLE_SIGN * src[f"d_hip_{s}"]
    for seg, prefix, acc, gyr in (("pelvis", "pelvis", fam.pelvis_accel, fam.pelvis_gyro),
                                  ("thigh_l", "thigh_l", fam.thigh_accel, fam.thigh_gyro),
                                  ("thigh_r", "thigh_r", fam.thigh_accel, fam.thigh_gyro)):
        names = imu_channels(seg)
        for i, a in enumerate("xyz"):
            channels[names[i]] = acc * src[f"{prefix}_accel_{a}"]
            channels[names[3 + i]] = gyr * src[f"{prefix}_gyro_{a}"]
        _check_imu(channels, names, seg, where)

    stem = path.stem
    rest = stem.split("_", 1)[1] if "_" in stem else ""
    condition = re.sub(r"_\d+$", "", rest)
    n = len(src["time"])
    return Trial(
        subject=fam_name,
        name=stem,
        sample_rate_hz=SAMPLE_RATE_HZ,
        channels=channels,
        activity=np.full(n, ACTIVITY_CODE["level"], dtype=np.int8),
        condition=condition,
        source=where,
    )


def _check_imu(channels: dict[str, np.ndarray], names: list[str], seg: str, where: str) -> None:
    acc = np.stack([channels[c] for c in names[:3]], axis=1)
    gyr = np.stack([channels[c] for c in names[3:]], axis=1)
    mean_norm = float(np.linalg.norm(acc, axis=1).mean())
    lo, hi = _ACCEL_MEAN_RANGE
    if not lo <= mean_norm <= hi:
        raise DataError(
            f"{where}: {seg} accelerometer has mean |accel| {mean_norm:.2f} m/s^2 after unit conversion, "
            f"expected about 9.8 (gravity); the unit table for this file family looks wrong"
        )
    peak = float(np.abs(gyr).max())
    if peak > _GYRO_MAX:
        raise DataError(
            f"{where}: {seg} gyroscope peaks at {peak:.1f} rad/s after unit conversion (limit {_GYRO_MAX}); "
            "the unit table for this file family looks wrong"
        )


@register_reader("trq-estimation")
def read_trq_estimation(root: Path, subjects: list[str] | None = None) -> list[Trial]:
    data = _data_dir(Path(root))
    files = sorted(p for p in data.iterdir() if p.is_file() and p.suffix in _SUFFIXES)
    unknown = [p.name for p in files if family_of(p) not in FAMILIES]
    if unknown:
        raise DataError(f"{data}: file(s) of unknown family {unknown}; known families: {sorted(FAMILIES)}")
    available = sorted({family_of(p) for p in files})
    check_subjects(subjects, available, str(data))
    wanted = set(subjects or available)
    return [read_file(p) for p in files if family_of(p) in wanted]
