import numpy as np

from exotraj.data.channels import DERIVED_CHANNELS, ACTIVITIES, FEATURE_PRESETS, HIP_ANGLE
from exotraj.data.readers.synthetic import SyntheticConfig, generate


def test_deterministic_and_antiphase():
    a, b = generate(SyntheticConfig(n_subjects=2, trials_per_subject=1)), generate(SyntheticConfig(n_subjects=2, trials_per_subject=1))
    np.testing.assert_array_equal(a[0].channels[HIP_ANGLE["l"]], b[0].channels[HIP_ANGLE["l"]])
    t = a[0]
    walk = t.activity == ACTIVITIES.index("level")
    ql, qr = t.channels[HIP_ANGLE["l"]][walk], t.channels[HIP_ANGLE["r"]][walk]
    assert np.corrcoef(ql - ql.mean(), qr - qr.mean())[0, 1] < -0.5


def test_has_both_feature_presets_and_activities():
    trials = generate()
    for preset in FEATURE_PRESETS.values():
        for name in preset:
            assert name in trials[0].channels or name in DERIVED_CHANNELS
    seen = {ACTIVITIES[c] for t in trials for c in np.unique(t.activity)}
    assert {"stand", "level", "ramp_ascent", "stair_ascent", "stair_descent", "run"} <= seen
