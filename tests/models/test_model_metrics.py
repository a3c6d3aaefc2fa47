import numpy as np
import pytest

from exotraj.models import metrics as M


def test_ade_groups_and_horizons():
    y = np.zeros((2, 40, 4))
    p = np.zeros((2, 40, 4))
    p[:, :, 0] = 3.0
    p[:, :, 1] = 4.0       # angle error norm 5 on every step
    p[:, 20:, 2] = 1.0     # velocity error only after step 20
    assert M.ade(y, p, M.GROUPS["angle"], 20) == pytest.approx(5.0)
    assert M.ade(y, p, M.GROUPS["velocity"], 20) == pytest.approx(0.0)
    assert M.ade(y, p, M.GROUPS["velocity"], 40) == pytest.approx(0.5)
    assert M.ade(y, p, M.GROUPS["combined"], 20) == pytest.approx(5.0)
    assert M.ade(y, p, M.GROUPS["combined"], 40) == pytest.approx(0.5 * 5 + 0.5 * np.sqrt(26))


def test_r2_paper_uses_norms_not_squares():
    y = np.zeros((1, 2, 4))
    y[0, 0, 0], y[0, 1, 0] = 1.0, -1.0          # mean 0, ||y - ybar|| = 1 each step
    p = np.zeros_like(y)
    p[0, 0, 0] = 0.5                            # errors 0.5 and 1.0 -> sum 1.5; den 2
    assert M.r2_paper(y, p, M.GROUPS["angle"], 2) == pytest.approx(1 - 1.5 / 2)
    # usual R^2 on channel 0: SSE = 0.25 + 1 = 1.25, SST = 2
    assert M.r2_per_channel(y, p, 2)[0] == pytest.approx(1 - 1.25 / 2)
    assert M.r2_paper(y, y, M.GROUPS["combined"]) == pytest.approx(1.0)


def test_all_metrics_keys():
    rng = np.random.default_rng(0)
    y = rng.standard_normal((5, 40, 4))
    m = M.all_metrics(y, y + 0.1)
    for k in ("ade", "r2_paper", "r2"):
        assert set(m[k]) == {"angle", "velocity", "combined"}
        assert set(m[k]["angle"]) == {"20", "40"}
    assert m["ade"]["combined"]["40"] == pytest.approx(0.2)
    short = M.all_metrics(y[:, :8], y[:, :8])
    assert set(short["ade"]["angle"]) == {"8"}
