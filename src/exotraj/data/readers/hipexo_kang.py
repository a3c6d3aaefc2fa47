"""Reader for the HipExo gait-phase logs (Kang et al.), ``data/ABxx/*.npy[.gz]``.

Each file is a float64 array (T, 38) at 200 Hz; the columns are documented in
``datasets/README.md``. Signs: the device encodes extension positive; we store flexion
positive (hip angle, velocity and torque are negated). Checked on the data: during stair
ascent the large excursion is negative in the file, i.e. flexion.
"""

from __future__ import annotations

import gzip
import re
from pathlib import Path

import numpy as np

from exotraj.data.channels import HIP_ANGLE, HIP_TORQUE, HIP_VELOCITY, imu_channels
from exotraj.data.readers import check_subjects, register_reader
from exotraj.data.readers.checks import check_time_column, fill_short_nan_gaps
from exotraj.data.trial import Trial
from exotraj.errors import DataError

SAMPLE_RATE_HZ = 200.0
N_COLUMNS = 38
_SUBJECT_RE = re.compile(r"^AB\d{2}$")
_TRIAL_RE = re.compile(r"^(CCW|CW)_(BT|ZI)(\d*)_(\d+)$")

# column -> (canonical name, sign)
_COLUMNS: dict[int, tuple[str, float]] = {
    0: (HIP_ANGLE["l"], -1.0),
    1: (HIP_ANGLE["r"], -1.0),
    2: ("hip_flexion_velocity_raw_l_rad_s", -1.0),
    3: ("hip_flexion_velocity_raw_r_rad_s", -1.0),
    4: (HIP_TORQUE["l"], -1.0),
    5: (HIP_TORQUE["r"], -1.0),
    6: ("pelvis_euler_x_rad", 1.0),
    7: ("pelvis_euler_y_rad", 1.0),
    8: ("pelvis_euler_z_rad", 1.0),
    21: (HIP_VELOCITY["l"], -1.0),  # filtered on the device (causal), usable as model input
    22: (HIP_VELOCITY["r"], -1.0),
    28: ("hip_flexion_torque_cmd_l_Nm", -1.0),
    29: ("hip_flexion_torque_cmd_r_Nm", -1.0),
}
_IMU = imu_channels("pelvis")  # accel x,y,z then gyro x,y,z
for _i, _c in enumerate((12, 13, 14, 9, 10, 11)):
    _COLUMNS[_c] = (_IMU[_i], 1.0)
_WALK_MODE_LEFT = 35  # 0 stand .. 5 stair descent: same codes as channels.ACTIVITIES
_TIME_MS = 20


def _data_dir(root: Path) -> Path:
    if any(_SUBJECT_RE.match(p.name) for p in root.iterdir() if p.is_dir()):
        return root
    if (root / "data").is_dir():
        return root / "data"
    raise DataError(f"{root}: no subject folders ABxx found (expected {root}/data/ABxx/*.npy[.gz])")


def load_array(path: Path) -> np.ndarray:
    """Load one ``.npy`` or ``.npy.gz`` file and check its shape."""
    try:
        if path.name.endswith(".gz"):
            with gzip.open(path, "rb") as f:
                arr = np.load(f, allow_pickle=False)
        else:
            arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise DataError(f"{path}: cannot read as a NumPy array ({e})") from None
    if arr.ndim != 2 or arr.shape[1] != N_COLUMNS:
        raise DataError(f"{path}: array has shape {arr.shape}, expected (T, {N_COLUMNS})")
    if arr.shape[0] < 2:
        raise DataError(f"{path}: only {arr.shape[0]} rows")
    return arr.astype(np.float64, copy=False)


def read_file(path: Path, subject: str | None = None) -> Trial:
    """Read one trial file into a :class:`Trial`."""
    arr = load_array(path)
    where = str(path)
    stem = path.name.removesuffix(".gz").removesuffix(".npy")
    check_time_column(arr[:, _TIME_MS] / 1000.0, SAMPLE_RATE_HZ, where)
    channels = {
        name: sign * fill_short_nan_gaps(arr[:, col], where, f"column {col} ({name})")
        for col, (name, sign) in _COLUMNS.items()
    }
    mode = fill_short_nan_gaps(arr[:, _WALK_MODE_LEFT], where, f"column {_WALK_MODE_LEFT} (walk mode)")
    mode = np.rint(mode).astype(int)
    if mode.min() < 0 or mode.max() > 5:
        raise DataError(f"{where}: walk mode (column {_WALK_MODE_LEFT}) outside 0..5: {np.unique(mode)}")
    m = _TRIAL_RE.match(stem)
    condition = f"{m.group(1)}_{m.group(2)}" if m else ""
    return Trial(
        subject=subject or path.parent.name,
        name=stem,
        sample_rate_hz=SAMPLE_RATE_HZ,
        channels=channels,
        activity=mode,
        condition=condition,
        source=where,
    )


@register_reader("hipexo-kang")
def read_hipexo_kang(root: Path, subjects: list[str] | None = None) -> list[Trial]:
    data = _data_dir(root)
    available = sorted(p.name for p in data.iterdir() if p.is_dir() and _SUBJECT_RE.match(p.name))
    check_subjects(subjects, available, str(data))
    trials: list[Trial] = []
    for subj in subjects or available:
        files = sorted(p for p in (data / subj).iterdir() if p.name.endswith((".npy", ".npy.gz")))
        if not files:
            raise DataError(f"{data / subj}: no .npy or .npy.gz files")
        stems: dict[str, Path] = {}
        for f in files:
            stem = f.name.removesuffix(".gz")
            if stem in stems:  # both .npy and .npy.gz present: the same trial once
                continue
            stems[stem] = f
            trials.append(read_file(f, subj))
    return trials
