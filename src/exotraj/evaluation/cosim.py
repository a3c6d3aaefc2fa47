"""Human-exoskeleton co-simulation (issue 7 item 3; the paper has none).

Each hip is the paper's rigid-body model (Eq. 11, parameters from
:class:`exotraj.control.config.MPCConfig`) driven by the exoskeleton torque AND a simulated
human torque::

    M y'' + C y' + G sin(y) + T_load(y, y') = u_exo + u_human

Plants (:class:`PlantConfig`):

- ``rigid``: ``T_load = 0``: exactly the paper's rigid body (the exoskeleton link; M = 0.0156,
  G = 0.879). The wearer's own limb load is absent, so the human needs < 1 N m to move it and
  any assistance beyond that is torque the human must resist.
- ``interaction``: ``T_load = T0 + K0 y + K1 y'`` on the ACTUAL state: the paper's Eq. 13
  interaction torque (which its MPC uses on the reference) read as the wearer's limb load, a
  viscous 4 N m s/rad. The torque the MPC is designed to supply is then work the human would
  otherwise do.

Human (:class:`HumanConfig`): it wants the recorded trajectory ``y_rec``. Its torque is an
inverse-dynamics feedforward of the recording (its learned motor program, through the same
plant) plus a feedback on its own proprioception (true state, no sensor noise) delayed by
``delay_s`` and low-passed (first order, ``cutoff_hz``), plus the muscles' intrinsic damping
(no neural delay) ``B_i``::

    u_human = ID(y_rec) + LPF( Kp (y_rec - y) + Kd (y_rec' - y') )(t - delay) + B_i (y_rec' - y')

With ``kp``/``kd`` left ``None`` they are set from the plant: ``Kp = M w_c^2 + B w_c + K``
(an upper bound of the plant's impedance at the feedback crossover ``w_c = 2 pi crossover_hz``)
and ``Kd = kd_ratio Kp / w_c``, and ``B_i`` brings the plant to critical damping (0 on ``interaction``, whose
load is already overdamped); this keeps the delayed loop stable on both plants and makes the
zero-exo case track the recording (tested).

Exoskeleton: sees the simulated sensors (state + Gaussian noise: ``angle_noise`` rad,
``velocity_noise`` rad/s). A predictor produces a trajectory every ``L - N`` ticks from the
latest observation; it is ready ``i`` ticks later (paper Fig. 3) and the controller gets the
reference rows from "now" on. The controller is ``exotraj.control.controller.make_controller``
("mpc", "pd") or ``zero``. Predictors here:

- ``oracle``: the recorded future plus Gaussian noise (``oracle_angle_noise``,
  ``oracle_velocity_noise`` per step, fresh per prediction), independent of the simulated state;
- ``cv``: constant-velocity extrapolation of the (noisy) simulated sensors: perception coupled to
  the simulated state;
- a trained model (:func:`model_predictor`): the hip angle / velocity features come from the
  simulated sensors, the others (IMU) from the recording.

Integration: ``substeps`` Stoermer-Verlet steps per control tick (torques held over the tick),
damping implicit; with ``C = 0`` and no load it is symplectic (pendulum energy conserved up to
O(h^2), tested).

Metrics per run (:func:`run_metrics`): angle tracking RMSE vs the recording; exoskeleton torque
smoothness ``S_rms`` (third difference, SPEC section 5); torque zero crossings per gait cycle
beyond the expected 2; share of torque power above 8 Hz; human effort (RMS and mean |u_human|)
and its saving vs the zero-torque run.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import Protocol

import numpy as np

from exotraj.control.config import MPCConfig, PDConfig
from exotraj.control.metrics import cycle_metrics, segment_gait_cycles, smoothness_rms
from exotraj.errors import ConfigError
from exotraj.timing import Timing

CONTROLLERS = ("zero", "pd", "mpc")
PLANTS = ("rigid", "interaction")


# ---------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class PlantConfig:
    """One hip: ``M y'' + C y' + G sin y + T_load = u_exo + u_human`` (per joint, both hips alike)."""

    inertia: float  # M, kg m^2
    damping: float  # C, N m s/rad
    gravity: float  # G, N m
    load_T0: float = 0.0  # T_load = load_T0 + load_K0 y + load_K1 y'
    load_K0: float = 0.0
    load_K1: float = 0.0
    name: str = "custom"

    def __post_init__(self) -> None:
        if not (self.inertia > 0):
            raise ConfigError(f"plant.inertia must be > 0, got {self.inertia!r}")
        for k in ("damping", "gravity", "load_T0", "load_K0", "load_K1"):
            if not math.isfinite(getattr(self, k)):
                raise ConfigError(f"plant.{k} must be finite, got {getattr(self, k)!r}")

    @classmethod
    def preset(cls, name: str, mpc: MPCConfig | None = None) -> "PlantConfig":
        m = mpc or MPCConfig()
        base = dict(inertia=m.inertia, damping=m.damping, gravity=m.gravity)
        if name == "rigid":
            return cls(**base, name=name)
        if name == "interaction":
            return cls(**base, load_T0=m.T0, load_K0=m.K0, load_K1=m.K1, name=name)
        raise ConfigError(f"unknown plant {name!r}; known: {', '.join(PLANTS)}")

    @property
    def viscous(self) -> float:
        return self.damping + self.load_K1

    @property
    def stiffness(self) -> float:
        return self.gravity + self.load_K0

    def impedance(self, w: float) -> float:
        """|M (jw)^2 + B jw + K| of the linearised plant."""
        return abs(complex(self.stiffness - self.inertia * w * w, self.viscous * w))

    def accel(self, y, v, u):
        return (u - self.damping * v - self.gravity * np.sin(y) - self.load_T0 - self.load_K0 * y
                - self.load_K1 * v) / self.inertia

    def energy(self, y, v):
        """Kinetic + gravity potential (conserved for C = 0, no load, no torque)."""
        return 0.5 * self.inertia * np.asarray(v) ** 2 + self.gravity * (1.0 - np.cos(y))


