"""Human-exoskeleton co-simulation through the run-time loop (the paper has none).

The plant, the simulated human and the sensors are a device of the runtime
(:class:`exotraj.runtime.devices.cosim.CosimDevice`, also ``exotraj run --device cosim:PATH``):
here every run is :class:`exotraj.runtime.loop.RuntimeLoop` itself on the virtual clock (the same
observation buffer, prediction scheduler, safety layer and controller as on hardware), closing
the loop through the simulated wearer. Inference takes ``i`` ticks (latency_steps), as the
schedule assumes.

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
beyond the expected 2; share of torque power above 8 Hz; human effort (RMS and mean |u_human|)
and its saving vs the zero-torque run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from exotraj.control.config import MPCConfig, PDConfig
from exotraj.control.metrics import cycle_metrics, segment_gait_cycles, smoothness_rms
from exotraj.data.channels import HIP_ANGLE, HIP_VELOCITY, imu_channels
from exotraj.errors import ConfigError
from exotraj.runtime.devices.cosim import (PLANTS, CosimConfig, CosimDevice, HumanConfig, PlantConfig,  # noqa: F401
                                           inverse_dynamics, verlet_tick)
from exotraj.timing import Timing

CONTROLLERS = ("zero", "pd", "mpc")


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
             predictor_name: str | None = None, trial=None, offsets=(0.0, 0.0), preprocess=None) -> CosimResult:
    """Co-simulate one recording through the run-time loop.

    ``recording`` (T, 4): calibrated [angle_l, angle_r, vel_l, vel_r]; ``trial``: its raw trial
    (the device reports its channels; None: a bare array, see :func:`trial_from_recording`, with
    Gaussian velocity noise and no calibration). ``predictor``: "oracle", "cv" or a predictor
    object (a trained model)."""
    from exotraj.data.channels import FEATURE_PRESETS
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
    feats = FEATURE_PRESETS["kang-1imu"]
    if isinstance(predictor, str):
        pname = predictor
        if predictor == "oracle":
            pred = OraclePredictor(dev, timing, feats, cfg.oracle_angle_noise, cfg.oracle_velocity_noise,
                                   cfg.seed, preprocess)
        elif predictor == "cv":
            pred = CVPredictor(timing, feats, preprocess)
        else:
            raise ConfigError(f"unknown predictor {predictor!r}; known: oracle, cv (or a predictor object)")
    else:
        pname, pred = predictor_name or "model", predictor
        if bare and getattr(pred, "preprocess", None) is None:
            pred.preprocess = preprocess
    ctrl = make_exo_controller(controller, timing, mpc, pd)
    rcfg = RuntimeConfig(timing=timing, realtime=False, inference_latency_s=timing.latency_steps * timing.dt,
                         controller=controller)
    lp = RuntimeLoop(pred, ctrl, dev, rcfg, controller_name=controller)
    summary = lp.run()
    n = dev.n
    table, col = lp.recorder.table(), lp.recorder.col
    # the recording object itself when the run covered it (callers group a trial's runs by it)
    res = CosimResult(controller=controller, plant=dev.plant.name, predictor=pname,
                      recording=rec if n == len(rec) else rec[:n],
                      state=dev.state[:n], u_exo=dev.u_exo[:n], u_human=dev.u_human[:n], dt=timing.dt,
                      summary=summary, pred_age=table[:n, col["pred_age"]],
                      ref_now=table[:n, col["ref_angle_l"]:col["ref_angle_l"] + 4])
    res.metrics = run_metrics(res, cfg.hf_cutoff_hz)
    # a safety fault (say the simulated hip leaving the sensor range) faded the torque out: the run
    # still completes, and the table reports the share of runs that faulted
    res.metrics["safety_fault"] = 1.0 if summary.get("fault") else 0.0
    res.metrics["fault_tick"] = float(summary["safety_events"][0]["tick"]) if summary.get("fault") else math.nan
    return res


def simulate_reference_zero(recording: np.ndarray, timing: Timing, cfg: CosimConfig = CosimConfig(),
                            mpc: MPCConfig | None = None) -> np.ndarray:
    """The stand-alone co-simulation without exoskeleton torque (the human alone), as it ran before
    the plant became a device: the reference the device is tested against. Returns the state (T, 4)."""
    rec = np.asarray(recording, float)
    dt, T = timing.dt, len(rec)
    plant = PlantConfig.preset(cfg.plant, mpc)
    hum = cfg.human
    kp, kd = hum.gains(plant)
    b_int = hum.intrinsic(plant)
    delay = int(round(hum.delay_s / dt))
    alpha = 1.0 - math.exp(-2 * math.pi * hum.cutoff_hz * dt)
    ff = inverse_dynamics(plant, rec, dt) if hum.feedforward else np.zeros((T, 2))
    state = np.empty((T, 4))
    y, v = rec[0, :2].copy(), rec[0, 2:].copy()
    fb = np.zeros(2)
    for k in range(T):
        state[k, :2], state[k, 2:] = y, v
        j = max(k - delay, 0)
        e = rec[j] - state[j]
        fb = fb + alpha * (kp * e[:2] + kd * e[2:] - fb)
        u_h = ff[k] + fb + b_int * (rec[k, 2:] - v)
        y, v = verlet_tick(plant, y, v, u_h, dt, cfg.substeps)
    return state


# ---------------------------------------------------------------------------- metrics


def s_rms(u: np.ndarray) -> float:
    """Torque smoothness S_rms (SPEC section 5), from :mod:`exotraj.control.metrics`."""
    return smoothness_rms(u) if len(u) >= 4 else math.nan


def zero_crossings(x: np.ndarray) -> int:
    s = np.sign(x)
    s = s[s != 0]
    return int(np.count_nonzero(s[1:] != s[:-1]))


def extra_crossings_per_cycle(u: np.ndarray, cycles: np.ndarray) -> float:
    """Mean over gait cycles ``(start, end)`` of max(0, sign changes of u in the cycle - 2)."""
    if len(cycles) == 0:
        return math.nan
    return float(np.mean([max(0, zero_crossings(u[a:b]) - 2) for a, b in cycles]))


def hf_power_ratio(u: np.ndarray, fs: float, cutoff_hz: float = 8.0) -> float:
    """Share of the (mean-removed) signal's power above ``cutoff_hz``."""
    x = np.asarray(u, float) - np.mean(u)
    p = np.abs(np.fft.rfft(x)) ** 2
    f = np.fft.rfftfreq(len(x), 1.0 / fs)
    tot = p[1:].sum()
    return float(p[f > cutoff_hz].sum() / tot) if tot > 0 else 0.0


