"""The controller's inputs exactly as the 200 Hz loop makes them, for offline evaluation.

A recording is replayed through :class:`exotraj.runtime.loop.RuntimeLoop` itself (replay device,
virtual clock, inference latency ``i`` ticks): the same observation buffer (state = calibrated
hip angle and the device's causal velocity), the same :class:`~exotraj.runtime.schedule.PredictionScheduler`
(a new prediction every L - N ticks, requested i ticks early, rows shifted by the prediction's
age) and the same predictor call as ``exotraj run``. A recording controller in the loop keeps
what the real controller would have been given at each tick; the evaluation then runs MPC and PD
on those inputs. One scheduling code path: the loop's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from exotraj.timing import Timing


class RecordingController:
    """Returns zero torque; records (state, reference rows) of every step."""

    name = "recorder"
    last_path = "none"

    def __init__(self, ref_steps: int) -> None:
        self.ref_steps = int(ref_steps)
        self.states: list[np.ndarray] = []
        self.refs: list[np.ndarray] = []
        self._armed = False

    def reset(self) -> None:
        """The loop resets its controller after the warm-up solves, which are not the recording's:
        the first reset clears them. Later resets (a new session, a fault cleared and re-armed)
        keep what was recorded."""
        if not self._armed:
            self.states.clear()
            self.refs.clear()
            self._armed = True

    def step(self, state: np.ndarray, reference: np.ndarray) -> np.ndarray:
        self.states.append(np.array(state, dtype=float))
        self.refs.append(np.array(reference[: self.ref_steps], dtype=float))
        return np.zeros(2)


@dataclass
class LoopInputs:
    """Per controller tick of one recording: ``ticks`` (loop tick index), ``states`` (n, 4),
    ``refs`` (n, n_ref, 4), ``pred_ids`` and ``ages`` (the prediction in use and its age k; the rows
    start at its step k - 1), plus the loop's ``summary``."""

    ticks: np.ndarray
    states: np.ndarray
    refs: np.ndarray
    pred_ids: np.ndarray
    ages: np.ndarray
    summary: dict


def loop_inputs(trial, predictor, timing: Timing | None = None, n_ref: int | None = None,
                latency_steps: int | None = None, runtime=None) -> LoopInputs:
    """Replay one raw :class:`~exotraj.data.trial.Trial` through the loop with ``predictor``;
    ``runtime``: a :class:`~exotraj.runtime.config.RuntimeConfig` whose scheduling settings (the
    swap blends) the replay takes (default: the defaults)."""
    from dataclasses import replace

    from exotraj.runtime.config import RuntimeConfig
    from exotraj.runtime.devices.replay import ReplayDevice
    from exotraj.runtime.loop import RuntimeLoop

    timing = timing or predictor.timing
    n_ref = n_ref or timing.usage_steps + 1
    lat = timing.latency_steps if latency_steps is None else latency_steps
    rec = RecordingController(n_ref)
    dev = ReplayDevice([trial], loop=False, source=f"{trial.subject}/{trial.name}")
    cfg = replace(runtime or RuntimeConfig(), timing=timing, realtime=False, inference_latency_s=lat * timing.dt,
                  controller="recorder", log_path=None)
    lp = RuntimeLoop(predictor, rec, dev, cfg, controller_name="recorder")
    summary = lp.run()
    table = lp.recorder.table()
    col = lp.recorder.table_col
    stepped = np.isfinite(table[:, col["torque_cmd_l"]])
    ticks = np.flatnonzero(stepped)
    if len(ticks) != len(rec.states):  # one controller step per tick with a torque command
        raise RuntimeError(f"loop recorded {len(rec.states)} controller steps for {len(ticks)} commanded ticks")
    states = np.array(rec.states) if rec.states else np.zeros((0, 4))
    refs = np.array(rec.refs) if rec.refs else np.zeros((0, n_ref, 4))
    return LoopInputs(ticks=ticks, states=states, refs=refs,
                      pred_ids=table[ticks, col["pred_id"]].astype(int),
                      ages=table[ticks, col["pred_age"]].astype(int), summary=summary)
