"""``exotraj outcomes`` (human outcome analysis) and ``exotraj cosim`` (human-exoskeleton
co-simulation). The lead's ``exotraj report`` goes in this module too (see the marked place)."""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from pathlib import Path

from exotraj.commands.common import add_dataset_args, load_from_args, write_json
from exotraj.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    o = sub.add_parser("outcomes", help="metabolic power, heart rate, EMG RMS and percent changes between conditions "
                                        "from your experiment's CSV files (docs/outcomes.md)")
    o.add_argument("--manifest", required=True, help="manifest CSV: subject, condition, trial_file, body_mass_kg[, task]")
    o.add_argument("--last-s", type=float, default=120.0, help="average over the last seconds of each trial (default 120)")
    o.add_argument("--emg-window-s", type=float, default=0.1, help="EMG RMS window in seconds (default 0.1)")
    o.add_argument("--emg-last-s", type=float, default=None, help="EMG analysis span in seconds (default: --last-s)")
    o.add_argument("--json", default=None, metavar="OUT", help="write every value as JSON ('-': stdout)")
    o.add_argument("--md", default=None, metavar="OUT", help="write the Markdown tables to a file")
    o.set_defaults(func=cmd_outcomes)

    c = sub.add_parser("cosim", help="human-exoskeleton co-simulation on recordings: MPC vs PD vs zero torque "
                                     "(tracking, torque jerk, zero-crossing oscillation, human effort)")
    add_dataset_args(c, default="hipexo-kang")
    c.add_argument("--trials-per-subject", type=int, default=2, help="zero-torque (ZI) trials per subject (default 2)")
    c.add_argument("--max-s", type=float, default=None, help="simulate only the first seconds of each trial")
    c.add_argument("--predictor", default=None, metavar="RUN_DIR", help="a trained model run dir: adds predictor 'model'")
    c.add_argument("--predictors", default="oracle,cv",
                   help="reference sources: oracle (recorded future + noise), cv (constant velocity of the "
                        "simulated sensors), model (needs --predictor) (default oracle,cv; +model with --predictor)")
    c.add_argument("--controllers", default="zero,pd,mpc", help="comma-separated: zero, pd, mpc (default all)")
    c.add_argument("--plants", default="rigid,interaction", help="rigid (paper's rigid body), interaction "
                                                                "(+ Eq. 13 as the limb load) (default both)")
    c.add_argument("--delay-ms", type=float, default=40.0, help="human feedback delay (default 40 ms)")
    c.add_argument("--cutoff-hz", type=float, default=4.0, help="human feedback bandwidth (default 4 Hz)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--json", default=None, metavar="OUT", help="write runs and summary as JSON")
    c.add_argument("--md", default=None, metavar="OUT", help="write the Markdown report")
    c.add_argument("--plot", default=None, metavar="OUT.png", help="plot torques and human effort of one trial")
    c.add_argument("--no-progress", action="store_true")
    c.set_defaults(func=cmd_cosim)

    # ---- `exotraj report` (the lead adds it here: register its parser below this line) ----


def _csv(text: str, known: tuple[str, ...], what: str) -> tuple[str, ...]:
    items = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in items if s not in known]
    if bad or not items:
        raise ConfigError(f"--{what}: unknown {bad or text!r}; choose from {', '.join(known)}")
    return items


def cmd_outcomes(args: argparse.Namespace) -> int:
    from exotraj.evaluation.outcomes import OutcomeConfig, analyze, outcomes_markdown

    res = analyze(args.manifest, OutcomeConfig(last_s=args.last_s, emg_window_s=args.emg_window_s,
                                               emg_last_s=args.emg_last_s))
    md = outcomes_markdown(res)
    print(md)
    if args.json:
        write_json(res, args.json)
    if args.md:
        Path(args.md).parent.mkdir(parents=True, exist_ok=True)
        Path(args.md).write_text(md)
    return 0


