"""Validated configuration of the run-time loop (safety limits, timing, workers, logging)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

from exotraj.errors import ConfigError
from exotraj.timing import Timing


def _pos(name: str, v: float, allow_zero: bool = False) -> None:
    if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ConfigError(f"{name} must be a finite number {'>= 0' if allow_zero else '> 0'}, got {v!r}")


@dataclass(frozen=True)
class SafetyConfig:
    """The always-on safety layer (device limits from SPEC section 6: 9 N m continuous, 22 N m peak).

    - Hard clamp: ``torque_limit_nm`` = min(peak, MPC bound, optional user limit).
    - Continuous rating: a moving RMS (time constant ``thermal_tau_s``; 0 disables) above
      ``continuous_torque_nm`` lowers the clamp to the continuous rating (slewed at the rate limit)
      until the RMS falls below 90 % of it.
    - ``rate_limit_nm_s``: the largest torque change per second of the output.
    - Faults (sensor NaN/Inf/out of range/jump/stale, worker crash or late, controller NaN,
      stop request) fade the torque to zero within ``fade_s`` (``fade_shape`` linear or cosine).
      ``ramp_in_s``: torque is scaled up from 0 over this time when assistance starts.
    - Fault policy (:mod:`exotraj.runtime.faults`): a *transient* fault clears once its cause has
      been absent for ``clear_s`` (no fault report and every sensor frame usable for that long),
      and assistance ramps back in; at most ``max_rearms_per_minute`` such automatic re-arms in
      any 60 s window (0: none), after which the next transient fault latches. A *latching*
      fault needs an operator's re-arm. ``latch_all``: every fault latches (the behaviour before
      the policy).
    """

    continuous_torque_nm: float = 9.0
    peak_torque_nm: float = 22.0
    mpc_torque_nm: float = 15.0
    user_torque_nm: float | None = None
    thermal_tau_s: float = 2.0
    rate_limit_nm_s: float = 500.0
    fade_s: float = 0.1
    fade_shape: str = "cosine"
    ramp_in_s: float = 0.2
    stale_timeout_s: float = 0.02
    angle_range_rad: float = 2.0
    velocity_range_rad_s: float = 30.0
    gyro_range_rad_s: float = 35.0
    accel_range_m_s2: float = 160.0
    angle_jump_rad: float = 0.3
    inference_timeout_s: float = 0.25
    clear_s: float = 0.5
    max_rearms_per_minute: int = 6
    latch_all: bool = False

    def __post_init__(self) -> None:
        for name in ("continuous_torque_nm", "peak_torque_nm", "mpc_torque_nm", "rate_limit_nm_s", "fade_s",
                     "stale_timeout_s", "angle_range_rad", "velocity_range_rad_s", "gyro_range_rad_s",
                     "accel_range_m_s2", "angle_jump_rad", "inference_timeout_s"):
            _pos(f"safety.{name}", getattr(self, name))
        _pos("safety.thermal_tau_s", self.thermal_tau_s, allow_zero=True)
        _pos("safety.ramp_in_s", self.ramp_in_s, allow_zero=True)
        _pos("safety.clear_s", self.clear_s)
        if isinstance(self.max_rearms_per_minute, bool) or not isinstance(self.max_rearms_per_minute, int) \
                or self.max_rearms_per_minute < 0:
            raise ConfigError("safety.max_rearms_per_minute must be an integer >= 0 (0: every fault latches), "
                              f"got {self.max_rearms_per_minute!r}")
        if not isinstance(self.latch_all, bool):
            raise ConfigError(f"safety.latch_all must be True or False, got {self.latch_all!r}")
        if self.user_torque_nm is not None:
            _pos("safety.user_torque_nm", self.user_torque_nm)
        if self.fade_shape not in ("linear", "cosine"):
            raise ConfigError(f"safety.fade_shape must be 'linear' or 'cosine', got {self.fade_shape!r}")
        if self.continuous_torque_nm > self.peak_torque_nm:
            raise ConfigError(f"safety.continuous_torque_nm ({self.continuous_torque_nm}) exceeds the peak "
                              f"({self.peak_torque_nm})")
        # The fade must not be slowed by the rate limit, or it would not reach zero in fade_s.
        slope = (math.pi / 2 if self.fade_shape == "cosine" else 1.0) * self.torque_limit_nm / self.fade_s
        if self.rate_limit_nm_s < slope:
            raise ConfigError(
                f"safety.rate_limit_nm_s ({self.rate_limit_nm_s}) is below the fade's steepest slope "
                f"({slope:.1f} N m/s for {self.torque_limit_nm} N m in {self.fade_s} s, {self.fade_shape}): "
                "raise the rate limit or lengthen fade_s")

    @property
    def torque_limit_nm(self) -> float:
        lims = [self.peak_torque_nm, self.mpc_torque_nm]
        if self.user_torque_nm is not None:
            lims.append(self.user_torque_nm)
        return float(min(lims))

    def to_dict(self) -> dict:
        return asdict(self)


#: the swap blends: along rows (off: it made the MPC chatter) and over ticks (every row), chosen
#: in the co-simulated loop on a validation subject (README, docs/results/cosim.md)
DEFAULT_BLEND_ROWS = 0
DEFAULT_BLEND_TICKS = 10


@dataclass(frozen=True)
class RuntimeConfig:
    """The run-time loop.

    - ``duration_s``: stop after this many seconds of loop time (None: when the device ends).
    - ``realtime``: pace ticks on the monotonic clock; otherwise virtual time, as fast as possible.
    - ``inference_latency_s``: on the virtual clock, the latency an inference "takes" (None: the
      measured compute time), so late-prediction logic is deterministic.
    - ``controller`` / ``controller_config``: passed to ``make_controller``.
    - ``session_reset``: a new session in the sensor stream (the next trial of a replay) restarts
      calibration, observation and prediction (torque held at zero until predictions resume).
    - ``rearm_on_session``: a fault still held (other than a stop request) is cleared at the next
      session boundary of the stream, once torque has faded out: for replays of independent
      trials, where a new trial is a fresh start; never on a real device's single session.
    - ``stop_on_fault``: after a latched fault has faded torque to zero, stop the loop (otherwise
      it keeps reading and logging with zero torque until the end).
    - ``switch_interval_s``: Python's GIL switch interval while the loop runs, so the I/O tick gets
      the interpreter back quickly from the inference thread.
    - ``pin_cpus``: pin the tick thread to CPU 0 and inference to the others, where supported.
    - ``inference_process``: on the real clock, run inference in its own process (when the model
      can be loaded again by path), so the tick never shares the interpreter lock with it.
    - ``rt_priority``: run the tick thread under SCHED_FIFO at this priority (1-99) where the OS
      allows it (Linux, privileges); None: normal scheduling. Restored when the run ends.
    - ``inference_threads``: torch intra-op threads in the inference worker (None: leave as is).
    - ``blend_rows``: cross-fade each new prediction in from the active one over this many rows;
      ``blend_ticks``: over this many ticks, every row alike (:mod:`exotraj.runtime.schedule`;
      both 0: the paper's plain swap).
    - ``table_columns``: what of each tick's row the loop keeps in memory for the run's end:
      ``"all"`` (what the evaluations that read the run's table need) or ``"summary"`` (only the
      columns of the summary, about a quarter of the row: long runs, whose log holds every column).
    """

    timing: Timing = field(default_factory=Timing)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    duration_s: float | None = None
    realtime: bool = False
    controller: str = "mpc"
    controller_config: dict | None = None
    inference_latency_s: float | None = None
    log_path: str | None = None
    log_flush_s: float = 1.0
    session_reset: bool = True
    stop_on_fault: bool = False
    rearm_on_session: bool = False
    max_frame_backlog: int = 2
    switch_interval_s: float | None = 0.0002
    pin_cpus: bool = True
    inference_threads: int | None = 1
    rt_priority: int | None = None
    inference_process: bool = True
    noise: str = "zero"
    nfe: int | None = None
    blend_rows: int = DEFAULT_BLEND_ROWS
    blend_ticks: int = DEFAULT_BLEND_TICKS
    table_columns: str = "all"

    def __post_init__(self) -> None:
        if self.duration_s is not None:
            _pos("duration_s", self.duration_s)
        if self.inference_latency_s is not None:
            _pos("inference_latency_s", self.inference_latency_s, allow_zero=True)
        _pos("log_flush_s", self.log_flush_s)
        if self.log_flush_s > 1.0:
            raise ConfigError(f"log_flush_s must be <= 1 s (a crash may lose at most 1 s), got {self.log_flush_s}")
        if not isinstance(self.max_frame_backlog, int) or self.max_frame_backlog < 1:
            raise ConfigError(f"max_frame_backlog must be an integer >= 1, got {self.max_frame_backlog!r}")
        if self.switch_interval_s is not None:
            _pos("switch_interval_s", self.switch_interval_s)
        if self.inference_threads is not None and (not isinstance(self.inference_threads, int)
                                                   or self.inference_threads < 1):
            raise ConfigError(f"inference_threads must be an integer >= 1 or None, got {self.inference_threads!r}")
        if self.rt_priority is not None and (not isinstance(self.rt_priority, int) or not 1 <= self.rt_priority <= 99):
            raise ConfigError(f"rt_priority must be an integer in 1..99 or None, got {self.rt_priority!r}")
        for name in ("blend_rows", "blend_ticks"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise ConfigError(f"{name} must be an integer >= 0 (0: the paper's plain swap), got {v!r}")
        if self.table_columns not in ("all", "summary"):
            raise ConfigError(f"table_columns must be 'all' or 'summary', got {self.table_columns!r}")
        if self.log_path is not None and not str(self.log_path).endswith((".parquet", ".csv", ".mcap")):
            raise ConfigError(f"log path must end in .parquet, .csv or .mcap, got {self.log_path!r}")

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["timing"] = self.timing.to_dict()
        d["safety"] = self.safety.to_dict()
        return d
