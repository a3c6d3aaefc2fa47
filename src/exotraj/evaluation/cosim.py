"""Human-exoskeleton co-simulation through the run-time loop (the paper has none).

The plant, the simulated human and the sensors are a device of the runtime
(:class:`exotraj.runtime.devices.cosim.CosimDevice`, also ``exotraj run --device cosim:PATH``):
here every run is :class:`exotraj.runtime.loop.RuntimeLoop` itself on the virtual clock (the same
observation buffer, prediction scheduler, safety layer and controller as on hardware), closing
the loop through the simulated wearer. Inference takes ``i`` ticks (latency_steps), as the
schedule assumes, unless the caller sets the latency (:func:`loop_latency_s`: the one rule for
``exotraj cosim`` and ``exotraj run --device cosim:PATH``, which both run :func:`simulate`; a folder
plays every trial in turn, :func:`simulate_path`). The recording is prepared with the model's own
pre-processing recipe (:func:`exotraj.runtime.devices.cosim.prepared_recording`).

Predictors (the loop's ``predict(obs)``):

- ``oracle``: the recorded future plus Gaussian noise (``oracle_angle_noise``,
  ``oracle_velocity_noise`` per step, fresh per prediction), independent of the simulated state;
- ``cv``: constant-velocity extrapolation of the last observed (simulated, noisy) hip state;
- ``model``: a trained predictor (:func:`exotraj.runtime.inference.make_inference_backend`) on
  the device's frames: simulated hip channels, the recording's IMU.

Controllers: ``zero`` (no assistance: the human-effort reference), ``pd`` and ``mpc`` from
:func:`exotraj.runtime.controllers.get_controller` (the loop's bounded-work MPC).

Metrics per run (:func:`run_metrics`): angle tracking RMSE vs the recording; exoskeleton torque
smoothness ``S_rms`` (third difference, SPEC section 5); torque zero crossings per gait cycle
beyond the expected 2; share of torque power above 8 Hz; the paper's ``T_shift`` and ``C_mpc`` on
the co-simulated torque; human effort (RMS and mean |u_human|) and its saving vs the zero-torque
run (the same device with the ``zero`` controller). The mechanism at prediction swaps (the ticks
where the loop's scheduler swaps in a new prediction): the reference jump (median |step of the
reference row 0| at swaps over the median at the other ticks, :func:`swap_jump_ratio`) and the
torque's third difference after swaps against elsewhere (:func:`swap_jerk_ratio`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from exotraj.control.config import MPCConfig, PDConfig
from exotraj.data.channels import HIP_ANGLE, HIP_VELOCITY, imu_channels
from exotraj.errors import ConfigError
from exotraj.runtime.devices.cosim import (PLANTS, CosimConfig, CosimDevice, HumanConfig, PlantConfig,  # noqa: F401
                                           inverse_dynamics, prepared_recording, verlet_tick)
from exotraj.evaluation.cosim_metrics import (extra_crossings_per_cycle, hf_power_ratio, run_metrics,  # noqa: F401
                                             s_rms, swap_jerk_ratio, swap_jump_ratio, swap_ticks, zero_crossings)
from exotraj.timing import Timing

CONTROLLERS = ("zero", "pd", "mpc")
#: the co-simulation's plants by default: ``rigid`` (no limb load) faults on most assisted runs,
#: see :data:`RIGID_NOTE`; it stays available by name
DEFAULT_PLANTS = ("interaction",)
RIGID_NOTE = ("the rigid plant is the exoskeleton link alone (no limb load): torque sized for the wearer's "
              "limb is torque the human must resist, and 83 % of the assisted runs on it ended in a safety "
              "fault (docs/results/cosim.md), so it is not run by default (--plants rigid,interaction)")
#: what the oracle and cv predictors read: the hip state only (no IMU needed)
HIP_STATE = (HIP_ANGLE["l"], HIP_ANGLE["r"], HIP_VELOCITY["l"], HIP_VELOCITY["r"])


def loop_latency_s(timing: Timing, latency_s: float | None = None) -> float:
    """The inference latency of a co-simulated run on the virtual clock: ``latency_s`` when the
    user sets it, else the schedule's own ``i = latency_steps`` ticks. The one rule for
    ``exotraj cosim`` and ``exotraj run --device cosim:`` (both go through :func:`simulate`)."""
    if latency_s is None:
        return timing.latency_steps * timing.dt
    if not (latency_s >= 0 and math.isfinite(latency_s)):
        raise ConfigError(f"inference latency must be >= 0 s, got {latency_s!r}")
    return float(latency_s)


# ---------------------------------------------------------------------------- predictors


def _default_preprocess():
    from exotraj.data.preprocess import PreprocessConfig

    return PreprocessConfig()


class OraclePredictor:
    """The recorded future of the device's current tick plus fresh Gaussian noise per prediction.

    The loop calls ``predict`` in the tick that requests it (virtual clock), so the base tick is
    the device's last read."""

    needs_warmup = False

    def __init__(self, device: CosimDevice, timing: Timing, feature_names, angle_noise: float,
                 velocity_noise: float, seed: int = 0, preprocess=None) -> None:
        self.device, self.timing = device, timing
        self.feature_names = tuple(feature_names)
        self.sd = np.array([angle_noise, angle_noise, velocity_noise, velocity_noise])
        self.rng = np.random.default_rng([seed, 1])
        self.preprocess = preprocess or _default_preprocess()

    def predict(self, obs, nfe=None, noise="zero") -> np.ndarray:
        rec, Tp = self.device.rec, self.timing.pred_steps
        base = self.device.last_read_index
        idx = np.minimum(np.arange(base + 1, base + 1 + Tp), len(rec) - 1)
        return (rec[idx] + self.rng.standard_normal((Tp, 4)) * self.sd)[None]


