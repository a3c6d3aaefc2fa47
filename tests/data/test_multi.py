"""Several datasets at once: each keeps its own calibration, subject names and selectors."""

from __future__ import annotations

import numpy as np
import pytest

from exotraj.data.multi import load_multi, parse_datasets
from exotraj.data.preprocess import load_prepared
from exotraj.data.readers import load_dataset
from exotraj.data.readers.open_format import write_trial
from exotraj.data.trial import Trial
from exotraj.errors import ConfigError


@pytest.fixture(scope="module")
def other_device(tmp_path_factory):
    """An open-format dataset: synthetic S01 and S02 recorded again with a standing offset of
    0.3 rad on the hips (so its calibration differs), as subjects S01 (a name synthetic has too)
    and X02."""
    root = tmp_path_factory.mktemp("other")
    for tr, name in zip(load_dataset("synthetic", None, ["S01", "S02"]), ("S01", "X02")):
        ch = dict(tr.channels)
        for c in ("hip_flexion_angle_l_rad", "hip_flexion_angle_r_rad"):
            ch[c] = ch[c] + 0.3
        write_trial(Trial(name, tr.name, tr.sample_rate_hz, ch, tr.activity, tr.condition), root)
    return root


def test_each_dataset_keeps_its_own_calibration_and_colliding_names_are_prefixed(other_device):
    specs = parse_datasets("synthetic,exotraj", f",{other_device}")
    md = load_multi(specs, "hips-only", ["synthetic:S01", "exotraj:*"])
    subjects = sorted({p.trial.subject for p in md.prepared})
    assert subjects == ["X02", "exotraj:S01", "synthetic:S01"]
    assert [d["dataset"] for d in md.record()] == ["synthetic", "exotraj"]
    assert md.record()[1]["root"] == str(other_device)
    # every trial's inputs, labels and calibration offsets equal a single-dataset load's
    single = {("synthetic", p.trial.name): p for p in load_prepared("synthetic", None, "hips-only", ["S01"])[0]}
    single.update({("exotraj", p.trial.subject, p.trial.name): p
                   for p in load_prepared("exotraj", other_device, "hips-only")[0]})
    for p in md.prepared:
        if p.trial.subject == "synthetic:S01":
            ref = single[("synthetic", p.trial.name)]
        else:
            ref = single[("exotraj", p.trial.subject.split(":")[-1], p.trial.name)]
        np.testing.assert_array_equal(p.features, ref.features)
        np.testing.assert_array_equal(p.targets, ref.targets)
        assert p.offsets == ref.offsets
    off = {(p.trial.subject, p.trial.name): p.offsets["hip_flexion_angle_l_rad"] for p in md.prepared}
    for (subj, name), v in off.items():  # the same recording, 0.3 rad higher: calibrated on its own
        if subj == "exotraj:S01":
            assert v == pytest.approx(off[("synthetic:S01", name)] + 0.3, abs=1e-9)
    # selectors: DATASET:SUBJECT, DATASET:*, a plain name where it is unambiguous
    assert md.resolve(["X02"]) == ["X02"] and md.resolve(["exotraj:S01"]) == ["exotraj:S01"]
    assert md.resolve(["exotraj:*"]) == ["exotraj:S01", "X02"]
    with pytest.raises(ConfigError, match="several datasets .*exotraj, synthetic.*DATASET:S01"):
        md.resolve(["S01"])
    with pytest.raises(ConfigError, match="dataset exotraj has no subject 'S07'"):
        md.resolve(["exotraj:S07"])


def test_dataset_and_root_lists_must_pair():
    assert parse_datasets("a,b", None) == [("a", None), ("b", None)]
    with pytest.raises(ConfigError, match="1 folder.*for 2 dataset"):
        parse_datasets("a,b", "/x")
    with pytest.raises(ConfigError, match="listed twice"):
        parse_datasets("a,a", None)


def test_train_on_two_datasets_records_them(other_device, tmp_path):
    from exotraj.cli import main
    from exotraj.models.registry import read_payload

    out = tmp_path / "run"
    assert main(["train", "--model", "linear", "--dataset", "synthetic,exotraj", "--root", f",{other_device}",
                 "--features", "hips-only", "--train-subjects", "synthetic:S01,X02", "--test-subjects", "exotraj:S01",
                 "--obs-steps", "50", "--threads", "1", "--no-progress", "--out", str(out)]) == 0
    extra = read_payload(out)["extra"]
    assert extra["dataset"] == "synthetic,exotraj"
    assert extra["train_subjects"] == ["synthetic:S01", "X02"]
    assert extra["datasets"] == [{"dataset": "synthetic", "root": None, "subjects": ["synthetic:S01"]},
                                 {"dataset": "exotraj", "root": str(other_device), "subjects": ["exotraj:S01", "X02"]}]
    assert any(k.startswith("X02/") for k, _, _ in extra["split_segments"]["train"])
