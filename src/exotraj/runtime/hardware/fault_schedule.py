"""A schedule of injected faults by time, for the simulated motors and the simulated IMU link.

One TOML file serves both simulators (``exotraj motor-sim --faults FILE`` takes the motor kinds,
``exotraj tcp-sim --faults FILE`` the IMU kinds, each ignoring the other's)::

    # t = 0: the host's first enter-motor-mode frame (motor-sim) / the first IMU frame (tcp-sim)
    [[fault]]
    at_s = 60.0          # start (s)
    kind = "lost"        # see KINDS
    duration_s = 0.5     # how long it lasts (s)
    motor = 1            # motor kinds: one motor id (default: every motor)
    code = 2             # error: the error code in the replies
    value = 90.0         # over_temperature: deg C in the replies; imu_jump: added to the IMU channels
    delay = 3            # late: replies held back this many commands

Kinds: motor side ``lost`` (no reply), ``late`` (replies held back ``delay`` commands),
``error`` (error ``code``), ``over_temperature`` (temperature ``value``), ``bus_error`` (an error
frame instead of the reply), ``wrong_length`` (a 6-byte frame to the host besides each reply),
``unknown_id`` (besides each reply, one frame from an identifier that is no node of the device
and one reply naming a motor id the device does not have), ``silent`` (the motor answers
nothing, special frames included); IMU side ``imu_silent`` (no IMU frame) and ``imu_jump`` (the
accelerometer and gyroscope channels offset by ``value``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path

from exotraj.errors import ConfigError
from exotraj.validation import read_toml

MOTOR_KINDS = ("lost", "late", "error", "over_temperature", "bus_error", "wrong_length", "unknown_id", "silent")
IMU_KINDS = ("imu_silent", "imu_jump")
KINDS = MOTOR_KINDS + IMU_KINDS
_FIELDS = ("at_s", "kind", "duration_s", "motor", "code", "value", "delay")


@dataclass(frozen=True)
class ScheduledFault:
    at_s: float
    kind: str
    duration_s: float = 0.5
    motor: int | None = None
    code: int = 2
    value: float | None = None  # None: 90 deg C (over_temperature), 200 (imu_jump)
    delay: int = 3

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"fault kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if not self.at_s >= 0 or not self.duration_s > 0:
            raise ConfigError(f"fault {self.kind} at {self.at_s} s: at_s must be >= 0 and duration_s > 0 "
                              f"(got duration {self.duration_s})")
        if self.delay < 1:
            raise ConfigError(f"fault late at {self.at_s} s: delay must be >= 1 command, got {self.delay}")

    @property
    def end_s(self) -> float:
        return self.at_s + self.duration_s

    @property
    def target(self) -> str:
        return "imu" if self.kind in IMU_KINDS else "motor"

    def active(self, t_s: float, motor_id: int | None = None) -> bool:
        return (self.at_s <= t_s < self.end_s
                and (motor_id is None or self.motor is None or self.motor == motor_id))

    def amount(self) -> float:
        """The kind's magnitude: ``value`` or its default."""
        if self.value is not None:
            return float(self.value)
        return 90.0 if self.kind == "over_temperature" else 200.0


@dataclass(frozen=True)
class FaultSchedule:
    faults: tuple[ScheduledFault, ...] = ()

    def of(self, target: str) -> tuple[ScheduledFault, ...]:
        """The faults one simulator injects (``motor`` or ``imu``)."""
        return tuple(f for f in self.faults if f.target == target)

    def scaled(self, factor: float) -> "FaultSchedule":
        """The same sequence with start times multiplied by ``factor`` (durations kept)."""
        return FaultSchedule(tuple(replace(f, at_s=f.at_s * factor) for f in self.faults))

    def to_toml(self, header: str = "") -> str:
        out = [f"# {line}" for line in header.splitlines()] if header else []
        for f in self.faults:
            out.append("\n[[fault]]")
            for k, v in asdict(f).items():
                if v is None or (k in ("code", "delay", "value") and not _uses(f.kind, k)):
                    continue
                out.append(f"{k} = {v!r}" if not isinstance(v, str) else f'{k} = "{v}"')
        return "\n".join(out).lstrip("\n") + "\n"


def _uses(kind: str, key: str) -> bool:
    return {"code": kind == "error", "delay": kind == "late",
            "value": kind in ("over_temperature", "imu_jump")}[key]


def load_schedule(path: str | Path) -> FaultSchedule:
    """Read a schedule file (TOML, ``[[fault]]`` tables, the module doc's format)."""
    raw = read_toml(path, f"--faults {path}")
    rows = raw.get("fault", [])
    if set(raw) - {"fault"} or not isinstance(rows, list):
        raise ConfigError(f"--faults {path}: expected only [[fault]] tables, got keys {sorted(raw)}")
    faults = []
    for i, row in enumerate(rows):
        bad = set(row) - set(_FIELDS)
        if bad or "at_s" not in row or "kind" not in row:
            raise ConfigError(f"--faults {path}: fault {i + 1}: needs at_s and kind, may have "
                              f"{', '.join(_FIELDS[2:])}; unknown key(s) {sorted(bad)}" if bad else
                              f"--faults {path}: fault {i + 1}: needs at_s and kind")
        try:
            faults.append(ScheduledFault(**row))
        except (ConfigError, TypeError) as e:
            raise ConfigError(f"--faults {path}: fault {i + 1}: {e}") from None
    return FaultSchedule(tuple(sorted(faults, key=lambda f: f.at_s)))


def soak_schedule(cycles: int = 2, spacing_s: float = 90.0, first_s: float = 60.0,
                  motor_ids: tuple[int, int] = (1, 2)) -> FaultSchedule:
    """Every kind once per cycle, one fault every ``spacing_s`` from ``first_s``: transient kinds
    and latching kinds alternate, so that no minute holds more automatic re-arms than the policy
    allows; the two motors take turns."""
    order = ("lost", "error", "late", "wrong_length", "silent", "over_temperature", "imu_silent", "bus_error",
             "imu_jump", "unknown_id")
    duration = {"lost": 0.3, "late": 1.0, "error": 0.5, "over_temperature": 2.0, "bus_error": 0.2,
                "wrong_length": 2.0, "unknown_id": 2.0, "silent": 1.0, "imu_silent": 1.0, "imu_jump": 0.05}
    faults, t = [], first_s
    for c in range(cycles):
        for j, kind in enumerate(order):
            motor = motor_ids[(c + j) % 2] if kind in MOTOR_KINDS else None
            faults.append(ScheduledFault(at_s=round(t, 3), kind=kind, duration_s=duration[kind], motor=motor))
            t += spacing_s
    return FaultSchedule(tuple(faults))
