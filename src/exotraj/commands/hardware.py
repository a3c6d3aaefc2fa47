"""Hardware-side commands: ``exotraj motor-sim`` (simulated AK motors on a CAN bus) and
``exotraj log convert`` (a Parquet / CSV run log to MCAP); plus the ``exotraj run`` options of
the CAN device, the second IMU source and the live view.

    exotraj motor-sim --interface udp_multicast --channel exo --motors 1,2 --replay RECORDING
    exotraj run --model RUN_DIR --device can:udp_multicast:exo --motors left=1,right=2 \\
        --motor-model ak80-9 --imu replay:RECORDING --duration 60 --log run.mcap --live --json
    exotraj log convert run.parquet run.mcap
"""

from __future__ import annotations

import argparse
import json
import signal
import sys

from exotraj.errors import ExotrajError


def register(sub: argparse._SubParsersAction) -> None:
    m = sub.add_parser("motor-sim", help="simulated AK motors in MIT mode on a CAN bus (for --device can:...)")
    m.add_argument("--interface", default="udp_multicast",
                   help="python-can interface (udp_multicast crosses processes; default)")
    m.add_argument("--channel", default="exo", help="bus channel (a name is mapped to a multicast group)")
    m.add_argument("--motors", default="1,2", help="motor ids, left first (default 1,2)")
    m.add_argument("--signs", default=None, help="motor sign per id, e.g. 1,-1 (default all +1)")
    m.add_argument("--motor-model", default="ak80-9", help="ak80-9 (default) or ak60-6")
    m.add_argument("--motor-firmware", default="v1")
    m.add_argument("--replay", default=None, help="recording the joints follow (trial file or folder, as replay:PATH)")
    m.add_argument("--dataset", default=None)
    m.add_argument("--plant", default=None, choices=["rigid", "interaction"],
                   help="move as the co-simulation plant (a simulated wearer tracking --replay plus the motor "
                        "torque; see exotraj run --device cosim:) instead of replaying the recording")
    m.add_argument("--advance", default="time", choices=["time", "command"],
                   help="replay: by wall time (default) or one sample per command")
    m.add_argument("--fault", action="append", default=[],
                   help="inject KIND@COMMAND[xCOUNT][:motor=ID][:code=N][:value=C][:delay=N]; KIND lost, late, "
                        "error, over_temperature, bus_error (repeatable)")
    m.add_argument("--faults", default=None, metavar="SCHEDULE",
                   help="fault schedule by time (TOML, docs/hardware.md): its motor kinds lost, late, error, "
                        "over_temperature, bus_error, wrong_length, unknown_id, silent")
    m.add_argument("--duration", type=float, default=None, help="seconds to serve (default: until interrupted)")
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=cmd_motor_sim)

    lg = sub.add_parser("log", help="run logs: convert a Parquet / CSV log to MCAP")
    lsub = lg.add_subparsers(dest="log_command", metavar="SUBCOMMAND")
    c = lsub.add_parser("convert", help="convert a .parquet / .csv run log (or a crashed run's journal) to .mcap")
    c.add_argument("src")
    c.add_argument("dst")
    c.set_defaults(func=cmd_log_convert)


def add_run_arguments(r: argparse.ArgumentParser) -> None:
    """The ``exotraj run`` options of this module (CAN device, second IMU source, live view)."""
    g = r.add_argument_group("CAN motors (--device can:INTERFACE:CHANNEL)")
    g.add_argument("--motors", default="left=1,right=2", help="motor ids per side (default left=1,right=2)")
    g.add_argument("--motor-model", default="ak80-9", help="ak80-9 (default) or ak60-6")
    g.add_argument("--motor-firmware", default="v1", help="MIT-mode layout v1 / v2 (v3 is refused)")
    g.add_argument("--motor-signs", default=None, help="hip = sign * motor, e.g. left=1,right=-1")
    g.add_argument("--motor-offsets", default=None, help="hip angle offset (rad) per side, e.g. left=0,right=0.02")
    g.add_argument("--zero-motors", action="store_true", help="set the motors' zero at start (leg held at 0)")
    g.add_argument("--motor-temp-limit", type=float, default=70.0, help="fault above this temperature (deg C)")
    g.add_argument("--can-config", default=None,
                   help="JSON file of further CAN device fields (limits overrides, reply_timeout_ticks, ...)")
    g.add_argument("--imu", default=None, help="second source of the IMU channels: tcp:HOST:PORT or replay:PATH")
    v = r.add_argument_group("live view")
    v.add_argument("--live", nargs="?", const="127.0.0.1:8765", default=None, metavar="[HOST:]PORT",
                   help="stream the log topics over a Foxglove WebSocket (default 127.0.0.1:8765)")
    v.add_argument("--live-rate", type=float, default=20.0, help="live messages per second per topic (default 20)")


def _sides(spec: str | None, what: str, default: float) -> dict[str, float]:
    from exotraj.runtime.hardware.can import parse_side_values

    vals = parse_side_values(spec, what) if spec else {}
    return {s: vals.get(s, default) for s in ("l", "r")}


