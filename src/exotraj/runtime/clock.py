"""Clocks for the 200 Hz loop: a real monotonic clock and a virtual one for tests and replay.

Deadlines are absolute and drift-free: tick ``k`` is due at ``start + k * dt`` (never
``now + dt``), so a late tick does not push every later one. :class:`MonotonicClock` sleeps
most of the way and spins the last fraction of a millisecond; :class:`FakeClock` only moves
when told to (``advance``) or when the loop sleeps until a deadline, so a replay on it runs as
fast as the CPU allows and is fully deterministic.

All times are integer nanoseconds.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    virtual: bool

    def now_ns(self) -> int: ...

    def sleep_until(self, deadline_ns: int) -> None: ...


class MonotonicClock:
    """``time.perf_counter_ns`` (monotonic): sleep to ``deadline - spin_ns``, then spin."""

    virtual = False

    def __init__(self, spin_ns: int = 200_000) -> None:
        self.spin_ns = int(spin_ns)

    @staticmethod
    def now_ns() -> int:
        return time.perf_counter_ns()

    def sleep_until(self, deadline_ns: int) -> None:
        now = time.perf_counter_ns()
        remaining = deadline_ns - now
        if remaining > self.spin_ns:
            time.sleep((remaining - self.spin_ns) * 1e-9)
        while time.perf_counter_ns() < deadline_ns:
            pass


class FakeClock:
    """Virtual time: ``sleep_until`` jumps to the deadline; ``advance`` moves time by hand."""

    virtual = True

    def __init__(self, start_ns: int = 0) -> None:
        self._t = int(start_ns)

    def now_ns(self) -> int:
        return self._t

    def advance(self, seconds: float = 0.0, ns: int = 0) -> None:
        self._t += int(round(seconds * 1e9)) + int(ns)

    def sleep_until(self, deadline_ns: int) -> None:
        if deadline_ns > self._t:
            self._t = int(deadline_ns)


class Deadlines:
    """Absolute deadlines ``start + k * period`` and overrun accounting.

    ``wait()`` sleeps until tick ``k``'s release time and returns how late the wake-up was (ns).
    A tick whose work ends after the next release time is a deadline miss (``end(...)``). When
    the loop has fallen more than ``max_behind`` periods behind, the missed releases are skipped
    (counted in ``skipped``) instead of run back to back.
    """

    def __init__(self, clock: Clock, period_s: float, max_behind: int = 2) -> None:
        self.clock = clock
        self.period_ns = int(round(period_s * 1e9))
        self.max_behind = max_behind
        self.start_ns = clock.now_ns()
        self.k = 0
        self.misses = 0
        self.skipped = 0
        self.max_late_ns = 0

    def release_ns(self, k: int | None = None) -> int:
        return self.start_ns + (self.k if k is None else k) * self.period_ns

    def wait(self) -> int:
        rel = self.release_ns()
        now = self.clock.now_ns()
        behind = (now - rel) // self.period_ns
        if behind > self.max_behind:
            self.skipped += int(behind)
            self.k += int(behind)
            rel = self.release_ns()
        self.clock.sleep_until(rel)
        late = self.clock.now_ns() - rel
        if late > self.max_late_ns:
            self.max_late_ns = late
        return late

    def end(self, end_ns: int | None = None) -> bool:
        """Close tick ``k``; True when it missed its deadline (ended after the next release)."""
        end_ns = self.clock.now_ns() if end_ns is None else end_ns
        missed = end_ns > self.release_ns() + self.period_ns
        if missed:
            self.misses += 1
        self.k += 1
        return missed
