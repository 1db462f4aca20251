"""Jobs off a service's control thread, one at a time, each with a deadline: one stuck job blocks nothing.

The policy server trains, loads and saves here while its control thread goes on commanding. A job runs
on a daemon thread of its own; when it ends, ``post(result)`` hands ``(job, outcome)`` back to the owner's
thread, which calls :meth:`Jobs.finish` there to run the job's ``done(value)`` or ``failed(error)``. Jobs
submitted meanwhile wait their turn in order.

A job still running ``timeout_s`` [s] after it began (a hung network file system, a fit that never ends)
is *abandoned* by :meth:`Jobs.poll`, which the owner calls once a pass: its ``failed`` gets a
:class:`JobTimeout`, the next job starts on a new thread, and whatever the abandoned one returns later is
dropped. Its thread cannot be killed; being a daemon thread it does not hold up the process's exit, and
:meth:`Jobs.close` waits for a running job at most a bounded time. Time is ``time.monotonic`` unless
the owner gives another clock (tests).
"""

from __future__ import annotations

import collections
import itertools
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from ilosa.errors import IlosaError


class JobTimeout(IlosaError):
    """A background job ran past its deadline and was abandoned."""


@dataclass
class Job:
    """One unit of background work: ``run()`` off the owner's thread, then ``done(value)`` or ``failed(error)``
    on it. ``timeout_s``: seconds it may run; ``what``: its name in messages."""

    run: Callable[[], Any]
    done: Callable[[Any], None]
    failed: Callable[[BaseException], None]
    timeout_s: float
    what: str
    late: Callable[[Any], None] | None = None  # given the result of a job that ends after it was abandoned
    number: int = 0
    deadline: float = float("inf")
    abandoned: bool = False
    outcome: tuple[bool, Any] | None = field(default=None, repr=False)


class Jobs:
    """A queue of :class:`Job`s run one at a time on daemon threads.

    post: called from the job's thread with the finished :class:`Job` (its ``outcome`` set); it must hand it
      to the owner's thread, which then calls :meth:`finish`. clock: monotonic seconds.
    """

    def __init__(self, post: Callable[[Job], None], name: str = "background",
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._post, self._name, self._clock = post, name, clock
        self._waiting: collections.deque[Job] = collections.deque()
        self._running: Job | None = None
        self._thread: threading.Thread | None = None
        self._numbers = itertools.count(1)
        self.abandoned = 0  # jobs given up at their deadline
        self.closed = False

    @property
    def running(self) -> Job | None:
        return self._running

    def submit(self, run: Callable[[], Any], done: Callable[[Any], None], failed: Callable[[BaseException], None],
               timeout_s: float, what: str = "job", late: Callable[[Any], None] | None = None) -> Job:
        """Queue a job (owner's thread); it starts at once if none is running. ``late(result)`` tidies up after a
        job that succeeds once abandoned (a temporary file it wrote, say)."""
        job = Job(run, done, failed, float(timeout_s), what, late, next(self._numbers))
        if self.closed:
            failed(IlosaError(f"{what} refused: shutting down"))
            return job
        self._waiting.append(job)
        self._start_next()
        return job

    def _start_next(self) -> None:
        if self._running is not None or not self._waiting:
            return
        job = self._running = self._waiting.popleft()
        job.deadline = self._clock() + job.timeout_s

        def body() -> None:
            try:
                job.outcome = (True, job.run())
            except BaseException as exc:  # handed to the owner like any result
                job.outcome = (False, exc)
            self._post(job)

        self._thread = threading.Thread(target=body, name=f"{self._name}-{job.number}", daemon=True)
        self._thread.start()

    def finish(self, job: Job) -> None:
        """Owner's thread: a job's thread posted it; run its callback (nothing if it was abandoned), start the next."""
        if job.abandoned:
            if job.late is not None and job.outcome is not None and job.outcome[0]:
                job.late(job.outcome[1])
            return
        if job is self._running:
            self._running = None
        ok, value = job.outcome
        try:
            (job.done if ok else job.failed)(value)
        finally:
            self._start_next()

    def poll(self) -> None:
        """Owner's thread, once a pass: abandon the running job if it is past its deadline."""
        job = self._running
        if job is None or self._clock() < job.deadline:
            return
        job.abandoned = True
        self._running = None
        self.abandoned += 1
        try:
            job.failed(JobTimeout(f"{job.what} gave no result in {job.timeout_s:g} s: abandoned"))
        finally:
            self._start_next()

    def close(self, wait_s: float) -> bool:
        """Refuse new jobs, drop the waiting ones (their ``failed`` is called), and wait at most ``wait_s`` [s]
        for the running one's thread; True if no job is left running."""
        self.closed = True
        while self._waiting:
            self._waiting.popleft().failed(IlosaError("cancelled at shutdown"))
        job = self._running
        if job is None:
            return True
        self._thread.join(max(0.0, wait_s))
        if job.outcome is None:
            return False
        self.finish(job)  # here: the owner's loop that would have taken its post has ended
        job.abandoned = True  # its post, if the owner still reads one, is dropped
        return True
