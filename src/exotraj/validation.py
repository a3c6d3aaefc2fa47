"""Field checks of the configuration dataclasses, written once.

Each check returns the value when it passes and otherwise raises ``error`` (default
:class:`~exotraj.errors.ConfigError`) with one message shape::

    {label} must be {what}{unit}[ or None], got {value!r}

``label`` names the field as the user knows it (``"timing.dt"``, ``"FlowConfig.alpha"``);
``unit`` follows the bound (``" s"``, ``" Hz"``). A value that is not a number fails the numeric
checks (with this message, not a ``TypeError``), and NaN fails every bound. Booleans are not
integers here.

A dataclass declares each field's rule where the field is declared and checks them all in
``__post_init__`` (cross-field rules stay written there)::

    @dataclass(frozen=True)
    class Timing:
        dt: float = positive(0.005, unit=" seconds")
        obs_steps: int = positive_int(250)

        def __post_init__(self) -> None:
            validate_fields(self, "timing")        # "timing.dt must be > 0 seconds, got 0"

The checks also stand alone: ``check_positive(x, "can.torque_limit_nm", finite=True)``.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, field, fields
from numbers import Integral, Real
from typing import Callable

from exotraj.errors import ConfigError

__all__ = ["check_positive", "check_nonnegative", "check_finite", "check_positive_int", "check_int_min",
           "check_range", "check_fields", "rule", "positive", "nonnegative", "finite", "positive_int", "int_min",
           "in_range", "validate_fields"]


def _show(v) -> str:
    return repr(v) if isinstance(v, str) else str(v)


def _fail(error, label: str, what: str, value, allow_none: bool = False):
    raise error(f"{label} must be {what}{' or None' if allow_none else ''}, got {_show(value)}")


def _real(v) -> bool:
    return isinstance(v, Real) and not isinstance(v, bool)


def _bound(value, label, op: Callable, what: str, unit: str, finite: bool, allow_none: bool, error):
    if value is None and allow_none:
        return value
    ok = _real(value) and op(float(value)) and (not finite or math.isfinite(value))
    if not ok:
        _fail(error, label, f"{'a finite number ' if finite else ''}{what}{unit}", value, allow_none)
    return value


def check_positive(value, label: str, *, unit: str = "", finite: bool = False, allow_none: bool = False,
                   error=ConfigError):
    """``value > 0`` (``finite``: and finite; ``allow_none``: None passes)."""
    return _bound(value, label, lambda v: v > 0, "> 0", unit, finite, allow_none, error)


def check_nonnegative(value, label: str, *, unit: str = "", finite: bool = False, allow_none: bool = False,
                      error=ConfigError):
    """``value >= 0`` (``finite``: and finite; ``allow_none``: None passes)."""
    return _bound(value, label, lambda v: v >= 0, ">= 0", unit, finite, allow_none, error)


def check_finite(value, label: str, *, allow_none: bool = False, error=ConfigError):
    """A finite number."""
    if value is None and allow_none:
        return value
    if not (_real(value) and math.isfinite(value)):
        _fail(error, label, "finite", value, allow_none)
    return value


def check_positive_int(value, label: str, *, error=ConfigError):
    """An integer >= 1 (not a bool, not a float)."""
    if not (isinstance(value, Integral) and not isinstance(value, bool) and value >= 1):
        _fail(error, label, "a positive integer", value)
    return value


def check_int_min(value, label: str, minimum: int, *, error=ConfigError):
    """An integer >= ``minimum`` (not a bool, not a float)."""
    if not (isinstance(value, Integral) and not isinstance(value, bool) and value >= minimum):
        _fail(error, label, f"an integer >= {minimum}", value)
    return value


def check_range(value, label: str, lo: float, hi: float, *, closed: str = "[)", error=ConfigError):
    """``lo <= value < hi``; ``closed`` names the interval's brackets: ``"[)"``, ``"[]"``, ``"()"``, ``"(]"``."""
    if closed not in ("[)", "[]", "()", "(]"):
        raise ValueError(f"closed must be one of '[)', '[]', '()', '(]', got {closed!r}")
    ok = _real(value)
    if ok:
        v = float(value)
        ok = (v >= lo if closed[0] == "[" else v > lo) and (v <= hi if closed[1] == "]" else v < hi)
    if not ok:
        _fail(error, label, f"in {closed[0]}{lo:g}, {hi:g}{closed[1]}", value)
    return value


def check_fields(obj, prefix: str, check: Callable, *names: str, **kw) -> None:
    """``check(getattr(obj, name), f"{prefix}.{name}", **kw)`` for each of ``names`` (``prefix`` ""
    : the bare field name)."""
    for name in names:
        check(getattr(obj, name), f"{prefix}.{name}" if prefix else name, **kw)


# -- rules declared with the field ----------------------------------------------------------------
def rule(check: Callable, default=MISSING, *, label: str | None = None, default_factory=MISSING, **kw):
    """A dataclass field (``default`` or ``default_factory``) that :func:`validate_fields` checks
    with ``check(value, label, **kw)``; ``label``: the name in messages (default the field's)."""
    return field(default=default, default_factory=default_factory,
                 metadata={"check": (check, kw), "label": label})


def positive(default=MISSING, **kw):
    """A field that must be > 0 (``unit``, ``finite``, ``allow_none``, ``error``, ``label``)."""
    return rule(check_positive, default, **kw)


def nonnegative(default=MISSING, **kw):
    """A field that must be >= 0 (``unit``, ``finite``, ``allow_none``, ``error``, ``label``)."""
    return rule(check_nonnegative, default, **kw)


def finite(default=MISSING, **kw):
    """A field that must be a finite number."""
    return rule(check_finite, default, **kw)


def positive_int(default=MISSING, **kw):
    """A field that must be an integer >= 1."""
    return rule(check_positive_int, default, **kw)


def int_min(default=MISSING, minimum: int = 0, **kw):
    """A field that must be an integer >= ``minimum``."""
    return rule(check_int_min, default, minimum=minimum, **kw)


def in_range(default=MISSING, lo: float = 0.0, hi: float = 1.0, closed: str = "[)", **kw):
    """A field that must lie in the interval ``lo``..``hi`` (brackets ``closed``)."""
    return rule(check_range, default, lo=lo, hi=hi, closed=closed, **kw)


def validate_fields(obj, prefix: str = "", sep: str = ".") -> None:
    """Check every field of the dataclass ``obj`` declared with a rule, in declaration order; the
    message names it ``prefix + sep + name`` (``prefix`` "": the bare name)."""
    for f in fields(obj):
        spec = f.metadata.get("check")
        if spec is None:
            continue
        check, kw = spec
        name = f.metadata.get("label") or f.name
        check(getattr(obj, f.name), f"{prefix}{sep}{name}" if prefix else name, **kw)


def read_toml(path, what: str) -> dict:
    """The TOML file ``path`` as a dict; a missing, unreadable or malformed file is a
    :class:`~exotraj.errors.ConfigError` that starts with ``what`` (naming the file to the user)."""
    import tomllib
    from pathlib import Path

    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"{what}: cannot read {path}: file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{what}: cannot read {path} ({getattr(e, 'strerror', None) or e})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{what}: {path} is not valid TOML ({e})") from None
