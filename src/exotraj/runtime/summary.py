"""The run's summary (``exotraj run --json``): loop rate, deadlines, stage timings, online ADE.

Online trajectory ADE: every prediction is compared with what then happened, the recorded
future of its session calibrated the same way (the session's online standing offsets; velocity
labels from the calibrated angle as :func:`exotraj.data.preprocess.velocity_labels` makes them
offline), over all T_p steps whose ticks were recorded in the same session. ADE is the mean
Euclidean error per step, for the angles [l, r], the velocities [l, r] and all four.

Faults (:func:`fault_summary`): ``faults`` (one entry per fault: ``tick``, ``kind``, ``class``
``transient`` | ``latching``, ``cleared_tick`` or None, and ``reason``, ``cleared_by``,
``latched_by``), ``rearms`` (``count``, ``by`` how, ``list`` of ``{tick, how, kind}``),
``fault_events`` (every transition: ``{tick, event, kind, reason}``), ``fault_policy`` (the
settings) and ``assisted_fraction`` (share of ticks with the safety layer passing the
controller's torque: state ok, ramp-in included).
"""

from __future__ import annotations

import os

import numpy as np

from exotraj.data.channels import HIP_ANGLE
from exotraj.data.preprocess import velocity_labels
from exotraj.runtime.loop import STAGES


def _pct(x) -> dict:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return {"p50": None, "p99": None, "max": None}
    p50, p99 = np.percentile(x, [50, 99])
    return {"p50": round(float(p50), 4), "p99": round(float(p99), 4), "max": round(float(x.max()), 4)}


def summary_columns(columns: list[str]) -> list[str]:
    """The columns of a tick's row that :func:`summarize` reads (of ``columns``, the row's)."""
    want = {"session", "new_sample", HIP_ANGLE["l"], HIP_ANGLE["r"], "torque_l", "torque_r", "tick_us",
            "infer_sync_us", "wake_late_us", "safety_state", "deadline_miss", "solver_path", "solver_iters",
            "solve_us", "tick_cpu_us", *[f"{s}_us" for s in STAGES]}
    return [c for c in columns if c in want]


def online_ade(loop, table: np.ndarray) -> dict:
    col = loop.recorder.table_col
    T_p = loop.timing.pred_steps
    n = len(table)
    if n == 0 or not loop.predictions:
        return {"angle": None, "velocity": None, "combined": None, "predictions": 0}
    session = table[:, col["session"]]
    ang = table[:, [col[HIP_ANGLE["l"]], col[HIP_ANGLE["r"]]]]
    new = table[:, col["new_sample"]] > 0
    target = np.full((n, 4), np.nan)
    fs = 1.0 / loop.timing.dt
    for s, off in loop.session_offsets.items():
        idx = np.flatnonzero(session == s)
        if len(idx) < 2:
            continue
        a = ang[idx] - off
        if not np.isfinite(a).all():  # a faulty stretch: evaluate up to the first bad sample
            good = np.isfinite(a).all(axis=1)
            first_bad = int(np.argmin(good))
            idx, a = idx[:first_bad], a[:first_bad]
            if len(idx) < 2:
                continue
        target[idx, :2] = a
        target[idx, 2] = velocity_labels(a[:, 0], fs, loop.preprocess)
        target[idx, 3] = velocity_labels(a[:, 1], fs, loop.preprocess)
    target[~new] = np.nan
    errs = []
    for base, s, pred in loop.predictions:
        lo, hi = base + 1, base + 1 + T_p
        if hi > n:
            continue
        y = target[lo:hi]
        if not np.isfinite(y).all() or (session[lo:hi] != s).any():
            continue
        errs.append(pred - y)
    if not errs:
        return {"angle": None, "velocity": None, "combined": None, "predictions": 0}
    e = np.stack(errs)
    return {"angle": round(float(np.linalg.norm(e[..., :2], axis=-1).mean()), 6),
            "velocity": round(float(np.linalg.norm(e[..., 2:], axis=-1).mean()), 6),
            "combined": round(float(np.linalg.norm(e, axis=-1).mean()), 6),
            "predictions": len(errs)}


def solver_paths(table: np.ndarray, col: dict) -> dict:
    """Per solver path: ticks, share of the controller's ticks, solve time percentiles (ms), median
    iterations; plus the slowest solve and how many took over 1 ms."""
    from exotraj.control.controller import SOLVER_PATHS

    if "solver_path" not in col or len(table) == 0:
        return {}
    code = table[:, col["solver_path"]]
    solve_ms = table[:, col["solve_us"]] * 1e-3
    iters = table[:, col["solver_iters"]]
    ran = np.isfinite(code) & (code > 0)
    n = int(ran.sum())
    out: dict = {"steps": n, "paths": {}, "codes": list(SOLVER_PATHS)}  # the log's solver_path values
    for i, name in enumerate(SOLVER_PATHS):
        m = ran & (code == i)
        if i == 0 or not m.any():
            continue
        out["paths"][name] = {"ticks": int(m.sum()), "share": round(float(m.sum()) / n, 6),
                              "solve_ms": _pct(solve_ms[m]),
                              "median_iterations": float(np.median(iters[m]))}
    sm = solve_ms[ran]
    out["max_solve_ms"] = round(float(sm.max()), 4) if n else None
    out["solves_over_1ms"] = int((sm > 1.0).sum()) if n else 0
    return out


