"""Recorded trials through the loop under fault policies: how much of the time assistance is on.

:func:`fault_replay` plays a set of trials (a hipexo-kang folder, by default all of it) through
the run-time loop on the virtual clock, once per :class:`PolicyVariant`, exactly as
``exotraj run --device replay:FOLDER --json`` does (one run, each trial a session; default loop
settings, the MPC), and reports per variant and per trial: the share of ticks with assistance on
(safety state ``ok``: the controller's torque passed through, ramp-in included), the faults with
their class and whether they cleared, re-arms, and every fault that latched, named by trial and
tick. :func:`sweep_clear` replays only the trials that faulted, per clear time, with the
prediction error of the first predictions after each re-arm (the cost of clearing early).

The predictor is a stand-in by default (:class:`exotraj.runtime.fakes.ExtrapolatingPredictor`,
fast), or a trained model; inference takes a fixed ``latency_s`` on the virtual clock, so the
result does not depend on the machine. Sensor faults in a recording do not depend on either:
they are the recording's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from exotraj.runtime.config import RuntimeConfig, SafetyConfig


@dataclass(frozen=True)
class PolicyVariant:
    name: str
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    rearm_each_trial: bool = False
    note: str = ""


def default_variants() -> list[PolicyVariant]:
    """The behaviour before the policy (every fault latches; with and without the replay-only
    ``--rearm-each-trial``) and the policy's defaults."""
    return [PolicyVariant("latch_all", SafetyConfig(latch_all=True), note="--latch-all: every fault latches "
                          "for the rest of the run (the default flags before the policy)"),
            PolicyVariant("latch_all_rearm_each_trial", SafetyConfig(latch_all=True), rearm_each_trial=True,
                          note="--latch-all --rearm-each-trial: each trial a fresh start (replays only)"),
            PolicyVariant("policy", SafetyConfig(), note="the default flags")]


#: a clear time is acceptable when the first predictions after its re-arm are at most this much
#: worse (online ADE of the angles) than the trial's other predictions
ADE_RATIO_OK = 1.2


def _trial_names(trials) -> list[str]:
    return [f"{t.subject}/{t.name}" if getattr(t, "subject", None) else t.name for t in trials]


def _run(trials, variant: PolicyVariant, predictor, controller: str, latency_s: float | None):
    from exotraj.runtime.controllers import get_controller, loop_mpc_config
    from exotraj.runtime.devices.replay import ReplayDevice
    from exotraj.runtime.loop import RuntimeLoop

    timing = predictor.timing
    ctrl, cname = get_controller(controller, timing, loop_mpc_config() if controller == "mpc" else None)
    cfg = RuntimeConfig(timing=timing, safety=variant.safety, inference_latency_s=latency_s,
                        rearm_on_session=variant.rearm_each_trial)
    dev = ReplayDevice(list(trials), loop=False, source="fault-replay")
    lp = RuntimeLoop(predictor, ctrl, dev, cfg, controller_name=cname)
    w0 = time.perf_counter()
    summary = lp.run()
    return summary, lp, time.perf_counter() - w0


def _split(summary: dict, lp, names: list[str]) -> dict:
    """Per-session (= per-trial) shares, faults and re-arms of one run."""
    from exotraj.runtime.safety import OK

    table = lp.recorder.table()
    col = lp.recorder.table_col
    session = table[:, col["session"]].astype(np.int64)
    ok = table[:, col["safety_state"]] == OK
    # a tick's session is the frame's; ticks are the same as reads here (a replay never skips)
    start = {int(s): int(np.flatnonzero(session == s)[0]) for s in np.unique(session)}

    def where(tick: int) -> tuple[str, int]:
        s = int(session[min(tick, len(session) - 1)])
        return names[s], tick - start[s]

    faults = []
    for f in summary["faults"]:
        trial, local = where(f["tick"])
        faults.append({**f, "trial": trial, "trial_tick": local})
    per_trial = []
    for s, name in enumerate(names):
        m = session == s
        n = int(m.sum())
        if n == 0:
            continue
        lo, hi = start[s], start[s] + n
        fs = [f for f in faults if lo <= f["tick"] < hi]
        per_trial.append({
            "trial": name, "ticks": n, "assisted_ticks": int(ok[m].sum()),
            "assisted_fraction": round(float(ok[m].mean()), 6),
            "faults": len(fs),
            "rearms": sum(1 for r in summary["rearms"]["list"] if lo <= r["tick"] < hi and r["how"] == "auto"),
            "latched": [f["trial_tick"] for f in fs if f["class"] == "latching"],
        })
    return {"faults": faults, "per_trial": per_trial}