def make_can_device(args: argparse.Namespace, predictor=None):
    """The CAN device of ``exotraj run`` (merged with ``--imu`` when given)."""
    from dataclasses import replace

    from exotraj.runtime.devices import open_device
    from exotraj.runtime.hardware.can import parse_motors

    motors = parse_motors(args.motors)
    signs = _sides(args.motor_signs, "--motor-signs", 1.0)
    offs = _sides(args.motor_offsets, "--motor-offsets", 0.0)
    motors = tuple(replace(m, sign=signs[m.side], offset_rad=offs[m.side]) for m in motors)
    extra = {}
    if args.can_config:
        try:
            with open(args.can_config) as f:
                extra = json.load(f)
        except (OSError, json.JSONDecodeError) as e:
            raise ExotrajError(f"--can-config {args.can_config}: cannot read JSON ({e})") from None
        if not isinstance(extra, dict):
            raise ExotrajError(f"--can-config {args.can_config}: expected a JSON object of CAN device fields")
    try:
        dev = open_device(args.device, motors=motors, model=args.motor_model, firmware=args.motor_firmware,
                          zero_on_start=args.zero_motors, temperature_limit_c=args.motor_temp_limit, **extra)
    except TypeError as e:
        raise ExotrajError(f"--can-config {args.can_config}: {e}") from None
    if not args.imu:
        return dev
    from exotraj.runtime.hardware.imu_merge import ImuMerge, imu_channels_needed

    kw = {"accept_timeout_s": args.accept_timeout} if args.imu.startswith("tcp:") else {}
    imu = open_device(args.imu, dataset=args.dataset, loop=True, **kw)
    needed = None
    if predictor is not None:
        # only what a device sends: derived inputs (hip_flexion_velocity_bd_*) are computed in the
        # loop from the motors' angle, and motor-side inputs (angle, velocity, raw velocity) come
        # from the motors
        needed = imu_channels_needed(predictor.feature_names, dev.channel_names)
    return ImuMerge(dev, imu, channels=needed)


def start_live(args: argparse.Namespace, loop):
    """The live view of ``exotraj run --live`` (started; call ``stop()`` after the run), or None."""
    if not args.live:
        return None
    from exotraj.runtime.telemetry.live import LiveView

    host, _, port = args.live.rpartition(":")
    if not port.isdigit():
        raise ExotrajError(f"--live {args.live!r}: expected [HOST:]PORT")
    view = LiveView(loop, host=host or "127.0.0.1", port=int(port), rate_hz=args.live_rate)
    view.start()
    if not args.json:
        print(f"live view: ws://{view.host}:{view.port} (Foxglove / Lichtblick: open connection)", file=sys.stderr)
    return view


def cmd_motor_sim(args: argparse.Namespace) -> int:
    from exotraj.runtime.hardware import ak_codec as ak
    from exotraj.runtime.hardware.can import open_bus
    from exotraj.runtime.hardware.motor_sim import MotorSimulator, parse_fault

    try:
        ids = [int(x) for x in args.motors.split(",") if x.strip()]
        signs = [float(x) for x in args.signs.split(",")] if args.signs else None
    except ValueError:
        raise ExotrajError(f"--motors {args.motors!r} / --signs {args.signs!r}: expected comma-separated numbers"
                           ) from None
    if signs is not None and len(signs) != len(ids):
        raise ExotrajError(f"--signs gives {len(signs)} values for {len(ids)} motors")
    if not args.replay:
        raise ExotrajError("motor-sim: give --replay RECORDING (the joints follow it, or with --plant the "
                           "simulated wearer tracks it)")
    lim = ak.limits_for(args.motor_model, args.motor_firmware)
    from exotraj.runtime.hardware.fault_schedule import load_schedule

    faults = [parse_fault(f) for f in args.fault]
    schedule = load_schedule(args.faults) if args.faults else None
    bus = open_bus(args.interface, args.channel)
    kw = dict(advance=args.advance, signs=signs, faults=faults, schedule=schedule)
    if args.plant:
        from exotraj.runtime.devices.cosim import CosimConfig, CosimDevice

        plant = CosimDevice.from_path(args.replay, dataset=args.dataset, cfg=CosimConfig(plant=args.plant))
        sim = MotorSimulator(bus, ids, lim, mode="plant", plant=plant, **kw)
    else:
        sim = MotorSimulator.from_recording(bus, ids, lim, args.replay, args.dataset, **kw)
    if not args.json:
        print(f"motor-sim: motors {ids} ({args.motor_model}) on {args.interface}:{args.channel}", file=sys.stderr)
    # the schedule's t = 0, for whoever aligns it with the run (exotraj soak reads this line)
    sim.on_motor_mode = lambda t: print(f"motor-sim: motor mode entered at {t:.6f}", file=sys.stderr, flush=True)
    signal.signal(signal.SIGTERM, lambda *_: sim.request_stop())
    try:
        stats = sim.serve(args.duration)
    except KeyboardInterrupt:
        stats = sim.stats()
    finally:
        bus.shutdown()
    print(json.dumps(stats, default=float) if args.json else
          f"received {stats['received']} frames, sent {stats['replies']} replies, lost {stats['lost']}, "
          f"late {stats['late']}, error frames {stats['error_frames']}")
    return 0 if stats["error"] is None else 1


def cmd_log_convert(args: argparse.Namespace) -> int:
    from exotraj.runtime.telemetry.log import parquet_to_mcap

    if not str(args.dst).endswith(".mcap"):
        raise ExotrajError(f"log convert: the output must end in .mcap, got {args.dst!r}")
    try:
        n = parquet_to_mcap(args.src, args.dst)
    except FileNotFoundError:
        raise ExotrajError(f"log convert: {args.src}: no such log (nor a crashed run's journal)") from None
    print(f"{args.dst}: {n} messages")
    return 0
