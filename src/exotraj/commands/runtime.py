"""``exotraj run`` (the 200 Hz loop on a device) and ``exotraj tcp-sim``.

    exotraj run --model RUN_DIR --device replay:FILE_OR_FOLDER [--dataset NAME] [--realtime]
                [--duration S] [--controller mpc|mpc-ipopt|pd] [--log OUT.parquet] --json
    exotraj run --model RUN_DIR --device tcp:127.0.0.1:5555 --realtime --duration 60
    exotraj tcp-sim --port 5555 --replay FILE

``--model fake:extrapolate`` runs the loop with a stand-in predictor (no trained model needed;
for trying the loop and devices, not for assistance).

Faults follow the policy of :mod:`exotraj.runtime.faults` (``--clear-ms``,
``--max-rearms-per-minute``, ``--latch-all``); ``kill -USR1 PID`` re-arms a latched fault in the
running process (``kill -TERM PID`` stops it).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys

from exotraj.errors import ExotrajError
from exotraj.commands.common import add_loop_args, loop_options


def register(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser("run", help="run the 200 Hz assistance loop on a device (replay or TCP)")
    r.add_argument("--model", required=True, help="RUN_DIR of a trained predictor (or fake:extrapolate)")
    r.add_argument("--backend", default="auto", choices=("auto", "onnx", "torch"),
                   help="inference backend (default auto: ONNX Runtime when installed, the run's model exported "
                        "once and cached beside the checkpoint after a parity check; else torch)")
    r.add_argument("--device", required=True, help="replay:PATH (a trial file or folder), tcp:HOST:PORT, "
                   "can:INTERFACE:CHANNEL (AK motors, see --motors), or cosim:PATH (a simulated wearer and "
                   "exoskeleton driven by the recording: the plant in the loop; a folder plays each trial in "
                   "turn, each its own session; the recording is prepared with the model's own recipe)")
    r.add_argument("--plant", default="interaction", choices=("rigid", "interaction"),
                   help="cosim: the simulated plant (default interaction: the wearer's limb load)")
    r.add_argument("--dataset", default=None, help="dataset reader for replay:PATH when the path cannot tell")
    r.add_argument("--realtime", action="store_true",
                   help="pace ticks on the monotonic clock (default for tcp); else virtual time, as fast as possible")
    r.add_argument("--duration", type=float, default=None,
                   help="seconds to run; a replay loops over its trials until then (default: play once); "
                        "cosim: the first seconds of each trial")
    r.add_argument("--controller", default="mpc", help="mpc (default), mpc-ipopt or pd")
    r.add_argument("--log", default=None, help="per-tick log, .parquet, .csv or .mcap (Foxglove, PlotJuggler)")
    r.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    r.add_argument("--latency", type=float, default=None,
                   help="virtual clock only: seconds each inference takes (default: the measured time; "
                        "cosim: the schedule's i ticks, latency_steps * dt, as exotraj cosim)")
    r.add_argument("--nfe", type=int, default=None, help="network evaluations per prediction (flow models)")
    r.add_argument("--max-torque", type=float, default=None, help="extra torque limit in N m (below 15 / 22)")
    r.add_argument("--rate-limit", type=float, default=500.0, help="torque rate limit in N m/s (default 500)")
    r.add_argument("--fade-ms", type=float, default=100.0, help="fade to zero on a fault within this (default 100)")
    r.add_argument("--jump-rad", type=float, default=0.3,
                   help="sensor-jump fault: a hip angle moving more than this in one step (default 0.3 rad)")
    r.add_argument("--rearm-each-trial", action="store_true",
                   help="replay: clear a latched fault at the next trial (each trial a fresh start)")
    r.add_argument("--stop-on-fault", action="store_true",
                   help="end the run once a latched fault has faded torque out (a transient one clears)")
    _d = _safety_defaults()
    r.add_argument("--clear-ms", type=float, default=_d.clear_s * 1e3,
                   help="a transient fault (stale / bad sensor sample, late reply or prediction) clears once its "
                        f"cause has been absent this long; assistance ramps back in (default {_d.clear_s * 1e3:g})")
    r.add_argument("--max-rearms-per-minute", type=int, default=_d.max_rearms_per_minute,
                   help="automatic re-arms allowed in any 60 s; the next transient fault then latches "
                        f"(default {_d.max_rearms_per_minute}; 0: every fault latches)")
    r.add_argument("--latch-all", action="store_true",
                   help="every fault latches until an operator re-arms (kill -USR1 PID) or the run ends "
                        "(the behaviour before the fault policy)")
    r.add_argument("--inference-threads", type=int, default=1, help="torch threads for inference (default 1)")
    r.add_argument("--rt-priority", type=int, default=None,
                   help="SCHED_FIFO priority (1-99) for the I/O tick thread, where permitted (Linux)")
    r.add_argument("--inference-in-thread", action="store_true",
                   help="run inference in a thread of this process (default: its own process on the real clock)")
    r.add_argument("--no-pin", action="store_true", help="do not pin the tick and inference threads to CPUs")
    r.add_argument("--accept-timeout", type=float, default=30.0, help="tcp: seconds to wait for the connection")
    add_loop_args(r)
    from exotraj.commands.hardware import add_run_arguments

    add_run_arguments(r)  # --motors, --motor-model, --imu, --live, ...
    r.set_defaults(func=cmd_run)

    t = sub.add_parser("tcp-sim", help="stand-in microcontroller: stream a recorded trial to `exotraj run --device tcp:...`")
    t.add_argument("--port", type=int, required=True)
    t.add_argument("--host", default="127.0.0.1")
    t.add_argument("--replay", required=True, help="trial file or folder (as replay:PATH)")
    t.add_argument("--dataset", default=None)
    t.add_argument("--duration", type=float, default=None, help="seconds to stream (loops the recording)")
    t.add_argument("--connect-timeout", type=float, default=30.0)
    t.add_argument("--faults", default=None, metavar="SCHEDULE",
                   help="fault schedule (TOML, docs/hardware.md): its IMU kinds imu_silent / imu_jump by time")
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=cmd_tcp_sim)


def _safety_defaults():
    from exotraj.runtime.config import SafetyConfig

    return SafetyConfig()


def _predictor(spec: str, backend: str):
    if spec.startswith("fake:"):
        from exotraj.runtime.fakes import ExtrapolatingPredictor

        if spec != "fake:extrapolate":
            raise ExotrajError(f"--model {spec!r}: the only stand-in is fake:extrapolate")
        return ExtrapolatingPredictor()
    from exotraj.runtime.inference import make_inference_backend

    return make_inference_backend(spec, backend)


def cmd_run(args: argparse.Namespace) -> int:
    from exotraj.runtime.config import RuntimeConfig, SafetyConfig
    from exotraj.runtime.controllers import get_controller, loop_mpc_config
    from exotraj.runtime.devices import open_device
    from exotraj.runtime.loop import RuntimeLoop

    predictor = _predictor(args.model, args.backend)
    timing = predictor.timing
    is_tcp = args.device.startswith("tcp:")
    is_can = args.device.startswith("can:")
    realtime = args.realtime or is_tcp or is_can
    blend_rows, blend_ticks, p_first = loop_options(args, predictor)
    safety = SafetyConfig(user_torque_nm=args.max_torque, rate_limit_nm_s=args.rate_limit,
                          fade_s=args.fade_ms / 1000.0, angle_jump_rad=args.jump_rad,
                          clear_s=args.clear_ms / 1000.0, max_rearms_per_minute=args.max_rearms_per_minute,
                          latch_all=args.latch_all)
    cfg = RuntimeConfig(timing=timing, safety=safety, duration_s=args.duration, realtime=realtime,
                        controller=args.controller, inference_latency_s=args.latency, log_path=args.log,
                        stop_on_fault=args.stop_on_fault, rearm_on_session=args.rearm_each_trial, pin_cpus=not args.no_pin,
                        inference_threads=args.inference_threads, nfe=args.nfe, rt_priority=args.rt_priority,
                        inference_process=not args.inference_in_thread, blend_rows=blend_rows,
                        blend_ticks=blend_ticks,
                        # a long run keeps only the summary's columns (the log holds them all); the
                        # co-simulation's report reads the whole table
                        table_columns="all" if args.device.startswith("cosim:") else "summary")
    mpc = loop_mpc_config(P_first=p_first) if args.controller == "mpc" else None
    if args.device.startswith("cosim:"):
        return _run_cosim(args, predictor, cfg, mpc)
    if args.controller == "mpc-ipopt":
        from exotraj.control.config import MPCConfig

        mpc = MPCConfig(P_first=p_first)
    controller, cname = get_controller(args.controller, timing, mpc)
    kw = {"accept_timeout_s": args.accept_timeout} if is_tcp else {"max_duration_s": args.duration}
    if is_can:
        from exotraj.commands.hardware import make_can_device

        device = make_can_device(args, predictor)
    else:
        device = open_device(args.device, dataset=args.dataset, loop=args.duration is not None, **kw)
    loop = RuntimeLoop(predictor, controller, device, cfg, controller_name=cname)
    from exotraj.commands.hardware import start_live

    live = start_live(args, loop)
    if not args.json:
        print(f"exotraj run: {args.device}, {'real time' if realtime else 'virtual clock'}, "
              f"controller {cname}, {args.duration or 'until the end'} s", file=sys.stderr)
    old = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, lambda *_: loop.request_stop())
    old_usr1 = _on_rearm_signal(loop.request_rearm)
    try:
        summary = loop.run()
    finally:
        signal.signal(signal.SIGTERM, old)
        _restore_rearm_signal(old_usr1)
        if live is not None:
            summary_live = live.stop()
    if live is not None:
        summary["live"] = summary_live
    if args.json:
        print(json.dumps(summary, default=float))
    else:
        _print_summary(summary)
    return 0


def _on_rearm_signal(handler):
    """SIGUSR1 -> an operator's re-arm (``kill -USR1 PID``); the previous handler, to restore."""
    if not hasattr(signal, "SIGUSR1"):
        return None
    old = signal.getsignal(signal.SIGUSR1)
    signal.signal(signal.SIGUSR1, lambda *_: handler())
    return old