class CVPredictor:
    """Constant-velocity extrapolation of the window's last hip angles and velocities."""

    needs_warmup = False

    def __init__(self, timing: Timing, feature_names, preprocess=None) -> None:
        self.timing = timing
        self.feature_names = f = tuple(feature_names)
        try:
            self._ia = [f.index(HIP_ANGLE["l"]), f.index(HIP_ANGLE["r"])]
            self._iv = [f.index(HIP_VELOCITY["l"]), f.index(HIP_VELOCITY["r"])]
        except ValueError:
            raise ConfigError("the cv predictor needs hip angles and velocities among the features") from None
        self._k = np.arange(1, timing.pred_steps + 1)[:, None] * timing.dt
        self.preprocess = preprocess or _default_preprocess()

    def predict(self, obs, nfe=None, noise="zero") -> np.ndarray:
        last = np.asarray(obs, dtype=float)[:, -1]
        a, v = last[:, self._ia], last[:, self._iv]
        out = np.empty((len(last), self.timing.pred_steps, 4))
        out[:, :, :2] = a[:, None] + self._k[None] * v[:, None]
        out[:, :, 2:] = v[:, None]
        return out


class ZeroController:
    """No assistance (the human-effort reference)."""

    name = "zero"
    ref_steps = 1
    last_path = "none"

    def reset(self) -> None:
        pass

    def step(self, state, reference):
        return np.zeros(2)


def make_exo_controller(name: str, timing: Timing, mpc: MPCConfig | None = None, pd: PDConfig | None = None):
    """``zero`` or the loop's controller (``mpc`` with its bounded-work settings, ``pd``, ...)."""
    if name == "zero":
        return ZeroController()
    from exotraj.control.controller import CONTROLLERS as REGISTRY
    from exotraj.runtime.controllers import get_controller

    if name not in REGISTRY:
        raise ConfigError(f"unknown controller {name!r}; known: zero, {', '.join(sorted(REGISTRY))}")
    return get_controller(name, timing, pd if name == "pd" else mpc)[0]


# ---------------------------------------------------------------------------- simulation


@dataclass
class CosimResult:
    controller: str
    plant: str
    predictor: str
    recording: np.ndarray  # (T, 4)
    state: np.ndarray  # (T, 4) simulated [angle_l, angle_r, vel_l, vel_r]
    u_exo: np.ndarray  # (T, 2)
    u_human: np.ndarray  # (T, 2)
    dt: float
    metrics: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)  # the loop's run summary
    pred_age: np.ndarray | None = None  # (T,) age of the reference each tick (NaN: none)
    ref_now: np.ndarray | None = None  # (T, 4) the reference's row 0 (now) each tick
    pred_id: np.ndarray | None = None  # (T,) id of the prediction in use each tick (NaN: none)
    trial: str = ""  # the trial's key (subject/name)


