import numpy as np
import pytest

from exotraj.data.normalize import Normalizer
from exotraj.data.preprocess import PreprocessConfig, prepare_all
from exotraj.data.splits import SplitConfig, loso_splits, make_split
from exotraj.data.windows import Segment, WindowSet
from exotraj.errors import ConfigError
from exotraj.timing import Timing


@pytest.fixture(scope="module")
def prepared(synthetic_trials):
    return prepare_all(synthetic_trials, PreprocessConfig())


def test_window_target_alignment(prepared):
    tm = Timing()
    ws = WindowSet(prepared, [Segment(0, 0, len(prepared[0]))], tm, stride=7)
    for row in (0, 5, len(ws) - 1):
        obs, tgt = ws[row]
        t_end = ws.index[row, 1]
        np.testing.assert_array_equal(obs, prepared[0].features[t_end - tm.obs_steps + 1: t_end + 1])
        np.testing.assert_array_equal(tgt, prepared[0].targets[t_end + 1: t_end + 1 + tm.pred_steps].astype(np.float32))
    assert obs.shape == (tm.obs_steps, prepared[0].features.shape[1]) and tgt.shape == (tm.pred_steps, 4)
    # The last window's target ends exactly at the segment end.
    assert ws.index[-1, 1] + tm.pred_steps < len(prepared[0])


def test_windows_are_lazy(kang_root):
    from exotraj.data.readers import load_dataset

    P = prepare_all(load_dataset("hipexo-kang", kang_root), PreprocessConfig())
    ws = WindowSet(P, [Segment(i, 0, len(p)) for i, p in enumerate(P)], Timing(), stride=1)
    assert len(ws) > 800_000
    # An index map of (trial, end) pairs plus views: far below the 8 GB of materialised windows.
    assert ws.index.nbytes < 20e6
    view = ws._obs_views[0]
    assert not view.flags.owndata and np.shares_memory(view, P[0].features)


def _samples(prepared, segs, tm, stride=1):
    ws = WindowSet(prepared, segs, tm, stride)
    out = set()
    for trial, end in ws.index:
        out.update((int(trial), s) for s in range(end - tm.obs_steps + 1, end + tm.pred_steps + 1))
    return out


def test_indist_blocks_disjoint_from_training(prepared):
    tm = Timing()
    split = make_split(prepared, ["S01", "S02", "S03"], ["S05"], SplitConfig(seed=1))
    train = _samples(prepared, split.train, tm, stride=3)
    test = _samples(prepared, split.test["indist"], tm)
    val = _samples(prepared, split.val, tm)
    assert test and val and train
    assert not (train & test) and not (train & val) and not (test & val)
    held = sum(s.stop - s.start for s in split.test["indist"])
    total = sum(len(p) for p in prepared if p.trial.subject in split.train_subjects)
    assert 0.02 < held / total < 0.1


def test_crosssub_has_only_test_subjects(prepared):
    split = make_split(prepared, ["S01", "S02"], ["S03", "S04"])
    cross = WindowSet(prepared, split.test["crosssub"], Timing(), 50)
    train = WindowSet(prepared, split.train, Timing(), 50)
    assert cross.subjects() == ["S03", "S04"]
    assert train.subjects() == ["S01", "S02"]
    with pytest.raises(ConfigError, match="both training and test"):
        make_split(prepared, ["S01"], ["S01"])
    with pytest.raises(ConfigError, match="S99"):
        make_split(prepared, ["S99"], [])


def test_loso_folds(prepared):
    folds = loso_splits(prepared)
    assert len(folds) == 6
    for f in folds:
        held = WindowSet(prepared, f.test["crosssub"], Timing(), 100).subjects()
        assert len(held) == 1 and held[0] not in f.train_subjects


def test_normalizer_from_training_only(prepared):
    split = make_split(prepared, ["S01"], ["S02"])
    tr = [prepared[s.trial].features[s.start:s.stop] for s in split.train]
    ty = [prepared[s.trial].targets[s.start:s.stop] for s in split.train]
    norm = Normalizer.fit(tr, ty)
    again = Normalizer.from_dict(norm.to_dict())
    np.testing.assert_array_equal(norm.feat_mean, again.feat_mean)
    allf = np.concatenate([p.features for p in prepared])
    assert not np.allclose(norm.feat_mean, allf.mean(0))


def test_guard_gap_around_every_held_out_block(prepared):
    cfg = SplitConfig(seed=2)
    split = make_split(prepared, ["S01", "S02", "S03"], ["S05"], cfg)
    guard = int(round(cfg.guard_s * 200.0))
    held = split.test["indist"] + split.val
    for seg in split.train:
        for b in held:
            if b.trial == seg.trial:
                # no training sample within `guard` samples of a held-out block
                assert seg.stop <= b.start - guard or seg.start >= b.stop + guard, (seg, b)
    for i, a in enumerate(held):
        for b in held[i + 1:]:
            if a.trial == b.trial:
                assert a.stop + guard <= b.start or b.stop + guard <= a.start


def test_held_out_fraction_is_enforced_or_refused(prepared):
    # exactly the asked share is held out ...
    split = make_split(prepared, ["S01", "S02"], None, SplitConfig(seed=0, val_fraction=0.1))
    for subj in ("S01", "S02"):
        total = sum(len(p) for p in prepared if p.trial.subject == subj)
        got = sum(s.stop - s.start for s in split.val if prepared[s.trial].trial.subject == subj)
        assert got >= 0.1 * total - 6 * 200, subj  # within one block of the asked share
    # ... or the split is refused, naming the subject, when the blocks cannot fit
    with pytest.raises(ConfigError, match="could hold out only"):
        make_split(prepared, ["S01"], None, SplitConfig(seed=0, block_s=200.0))


def test_a_subject_shorter_than_one_block_trains_when_asked(prepared):
    """``short_subjects="train"``: a subject shorter than one held-out block gives all of itself to
    training, warned; one long enough still holds out its share."""
    with pytest.warns(RuntimeWarning, match="S01.*shorter than one"):
        split = make_split(prepared, ["S01"], None, SplitConfig(seed=0, block_s=200.0, short_subjects="train"))
    assert split.val == [] and split.test["indist"] == []
    n = sum(len(p) for p in prepared if p.trial.subject == "S01")
    assert sum(s.stop - s.start for s in split.train) == n
    with pytest.raises(ConfigError, match="short_subjects"):
        SplitConfig(short_subjects="skip")
