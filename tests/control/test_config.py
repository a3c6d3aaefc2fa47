import math

import numpy as np
import pytest

from exotraj.control.config import MPCConfig, PDConfig
from exotraj.errors import ConfigError


def test_defaults_are_the_papers_table():
    c = MPCConfig()
    assert c.Q == (10.0, 0.1) and c.R == 0.5 and c.P == 0.001 and c.O == (0.1, 0.1)
    assert c.inertia == 0.0156 and c.gravity == 0.879 and c.K1 == 4.0
    assert c.angle_bounds == pytest.approx((-0.4 * math.pi, 0.4 * math.pi))
    assert c.uv_ratio == pytest.approx(20.0)


def test_accepts_diagonal_matrix():
    c = MPCConfig(Q=np.diag([10.0, 0.1]))
    assert c.Q == (10.0, 0.1)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"R": -0.5}, ["mpc.R", ">= 0"]),
        ({"P": -1}, ["mpc.P"]),
        ({"Q": (10.0, -0.1)}, ["mpc.Q", ">= 0"]),
        ({"Q": (1.0, 2.0, 3.0)}, ["mpc.Q", "shape (3,)"]),
        ({"O": [[1.0, 0.5], [0.5, 1.0]]}, ["mpc.O", "diagonal"]),
        ({"R": [0.5, 0.5]}, ["mpc.R", "one scalar"]),
        ({"inertia": 0.0}, ["mpc.inertia", "> 0"]),
        ({"torque_bounds": (15, -15)}, ["mpc.torque_bounds", "lower < upper"]),
        ({"torque_bounds": (1, 15)}, ["torque_bounds", "contain 0"]),
        ({"angle_bounds": (0.0,)}, ["mpc.angle_bounds"]),
        ({"R": 0.0, "P": 0.0}, ["unregularised"]),
        ({"tol": 0.0}, ["mpc.tol"]),
        ({"R": float("nan")}, ["mpc.R"]),
    ],
)
def test_bad_mpc_values_are_rejected_clearly(kwargs, words):
    with pytest.raises(ConfigError) as e:
        MPCConfig(**kwargs)
    for w in words:
        assert w in str(e.value)


def test_uv_ratio_sets_R():
    assert MPCConfig().with_uv_ratio(50).R == pytest.approx(0.2)
    assert MPCConfig().with_uv_ratio(5).R == pytest.approx(2.0)
    with pytest.raises(ConfigError, match="ratio"):
        MPCConfig().with_uv_ratio(-1)


@pytest.mark.parametrize("kwargs, word", [({"kp": -1}, "pd.kp"), ({"kd": [1, 2]}, "pd.kd"),
                                          ({"lookahead": 0}, "pd.lookahead")])
def test_bad_pd_values_are_rejected(kwargs, word):
    with pytest.raises(ConfigError, match=word):
        PDConfig(**kwargs)