def trial_from_recording(recording: np.ndarray, timing: Timing, name: str = "recording"):
    """A raw trial whose hip channels are the (already calibrated) recording, IMU zero: for
    co-simulating a bare (T, 4) array; its predictors then skip calibration."""
    from exotraj.data.trial import Trial

    rec = np.asarray(recording, dtype=float)
    ch = {HIP_ANGLE["l"]: rec[:, 0], HIP_ANGLE["r"]: rec[:, 1], HIP_VELOCITY["l"]: rec[:, 2],
          HIP_VELOCITY["r"]: rec[:, 3]}
    for c in imu_channels("pelvis"):
        ch[c] = np.zeros(len(rec))
    return Trial(subject="sim", name=name, sample_rate_hz=timing.rate_hz, channels=ch,
                 activity=np.zeros(len(rec), dtype=np.int8), source=name)


def simulate(recording, controller: str, timing: Timing, cfg: CosimConfig = CosimConfig(),
             predictor="oracle", mpc: MPCConfig | None = None, pd: PDConfig | None = None,
             predictor_name: str | None = None, trial=None, offsets=(0.0, 0.0), preprocess=None, *,
             latency_s: float | None = None, runtime=None, on_loop=None) -> CosimResult:
    """Co-simulate one recording through the run-time loop.

    ``recording`` (T, 4): calibrated [angle_l, angle_r, vel_l, vel_r]; ``trial``: its raw trial
    (the device reports its channels; None: a bare array, see :func:`trial_from_recording`, with
    Gaussian velocity noise and no calibration). ``predictor``: "oracle", "cv" or a predictor
    object (a trained model). ``preprocess``: the recipe the recording was prepared with (the
    oracle and cv predictors' loop calibrates with it). ``latency_s``: see :func:`loop_latency_s`.
    ``runtime``: a :class:`~exotraj.runtime.config.RuntimeConfig` whose other settings (safety,
    log, clock, NFE) the run takes (default: the defaults on the virtual clock); ``on_loop``:
    called with the loop before it runs (a stop handler, a live view)."""
    from exotraj.data.preprocess import PreprocessConfig
    from exotraj.runtime.config import RuntimeConfig
    from exotraj.runtime.loop import RuntimeLoop

    rec = np.asarray(recording, float)
    if rec.ndim != 2 or rec.shape[1] != 4 or len(rec) < 10:
        raise ConfigError(f"recording must have shape (T >= 10, 4), got {rec.shape}")
    bare = trial is None
    if bare:
        trial = trial_from_recording(rec, timing)
        if cfg.velocity_noise_model == "recorded":
            cfg = replace(cfg, velocity_noise_model="gaussian")  # a bare array has no device error
        preprocess = PreprocessConfig(calibrate=False)
    dev = CosimDevice(trial, rec, offsets, cfg, mpc, dt=timing.dt)
    if isinstance(predictor, str):
        pname = predictor
        if predictor == "oracle":
            pred = OraclePredictor(dev, timing, HIP_STATE, cfg.oracle_angle_noise, cfg.oracle_velocity_noise,
                                   cfg.seed, preprocess)
        elif predictor == "cv":
            pred = CVPredictor(timing, HIP_STATE, preprocess)
        else:
            raise ConfigError(f"unknown predictor {predictor!r}; known: oracle, cv (or a predictor object)")
    else:
        pname, pred = predictor_name or "model", predictor
        if bare and getattr(pred, "preprocess", None) is None:
            pred.preprocess = preprocess
    ctrl = make_exo_controller(controller, timing, mpc, pd)
    rcfg = replace(runtime or RuntimeConfig(realtime=False), timing=timing,
                   inference_latency_s=loop_latency_s(timing, latency_s), controller=controller)
    lp = RuntimeLoop(pred, ctrl, dev, rcfg, controller_name=controller)
    if on_loop is not None:
        on_loop(lp)
    summary = lp.run()
    summary["inference_latency_s"] = rcfg.inference_latency_s
    n = dev.n
    table, col = lp.recorder.table(), lp.recorder.table_col
    # the recording object itself when the run covered it (callers group a trial's runs by it)
    res = CosimResult(controller=controller, plant=dev.plant.name, predictor=pname,
                      recording=rec if n == len(rec) else rec[:n],
                      state=dev.state[:n], u_exo=dev.u_exo[:n], u_human=dev.u_human[:n], dt=timing.dt,
                      summary=summary, pred_age=table[:n, col["pred_age"]],
                      ref_now=table[:n, col["ref_angle_l"]:col["ref_angle_l"] + 4],
                      pred_id=table[:n, col["pred_id"]], trial="" if bare else trial.key)
    res.metrics = run_metrics(res, cfg.hf_cutoff_hz)
    # a safety fault (say the simulated hip leaving the sensor range) faded the torque out: the run
    # still completes, and the table reports the share of runs that faulted
    # any fault counts, also one the fault policy cleared and re-armed
    events = summary.get("safety_events") or []
    res.metrics["safety_fault"] = 1.0 if (events or summary.get("fault")) else 0.0
    res.metrics["fault_tick"] = float(events[0]["tick"]) if events else math.nan
    return res


