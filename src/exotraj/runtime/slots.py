"""Non-blocking hand-over between workers: a latest-value slot and a bounded queue.

Both rely on CPython's atomic reference assignment and ``collections.deque`` append/pop
(no lock on the producer's path). Only a consumer that chooses to block (``get(timeout)``)
waits, on an event the producer sets without ever waiting itself.
"""

from __future__ import annotations

import threading
from collections import deque
from typing import Generic, TypeVar

T = TypeVar("T")


class LatestSlot(Generic[T]):
    """Holds the latest value; a write overwrites, a read never blocks.

    ``version`` counts writes so a reader can tell a new value from one it has seen.
    """

    def __init__(self) -> None:
        self._item: tuple[int, T] | None = None
        self._version = 0

    def put(self, value: T) -> int:
        self._version += 1
        self._item = (self._version, value)  # one atomic reference store
        return self._version

    def get(self) -> tuple[int, T | None]:
        item = self._item
        return (0, None) if item is None else item

    def take(self) -> T | None:
        """Return the value and empty the slot (None when empty)."""
        item, self._item = self._item, None
        return None if item is None else item[1]

    @property
    def version(self) -> int:
        return self._version


class BoundedQueue(Generic[T]):
    """Bounded FIFO; ``put_nowait`` never blocks: when full it drops the oldest (``drop="oldest"``)
    or refuses the new item (``drop="newest"``), counting drops."""

    def __init__(self, maxsize: int, drop: str = "oldest") -> None:
        if maxsize < 1:
            raise ValueError("maxsize must be >= 1")
        if drop not in ("oldest", "newest"):
            raise ValueError("drop must be 'oldest' or 'newest'")
        self.maxsize = maxsize
        self.drop = drop
        self._q: deque[T] = deque()
        self._event = threading.Event()
        self.dropped = 0

    def put_nowait(self, item: T) -> bool:
        accepted = True
        if len(self._q) >= self.maxsize:
            if self.drop == "newest":
                self.dropped += 1
                return False
            try:
                self._q.popleft()
                self.dropped += 1
            except IndexError:
                pass
        self._q.append(item)
        self._event.set()
        return accepted

    def get_nowait(self) -> T | None:
        try:
            return self._q.popleft()
        except IndexError:
            return None

    def get(self, timeout: float | None = None) -> T | None:
        """Blocking get for a consumer thread (never used on the I/O tick)."""
        item = self.get_nowait()
        if item is not None:
            return item
        self._event.clear()
        item = self.get_nowait()  # re-check after clear: no lost wake-up
        if item is not None:
            return item
        self._event.wait(timeout)
        return self.get_nowait()

    def __len__(self) -> int:
        return len(self._q)
