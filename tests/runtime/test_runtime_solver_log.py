"""What the loop ran, recorded: per-tick solver path / iterations / solve time, per-path shares,
and deadline misses split by cause."""

from __future__ import annotations

import numpy as np

from exotraj.control.controller import PATH_CODE, SOLVER_PATHS
from exotraj.runtime.controllers import get_controller
from exotraj.runtime.loop import _columns
from exotraj.runtime.summary import miss_split, solver_paths
from exotraj.timing import Timing

from rt_helpers import run


def test_mpc_ticks_log_their_path_iterations_and_solve_time(gait_trial):
    import pandas as pd

    ctrl, _ = get_controller("mpc", Timing())
    s, lp, dev = run([gait_trial], controller=ctrl)
    df = pd.DataFrame(lp.recorder.table(), columns=lp.columns)  # the rows the log writer receives
    ran = df[df["solver_path"] > 0]
    assert len(ran) > 500
    assert set(ran["solver_path"].unique()) <= {PATH_CODE[p] for p in ("newton", "active-set", "clipped")}
    assert (ran["solver_iters"] >= 1).all() and (ran["solve_us"] > 0).all()
    assert (ran["solve_us"] <= ran["mpc_us"] + 1e-6).all()  # the solve is part of the controller stage
    sv = s["solver"]
    assert sv["steps"] == len(ran)
    assert sum(p["ticks"] for p in sv["paths"].values()) == sv["steps"]
    assert abs(sum(p["share"] for p in sv["paths"].values()) - 1.0) < 1e-5
    assert sv["paths"]["newton"]["ticks"] == int((ran["solver_path"] == PATH_CODE["newton"]).sum())
    # ticks without a controller step (calibration, no reference yet) record path "none"
    assert (df["solver_path"] == 0).sum() == s["ticks"] - len(ran)


def test_pd_ticks_are_recorded_as_pd(gait_trial):
    ctrl, _ = get_controller("pd", Timing())
    s, lp, dev = run([gait_trial], controller=ctrl)
    assert list(s["solver"]["paths"]) == ["pd"]


def test_miss_split_by_cause():
    cols = _columns(("hip_angle_l_rad",))
    col = {c: i for i, c in enumerate(cols)}
    dt = Timing().dt
    t = np.full((5, len(cols)), np.nan)
    # rows: (deadline_miss, wake_late_us, tick_us, tick_cpu_us)
    rows = [(0, 10, 300, 290),      # on time
            (1, 0, 6000, 5900),     # own work overran the 5 ms tick
            (1, 4900, 300, 290),    # woke 4.9 ms late, then a normal tick
            (1, 100, 5200, 300),    # lost the CPU in the middle of the tick
            (1, 3000, 3000, 2900)]  # late, and then slow, but its CPU time fits the period
    for i, (m, late, wall, cpu) in enumerate(rows):
        t[i, col["deadline_miss"]], t[i, col["wake_late_us"]] = m, late
        t[i, col["tick_us"]], t[i, col["tick_cpu_us"]], t[i, col["infer_sync_us"]] = wall, cpu, 0
    assert miss_split(t, col, dt) == {"own_work": 1, "woke_late": 2, "paused_in_tick": 1}


def test_solver_paths_summary_from_a_table():
    cols = _columns(("hip_angle_l_rad",))
    col = {c: i for i, c in enumerate(cols)}
    t = np.full((6, len(cols)), np.nan)
    codes = [0, 1, 1, 1, 2, 3]
    for i, c in enumerate(codes):
        t[i, col["solver_path"]] = c
        t[i, col["solver_iters"]] = 3
        t[i, col["solve_us"]] = 50.0 if c != 3 else 1500.0
    out = solver_paths(t, col)
    assert out["steps"] == 5
    assert out["paths"][SOLVER_PATHS[1]]["share"] == 0.6 and out["paths"]["clipped"]["ticks"] == 1
    assert out["solves_over_1ms"] == 1 and out["max_solve_ms"] == 1.5