def simulate_trial(trial, controller: str, timing: Timing, cfg: CosimConfig = CosimConfig(), predictor="oracle",
                   preprocess=None, max_s: float | None = None, **kw) -> CosimResult:
    """One raw trial: prepared with ``preprocess`` (for a model, its own recipe:
    :func:`exotraj.runtime.inference.preprocess_of`; None: the model's when ``predictor`` is one,
    else the default), cut to ``max_s`` seconds, then :func:`simulate` (``kw``: its options)."""
    if preprocess is None and not isinstance(predictor, str):
        from exotraj.runtime.inference import preprocess_of

        preprocess = preprocess_of(predictor)
    rec, off = prepared_recording(trial, preprocess, max_s)
    return simulate(rec, controller, timing, cfg, predictor=predictor, trial=trial, offsets=off,
                    preprocess=preprocess, **kw)


def _log_path_of(path, i: int, n: int):
    if path is None or n == 1:
        return path
    from pathlib import Path

    p = Path(path)
    suffix = "".join(p.suffixes[-1:])
    return str(p.with_name(f"{p.name[: len(p.name) - len(suffix)]}_{i:03d}{suffix}"))


def simulate_path(path: str, predictor, controller: str = "mpc", timing: Timing | None = None,
                  cfg: CosimConfig = CosimConfig(), *, dataset: str | None = None, max_s: float | None = None,
                  predictor_name: str = "model", runtime=None, progress=None, **kw) -> list[CosimResult]:
    """``exotraj run --device cosim:PATH``: every trial ``replay:PATH`` names, in turn, each its own
    device and loop (:func:`simulate_trial`, the recording prepared with the model's own recipe),
    ``max_s`` seconds of each. ``runtime.log_path`` gets the trial's index when there are several
    (``run.parquet`` -> ``run_000.parquet``, ...). A stop request ends the sequence."""
    from exotraj.runtime.devices.replay import load_trials
    from exotraj.runtime.inference import preprocess_of

    timing = timing or predictor.timing
    pre = preprocess_of(predictor)
    trials = load_trials(path, dataset)
    if not trials:
        raise ConfigError(f"cosim:{path}: no trials")
    out = []
    for i, tr in enumerate(trials):
        rt = runtime
        if rt is not None and rt.log_path is not None:
            rt = replace(rt, log_path=_log_path_of(rt.log_path, i, len(trials)))
        if progress is not None:
            progress(i, len(trials), tr)
        r = simulate_trial(tr, controller, timing, cfg, predictor, pre, max_s, predictor_name=predictor_name,
                           runtime=rt, **kw)
        r.summary["log_path"] = rt.log_path if rt is not None else None
        out.append(r)
        if r.summary.get("stop_reason") == "stop_requested":
            break
    return out


