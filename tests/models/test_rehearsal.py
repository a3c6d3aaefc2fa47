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