@dataclass(frozen=True)
class HumanConfig:
    delay_s: float = 0.04
    cutoff_hz: float = 4.0
    crossover_hz: float = 1.5
    kd_ratio: float = 0.5
    kp: float | None = None
    kd: float | None = None
    intrinsic_damping_ratio: float = 1.0
    intrinsic_damping: float | None = None
    feedforward: bool = True

    def __post_init__(self) -> None:
        if not (self.delay_s >= 0):
            raise ConfigError(f"human.delay_s must be >= 0, got {self.delay_s!r}")
        for k in ("cutoff_hz", "crossover_hz"):
            if not (getattr(self, k) > 0):
                raise ConfigError(f"human.{k} must be > 0 Hz, got {getattr(self, k)!r}")

    def gains(self, plant: PlantConfig) -> tuple[float, float]:
        """Delayed feedback gains (Kp, Kd): by default ``Kp = M w_c^2 + B w_c + K`` at the crossover
        ``w_c`` (an upper bound of the plant's impedance there), ``Kd = kd_ratio Kp / w_c``."""
        wc = 2 * math.pi * self.crossover_hz
        kp = self.kp if self.kp is not None else plant.inertia * wc * wc + plant.viscous * wc + plant.stiffness
        kd = self.kd if self.kd is not None else self.kd_ratio * kp / wc
        return float(kp), float(kd)

    def intrinsic(self, plant: PlantConfig) -> float:
        """Muscle intrinsic damping (no neural delay, N m s/rad) on the velocity error: by default
        what brings the plant with it to ``intrinsic_damping_ratio`` times critical damping."""
        if self.intrinsic_damping is not None:
            return float(self.intrinsic_damping)
        crit = 2.0 * math.sqrt(plant.inertia * max(plant.stiffness, 0.0))
        return max(0.0, self.intrinsic_damping_ratio * crit - plant.viscous)


