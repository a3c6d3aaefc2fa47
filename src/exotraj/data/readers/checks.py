"""Checks shared by readers: NaN runs, sampling."""

from __future__ import annotations

import numpy as np

from exotraj.errors import DataError

MAX_NAN_GAP = 5  # samples; shorter gaps are linearly interpolated, longer ones are an error


def fill_short_nan_gaps(x: np.ndarray, where: str, column: str, max_gap: int = MAX_NAN_GAP) -> np.ndarray:
    """Interpolate NaN/Inf gaps of at most ``max_gap`` samples; raise on longer runs."""
    bad = ~np.isfinite(x)
    if not bad.any():
        return x
    edges = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    longest = int((ends - starts).max())
    if longest > max_gap or bad.all():
        i = int(np.argmax(ends - starts))
        raise DataError(
            f"{where}: column {column!r} has a run of {ends[i] - starts[i]} NaN/Inf samples starting at "
            f"row {starts[i]} (at most {max_gap} are interpolated)"
        )
    idx = np.arange(len(x))
    out = x.copy()
    out[bad] = np.interp(idx[bad], idx[~bad], x[~bad])
    return out


def check_time_column(t_s: np.ndarray, expected_hz: float, where: str, tolerance: float = 0.2) -> None:
    """Time stamps (s) must be non-decreasing and their mean rate within ``tolerance`` of expected."""
    t_s = np.asarray(t_s, dtype=float)
    d = np.diff(t_s[np.isfinite(t_s)])
    if len(d) == 0:
        return
    back = np.flatnonzero(d < 0)
    if len(back) > 0.01 * len(d):
        raise DataError(
            f"{where}: time stamps go backwards at {len(back)} rows (first at row {back[0] + 1}); "
            "expected non-decreasing time"
        )
    span = t_s[-1] - t_s[0]
    if span <= 0:
        raise DataError(f"{where}: time stamps do not advance (span {span} s)")
    rate = len(d) / span
    if abs(rate - expected_hz) > tolerance * expected_hz:
        raise DataError(
            f"{where}: sampling rate from time stamps is {rate:.1f} Hz, expected {expected_hz:g} Hz "
            f"(+-{tolerance:.0%})"
        )
