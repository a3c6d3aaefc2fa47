"""A soak run: the 200 Hz loop over CAN for a long time, with faults injected on a schedule.

Three processes, as on a bench: ``exotraj motor-sim`` (two simulated AK motors on the
``udp_multicast`` bus, following a recording, with the schedule's motor faults), ``exotraj run``
(the loop on ``--device can:...`` with the IMU channels from ``--imu tcp:...``, an MCAP log) and
``exotraj tcp-sim`` (the IMU link: the same recording streamed over TCP, with the schedule's IMU
faults). An operator's re-arm (``SIGUSR1`` to the run) follows each fault of a latching kind
``rearm_after_s`` after its end. Afterwards every injected fault is matched with what the loop
reported (:data:`EXPECTED`), and the MCAP log is read back one message at a time:

- per fault kind: injected, detected, faded to zero within ``fade_s`` of detection (the
  policy's 100 ms), re-armed (automatically or by the operator), latched;
- torque within the limit at every tick, ticks logged per topic against ticks run;
- resident memory when the ticks started and when they ended, tick p99, deadline misses by cause.

The schedule's t = 0 is when each simulator started (motor mode entered / the first IMU frame);
both print that instant and the loop reports its tick 0 in Unix time, so a fault at ``at_s``
falls on tick ``round((t0_sim + at_s - t0_run) / dt)``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from exotraj.errors import ExotrajError
from exotraj.runtime.hardware.fault_schedule import FaultSchedule, soak_schedule

#: injected kind -> (the fault kinds the loop may report for it, the class the policy gives it);
#: no kinds: frames that must be counted and ignored, no fault
EXPECTED: dict[str, tuple[frozenset, str | None]] = {
    "lost": (frozenset({"can_reply_late", "can_reply_lost", "sensor_stale"}), "transient"),
    "late": (frozenset({"can_reply_late", "can_reply_lost", "sensor_stale"}), "transient"),
    "silent": (frozenset({"can_reply_late", "sensor_stale"}), "transient"),
    "error": (frozenset({"can_motor_error"}), "latching"),
    "over_temperature": (frozenset({"can_over_temperature"}), "latching"),
    "bus_error": (frozenset({"can_bus_error"}), "latching"),
    "imu_silent": (frozenset({"imu_stale"}), "transient"),
    "imu_jump": (frozenset({"sensor_range", "sensor_jump"}), "transient"),
    "wrong_length": (frozenset(), None),
    "unknown_id": (frozenset(), None),
}
#: the CAN device's counter of the frames an ignored kind puts on the bus
COUNTER = {"wrong_length": "wrong_length_frames", "unknown_id": "unknown_id_frames"}
PER_TICK_TOPICS = ("/exo/sensors", "/exo/state", "/exo/reference", "/exo/torque", "/exo/timing", "/exo/solver",
                   "/exo/safety")


@dataclass(frozen=True)
class SoakConfig:
    model: str  # RUN_DIR (or fake:extrapolate)
    replay: str  # recording the motors and the IMU link follow
    duration_s: float = 1800.0
    schedule: FaultSchedule = field(default_factory=soak_schedule)
    out_dir: str = "runs/soak"
    channel: str | None = None  # udp_multicast channel (None: one of this run's own)
    rearm_after_s: float = 3.0  # the operator re-arms a latched fault this long after the fault ended
    detect_margin_s: float = 0.5  # a report counts for a fault up to this long after its end
    run_args: tuple[str, ...] = ()  # further `exotraj run` flags
    exe: tuple[str, ...] = ()  # the exotraj command (default: this interpreter's)
    # SCHED_FIFO priorities (None: normal scheduling): the simulators stand in for firmware and a
    # sensor board, which host load does not delay; the loop's is `exotraj run --rt-priority`
    sim_rt_priority: int | None = None
    rt_priority: int | None = None

    def __post_init__(self) -> None:
        if not self.duration_s > 0:
            raise ExotrajError(f"soak: duration must be > 0 s, got {self.duration_s}")
        late = [f for f in self.schedule.faults if f.end_s + self.detect_margin_s > self.duration_s]
        if late:
            raise ExotrajError(f"soak: {len(late)} fault(s) of the schedule end after the {self.duration_s:.0f} s "
                               f"run, the first {late[0].kind} at {late[0].at_s} s")


def _exe(cfg: SoakConfig) -> list[str]:
    if cfg.exe:
        return list(cfg.exe)
    here = Path(sys.executable).parent / "exotraj"
    return [str(here)] if here.exists() else [sys.executable, "-m", "exotraj.cli"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Proc:
    """A child process whose stderr is watched for one ``... at|from UNIX`` line (its t = 0)."""

    def __init__(self, name: str, argv: list[str], out: Path, marker: str) -> None:
        self.name, self.marker, self.t0_unix = name, marker, None
        self.stdout_path, self.stderr_path = out / f"{name}.json", out / f"{name}.log"
        self._stdout = open(self.stdout_path, "w")
        self._stderr = open(self.stderr_path, "w")
        self.p = subprocess.Popen(argv, stdout=self._stdout, stderr=subprocess.PIPE, text=True)
        self._t = threading.Thread(target=self._watch, daemon=True)
        self._t.start()

    def _watch(self) -> None:
        for line in self.p.stderr:
            self._stderr.write(line)
            self._stderr.flush()
            if self.t0_unix is None and self.marker in line:
                try:
                    self.t0_unix = float(line.rsplit(" ", 1)[1])
                except ValueError:
                    pass

    def finish(self, timeout: float, terminate: bool = True) -> dict | None:
        if terminate and self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
        try:
            self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait(5)
        self._t.join(5)
        self._stdout.close()
        self._stderr.close()
        text = self.stdout_path.read_text().strip()
        try:
            return json.loads(text.splitlines()[-1]) if text else None
        except json.JSONDecodeError:
            return None


def run_soak(cfg: SoakConfig, progress=None) -> dict:
    """Run the three processes for ``cfg.duration_s`` and return :func:`analyze`'s report."""
    say = progress or (lambda s: print(s, file=sys.stderr, flush=True))
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sched_path = out / "schedule.toml"
    sched_path.write_text(cfg.schedule.to_toml("fault schedule of exotraj soak (t = 0: each simulator's start)"))
    mcap = out / "soak.mcap"
    channel = cfg.channel or f"soak{os.getpid()}"
    port = _free_port()
    exe = _exe(cfg)
    sim_exe = (["chrt", "-f", str(cfg.sim_rt_priority)] if cfg.sim_rt_priority else []) + exe
    loop_rt = ["--rt-priority", str(cfg.rt_priority)] if cfg.rt_priority else []
    spare = 60.0  # the simulators outlive the run
    motors = _Proc("motor_sim", [*sim_exe, "motor-sim", "--interface", "udp_multicast", "--channel", channel,
                                 "--motors", "1,2", "--replay", cfg.replay, "--faults", str(sched_path),
                                 "--duration", f"{cfg.duration_s + spare:.0f}", "--json"], out,
                   "motor mode entered at")
    run = imu = None
    rearms: list[dict] = []
    try:
        run = _Proc("run", [*exe, "run", "--model", cfg.model, "--device", f"can:udp_multicast:{channel}",
                            "--motors", "left=1,right=2", "--imu", f"tcp:127.0.0.1:{port}",
                            "--duration", f"{cfg.duration_s:g}", "--log", str(mcap), "--json", *loop_rt, *cfg.run_args],
                    out, "\0")
        imu = _Proc("imu_sim", [*sim_exe, "tcp-sim", "--port", str(port), "--replay", cfg.replay, "--duration",
                                f"{cfg.duration_s + spare:.0f}", "--connect-timeout", "120", "--faults",
                                str(sched_path), "--json"], out, "streaming from")
        latching = [f for f in cfg.schedule.of("motor") if EXPECTED[f.kind][1] == "latching"]
        due = sorted(f.end_s + cfg.rearm_after_s for f in latching)
        t_start, last_report = time.monotonic(), 0.0
        deadline = t_start + cfg.duration_s + 300.0
        while run.p.poll() is None:
            time.sleep(0.05)
            now = time.monotonic()
            if motors.t0_unix is not None:
                t = time.time() - motors.t0_unix
                while due and t >= due[0]:
                    run.p.send_signal(signal.SIGUSR1)  # the operator's re-arm
                    rearms.append({"t_s": round(t, 3), "t_unix": time.time()})
                    due.pop(0)
                if now - last_report >= 60.0:
                    last_report = now
                    n = sum(f.at_s <= t for f in cfg.schedule.faults)
                    say(f"soak: {t / 60:.1f} of {cfg.duration_s / 60:.1f} min, {n} of "
                        f"{len(cfg.schedule.faults)} faults injected, {len(rearms)} operator re-arm(s)")
            if now > deadline:
                run.p.kill()
                raise ExotrajError(f"soak: the run did not end within {cfg.duration_s + 300:.0f} s")
    finally:
        summary = run.finish(60, terminate=False) if run is not None else None
        imu_stats = imu.finish(30) if imu is not None else None
        motor_stats = motors.finish(30)
    if summary is None:
        raise ExotrajError(f"soak: the run printed no summary (see {run.stderr_path})")
    t0 = {"run": summary.get("t0_unix"), "motor": motors.t0_unix or (motor_stats or {}).get("t0_unix"),
          "imu": imu.t0_unix or (imu_stats or {}).get("t0_unix")}
    report = analyze(summary, motor_stats or {}, imu_stats or {}, cfg.schedule, mcap, t0, cfg.detect_margin_s)
    report["operator_rearms_sent"] = rearms
    report["config"] = {"model": cfg.model, "replay": cfg.replay, "duration_s": cfg.duration_s,
                        "rearm_after_s": cfg.rearm_after_s, "run_args": list(cfg.run_args),
                        "sim_rt_priority": cfg.sim_rt_priority, "rt_priority": cfg.rt_priority,
                        "schedule": str(sched_path), "mcap": str(mcap)}
    return report