def miss_split(table: np.ndarray, col: dict, dt: float) -> dict:
    """Deadline misses by cause: ``own_work`` (the tick's CPU time alone exceeded the period: a
    slow controller), else the machine: ``woke_late`` (the wake-up came later than the time the
    tick then spent off the CPU) or ``paused_in_tick`` (the process lost the CPU while working)."""
    if "tick_cpu_us" not in col or len(table) == 0:
        return {"own_work": 0, "woke_late": 0, "paused_in_tick": 0}
    miss = table[:, col["deadline_miss"]] > 0
    cpu = table[:, col["tick_cpu_us"]]
    wall = table[:, col["tick_us"]] + np.nan_to_num(table[:, col["infer_sync_us"]])
    late = table[:, col["wake_late_us"]]
    own = miss & (cpu > dt * 1e6)
    woke = miss & ~own & (late >= wall - cpu)
    return {"own_work": int(own.sum()), "woke_late": int(woke.sum()), "paused_in_tick": int((miss & ~own & ~woke).sum())}


def fault_summary(safety, table: np.ndarray | None = None, col: dict | None = None) -> dict:
    """The fault policy's record of a run (the keys the module doc lists)."""
    from exotraj.runtime.safety import OK

    cfg = safety.cfg
    out = {
        "faults": [dict(e) for e in safety.faults],
        "rearms": {"count": sum(safety.n_rearms.values()), "by": dict(safety.n_rearms),
                   "list": [dict(r) for r in safety.rearms]},
        "fault_events": [dict(e) for e in safety.transitions],
        "fault_policy": {"clear_s": cfg.clear_s, "fade_s": cfg.fade_s,
                         "max_rearms_per_minute": cfg.max_rearms_per_minute,
                         "latch_all": cfg.latch_all, "latched": bool(safety.latched and safety.faulted)},
    }
    if table is not None and col is not None and "safety_state" in col:
        n = len(table)
        out["assisted_fraction"] = round(float((table[:, col["safety_state"]] == OK).sum()) / n, 6) if n else None
    return out


def _backend(predictor) -> dict:
    """Which inference backend ran (and, for the automatic choice, why)."""
    src = getattr(predictor, "exotraj_source", None)
    return {"name": src[1] if src else type(predictor).__name__,
            "note": getattr(predictor, "exotraj_backend_note", None)}


def resident_mb() -> float | None:
    """This process's resident memory (MiB), from ``/proc/self/statm``; None where there is none."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return round(pages * os.sysconf("SC_PAGE_SIZE") / 2**20, 2)


def memory_summary(loop) -> dict:
    """Resident memory of the loop's process (MiB) when the ticks started and when they ended, and
    its peak (``getrusage``); an inference worker process is not included."""
    import resource

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    return {"start": loop.rss_mb.get("start"), "end": loop.rss_mb.get("end"), "peak": round(peak, 2)}


def summarize(loop) -> dict:
    table = loop.recorder.table()
    col = loop.recorder.table_col
    dt = loop.timing.dt
    ticks = len(table)
    tq = table[:, [col["torque_l"], col["torque_r"]]] if ticks else np.zeros((0, 2))
    rate = np.abs(np.diff(tq, axis=0)).max() / dt if ticks > 1 else 0.0
    sched = loop.sched
    dl = loop.deadlines
    sim_s = ticks * dt
    stage_ms = {s: _pct(table[:, col[f"{s}_us"]] * 1e-3) for s in STAGES} if ticks else {}
    scheduled = sched.scheduled_requests
    out = {
        "ticks": ticks,
        "duration_s": round(sim_s, 3),
        "wall_s": round(loop.wall_s, 3),
        "clock": "virtual" if loop.clock.virtual else "realtime",
        "loop_hz": round(ticks / loop.wall_s, 2) if loop.clock.virtual is False and loop.wall_s > 0 else
        round(1.0 / dt, 2),
        "speed_x_realtime": round(sim_s / loop.wall_s, 2) if loop.wall_s > 0 else None,
        "deadline_misses": int(dl.misses) if dl else 0,
        "deadline_miss_causes": miss_split(table, col, dt),
        "skipped_ticks": int(dl.skipped) if dl else 0,
        "max_wake_late_ms": round(dl.max_late_ns * 1e-6, 4) if dl else None,
        "tick_ms": _pct(table[:, col["tick_us"]] * 1e-3) if ticks else _pct([]),
        "stage_ms": stage_ms,
        "inference_ms": _pct(np.asarray(loop.inference_compute_ns) * 1e-6),
        "inference_latency_ms": _pct(np.asarray(loop.inference_latency_ns) * 1e-6),
        "predictions": len(loop.predictions),
        "prediction_requests": sched.requests,
        "late_predictions": int(sched.late_predictions),
        "inference_on_time_fraction": (round(1.0 - sched.late_predictions / scheduled, 6) if scheduled else None),
        "max_reference_age_steps": int(sched.max_age_used),
        "online_ade": online_ade(loop, table),
        "max_abs_torque_nm": round(float(np.abs(tq).max()), 6) if ticks else 0.0,
        "max_torque_rate_nm_s": round(float(rate), 4),
        "torque_limit_nm": loop.safety.limit,
        "safety_events": list(loop.safety.events),
        "safety_notes": len(loop.safety.notes),
        "fault": loop.safety.fault_reason,
        "stop_reason": loop.stop_reason,
        "repeated_samples": loop.repeated_samples,
        "controller": loop.controller_name,
        "backend": _backend(loop.predictor),
        "solver": solver_paths(table, col),
        "rt_priority_applied": loop.rt_priority_applied,
        "device": loop.device.stats() if hasattr(loop.device, "stats") else {},
        "timing": loop.timing.to_dict(),
        "resident_memory_mb": memory_summary(loop),
        "t0_unix": loop.t0_unix,
    }
    out.update(fault_summary(loop.safety, table, col))
    if hasattr(loop.device, "can_stats"):  # frames, lost / late replies, error codes, bus errors
        out["can"] = loop.device.can_stats()
    if loop.cfg.log_path:
        out["log"] = str(loop.cfg.log_path)
    return out