def _restore_rearm_signal(old) -> None:
    if old is not None and hasattr(signal, "SIGUSR1"):
        signal.signal(signal.SIGUSR1, old)


def _run_cosim(args: argparse.Namespace, predictor, cfg, mpc=None) -> int:
    """``--device cosim:PATH``: every trial of PATH in turn through the loop with the simulated
    wearer (:func:`exotraj.evaluation.cosim.simulate_path`, the function ``exotraj cosim`` runs)."""
    from exotraj.commands.hardware import start_live
    from exotraj.evaluation.cosim import CosimConfig, path_summary, simulate_path

    path = args.device.partition(":")[2]
    if not path:
        raise ExotrajError(f"--device {args.device!r}: expected cosim:PATH")
    state = {"loop": None, "live": None, "stop": False}

    def on_loop(lp) -> None:
        if state["live"] is not None:
            state["live"].stop()
        state["loop"], state["live"] = lp, start_live(args, lp)
        if state["stop"]:
            lp.request_stop()

    def on_term(*_) -> None:
        state["stop"] = True
        if state["loop"] is not None:
            state["loop"].request_stop()

    def progress(i, n, tr) -> None:
        if not args.json:
            print(f"exotraj run: cosim trial {i + 1}/{n} {tr.key}, plant {args.plant}, "
                  f"{'real time' if cfg.realtime else 'virtual clock'}, controller {args.controller}", file=sys.stderr)

    old = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, on_term)
    old_usr1 = _on_rearm_signal(lambda: state["loop"] is not None and state["loop"].request_rearm())
    try:
        results = simulate_path(path, predictor, args.controller, predictor.timing, CosimConfig(plant=args.plant),
                                dataset=args.dataset, max_s=args.duration, latency_s=args.latency, runtime=cfg, mpc=mpc,
                                on_loop=on_loop, progress=progress)
    finally:
        signal.signal(signal.SIGTERM, old)
        _restore_rearm_signal(old_usr1)
        if state["live"] is not None:
            state["live"].stop()
    out = {"device": args.device, **path_summary(results)}
    if args.json:
        print(json.dumps(out, default=float))
        return 0
    for t in out["trials"]:
        m = t["metrics"]
        print(f"== {t['trial']} ({t['seconds']} s): angle RMSE {m['angle_rmse_rad']:.4f} rad, exo torque RMS "
              f"{m['exo_torque_rms_Nm']:.3f} N m, S_rms {m['exo_s_rms']:.4f}, human RMS {m['human_rms_Nm']:.3f} N m")
        _print_summary(t["loop"])
    a = out["aggregate"]
    print(f"{a['trials']} trial(s), {a['ticks']} ticks, faults in {len(a['faulted_trials'])}, late predictions "
          f"{a['late_predictions']} of {a['predictions']}, inference latency {a['inference_latency_s']} s")
    return 0