def cmd_cosim(args: argparse.Namespace) -> int:
    from exotraj.evaluation import cosim as cs
    from exotraj.timing import Timing

    controllers = _csv(args.controllers, cs.CONTROLLERS, "controllers")
    plants = _csv(args.plants, cs.PLANTS, "plants")
    predictors = list(_csv(args.predictors, ("oracle", "cv", "model"), "predictors"))
    if args.trials_per_subject < 1:
        raise ConfigError(f"--trials-per-subject must be >= 1, got {args.trials_per_subject}")
    model, pre, timing = None, None, Timing()
    if args.predictor:
        from exotraj.data.preprocess import PreprocessConfig
        from exotraj.models.registry import load_predictor, read_payload

        model = load_predictor(args.predictor)
        timing = model.timing
        p = read_payload(args.predictor).get("preprocess")
        pre = PreprocessConfig.from_dict(p) if p else PreprocessConfig(features=tuple(model.feature_names))
        if "model" not in predictors:
            predictors.append("model")
    elif "model" in predictors:
        raise ConfigError("--predictors model needs --predictor RUN_DIR")
    trials = cs.select_trials(load_from_args(args), args.trials_per_subject)
    cfg = cs.CosimConfig(human=cs.HumanConfig(delay_s=args.delay_ms / 1000.0, cutoff_hz=args.cutoff_hz),
                         seed=args.seed)
    rows, results = cs.run_experiment(trials, timing, cfg, controllers, plants, tuple(predictors), model, pre,
                                      args.max_s, progress=not args.no_progress)
    summary = cs.summarize(rows)
    command = "exotraj " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[0].endswith("exotraj") \
        else "exotraj cosim ..."
    table = cs.summary_markdown(summary)
    print(table)
    meta = {"command": command, "trials": [t.key for t in trials], "timing": timing.to_dict(),
            "config": cfg.to_dict(), "human_gains": {p: dict(zip(("kp", "kd"), cfg.human.gains(cs.PlantConfig.preset(p))),
                                                             intrinsic_damping=cfg.human.intrinsic(cs.PlantConfig.preset(p)))
                                                     for p in plants},
            "predictor_run": args.predictor}
    if args.json:
        write_json({"meta": meta, "summary": summary, "runs": rows}, args.json)
    if args.md:
        Path(args.md).parent.mkdir(parents=True, exist_ok=True)
        Path(args.md).write_text(cosim_markdown(meta, table))
    if args.plot:
        plot_cosim(results, args.plot)
    return 0


def cosim_markdown(meta: dict, table: str) -> str:
    gains = ", ".join(f"{p}: Kp {g['kp']:.3g} N m/rad, Kd {g['kd']:.3g} N m s/rad, intrinsic {g['intrinsic_damping']:.3g} "
                      f"N m s/rad" for p, g in meta["human_gains"].items())
    return (f"# Co-simulation: MPC vs PD vs zero torque\n\n```\n{meta['command']}\n```\n\n"
            f"Trials ({len(meta['trials'])}): {', '.join(meta['trials'])}. Human: delay "
            f"{meta['config']['human']['delay_s'] * 1e3:.0f} ms, bandwidth {meta['config']['human']['cutoff_hz']:g} Hz; "
            f"{gains}. Sensor noise {meta['config']['angle_noise']} rad / {meta['config']['velocity_noise']} rad/s. "
            "Mean over trials.\n\n" + table)


def plot_cosim(results: list, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    first = results[0].recording
    mine = [r for r in results if r.recording is first]
    plants = sorted({r.plant for r in mine})
    fig, axes = plt.subplots(2, len(plants), figsize=(7 * len(plants), 7), squeeze=False, sharex=True)
    for j, plant in enumerate(plants):
        pred = next((r.predictor for r in mine if r.plant == plant and r.controller != "zero"), None)
        runs = [r for r in mine if r.plant == plant and (r.controller == "zero" or r.predictor == pred)]
        n = min(len(first), int(6.0 / runs[0].dt))
        t = np.arange(n) * runs[0].dt
        ax = axes[0, j]
        for r in runs:
            if r.controller != "zero":
                ax.plot(t, r.u_exo[:n, 0], label=f"exo {r.controller} ({r.predictor})")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_title(f"plant {plant}: left-hip exoskeleton torque")
        ax.set_ylabel("N m")
        ax.legend(fontsize=8)
        ax = axes[1, j]
        for r in runs:
            ax.plot(t, r.u_human[:n, 0], label=f"human, {r.controller}")
        ax.set_title("human torque")
        ax.set_xlabel("s")
        ax.set_ylabel("N m")
        ax.legend(fontsize=8)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
