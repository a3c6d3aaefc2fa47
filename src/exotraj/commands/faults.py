"""``exotraj fault-replay``: recorded trials through the loop on the virtual clock, every fault
latching against the fault policy (:mod:`exotraj.evaluation.fault_replay`); ``exotraj soak``:
the loop over CAN in real time with faults injected on a schedule (:mod:`exotraj.evaluation.soak`).

    exotraj fault-replay --root ../shared/datasets/hipexo-kang [--model RUN_DIR] [--sweep-model RUN_DIR]
                         [--out docs/results/fault_policy]
    exotraj soak --model RUN_DIR --replay RECORDING [--duration 1800] [--schedule FILE] --out DIR
"""

from __future__ import annotations

import argparse
import json
import sys

from exotraj.errors import ExotrajError


def register(sub: argparse._SubParsersAction) -> None:
    f = sub.add_parser("fault-replay", help="recorded trials through the loop (virtual clock): assisted time and "
                                            "re-arms with every fault latching vs the fault policy")
    f.add_argument("--root", required=True, help="a hipexo-kang folder (all subjects) or a subject folder")
    f.add_argument("--dataset", default=None)
    f.add_argument("--subjects", default=None, help="comma-separated subject ids (default: all)")
    f.add_argument("--model", default="fake:extrapolate",
                   help="predictor of the replay (default fake:extrapolate: fast; sensor faults do not depend on it)")
    f.add_argument("--backend", default="auto", choices=("auto", "onnx", "torch"))
    f.add_argument("--controller", default="mpc")
    f.add_argument("--latency", type=float, default=0.001, help="seconds each inference takes (virtual clock)")
    f.add_argument("--sweep-clear", default="0.1,0.25,0.5,1.0,1.5",
                   help="clear times (s) to replay on the trials that faulted ('' to skip)")
    f.add_argument("--sweep-model", default=None,
                   help="predictor of the clear-time sweep (default --model): a trained one shows what a window "
                        "holding the glitch does to the predictions after a re-arm")
    f.add_argument("--out", default=None, help="write OUT.json and OUT.md (default: JSON on stdout)")
    f.set_defaults(func=cmd_fault_replay)

    k = sub.add_parser("soak", help="the loop over CAN in real time (motor-sim, run, IMU over TCP: three processes) "
                                    "with faults injected on a schedule; what was detected, faded, re-armed, latched")
    k.add_argument("--model", required=True, help="RUN_DIR of a trained predictor (or fake:extrapolate)")
    k.add_argument("--replay", required=True, help="recording the motors and the IMU link follow (a trial file)")
    k.add_argument("--duration", type=float, default=1800.0, help="seconds of the run (default 1800)")
    k.add_argument("--schedule", default=None,
                   help="fault schedule (TOML, docs/hardware.md; default: every kind twice, one fault every 90 s "
                        "from 60 s)")
    k.add_argument("--scale", type=float, default=1.0,
                   help="multiply the schedule's start times by this (e.g. 0.03: the 30-minute schedule in 60 s)")
    k.add_argument("--cycles", type=int, default=2, help="the default schedule: every kind this many times")
    k.add_argument("--rearm-after", type=float, default=3.0,
                   help="the operator re-arms (SIGUSR1) this long after a latching fault ended (s)")
    k.add_argument("--rt", action="store_true",
                   help="SCHED_FIFO: the simulators at priority 20 (they stand in for firmware), the loop at 10 "
                        "(exotraj run --rt-priority 10); needs the privilege to set it")
    k.add_argument("--out", default="runs/soak", help="folder of the schedule, the MCAP log and the processes' output")
    k.add_argument("--json", default=None, help="write the report here")
    k.add_argument("--markdown", default=None, help="write the tables here")
    k.add_argument("run_args", nargs=argparse.REMAINDER,
                   help="after --: further `exotraj run` flags (e.g. -- --controller pd)")
    k.set_defaults(func=cmd_soak)


def cmd_fault_replay(args: argparse.Namespace) -> int:
    from exotraj.commands.runtime import _predictor as predictor_of
    from pathlib import Path

    from exotraj.evaluation.fault_replay import fault_replay, sweep_clear, to_markdown
    from exotraj.runtime.devices.replay import load_trials

    trials = load_trials(args.root, args.dataset)
    if args.subjects:
        keep = {s.strip() for s in args.subjects.split(",") if s.strip()}
        trials = [t for t in trials if t.subject in keep]
    if not trials:
        raise ExotrajError(f"fault-replay: no trials in {args.root}"
                           + (f" for {args.subjects}" if args.subjects else ""))

    def say(msg: str) -> None:
        print(msg, file=sys.stderr)

    res = fault_replay(trials, predictor=predictor_of(args.model, args.backend), controller=args.controller,
                       latency_s=args.latency, progress=say)
    sweep = None
    clears = [float(x) for x in args.sweep_clear.split(",") if x.strip()] if args.sweep_clear else []
    faulted = {f["trial"] for v in res["variants"].values() for f in v["faults"]}
    if clears and faulted:
        say(f"fault-replay: clear-time sweep on {len(faulted)} trial(s) with a fault")
        names = [f"{t.subject}/{t.name}" if t.subject else t.name for t in trials]
        sub = [t for t, n in zip(trials, names) if n in faulted]
        sweep_model = args.sweep_model or args.model
        sweep = sweep_clear(sub, clears, predictor=predictor_of(sweep_model, args.backend), controller=args.controller,
                            latency_s=args.latency)
        res["clear_sweep"] = {"predictor": sweep_model, "rows": sweep}
    res["command"] = "exotraj " + " ".join(sys.argv[1:]) if sys.argv and sys.argv[0].endswith("exotraj") else None
    if args.out is None:
        print(json.dumps(res, default=float))
        return 0
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(res, indent=1, default=float) + "\n")
    out.with_suffix(".md").write_text(to_markdown(res, sweep, res["command"] or ""))
    say(f"fault-replay: wrote {out.with_suffix('.json')} and {out.with_suffix('.md')}")
    return 0


def cmd_soak(args: argparse.Namespace) -> int:
    from pathlib import Path

    from exotraj.evaluation.soak import SoakConfig, markdown, ok, run_soak
    from exotraj.runtime.hardware.fault_schedule import load_schedule, soak_schedule

    schedule = load_schedule(args.schedule) if args.schedule else soak_schedule(cycles=args.cycles)
    if args.scale != 1.0:
        schedule = schedule.scaled(args.scale)
    extra = tuple(a for a in args.run_args if a != "--")
    cfg = SoakConfig(model=args.model, replay=args.replay, duration_s=args.duration, schedule=schedule,
                     out_dir=args.out, rearm_after_s=args.rearm_after, run_args=extra,
                     sim_rt_priority=20 if args.rt else None, rt_priority=10 if args.rt else None)
    report = run_soak(cfg)
    report["command"] = "exotraj " + " ".join(sys.argv[1:])
    report["passed"] = ok(report)
    table = markdown(report)
    print(table)
    for path, text in ((args.json, json.dumps(report, indent=1, default=float) + "\n"), (args.markdown, table)):
        if path:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_text(text)
    print(f"soak: {'every injected fault handled as the policy says' if report['passed'] else 'FAILED: see the table'}",
          file=sys.stderr)
    return 0 if report["passed"] else 1