def run_metrics(res: CosimResult, hf_cutoff_hz: float = 8.0) -> dict:
    fs = 1.0 / res.dt
    err = res.state[:, :2] - res.recording[:, :2]
    out = {
        "angle_rmse_rad": float(np.sqrt(np.mean(err ** 2))),
        "velocity_rmse_rad_s": float(np.sqrt(np.mean((res.state[:, 2:] - res.recording[:, 2:]) ** 2))),
        "exo_torque_rms_Nm": float(np.sqrt(np.mean(res.u_exo ** 2))),
        "exo_s_rms": s_rms(res.u_exo),
        "exo_power_W": float(np.mean(np.sum(res.u_exo * res.state[:, 2:], axis=1))),
        "human_rms_Nm": float(np.sqrt(np.mean(res.u_human ** 2))),
        "human_abs_mean_Nm": float(np.mean(np.abs(res.u_human))),
    }
    extra, hf, tsh, com = [], [], [], []
    n_cycles = 0
    for j in range(2):
        cycles = segment_gait_cycles(res.recording[:, j], res.dt)
        n_cycles += len(cycles)
        if np.any(res.u_exo[:, j] != 0):
            extra.append(extra_crossings_per_cycle(res.u_exo[:, j], cycles))
            hf.append(hf_power_ratio(res.u_exo[:, j], fs, hf_cutoff_hz))
            if len(cycles):
                cm = cycle_metrics(res.state[:, j], res.u_exo[:, j], cycles)
                tsh.extend(cm.t_shift.tolist())
                com.extend(cm.comfort.tolist())
    out["gait_cycles"] = n_cycles
    finite = [x for x in extra if math.isfinite(x)]
    out["extra_zero_crossings_per_cycle"] = float(np.mean(finite)) if finite else (math.nan if extra else 0.0)
    out["exo_hf_power_ratio"] = float(np.mean(hf)) if hf else 0.0
    out["t_shift"] = float(np.mean(tsh)) if tsh else math.nan
    out["comfort"] = float(np.mean(com)) if com else math.nan
    return out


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
    ("exo_hf_power_ratio", "torque power > 8 Hz", 3),
    ("exo_power_W", "exo power (W)", 2),
    ("human_rms_Nm", "human RMS (N m)", 2),
    ("human_rms_saving_pct", "human RMS saving (%)", 1),
    ("human_abs_mean_saving_pct", "human mean abs saving (%)", 1),
    ("safety_fault", "runs with a safety fault", 2),
)