def path_summary(results: list[CosimResult]) -> dict:
    """The JSON of ``exotraj run --device cosim:PATH``: per trial the loop's summary and the run's
    metrics, and an aggregate over the trials (sums of ticks and predictions, mean metrics)."""
    per = [{"trial": r.trial, "plant": r.plant, "controller": r.controller, "seconds": round(len(r.recording) * r.dt, 3),
            "metrics": r.metrics, "loop": r.summary} for r in results]
    ms = [r.metrics for r in results]
    mean = {}
    for k in (ms[0] if ms else {}):
        v = np.array([m.get(k, math.nan) for m in ms], float)
        mean[k] = float(np.nanmean(v)) if np.any(np.isfinite(v)) else math.nan
    ade = [r.summary["online_ade"]["combined"] for r in results
           if (r.summary.get("online_ade") or {}).get("combined") is not None]
    agg = {"trials": len(results), "ticks": int(sum(r.summary.get("ticks", 0) for r in results)),
           "seconds": round(sum(len(r.recording) * r.dt for r in results), 3),
           "faulted_trials": [r.trial for r in results if r.summary.get("fault")],
           "predictions": int(sum(r.summary.get("predictions", 0) for r in results)),
           "late_predictions": int(sum(r.summary.get("late_predictions", 0) for r in results)),
           "max_abs_torque_nm": max((r.summary.get("max_abs_torque_nm", 0.0) for r in results), default=0.0),
           "online_ade_combined_mean": float(np.mean(ade)) if ade else None,
           "inference_latency_s": results[0].summary.get("inference_latency_s") if results else None,
           "metrics_mean": mean}
    return {"trials": per, "aggregate": agg}


# ---------------------------------------------------------------------------- experiment