@dataclass(frozen=True)
class CosimConfig:
    plant: str = "rigid"
    human: HumanConfig = field(default_factory=HumanConfig)
    angle_noise: float = 0.002  # rad, exo sensors
    velocity_noise: float = 0.3  # rad/s (device velocity noise ~0.4 rad/s RMS, datasets/README)
    oracle_angle_noise: float = 0.02  # rad per predicted step
    oracle_velocity_noise: float = 0.2  # rad/s per predicted step
    substeps: int = 10
    seed: int = 0
    hf_cutoff_hz: float = 8.0

    def __post_init__(self) -> None:
        if self.plant not in PLANTS:
            raise ConfigError(f"unknown plant {self.plant!r}; known: {', '.join(PLANTS)}")
        if not isinstance(self.substeps, int) or self.substeps < 1:
            raise ConfigError(f"cosim.substeps must be a positive integer, got {self.substeps!r}")
        for k in ("angle_noise", "velocity_noise", "oracle_angle_noise", "oracle_velocity_noise"):
            if not (getattr(self, k) >= 0):
                raise ConfigError(f"cosim.{k} must be >= 0, got {getattr(self, k)!r}")

    def to_dict(self) -> dict:
        return asdict(self)


# ---------------------------------------------------------------------------- integrator


def verlet_tick(plant: PlantConfig, y: np.ndarray, v: np.ndarray, u: np.ndarray, dt: float, substeps: int):
    """Advance (y, v) by one tick of ``dt`` under constant torque ``u``: kick-drift-kick with the
    viscous part implicit (exactly Stoermer-Verlet, symplectic, when it is zero)."""
    h = dt / substeps
    c = 0.5 * h * plant.viscous / plant.inertia
    f = lambda yy: (u - plant.gravity * np.sin(yy) - plant.load_T0 - plant.load_K0 * yy) / plant.inertia  # noqa: E731
    a = f(y)
    for _ in range(substeps):
        v = (v + 0.5 * h * a) / (1.0 + c)  # half kick, damping on the new velocity
        y = y + h * v  # drift
        a = f(y)
        v = (v + 0.5 * h * a) / (1.0 + c)  # half kick
    return y, v


# ---------------------------------------------------------------------------- predictors