def summary_markdown(summary: list[dict]) -> str:
    head = "| plant | predictor | controller | n | " + " | ".join(c[1] for c in TABLE_COLUMNS) + " |"
    lines = [head, "|" + "---|" * (4 + len(TABLE_COLUMNS))]
    for s in summary:
        cells = []
        for key, _, nd in TABLE_COLUMNS:
            v = s.get(key, math.nan)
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
                   controllers: tuple[str, ...] = ("zero", "pd", "mpc"), plants: tuple[str, ...] = PLANTS,
                   predictors: tuple[str, ...] = ("oracle",), model=None, model_preprocess=None,
                   max_s: float | None = None, progress: bool = True) -> tuple[list[dict], list[CosimResult]]:
    """Co-simulate every (trial, plant, predictor, controller) through the loop; 'zero' runs once per
    (trial, plant) and serves every predictor as the effort reference. Returns per-run rows and
    the results. ``model``: a loaded predictor (for predictor "model")."""
    from exotraj.data.preprocess import PreprocessConfig, prepare_trial

    pre = model_preprocess or PreprocessConfig()
    jobs = []
    for tr in trials:
        prep = prepare_trial(tr, pre)
        n = len(prep.targets) if max_s is None else min(len(prep.targets), int(round(max_s / timing.dt)))
        rec = prep.targets[:n]
        off = (prep.offsets.get(HIP_ANGLE["l"], 0.0), prep.offsets.get(HIP_ANGLE["r"], 0.0))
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
    zero_of: dict[tuple[str, str], CosimResult] = {}
    for tr, rec, off, plant, pred, c in it:
        pcfg = replace(cfg, plant=plant)
        if pred == "model":
            if model is None:
                raise ConfigError("predictor 'model' needs --predictor RUN_DIR")
            p = model
        else:
            p = pred
        r = simulate(rec, c, timing, pcfg, predictor=p, predictor_name=pred, trial=tr, offsets=off)
        if c == "zero":
            zero_of[(tr.key, plant)] = r
        z = zero_of.get((tr.key, plant))
        if z is not None:
            for k in ("human_rms_Nm", "human_abs_mean_Nm"):
                r.metrics[k.replace("_Nm", "_saving_pct")] = 100.0 * (1.0 - r.metrics[k] / z.metrics[k])
        results.append(r)
        sv = r.summary.get("solver") or {}
        rows.append({"trial": tr.key, "plant": plant, "predictor": "-" if c == "zero" else pred,
                     "controller": c, "seconds": len(r.recording) * timing.dt, "metrics": r.metrics,
                     "loop": {"late_predictions": r.summary.get("late_predictions"),
                              "solver_paths": {k: v["share"] for k, v in (sv.get("paths") or {}).items()},
                              "max_abs_torque_nm": r.summary.get("max_abs_torque_nm"),
                              "online_ade": r.summary.get("online_ade"), "fault": r.summary.get("fault")}})
    return rows, results