def read_log_columns(mcap: Path, columns: dict[str, tuple[str, ...]]) -> tuple[dict, dict]:
    """Message counts per topic and the wanted fields per tick (``columns``: topic -> fields),
    reading the MCAP file one message at a time."""
    from exotraj.runtime.telemetry.mcap_log import iter_mcap

    counts: dict[str, int] = {}
    cols: dict[str, list] = {f: [] for fs in columns.values() for f in fs}
    for what, topic, val in iter_mcap(mcap):
        if what == "channel":
            counts.setdefault(topic, 0)
        elif what == "message":
            counts[topic] = counts.get(topic, 0) + 1
            fs = columns.get(topic)
            if fs:
                msg = json.loads(val[1])
                for f in fs:  # one message per tick, in tick order: row k is tick k
                    v = msg.get(f)
                    cols[f].append(math.nan if v is None else v)
    return counts, {k: np.asarray(v, dtype=np.float64) for k, v in cols.items()}


def _tick_of(t0_sim, wall: np.ndarray, at_s: float) -> int | None:
    """The first tick that ran at or after ``t0_sim + at_s`` (Unix time), from each tick's wall time."""
    if t0_sim is None or not len(wall):
        return None
    return int(np.searchsorted(wall, t0_sim + at_s))


def match_faults(schedule: FaultSchedule, faults: list[dict], t0: dict, wall: np.ndarray, dt: float,
                 margin_s: float) -> list[dict]:
    """Each injected fault with the loop's first report of an expected kind in its window
    (from its tick to ``margin_s`` after its end), and whether it faded, cleared, latched.
    ``wall``: each tick's start in Unix time (a loaded machine skips releases: a fault at wall
    time T then falls on an earlier tick than ``T / dt``)."""
    used: set[int] = set()
    rows, windows = [], []
    for f in schedule.faults:
        kinds, cls = EXPECTED[f.kind]
        start = _tick_of(t0["imu" if f.target == "imu" else "motor"], wall, f.at_s)
        row = {"kind": f.kind, "at_s": f.at_s, "duration_s": f.duration_s, "motor": f.motor, "tick": start,
               "expected": sorted(kinds), "expected_class": cls, "detected": None}
        if start is not None:
            end = int(_tick_of(t0["imu" if f.target == "imu" else "motor"], wall, f.end_s + margin_s))
            windows.append((start - 1, end))
        if start is not None and kinds:
            for i, e in enumerate(faults):
                if i not in used and e["kind"] in kinds and start - 1 <= e["tick"] <= end:
                    used.add(i)
                    row["detected"] = {k: e.get(k) for k in ("tick", "kind", "class", "cleared_tick", "cleared_by",
                                                             "latched_by", "reason")}
                    row["detection_ticks"] = e["tick"] - start
                    break
        rows.append(row)
    for i, e in enumerate(faults):  # the rest: a consequence inside a window, or nothing injected explains it
        if i not in used:
            e["during_injected"] = any(a <= e["tick"] <= b for a, b in windows)
            e["unmatched"] = not e["during_injected"]
    return rows


