"""Rehearsal: replay windows drawn from the parent's data at the share asked for."""

import numpy as np
import pytest

from exotraj.data.windows import Segment
from exotraj.errors import ExotrajError
from exotraj.models.rehearsal import rehearsal_count, replay_segments


def test_replay_windows_lie_in_the_pool_and_count_the_share():
    assert rehearsal_count(100, 0.5) == 100 and rehearsal_count(100, 0.75) == 300 and rehearsal_count(100, 0) == 0
    with pytest.raises(ExotrajError, match="rehearsal share"):
        rehearsal_count(100, 1.0)
    pool = [Segment(0, 0, 500), Segment(1, 100, 140), Segment(2, 0, 2000)]  # trial 1 is shorter than a window
    rng = np.random.default_rng(0)
    segs = replay_segments(pool, 400, 90, rng, offset=10)
    assert len(segs) == 400
    assert all(s.stop - s.start == 90 for s in segs)
    assert {s.trial for s in segs} == {10, 12}  # shifted by the offset; the short segment never drawn
    assert all(0 <= s.start and s.stop <= (500 if s.trial == 10 else 2000) for s in segs)
    # uniform over the samples: the 2000-sample trial is drawn about 1911 / (411 + 1911) of the time
    share = np.mean([s.trial == 12 for s in segs])
    assert abs(share - 1911 / 2322) < 0.06
    again = replay_segments(pool, 400, 90, np.random.default_rng(0), offset=10)
    assert again == segs


def test_the_default_share_is_off_with_a_note_where_the_parents_data_cannot_serve(monkeypatch):
    import exotraj.models.rehearsal as R
    from exotraj.errors import ConfigError, DataError

    def lacks(*a, **k):
        raise DataError("AB01/x: features need channel(s) ['imu_x'] that this dataset lacks")

    monkeypatch.setattr(R, "parent_training_data", lacks)
    notes = []
    assert R.rehearsal_data("parent", {}, None, log=notes.append) == (0.0, [], [])
    assert notes and notes[0].startswith("rehearsal off: AB01/x")
    with pytest.raises(DataError):  # asked for: the reason, not a silent fallback
        R.rehearsal_data("parent", {}, 0.5, log=notes.append)

    def unrecorded(*a, **k):
        raise ConfigError("parent: the checkpoint does not say which dataset")

    monkeypatch.setattr(R, "parent_training_data", unrecorded)
    assert R.rehearsal_data("parent", {}, None, log=notes.append)[0] == 0.0
    assert R.rehearsal_data("parent", {}, 0.0, log=notes.append) == (0.0, [], [])  # off: nothing read