def summarize(rows: list[dict], keys: tuple[str, ...] = ("plant", "predictor", "controller")) -> list[dict]:
    """Mean and sd over recordings of every metric, per (plant, predictor, controller)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r["metrics"])
    out = []
    for key, ms in groups.items():
        d = dict(zip(keys, key))
        d["n"] = len(ms)
        for m in ms[0]:
            vals = np.array([x.get(m, math.nan) for x in ms], float)
            d[m] = float(np.nanmean(vals)) if np.any(np.isfinite(vals)) else math.nan
            d[m + "_sd"] = float(np.nanstd(vals, ddof=1)) if np.sum(np.isfinite(vals)) > 1 else math.nan
        out.append(d)
    return out


TABLE_COLUMNS = (
    ("angle_rmse_rad", "angle RMSE (rad)", 3),
    ("exo_torque_rms_Nm", "exo torque RMS (N m)", 2),
    ("exo_s_rms", "exo S_rms (N m)", 3),
    ("extra_zero_crossings_per_cycle", "extra zero crossings / cycle", 2),
    ("T_shift", "T_shift", 3),
    ("C_mpc", "C_mpc", 3),
    ("exo_hf_power_ratio", "torque power > 8 Hz", 3),
    ("ref_jump_ratio_velocity", "ref velocity jump at swaps / within a prediction", 2),
    ("torque_d3_swap_ratio", "torque Δ³ after swaps / elsewhere", 2),
    ("exo_power_W", "exo power (W)", 2),
    ("human_rms_Nm", "human RMS (N m)", 2),
    ("human_rms_saving_pct", "human RMS saving (%)", 1),
    ("human_abs_mean_saving_pct", "human mean abs saving (%)", 1),
    ("safety_fault", "runs with a safety fault", 2),
)


#: the names earlier results used for a column
_OLD_KEYS = {"T_shift": "t_shift", "C_mpc": "comfort"}


def summary_markdown(summary: list[dict]) -> str:
    """The summary rows as one Markdown table (:data:`TABLE_COLUMNS`)."""
    head = "| plant | predictor | controller | n | " + " | ".join(c[1] for c in TABLE_COLUMNS) + " |"
    lines = [head, "|" + "---|" * (4 + len(TABLE_COLUMNS))]
    for s in summary:
        cells = []
        for key, _, nd in TABLE_COLUMNS:
            v = s.get(key, s.get(_OLD_KEYS.get(key, ""), math.nan))
            cells.append("-" if v is None or not math.isfinite(v) else f"{v:.{nd}f}")
        lines.append(f"| {s['plant']} | {s['predictor']} | {s['controller']} | {s['n']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def with_plant(cfg: CosimConfig, plant: str) -> CosimConfig:
    return replace(cfg, plant=plant)


def select_trials(trials: list, per_subject: int, pattern: str = "ZI") -> list:
    """Up to ``per_subject`` trials per subject whose name contains ``pattern`` (zero-torque
    recordings: the wearer's unassisted motion), alternating CCW / CW when both exist."""
    out = []
    for subj in sorted({t.subject for t in trials}):
        mine = sorted([t for t in trials if t.subject == subj and pattern in t.name], key=lambda t: t.name)
        if not mine:
            mine = sorted([t for t in trials if t.subject == subj], key=lambda t: t.name)
        groups: dict[str, list] = {}
        for t in mine:
            groups.setdefault(t.name.split("_")[0], []).append(t)
        order = [g[i] for i in range(max(map(len, groups.values()))) for g in groups.values() if i < len(g)]
        out.extend(order[:per_subject])
    return out


def run_experiment(trials: list, timing: Timing, cfg: CosimConfig = CosimConfig(),
                   controllers: tuple[str, ...] = ("zero", "pd", "mpc"), plants: tuple[str, ...] = DEFAULT_PLANTS,
                   predictors: tuple[str, ...] = ("oracle",), model=None, model_preprocess=None,
                   max_s: float | None = None, progress: bool = True,
                   latency_s: float | None = None, runtime=None,
                   mpc: MPCConfig | None = None) -> tuple[list[dict], list[CosimResult]]:
    """Co-simulate every (trial, plant, predictor, controller) through the loop; 'zero' runs once per
    (trial, plant), first whatever the order of ``controllers``, and serves every predictor as the
    effort reference (the savings are computed once every run is done). Returns per-run rows and
    the results. ``model``: a loaded predictor (for predictor "model"); the trials are prepared
    with its recipe (``model_preprocess``, default :func:`~exotraj.runtime.inference.preprocess_of`),
    and so are the other predictors' loops. ``latency_s``: :func:`loop_latency_s`."""
    if model_preprocess is None and model is not None:
        from exotraj.runtime.inference import preprocess_of

        model_preprocess = preprocess_of(model)
    pre = model_preprocess
    if "model" in predictors and model is None:
        raise ConfigError("predictor 'model' needs --predictor RUN_DIR")
    controllers = tuple(sorted(dict.fromkeys(controllers), key=lambda c: c != "zero"))  # zero first
    jobs = []
    for tr in trials:
        rec, off = prepared_recording(tr, pre, max_s)
        for plant in plants:
            for pred in predictors:
                for c in controllers:
                    if c == "zero" and pred != predictors[0]:
                        continue
                    jobs.append((tr, rec, off, plant, pred, c))
    try:
        from tqdm import tqdm

        it = tqdm(jobs, desc="cosim", unit="run", disable=not progress)
    except ModuleNotFoundError:  # pragma: no cover
        it = jobs
    results: list[CosimResult] = []
    rows: list[dict] = []
    for tr, rec, off, plant, pred, c in it:
        pcfg = replace(cfg, plant=plant)
        p = model if pred == "model" else pred
        r = simulate(rec, c, timing, pcfg, predictor=p, predictor_name=pred, trial=tr, offsets=off,
                     preprocess=pre, latency_s=latency_s, runtime=runtime, mpc=mpc)
        results.append(r)
        sv = r.summary.get("solver") or {}
        rows.append({"trial": tr.key, "plant": plant, "predictor": "-" if c == "zero" else pred,
                     "controller": c, "seconds": len(r.recording) * timing.dt, "metrics": r.metrics,
                     "loop": {"late_predictions": r.summary.get("late_predictions"),
                              "solver_paths": {k: v["share"] for k, v in (sv.get("paths") or {}).items()},
                              "max_abs_torque_nm": r.summary.get("max_abs_torque_nm"),
                              "online_ade": r.summary.get("online_ade"), "fault": r.summary.get("fault"),
                              "inference_latency_s": r.summary.get("inference_latency_s")}})
    add_savings(rows)
    return rows, results


def add_savings(rows: list[dict]) -> None:
    """``human_rms_saving_pct`` and ``human_abs_mean_saving_pct`` of every run against the zero run
    of its (trial, plant), in place, once all runs are done (so the order of the runs does not
    matter); runs without a zero run get none."""
    zero = {(r["trial"], r["plant"]): r["metrics"] for r in rows if r["controller"] == "zero"}
    for r in rows:
        z = zero.get((r["trial"], r["plant"]))
        if z is None:
            continue
        for k in ("human_rms_Nm", "human_abs_mean_Nm"):
            r["metrics"][k.replace("_Nm", "_saving_pct")] = (100.0 * (1.0 - r["metrics"][k] / z[k]) if z[k] > 0
                                                             else math.nan)
