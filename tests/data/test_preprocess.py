import numpy as np
import pytest

from exotraj.data.channels import ACTIVITY_CODE, HIP_ANGLE
from exotraj.data.preprocess import PreprocessConfig, causal_lowpass, prepare_trial
from exotraj.data.trial import Trial
from exotraj.errors import ConfigError


def _trial(n=2000, offset=0.3):
    t = np.arange(n) / 200
    act = np.full(n, ACTIVITY_CODE["level"])
    act[:200] = ACTIVITY_CODE["stand"]
    q = np.where(np.arange(n) < 200, 0.0, 0.4 * np.sin(2 * np.pi * t))
    ch = {HIP_ANGLE["l"]: q + offset, HIP_ANGLE["r"]: -q + offset / 2}
    return Trial("X", "t", 200.0, ch, act)


def test_calibration_zeroes_standing_posture():
    p = prepare_trial(_trial(), PreprocessConfig(features=(HIP_ANGLE["l"], HIP_ANGLE["r"])))
    assert p.offsets[HIP_ANGLE["l"]] == pytest.approx(0.3)
    assert p.offsets[HIP_ANGLE["r"]] == pytest.approx(0.15)
    np.testing.assert_allclose(p.targets[:200, :2], 0, atol=1e-12)
    np.testing.assert_allclose(p.features[:200], 0, atol=1e-6)


def test_velocity_label_matches_derivative():
    p = prepare_trial(_trial(), PreprocessConfig(features=(HIP_ANGLE["l"],)))
    t = np.arange(2000) / 200
    true = 0.4 * 2 * np.pi * np.cos(2 * np.pi * t)
    mid = slice(400, 1600)
    np.testing.assert_allclose(p.targets[mid, 2], true[mid], atol=0.02)


def test_input_filter_is_causal():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 3))
    y = causal_lowpass(x, 200.0, 10.0, 2)
    x2 = x.copy()
    x2[300:] = rng.normal(size=(200, 3)) * 10  # change the future only
    y2 = causal_lowpass(x2, 200.0, 10.0, 2)
    np.testing.assert_array_equal(y[:300], y2[:300])
    assert not np.allclose(y[300:], y2[300:])


def test_prepared_inputs_are_causal_end_to_end():
    tr = _trial()
    cfg = PreprocessConfig(features=(HIP_ANGLE["l"], HIP_ANGLE["r"]), input_cutoff_hz=8.0)
    a = prepare_trial(tr, cfg).features
    tr.channels[HIP_ANGLE["l"]][1500:] += 1.0
    b = prepare_trial(tr, cfg).features
    np.testing.assert_array_equal(a[:1500], b[:1500])


def test_bad_config():
    with pytest.raises(ConfigError, match="unknown feature preset"):
        PreprocessConfig(features="nope")
    with pytest.raises(ConfigError, match="label_cutoff_hz"):
        PreprocessConfig(label_cutoff_hz=-1)


def test_missing_feature_channel_named():
    from exotraj.errors import DataError

    with pytest.raises(DataError, match="pelvis_gyro_x_rad_s"):
        prepare_trial(_trial(), PreprocessConfig())