def fault_replay(trials, variants: list[PolicyVariant] | None = None, predictor=None, controller: str = "mpc",
                 latency_s: float | None = 0.001, progress=None) -> dict:
    """Every variant over ``trials`` (one run each, trials as sessions); see the module doc."""
    from exotraj.runtime.fakes import ExtrapolatingPredictor

    variants = variants or default_variants()
    predictor = predictor or ExtrapolatingPredictor()
    names = _trial_names(trials)
    out = {"trials": len(trials), "recorded_s": round(sum(t.duration_s for t in trials), 3),
           "predictor": _predictor_name(predictor), "controller": controller, "inference_latency_s": latency_s,
           "variants": {}}
    for v in variants:
        if progress:
            progress(f"fault-replay: {v.name} over {len(trials)} trial(s)")
        s, lp, wall = _run(trials, v, predictor, controller, latency_s)
        split = _split(s, lp, names)
        pt = split["per_trial"]
        rearms = [p["rearms"] for p in pt]
        latched = [{"trial": f["trial"], "trial_tick": f["trial_tick"], "tick": f["tick"], "kind": f["kind"],
                    "reason": f["reason"], "latched_by": f["latched_by"]}
                   for f in split["faults"] if f["class"] == "latching"]
        out["variants"][v.name] = {
            "note": v.note, "safety": {"clear_s": v.safety.clear_s, "max_rearms_per_minute":
                                       v.safety.max_rearms_per_minute, "latch_all": v.safety.latch_all},
            "rearm_each_trial": v.rearm_each_trial,
            "ticks": s["ticks"], "wall_s": round(wall, 1),
            "assisted_fraction": s["assisted_fraction"],
            "faults": split["faults"], "latched": latched,
            "rearms": s["rearms"]["count"], "rearms_by": s["rearms"]["by"],
            "rearms_per_trial": {"mean": round(float(np.mean(rearms)), 4) if rearms else 0.0,
                                 "max": int(max(rearms)) if rearms else 0,
                                 "trials_with_rearms": int(sum(r > 0 for r in rearms))},
            "trials_with_faults": sum(1 for p in pt if p["faults"]),
            "max_faults_in_60s": _max_in_window(split["faults"], int(round(60.0 / predictor.timing.dt))),
            "fault_free_trial_assisted_fraction": _share([p for p in pt if not p["faults"]]),
            "per_trial": pt,
        }
    return out


def _max_in_window(faults: list[dict], window: int) -> int:
    """The most faults (new episodes or kinds) in any window of ``window`` ticks."""
    t = np.sort([f["tick"] for f in faults])
    return int(max((np.searchsorted(t, x + window) - i for i, x in enumerate(t)), default=0))


def pick_clear(rows: list[dict], ratio_ok: float = ADE_RATIO_OK) -> tuple[float | None, dict]:
    """The shortest clear time whose first predictions after the re-arm are at most ``ratio_ok``
    times worse than elsewhere, in every trial swept; and the worst ratio per clear time."""
    worst: dict = {}
    for r in rows:
        if r["clear_s"] is None or r["ade_after_rearm"] is None or not r["ade_elsewhere"]:
            continue
        q = r["ade_after_rearm"] / r["ade_elsewhere"]
        worst[r["clear_s"]] = max(worst.get(r["clear_s"], 0.0), round(q, 4))
    ok = [c for c, q in sorted(worst.items()) if q <= ratio_ok]
    return (ok[0] if ok else None), worst


def _predictor_name(predictor) -> str:
    src = getattr(predictor, "exotraj_source", None)
    return f"{src[0]} ({src[1]})" if src else type(predictor).__name__


def _share(rows: list[dict]) -> float | None:
    n = sum(r["ticks"] for r in rows)
    return round(sum(r["assisted_ticks"] for r in rows) / n, 6) if n else None


