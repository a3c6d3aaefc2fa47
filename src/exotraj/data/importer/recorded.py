"""When a file was recorded, from the ``date`` and ``clock`` groups of the map's file-name pattern.

The result is the open-format sidecar's ``recorded`` object: ``{"date", "clock", "start",
"source": "file name"}`` with the stamps as captured and ``start`` the ISO 8601 local time they
give (``2024-10-10T10:21:54``), or null when they give none.

- ``date``: ``YYYYMMDD`` (8 digits); anything else gives no start.
- ``clock``: ``HHMMSS`` or ``HHMM``. A clock of 3 or 5 digits lost the leading zero of its hour
  and is left-padded: ``HMM`` (``930`` = 09:30), ``HMMSS`` (``93015`` = 09:30:15). Other
  lengths give no start, and so does a clock whose padded reading is no time of day (hour >= 24,
  minutes or seconds >= 60: ``1094`` read as ``HHMM`` is 10:94), since guessing which digits are
  missing could put the trial anywhere in the recording order.
"""

from __future__ import annotations

import datetime

SOURCE = "file name"
GROUPS = ("date", "clock")


def parse_clock(clock: str) -> tuple[tuple[int, int, int] | None, str]:
    """(hour, minute, second), or None and why not."""
    if not clock.isdigit():
        return None, f"clock {clock!r} is not all digits"
    n = len(clock)
    if n not in (3, 4, 5, 6):
        return None, f"clock {clock!r} has {n} digit(s); it needs HHMMSS, HHMM, HMMSS or HMM"
    form = {3: "HMM", 4: "HHMM", 5: "HMMSS", 6: "HHMMSS"}[n]
    padded = clock.zfill(6 if n > 4 else 4)
    h, m = int(padded[0:2]), int(padded[2:4])
    s = int(padded[4:6]) if len(padded) == 6 else 0
    if h >= 24 or m >= 60 or s >= 60:
        shown = f"{h:02d}:{m:02d}" + (f":{s:02d}" if len(padded) == 6 else "")
        return None, f"clock {clock!r} read as {form} is {shown}, not a time of day"
    return (h, m, s), ""


def parse_date(date: str) -> tuple[datetime.date | None, str]:
    """The date of a ``YYYYMMDD`` stamp, or None and why not."""
    if not (len(date) == 8 and date.isdigit()):
        return None, f"date {date!r} is not YYYYMMDD"
    try:
        return datetime.date(int(date[:4]), int(date[4:6]), int(date[6:])), ""
    except ValueError:
        return None, f"date {date!r} is no calendar date"


def recorded_from_fields(fields: dict[str, str]) -> tuple[dict | None, str]:
    """The sidecar's ``recorded`` object from the pattern's fields and, when its ``start`` is null,
    why (``""`` otherwise); None when the file name captured neither a date nor a clock."""
    date, clock = fields.get("date") or None, fields.get("clock") or None
    if date is None and clock is None:
        return None, ""
    day, why_d = parse_date(date) if date else (None, "no date in the file name")
    hms, why_c = parse_clock(clock) if clock else (None, "no clock in the file name")
    start = None
    if day is not None and hms is not None:
        start = datetime.datetime(day.year, day.month, day.day, *hms).isoformat()
    why = "" if start else "; ".join(w for w in (why_d, why_c) if w)
    return {"date": date, "clock": clock, "start": start, "source": SOURCE}, why
