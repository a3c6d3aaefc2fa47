import gzip
import shutil

import numpy as np
import pytest

from exotraj.data.channels import FEATURE_PRESETS, HIP_ANGLE
from exotraj.data.readers import load_dataset
from exotraj.data.readers.hipexo_kang import read_file
from exotraj.errors import DataError


def test_reads_all_subjects_and_trials(kang_root):
    trials = load_dataset("hipexo-kang", kang_root)
    assert sorted({t.subject for t in trials}) == [f"AB0{i}" for i in range(1, 8)]
    assert len(trials) == 150
    minutes = sum(t.duration_s for t in trials) / 60
    assert 70 < minutes < 73
    t = trials[0]
    assert t.sample_rate_hz == 200.0
    for name in FEATURE_PRESETS["kang-1imu"]:
        assert np.isfinite(t.channels[name]).all()


def test_subject_filter_and_unknown_subject(kang_root):
    trials = load_dataset("hipexo-kang", kang_root, ["AB02"])
    assert {t.subject for t in trials} == {"AB02"}
    with pytest.raises(DataError, match="AB99"):
        load_dataset("hipexo-kang", kang_root, ["AB99"])


def test_missing_folder_is_a_clear_error(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        load_dataset("hipexo-kang", tmp_path / "nope")
    with pytest.raises(DataError, match="no subject folders"):
        load_dataset("hipexo-kang", tmp_path)


def test_plain_npy_reads_like_gz(kang_root, tmp_path):
    src = kang_root / "data" / "AB01" / "CCW_ZI_1.npy.gz"
    dst = tmp_path / "data" / "AB01" / "CCW_ZI_1.npy"
    dst.parent.mkdir(parents=True)
    with gzip.open(src) as f, open(dst, "wb") as g:
        shutil.copyfileobj(f, g)
    a, b = read_file(src, "AB01"), read_file(dst, "AB01")
    for k in a.channels:
        np.testing.assert_array_equal(a.channels[k], b.channels[k])
    assert load_dataset("hipexo-kang", tmp_path)[0].name == "CCW_ZI_1"


def test_flexion_is_positive_in_stair_ascent(kang_root):
    # Stair ascent needs large hip flexion: after the sign flip it must be the positive excursion.
    for t in load_dataset("hipexo-kang", kang_root, ["AB01"]):
        if not t.name.startswith("CW_"):
            continue
        q = t.channels[HIP_ANGLE["l"]] - np.median(t.channels[HIP_ANGLE["l"]][:200])
        m = t.activity == 4
        assert np.percentile(q[m], 98) > -np.percentile(q[m], 2)


def _write(tmp_path, arr, name="CCW_ZI_1.npy"):
    p = tmp_path / "data" / "AB01" / name
    p.parent.mkdir(parents=True, exist_ok=True)
    np.save(p, arr)
    return p


def _good(n=1000):
    a = np.zeros((n, 38))
    a[:, 20] = np.arange(n) * 5.0
    return a


def test_wrong_column_count(tmp_path):
    p = _write(tmp_path, np.zeros((100, 37)))
    with pytest.raises(DataError, match=r"CCW_ZI_1.npy.*shape \(100, 37\).*38"):
        read_file(p)


def test_nan_run_named(tmp_path):
    a = _good()
    a[100:120, 0] = np.nan
    p = _write(tmp_path, a)
    with pytest.raises(DataError, match=r"CCW_ZI_1.npy.*column 0.*run of 20 NaN.*row 100"):
        read_file(p)
    a[100:120, 0] = 0
    a[50:52, 0] = np.nan  # short gaps are interpolated
    assert np.isfinite(read_file(_write(tmp_path, a)).channels[HIP_ANGLE["l"]]).all()


def test_non_monotonic_and_wrong_rate(tmp_path):
    a = _good()
    a[::10, 20] -= 50
    with pytest.raises(DataError, match="backwards"):
        read_file(_write(tmp_path, a))
    a = _good()
    a[:, 20] = np.arange(len(a)) * 10.0  # 100 Hz stamps
    with pytest.raises(DataError, match=r"100\.0 Hz, expected 200 Hz"):
        read_file(_write(tmp_path, a))