def sweep_clear(trials, clear_s: list[float], predictor=None, controller: str = "mpc", latency_s: float | None = 0.001,
                after: int = 20) -> list[dict]:
    """Each trial alone, per clear time (policy otherwise default; ``latch_all`` as the baseline):
    assisted share, re-arms, and the online ADE of the first ``after`` predictions made after each
    re-arm against that of all the trial's other predictions (a window holding the glitch gives
    worse predictions: the cost of clearing early)."""
    from exotraj.runtime.fakes import ExtrapolatingPredictor

    predictor = predictor or ExtrapolatingPredictor()
    rows = []
    names = _trial_names(trials)
    T_p = predictor.timing.pred_steps
    for tr, name in zip(trials, names):
        for c in [None, *clear_s]:
            v = (PolicyVariant("latch_all", SafetyConfig(latch_all=True)) if c is None
                 else PolicyVariant(f"clear_{c:g}", SafetyConfig(clear_s=c)))
            s, lp, _ = _run([tr], v, predictor, controller, latency_s)
            errs = _prediction_errors(lp)
            rearm_ticks = [r["tick"] for r in s["rearms"]["list"]]
            after_m = np.zeros(len(errs), dtype=bool)
            bases = np.array([b for b, _, _ in lp.predictions[:len(errs)]]) if errs is not None else np.zeros(0)
            for t in rearm_ticks:
                idx = np.flatnonzero(bases >= t)[:after]
                after_m[idx] = True
            valid = np.isfinite(errs)
            rows.append({
                "trial": name, "variant": v.name, "clear_s": c, "ticks": s["ticks"],
                "assisted_fraction": s["assisted_fraction"], "rearms": s["rearms"]["count"],
                "faults": [(f["tick"], f["kind"], f["class"], f["cleared_tick"]) for f in s["faults"]],
                "ade_after_rearm": _mean(errs[after_m & valid]),
                "ade_elsewhere": _mean(errs[~after_m & valid]),
                "predictions_after_rearm": int((after_m & valid).sum()),
                "T_p": T_p,
            })
    return rows


def _mean(x) -> float | None:
    return round(float(np.mean(x)), 6) if len(x) else None


def _prediction_errors(lp) -> np.ndarray:
    """Per prediction (in ``lp.predictions`` order): the mean Euclidean error over its horizon of
    the angles (rad) against what the recording then did (calibrated as the loop did), NaN where
    the horizon left the session or the recording was not finite."""
    from exotraj.data.channels import HIP_ANGLE

    table = lp.recorder.table()
    col = lp.recorder.table_col
    n = len(table)
    T_p = lp.timing.pred_steps
    session = table[:, col["session"]]
    ang = table[:, [col[HIP_ANGLE["l"]], col[HIP_ANGLE["r"]]]].copy()
    for s, off in lp.session_offsets.items():
        m = session == s
        ang[m] -= off
    out = np.full(len(lp.predictions), np.nan)
    for i, (base, s, pred) in enumerate(lp.predictions):
        lo, hi = base + 1, base + 1 + T_p
        if hi > n or (session[lo:hi] != s).any():
            continue
        y = ang[lo:hi]
        if np.isfinite(y).all():
            out[i] = float(np.linalg.norm(pred[:, :2] - y, axis=-1).mean())
    return out


