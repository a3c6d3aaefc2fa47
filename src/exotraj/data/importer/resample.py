"""Time-stamped samples onto a uniform grid at the model's rate, saying what was done.

- Time stamps are checked: finite, strictly increasing (a step back or a repeated stamp is an
  error naming the row), at least two, spanning more than zero seconds.
- A step between stamps longer than ``max_gap_s`` is a gap: the recording is split there into
  segments, each resampled on its own (a gap is never bridged).
- Upsampling (source rate at most ``1 + SAME_RATE_TOLERANCE`` times the target): a smooth
  interpolant through the samples, evaluated on the grid: a cubic spline (``"cubic"``,
  not-a-knot; C2, error ~1e-5 of the amplitude for a 1.3 Hz sine at 70 Hz) or PCHIP
  (``"pchip"``; C1, ~1e-3 there, but it never overshoots the samples: use it when the stamps
  jitter more than the sampling did, e.g. a fixed-rate loop logged by a busy computer).
- Downsampling: the same interpolant onto a uniform grid at ``M`` times the target rate
  (``M * target >= 2 * source``: the interpolant's first spectral images then lie above the
  fine grid's Nyquist rate and cannot fold into the pass band), then a linear-phase FIR anti-alias
  low-pass (Kaiser window, pass band to ``PASS_FRACTION`` of the target's Nyquist rate) and
  decimation by ``M`` (:func:`scipy.signal.resample_poly`, zero-phase: its delay is
  compensated). The first and last half filter length of each segment, where the filter would
  see padding instead of data, are dropped.

Grid: ``t0 + k / rate`` from each segment's first stamp to its last.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline, PchipInterpolator
from scipy.signal import firwin, resample_poly

from exotraj.errors import DataError

SAME_RATE_TOLERANCE = 0.05  # source within 5 % above the target: interpolate, no decimation
INTERPOLANTS = ("cubic", "pchip")
PASS_FRACTION = 0.8  # anti-alias cutoff as a fraction of the target's Nyquist rate
TAPS_PER_FACTOR = 40  # FIR length = TAPS_PER_FACTOR * M + 1 fine samples (0.2 s at 200 Hz)
KAISER_BETA = 8.6  # ~ -86 dB stop band


@dataclass
class TimeStats:
    """Sampling of one recording: median rate, jitter and the gaps found."""

    rows: int
    span_s: float
    rate_hz: float  # 1 / median step (gaps excluded)
    mean_rate_hz: float  # steps / their duration (gaps excluded)
    jitter_ms: float  # standard deviation of the steps (gaps excluded)
    max_step_ms: float
    gaps: list[tuple[float, float]] = field(default_factory=list)  # (start s from first stamp, length s)

    def to_dict(self) -> dict:
        return {"rows": self.rows, "span_s": self.span_s, "rate_hz": self.rate_hz,
                "mean_rate_hz": self.mean_rate_hz, "jitter_ms": self.jitter_ms, "max_step_ms": self.max_step_ms,
                "gaps": [{"at_s": a, "length_s": b} for a, b in self.gaps]}


@dataclass
class Segment:
    """One gap-free stretch on the uniform grid."""

    t: np.ndarray  # grid times (s, source clock)
    values: np.ndarray  # (len(t), channels)
    source_index: np.ndarray  # per grid sample: the source row at or before it (zero-order hold)


def check_time(t: np.ndarray, where: str, column: str, rows: np.ndarray | None = None) -> None:
    """Time stamps must be finite, strictly increasing and span more than zero seconds.

    ``rows``: the data row (0-based, header not counted) of each stamp, for the messages.
    """
    t = np.asarray(t, dtype=np.float64)
    row = (lambda i: int(rows[i])) if rows is not None else (lambda i: int(i))
    if len(t) < 2:
        raise DataError(f"{where}: the sample rate cannot be determined from {len(t)} time stamp(s) in "
                        f"column {column!r}; at least 2 are needed")
    bad = np.flatnonzero(~np.isfinite(t))
    if len(bad):
        raise DataError(f"{where}: column {column!r} has a non-finite time stamp {float(t[bad[0]])!r} at data row "
                        f"{row(bad[0])}")
    d = np.diff(t)
    back = np.flatnonzero(d < 0)
    if len(back):
        i = int(back[0])
        raise DataError(f"{where}: time goes backwards in column {column!r} at data row {row(i + 1)} "
                        f"({float(t[i])!r} -> {float(t[i + 1])!r} s; {len(back)} such step(s)); time stamps must "
                        "increase")
    if t[-1] == t[0]:
        raise DataError(f"{where}: the sample rate cannot be determined: every time stamp in column "
                        f"{column!r} is {float(t[0])!r}")
    same = np.flatnonzero(d == 0)
    if len(same):
        i = int(same[0])
        raise DataError(f"{where}: column {column!r} repeats the time stamp {float(t[i])!r} at data rows {row(i)} "
                        f"and {row(i + 1)} ({len(same)} such pair(s)); time stamps must strictly increase")


def time_stats(t: np.ndarray, max_gap_s: float) -> TimeStats:
    """Rates and jitter over the steps that are not gaps (a gap would swamp both)."""
    d = np.diff(t)
    gap = d > max_gap_s
    steps = d[~gap] if (~gap).any() else d
    gaps = [(float(t[i] - t[0]), float(d[i])) for i in np.flatnonzero(gap)]
    return TimeStats(rows=len(t), span_s=float(t[-1] - t[0]), rate_hz=1.0 / float(np.median(steps)),
                     mean_rate_hz=len(steps) / float(steps.sum()), jitter_ms=float(np.std(steps) * 1e3),
                     max_step_ms=float(d.max() * 1e3), gaps=gaps)


def split_at_gaps(t: np.ndarray, max_gap_s: float) -> list[slice]:
    """Row ranges between gaps longer than ``max_gap_s``."""
    cuts = np.flatnonzero(np.diff(t) > max_gap_s) + 1
    edges = [0, *cuts.tolist(), len(t)]
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]


def method_for(source_rate_hz: float, target_hz: float) -> tuple[str, int]:
    """("interpolate", 1) or ("decimate", M) and the decimation factor M."""
    if source_rate_hz <= target_hz * (1.0 + SAME_RATE_TOLERANCE):
        return "interpolate", 1
    return "decimate", int(math.ceil(2.0 * source_rate_hz / target_hz))


def describe(source_rate_hz: float, target_hz: float, interpolant: str = "cubic") -> str:
    kind, m = method_for(source_rate_hz, target_hz)
    if kind == "interpolate":
        verb = "upsampled" if source_rate_hz < target_hz * (1 - SAME_RATE_TOLERANCE) else "re-gridded"
        return f"{verb} {source_rate_hz:.1f}->{target_hz:g} Hz ({interpolant})"
    return (f"downsampled {source_rate_hz:.1f}->{target_hz:g} Hz ({interpolant} to {m * target_hz:g} Hz, "
            f"FIR anti-alias, decimate {m})")


def anti_alias_taps(m: int) -> np.ndarray:
    """Low-pass FIR for decimation by ``m`` on the fine grid (unit DC gain)."""
    return firwin(TAPS_PER_FACTOR * m + 1, PASS_FRACTION / m, window=("kaiser", KAISER_BETA))


def resample_segment(t: np.ndarray, x: np.ndarray, target_hz: float,
                     interpolant: str = "cubic") -> tuple[np.ndarray, np.ndarray]:
    """Uniform grid ``t[0] + k / target_hz`` over ``[t[0], t[-1]]`` and the values there.

    ``x`` is (rows, channels); ``t`` strictly increasing with at least two rows. When
    downsampling, the grid starts and ends half a filter length inside the segment.
    """
    if interpolant not in INTERPOLANTS:
        raise ValueError(f"interpolant must be one of {INTERPOLANTS}, got {interpolant!r}")
    span = float(t[-1] - t[0])
    src_rate = (len(t) - 1) / span
    kind, m = method_for(src_rate, target_hz)
    if len(t) < 4 and interpolant == "cubic":
        interpolant = "pchip"  # not-a-knot needs 4 points
    interp = (CubicSpline(t, x, axis=0, extrapolate=False) if interpolant == "cubic"
              else PchipInterpolator(t, x, axis=0, extrapolate=False))
    n_fine = int(math.floor(span * m * target_hz + 1e-9)) + 1
    fine_t = t[0] + np.arange(n_fine) / (m * target_hz)
    fine_t[-1] = min(fine_t[-1], t[-1])  # rounding must not step past the last stamp
    fine = interp(fine_t)
    if kind == "interpolate":
        return fine_t, fine
    taps = anti_alias_taps(m)
    y = resample_poly(fine, 1, m, axis=0, window=taps, padtype="line")
    grid = t[0] + np.arange(len(y)) / target_hz
    trim = int(math.ceil((len(taps) // 2) / m))
    if len(y) <= 2 * trim:
        return grid[:0], y[:0]
    return grid[trim:len(y) - trim], y[trim:len(y) - trim]


def resample(t: np.ndarray, x: np.ndarray, target_hz: float, max_gap_s: float,
             interpolant: str = "cubic") -> list[Segment]:
    """Split at gaps longer than ``max_gap_s``, resample each part; one :class:`Segment` per part
    (empty when the part is too short to give a grid sample)."""
    out = []
    for sl in split_at_gaps(t, max_gap_s):
        ts = t[sl]
        if len(ts) < 2:
            out.append(Segment(ts[:0], x[sl][:0], np.zeros(0, dtype=np.int64)))
            continue
        g, y = resample_segment(ts, x[sl], target_hz, interpolant)
        idx = sl.start + np.clip(np.searchsorted(ts, g, side="right") - 1, 0, len(ts) - 1)
        out.append(Segment(g, y, idx))
    return out