def analyze(summary: dict, motor_stats: dict, imu_stats: dict, schedule: FaultSchedule, mcap: Path, t0: dict,
            margin_s: float = 0.5) -> dict:
    """The soak's report from the run's summary, the simulators' stats and the MCAP log."""
    dt = summary["timing"]["dt"]
    fade_ticks = int(math.ceil(summary["fault_policy"]["fade_s"] / dt - 1e-9))
    counts, log = read_log_columns(mcap, {"/exo/torque": ("torque_l", "torque_r"), "/exo/sensors": ("t_s",)})
    tq = np.c_[log["torque_l"], log["torque_r"]] if len(log["torque_l"]) else np.zeros((0, 2))
    ticks = summary["ticks"]
    limit = summary["torque_limit_nm"]
    faults = [dict(e) for e in summary.get("faults", [])]
    # t_s: each tick's clock time since tick 0 (skipped releases included), so tick k ran at t0 + t_s[k]
    wall = t0["run"] + log["t_s"] if t0["run"] is not None else np.zeros(0)
    rows = match_faults(schedule, faults, t0, np.maximum.accumulate(wall) if len(wall) else wall, dt, margin_s)
    for r in rows:
        d = r["detected"]
        if d is None:
            continue
        k = d["tick"]
        seg = np.abs(tq[k:k + fade_ticks + 1]).max(axis=1) if k < len(tq) else np.zeros(0)
        zero = np.flatnonzero(seg == 0.0)
        r["faded_ms"] = round(float(zero[0]) * dt * 1e3, 1) if len(zero) else None
        r["faded_in_time"] = bool(len(zero))
    can = summary.get("can", {})
    by_kind = {}
    for r in rows:
        b = by_kind.setdefault(r["kind"], {"injected": 0, "detected": 0, "faded_in_time": 0, "rearmed_auto": 0,
                                           "rearmed_operator": 0, "latched": 0, "max_detection_ms": None,
                                           "expected_class": r["expected_class"]})
        b["injected"] += 1
        d = r["detected"]
        if d is not None:
            b["detected"] += 1
            b["faded_in_time"] += bool(r.get("faded_in_time"))
            b["latched"] += d["class"] == "latching"
            if d["cleared_tick"] is not None:
                b["rearmed_auto" if d["cleared_by"] == "auto" else "rearmed_operator"] += 1
            ms = r["detection_ticks"] * dt * 1e3
            b["max_detection_ms"] = round(max(ms, b["max_detection_ms"] or 0.0), 1)
    for kind, counter in COUNTER.items():
        if kind in by_kind:
            sent = motor_stats.get("injected", {}).get(kind, 0)
            seen = can.get(counter, 0)
            b = by_kind[kind]
            b.update(frames_injected=sent, frames_counted=seen, ignored=seen == sent and sent > 0)
            b["detected"] = b["injected"] if b["ignored"] else 0  # counted (and no fault raised for them)
    unmatched = [e for e in faults if e.get("unmatched")]
    topics = {t: {"logged": n, "expected": ticks if t in PER_TICK_TOPICS else
                  (summary["predictions"] if t == "/exo/prediction" else None)} for t, n in sorted(counts.items())}
    over = int((np.abs(tq) > limit + 1e-9).any(axis=1).sum()) if len(tq) else 0
    return {
        "ticks": ticks, "duration_s": summary["duration_s"], "wall_s": summary["wall_s"],
        "faults_injected": len(rows), "faults_detected": sum(r["detected"] is not None for r in rows)
        + sum(by_kind[k]["detected"] for k in COUNTER if k in by_kind),
        "by_kind": by_kind, "faults": rows, "unmatched_faults": unmatched,
        "other_faults_during_injected": [e for e in faults if e.get("during_injected")],
        "torque": {"limit_nm": limit, "max_abs_nm": float(np.abs(tq).max()) if len(tq) else 0.0,
                   "ticks_over_limit": over, "ticks_logged": int(len(tq)), "non_finite": int((~np.isfinite(tq)).sum())},
        "topics": topics, "ticks_lost": {t: v["expected"] - v["logged"] for t, v in topics.items()
                                         if v["expected"] is not None},
        "resident_memory_mb": summary.get("resident_memory_mb"),
        "tick_ms": summary.get("tick_ms"), "deadline_misses": summary.get("deadline_misses"),
        "deadline_miss_causes": summary.get("deadline_miss_causes"),
        "assisted_fraction": summary.get("assisted_fraction"), "rearms": summary.get("rearms"),
        "can": {k: can.get(k) for k in ("frames_sent", "frames_received", "replies", "lost_replies", "late_replies",
                                        "missing_ticks", "bus_errors", "other_frames", "wrong_length_frames",
                                        "unknown_id_frames", "over_temperature", "error_codes")},
        "imu": {k: imu_stats.get(k) for k in ("sent", "silent_frames", "jumped_frames", "error")},
        "motor_sim": {k: motor_stats.get(k) for k in ("received", "replies", "lost", "late", "error_frames",
                                                      "injected", "silent", "error")},
        "t0_unix": t0,
    }