class Predictor(Protocol):
    def __call__(self, tick: int, sensed: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Trajectory (T_p, 4) for ticks tick+1 .. tick+T_p; ``sensed`` = sensor history (tick+1, 4)."""


def oracle_predictor(recording: np.ndarray, timing: Timing, angle_noise: float, velocity_noise: float) -> Predictor:
    T, Tp = len(recording), timing.pred_steps
    sd = np.array([angle_noise, angle_noise, velocity_noise, velocity_noise])

    def predict(tick, sensed, rng):
        idx = np.minimum(np.arange(tick + 1, tick + 1 + Tp), T - 1)
        return recording[idx] + rng.standard_normal((Tp, 4)) * sd

    return predict


def cv_predictor(timing: Timing) -> Predictor:
    """Constant-velocity extrapolation of the latest sensed state."""
    k = np.arange(1, timing.pred_steps + 1)[:, None] * timing.dt

    def predict(tick, sensed, rng):
        s = sensed[tick]
        return np.concatenate([s[:2] + k * s[2:], np.repeat(s[None, 2:], len(k), axis=0)], axis=1)

    return predict


def model_predictor(model, features: np.ndarray, feature_names: tuple[str, ...] | list[str]) -> Predictor:
    """A trained predictor (``predict(obs [B, T_o, F]) -> [B, T_p, 4]``) fed with the simulated
    hip angles / velocities and the recording's other features (``features``: (T, F), the
    prepared trial's inputs in ``feature_names`` order)."""
    from exotraj.data.channels import HIP_ANGLE, HIP_VELOCITY

    names = list(feature_names)
    if list(model.feature_names) != names:
        raise ConfigError(f"model features {list(model.feature_names)} differ from the trial's {names}")
    sim_cols = {names.index(c): j for j, c in enumerate((HIP_ANGLE["l"], HIP_ANGLE["r"],
                                                         HIP_VELOCITY["l"], HIP_VELOCITY["r"])) if c in names}
    To = model.timing.obs_steps

    def predict(tick, sensed, rng):
        lo = tick + 1 - To
        idx = np.clip(np.arange(lo, tick + 1), 0, None)
        obs = features[idx].astype(np.float32).copy()
        for col, j in sim_cols.items():
            obs[:, col] = sensed[idx, j]
        return np.asarray(model.predict(obs[None]))[0]

    return predict


# ---------------------------------------------------------------------------- controllers


def make_exo_controller(name: str, timing: Timing, mpc: MPCConfig | None = None, pd: PDConfig | None = None):
    """``zero`` or a :func:`exotraj.control.controller.make_controller` controller ("mpc", "pd", ...)."""
    if name == "zero":
        return _Zero()
    from exotraj.control.controller import CONTROLLERS as REGISTRY, make_controller

    if name not in REGISTRY:
        raise ConfigError(f"unknown controller {name!r}; known: zero, {', '.join(sorted(REGISTRY))}")
    return make_controller(name, timing, pd if name == "pd" else mpc)


class _Zero:
    name = "zero"
    ref_steps = 1

    def reset(self) -> None:
        pass

    def step(self, state, reference):
        return np.zeros(2)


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


def inverse_dynamics(plant: PlantConfig, recording: np.ndarray, dt: float) -> np.ndarray:
    """Torque (T, 2) that moves the plant along the recording (angle, velocity; acceleration = d/dt velocity)."""
    acc = np.gradient(recording[:, 2:], dt, axis=0)
    y, v = recording[:, :2], recording[:, 2:]
    return plant.inertia * acc + plant.damping * v + plant.gravity * np.sin(y) + plant.load_T0 \
        + plant.load_K0 * y + plant.load_K1 * v


def simulate(recording: np.ndarray, controller: str, timing: Timing, cfg: CosimConfig = CosimConfig(),
             predictor: Predictor | str = "oracle", mpc: MPCConfig | None = None, pd: PDConfig | None = None,
             predictor_name: str | None = None) -> CosimResult:
    """Co-simulate one recording (T, 4) [angle_l, angle_r, vel_l, vel_r] (calibrated, rad, rad/s)."""
    rec = np.asarray(recording, float)
    if rec.ndim != 2 or rec.shape[1] != 4 or len(rec) < 10:
        raise ConfigError(f"recording must have shape (T >= 10, 4), got {rec.shape}")
    dt, T = timing.dt, len(rec)
    plant = PlantConfig.preset(cfg.plant, mpc)
    hum = cfg.human
    kp, kd = hum.gains(plant)
    b_int = hum.intrinsic(plant)
    delay = int(round(hum.delay_s / dt))
    alpha = 1.0 - math.exp(-2 * math.pi * hum.cutoff_hz * dt)  # first-order low-pass per tick
    ff = inverse_dynamics(plant, rec, dt) if hum.feedforward else np.zeros((T, 2))
    rng = np.random.default_rng(cfg.seed)
    noise = rng.standard_normal((T, 4)) * np.array([cfg.angle_noise] * 2 + [cfg.velocity_noise] * 2)
    pred_rng = np.random.default_rng([cfg.seed, 1])
    if isinstance(predictor, str):
        pname = predictor
        if predictor == "oracle":
            predictor = oracle_predictor(rec, timing, cfg.oracle_angle_noise, cfg.oracle_velocity_noise)
        elif predictor == "cv":
            predictor = cv_predictor(timing)
        else:
            raise ConfigError(f"unknown predictor {predictor!r}; known: oracle, cv (or a callable)")
    else:
        pname = predictor_name or "model"
    ctrl = make_exo_controller(controller, timing, mpc, pd)
    if hasattr(ctrl, "reset"):
        ctrl.reset()

    state = np.empty((T, 4))
    sensed = np.empty((T, 4))
    u_exo = np.zeros((T, 2))
    u_h = np.zeros((T, 2))
    y, v = rec[0, :2].copy(), rec[0, 2:].copy()
    fb = np.zeros(2)
    per_pred, lat = timing.steps_per_prediction, timing.latency_steps
    current, pending, cur_start, pend_start = None, None, 0, 0
    for k in range(T):
        state[k, :2], state[k, 2:] = y, v
        sensed[k] = state[k] + noise[k]
        # --- perception: start a prediction every L - N ticks, usable `lat` ticks later
        if k % per_pred == 0:
            pending, pend_start = predictor(k, sensed, pred_rng), k
        if pending is not None and k >= pend_start + lat:
            current, cur_start, pending = pending, pend_start, None
        # --- exoskeleton torque
        if controller != "zero" and current is not None:
            s = k - cur_start  # prediction row s-1 is the reference for "now" (row 0 = tick start+1)
            ref = current[max(s - 1, 0):]
            u_exo[k] = np.asarray(ctrl.step(sensed[k].copy(), ref), float)
        # --- human torque: feedforward + delayed, low-passed feedback on the true state
        j = max(k - delay, 0)
        e = rec[j] - state[j]
        fb = fb + alpha * (kp * e[:2] + kd * e[2:] - fb)
        u_h[k] = ff[k] + fb + b_int * (rec[k, 2:] - v)
        y, v = verlet_tick(plant, y, v, u_exo[k] + u_h[k], dt, cfg.substeps)
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(v))):
            raise ConfigError(f"co-simulation diverged at tick {k} ({controller}, plant {plant.name})")
    res = CosimResult(controller=controller, plant=plant.name, predictor=pname, recording=rec, state=state,
                      u_exo=u_exo, u_human=u_h, dt=dt)
    res.metrics = run_metrics(res, cfg.hf_cutoff_hz)
    return res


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
    """Co-simulate every (trial, plant, predictor, controller); 'zero' runs once per (trial, plant)
    and serves every predictor as the effort reference. Returns per-run rows and the results."""
    from exotraj.data.preprocess import PreprocessConfig, prepare_trial

    pre = model_preprocess or PreprocessConfig()
    jobs = []
    for tr in trials:
        prep = prepare_trial(tr, pre)
        n = len(prep.targets) if max_s is None else min(len(prep.targets), int(round(max_s / timing.dt)))
        rec = prep.targets[:n]
        feats = prep.features[:n]
        for plant in plants:
            for pred in predictors:
                for c in controllers:
                    if c == "zero" and pred != predictors[0]:
                        continue
                    jobs.append((tr, rec, feats, plant, pred, c))
    try:
        from tqdm import tqdm

        it = tqdm(jobs, desc="cosim", unit="run", disable=not progress)
    except ModuleNotFoundError:  # pragma: no cover
        it = jobs
    results: list[CosimResult] = []
    rows: list[dict] = []
    zero_of: dict[tuple[str, str], CosimResult] = {}
    for tr, rec, feats, plant, pred, c in it:
        pcfg = replace(cfg, plant=plant)
        if pred == "model":
            if model is None:
                raise ConfigError("predictor 'model' needs --predictor RUN_DIR")
            p = model_predictor(model, feats, pre.feature_names)
        else:
            p = pred
        r = simulate(rec, c, timing, pcfg, predictor=p, predictor_name=pred)
        if c == "zero":
            zero_of[(tr.key, plant)] = r
        z = zero_of.get((tr.key, plant))
        if z is not None:
            for k in ("human_rms_Nm", "human_abs_mean_Nm"):
                r.metrics[k.replace("_Nm", "_saving_pct")] = 100.0 * (1.0 - r.metrics[k] / z.metrics[k])
        results.append(r)
        rows.append({"trial": tr.key, "plant": plant, "predictor": "-" if c == "zero" else pred,
                     "controller": c, "seconds": len(rec) * timing.dt, "metrics": r.metrics})
    return rows, results
