"""Units a device log may use, and their conversion to the SI units of the canonical channels.

Each unit has a dimension (``angle``, ``angular_velocity``, ``acceleration``, ``torque``,
``time``, ``dimensionless``) and a factor to the SI unit of that dimension; a mapped column
may only feed a channel of the same dimension (a ``deg`` column cannot become a ``_rad_s``
channel). Several spellings name one unit (``deg/s`` = ``deg_s`` = ``dps``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from exotraj.data.channels import unit_of
from exotraj.errors import ConfigError

G = 9.80665  # m/s^2 per g (standard gravity)
DEG = math.pi / 180.0  # rad per degree


@dataclass(frozen=True)
class Unit:
    name: str
    dimension: str
    factor: float  # multiply by this to get the SI unit of the dimension


_TABLE: tuple[tuple[tuple[str, ...], str, float], ...] = (
    (("rad",), "angle", 1.0),
    (("deg", "degree", "degrees"), "angle", DEG),
    (("rad/s", "rad_s", "rps"), "angular_velocity", 1.0),
    (("deg/s", "deg_s", "dps"), "angular_velocity", DEG),
    (("m/s^2", "m_s2", "m/s2"), "acceleration", 1.0),
    (("g",), "acceleration", G),
    (("mg",), "acceleration", G * 1e-3),
    (("N m", "Nm", "N*m"), "torque", 1.0),
    (("N mm", "Nmm"), "torque", 1e-3),
    (("s", "sec"), "time", 1.0),
    (("ms",), "time", 1e-3),
    (("us",), "time", 1e-6),
    (("ns",), "time", 1e-9),
    (("1", "", "none"), "dimensionless", 1.0),
)

UNITS: dict[str, Unit] = {alias: Unit(names[0], dim, f) for names, dim, f in _TABLE for alias in names}
# The SI unit string of each canonical channel suffix (exotraj.data.channels.unit_of) -> dimension.
_CHANNEL_DIMENSION = {"rad": "angle", "rad/s": "angular_velocity", "m/s^2": "acceleration", "N m": "torque",
                      "1": "dimensionless"}


def known_units() -> list[str]:
    return sorted({u.name for u in UNITS.values()} - {"1"}) + ["1"]


def parse_unit(text: object, where: str) -> Unit:
    """The unit named ``text``; an unknown name is a :class:`ConfigError` naming ``where``."""
    if not isinstance(text, str) or text.strip() not in UNITS:
        raise ConfigError(f"{where}: unknown unit {text!r}; known units: {', '.join(known_units())}")
    return UNITS[text.strip()]


def channel_dimension(channel: str) -> str:
    return _CHANNEL_DIMENSION[unit_of(channel)]


def check_feeds(unit: Unit, channel: str, where: str) -> None:
    """A column in ``unit`` may feed ``channel`` only if both have one dimension."""
    dim = channel_dimension(channel)
    if unit.dimension != dim:
        raise ConfigError(
            f"{where}: unit {unit.name!r} is a{'n' if unit.dimension[0] in 'aeiou' else ''} {unit.dimension} "
            f"but channel {channel!r} holds {dim} ({unit_of(channel)})"
        )