def ok(report: dict) -> bool:
    """Every injected fault detected (or counted and ignored), faded in time and handled as its class
    says; torque within the limit at every tick; nothing lost from the log."""
    for r in report["faults"]:
        kinds, cls = EXPECTED[r["kind"]]
        if kinds and (r["detected"] is None or not r.get("faded_in_time") or r["detected"]["cleared_tick"] is None):
            return False
    return (all(b["detected"] == b["injected"] for b in report["by_kind"].values())
            and report["torque"]["ticks_over_limit"] == 0 and report["torque"]["non_finite"] == 0
            and all(v == 0 for v in report["ticks_lost"].values()))


def markdown(report: dict) -> str:
    """The soak's tables (Markdown)."""
    lines = ["| fault kind | class | injected | detected | faded within fade_s | re-armed (auto / operator) | "
             "latched | slowest detection (ms) |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for kind, b in report["by_kind"].items():
        det = (f"{b['detected']} (frames {b['frames_counted']} counted of {b['frames_injected']} sent, ignored)"
               if kind in COUNTER else str(b["detected"]))
        lines.append(f"| {kind} | {b['expected_class'] or 'none (ignored)'} | {b['injected']} | {det} | "
                     f"{b['faded_in_time'] if kind not in COUNTER else '-'} | {b['rearmed_auto']} / "
                     f"{b['rearmed_operator']} | {b['latched']} | {b['max_detection_ms'] if kind not in COUNTER else '-'} |")
    t = report["torque"]
    mem = report.get("resident_memory_mb") or {}
    tick = report.get("tick_ms") or {}
    lines += ["", "| | |", "| --- | --- |",
              f"| ticks | {report['ticks']} ({report['duration_s']:.1f} s, wall {report['wall_s']:.1f} s) |",
              f"| torque | max abs {t['max_abs_nm']:.3f} N m (limit {t['limit_nm']}), {t['ticks_over_limit']} ticks "
              f"over the limit, {t['non_finite']} non-finite |",
              f"| ticks lost from the log | {report['ticks_lost']} |",
              f"| resident memory (MiB) | start {mem.get('start')}, end {mem.get('end')}, peak {mem.get('peak')} |",
              f"| tick | p50 {tick.get('p50')} / p99 {tick.get('p99')} / max {tick.get('max')} ms |",
              f"| deadline misses | {report['deadline_misses']}: {report['deadline_miss_causes']} |",
              f"| assisted | {100 * (report.get('assisted_fraction') or 0):.2f} % of ticks |",
              f"| further reports inside an injected fault's window | "
              f"{len(report['other_faults_during_injected'])} |",
              f"| faults outside every injected fault's window | {len(report['unmatched_faults'])}"
              + (": " + ", ".join(f"{e['kind']} at tick {e['tick']}" for e in report["unmatched_faults"][:8])
                 if report["unmatched_faults"] else "") + " |"]
    return "\n".join(lines) + "\n"
