"""The realtime control thread's wake-up: an auto-reset signal on one raw lock.

``threading.Event`` waits on a ``Condition``: each ``wait`` allocates a waiter lock and queues it, and the waker
holds the condition's lock while it releases the waiter, so the woken thread can block once more on that lock
before it runs. Here the signal is the lock itself: unlocked means signalled. :meth:`Wake.set` releases it (from
any thread; a second ``set`` before the next wait finds it released and does nothing), :meth:`Wake.wait`
acquires it, which consumes the signal: one futex wake, no allocation.
"""

from __future__ import annotations

import threading


class Wake:
    """Auto-reset signal: :meth:`set` from any thread, :meth:`wait` from the one waiting thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._lock.acquire()  # held: not signalled

    def set(self) -> None:
        """Signal the waiter (signals before its next wait coalesce into one)."""
        try:
            self._lock.release()
        except RuntimeError:  # already released: already signalled
            pass

    def wait(self, timeout: float) -> bool:
        """Wait at most ``timeout`` [s] for a signal and consume it: True if signalled."""
        return self._lock.acquire(timeout=max(timeout, 0.0))