def _print_summary(s: dict) -> None:
    def ms(d):
        return "n/a" if d["p50"] is None else f"p50 {d['p50']:.3f} / p99 {d['p99']:.3f} / max {d['max']:.3f} ms"

    ade = s["online_ade"]
    print(f"ticks {s['ticks']} ({s['duration_s']} s, {s['clock']}), loop {s['loop_hz']} Hz, "
          f"deadline misses {s['deadline_misses']}")
    mc = s.get("deadline_miss_causes") or {}
    if s["deadline_misses"]:
        print(f"  misses by cause: own work {mc.get('own_work', 0)}, woke late {mc.get('woke_late', 0)}, "
              f"paused in the tick {mc.get('paused_in_tick', 0)}")
    print(f"tick (MPC + I/O): {ms(s['tick_ms'])}")
    sv = s.get("solver") or {}
    if sv.get("paths"):
        shares = ", ".join(f"{k} {100 * v['share']:.2f} %" for k, v in sv["paths"].items())
        print(f"solver paths: {shares}; slowest solve {sv['max_solve_ms']:.3f} ms, "
              f"{sv['solves_over_1ms']} over 1 ms")
    be = s.get("backend") or {}
    print(f"inference:        {ms(s['inference_ms'])} (backend {be.get('name')}"
          f"{'; ' + be['note'] if be.get('note') else ''})")
    print(f"predictions {s['predictions']}, late {s['late_predictions']}, on time "
          f"{s['inference_on_time_fraction']}")
    if ade["angle"] is not None:
        print(f"online ADE: angle {ade['angle']:.4f} rad, velocity {ade['velocity']:.4f} rad/s, "
              f"combined {ade['combined']:.4f} ({ade['predictions']} predictions)")
    print(f"max |torque| {s['max_abs_torque_nm']:.3f} N m (limit {s['torque_limit_nm']}), "
          f"max rate {s['max_torque_rate_nm_s']:.1f} N m/s")
    print(f"stop: {s['stop_reason']}; safety events: {s['safety_events'] or 'none'}")
    if s.get("faults"):
        latched = [f for f in s["faults"] if f["class"] == "latching"]
        print(f"faults {len(s['faults'])} ({len(latched)} latching), re-arms {s['rearms']['count']} "
              f"{s['rearms']['by'] or ''}, assisted {100 * (s.get('assisted_fraction') or 0):.1f} % of ticks")


def cmd_tcp_sim(args: argparse.Namespace) -> int:
    from exotraj.runtime.devices.tcp import TcpSimulator

    from exotraj.runtime.hardware.fault_schedule import load_schedule

    schedule = load_schedule(args.faults) if args.faults else None
    sim = TcpSimulator.from_replay(args.replay, dataset=args.dataset, host=args.host, port=args.port,
                                   duration_s=args.duration, loop=args.duration is not None,
                                   connect_timeout_s=args.connect_timeout, schedule=schedule)
    sim.on_stream = lambda t: print(f"tcp-sim: streaming from {t:.6f}", file=sys.stderr, flush=True)
    stats = sim.run()
    print(json.dumps(stats) if args.json else
          f"sent {stats['sent']} sensor frames, received {stats['torque_frames']} torque frames, "
          f"max |torque| {stats['max_abs_torque_nm']:.3f} N m, rejected {stats['rx']}")
    return 0 if stats["error"] is None else 1