def to_markdown(res: dict, sweep: list[dict] | None = None, command: str = "") -> str:
    """The report of :func:`fault_replay` (and :func:`sweep_clear`)."""
    v = res["variants"]
    lines = ["# Fault policy on the recordings: assisted time before and after", ""]
    if command:
        lines += [f"`{command}`", ""]
    lines += [f"{res['trials']} hipexo-kang trials ({res['recorded_s'] / 60:.1f} min), one run per variant with "
              f"each trial a session (as `exotraj run --device replay:FOLDER --json`), virtual clock, controller "
              f"{res['controller']}, predictor {res['predictor']} (inference {res['inference_latency_s']} s).", "",
              "| variant | assisted share of all ticks | faults | re-arms (how) | automatic re-arms per trial "
              "mean / max | trials with faults | latched faults | most faults in 60 s | wall s |",
              "|---|---|---|---|---|---|---|---|---|"]
    for name, r in v.items():
        how = ", ".join(f"{k} {n}" for k, n in sorted(r["rearms_by"].items()))
        lines.append(f"| {name} | {100 * r['assisted_fraction']:.2f} % | {len(r['faults'])} | {r['rearms']}"
                     f"{' (' + how + ')' if how else ''} | "
                     f"{r['rearms_per_trial']['mean']:.3f} / {r['rearms_per_trial']['max']} | "
                     f"{r['trials_with_faults']} | {len(r['latched'])} | {r.get('max_faults_in_60s', '-')} | "
                     f"{r['wall_s']} |")
    ff = [r["fault_free_trial_assisted_fraction"] for r in v.values() if r["fault_free_trial_assisted_fraction"]]
    if ff:
        lines += ["", f"Assisted share of the trials without a fault: {100 * ff[-1]:.2f} % (the rest of each trial "
                  "is its start: the standing calibration and the first observation window, held at zero torque)."]
    lines += ["", "Faults, per variant (trial, tick in the trial, kind, class, cleared tick in the run):", ""]
    for name, r in v.items():
        for f in r["faults"]:
            c = "never" if f["cleared_tick"] is None else f"{f['cleared_tick'] - f['tick']} ticks later"
            lines.append(f"- {name}: {f['trial']} tick {f['trial_tick']}: `{f['kind']}` ({f['class']}"
                         f"{', ' + f['latched_by'] if f['latched_by'] else ''}), cleared {c}: {f['reason']}")
    for name, r in v.items():
        faulted = [p for p in r["per_trial"] if p["faults"]]
        if faulted:
            lines += ["", f"Trials with a fault under {name}: " + "; ".join(
                f"{p['trial']} assisted {100 * p['assisted_fraction']:.1f} %" for p in faulted)]
    pol = v.get("policy")
    if pol:
        lim = pol["safety"]["max_rearms_per_minute"]
        most = pol["max_faults_in_60s"]
        lines += ["", f"Re-arm limit: the recordings have at most {most} fault(s) in any 60 s under the policy; the "
                  f"limit ({lim} a minute) is {'above' if lim >= most else 'BELOW'} that, so a recorded glitch "
                  f"{'never reaches' if lim >= most else 'reaches'} it."]
    lat = v.get("policy", {}).get("latched")
    lines += ["", "Recorded glitches that still latch under the policy: " +
              ("none." if not lat else "; ".join(f"{x['trial']} tick {x['trial_tick']} ({x['kind']})" for x in lat))]
    if sweep:
        sp = res.get("clear_sweep", {}).get("predictor", res["predictor"])
        lines += ["", "## Clear time, on the trials with a recorded glitch (each trial alone)", "",
                  f"Predictor {sp}. ADE: online angle error of the first 20 predictions made after the re-arm "
                  "(their windows still hold the glitch) and of all the trial's other predictions.", "",
                  "| trial | variant | assisted share | re-arms | ADE angle after the re-arm (rad, predictions) | "
                  "ADE elsewhere (rad) | ratio |", "|---|---|---|---|---|---|---|"]
        for r in sweep:
            a = "-" if r["ade_after_rearm"] is None else f"{r['ade_after_rearm']:.4f} ({r['predictions_after_rearm']})"
            e = "-" if r["ade_elsewhere"] is None else f"{r['ade_elsewhere']:.4f}"
            q = ("-" if r["ade_after_rearm"] is None or not r["ade_elsewhere"]
                 else f"{r['ade_after_rearm'] / r['ade_elsewhere']:.2f}")
            lines.append(f"| {r['trial']} | {r['variant']} | {100 * r['assisted_fraction']:.2f} % | {r['rearms']} | "
                         f"{a} | {e} | {q} |")
        pick, worst = pick_clear(sweep)
        lines += ["", "Worst ratio per clear time: " + ", ".join(f"{c:g} s: {q:.2f}" for c, q in sorted(worst.items()))
                  + f". Shortest clear time with every ratio <= {ADE_RATIO_OK}: "
                  + (f"{pick:g} s" if pick is not None else "none")
                  + f" (default `clear_s` {SafetyConfig().clear_s:g} s)."]
    return "\n".join(lines) + "\n"
