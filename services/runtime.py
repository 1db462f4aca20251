"""The template every service process follows: argv → argparse → logging → signals → Node → run → exit code.

:func:`service_main` is each program's ``main``. The program gives its options
(``add_arguments``) and a ``prepare(args, stop)`` that validates the whole command
line and returns a :class:`Plan` (or an exit code, for commands that only print);
the template owns the rest, so that these rules hold for every service alike:

- **argv**: ``None`` means ``sys.argv[1:]`` (so ``python -m services.x ...`` and
  ``ilosa x ...`` read the same words), resolved once, before anything else.
- **errors**: a bad value (:class:`ilosa.errors.IlosaError`, an unreadable or
  unwritable file) is one line on stderr naming it, and nothing has been started;
  every Zenoh endpoint and config file is checked before the session opens.
- **alive**: the ``alive/<name>`` token is declared after ``build``, so a peer that
  sees it finds every subscriber and control handler of the service already there.
- **lockstep**: a service that answers the lockstep clock declares its
  ``lockstep/<role>`` token after its subscribers exist and before it runs
  (:attr:`Plan.lockstep_role`); a token declared earlier could make the plant start
  time before the service hears state 0.
- **exit codes** (:data:`EXIT_OK` ... :data:`EXIT_INTERRUPTED`): 0 when the work is
  done or the service was asked to stop (SIGINT/SIGTERM are its normal end), 1 when
  the work failed, 2 for bad input, 130 when a command that has an end of its own
  (a demo, an experiment) is cut short by Ctrl-C.

:class:`Pacer` and :func:`paced` are the one fixed-rate loop, :class:`RateLimit` bounds the rate of a
loop driven by arrivals; :class:`ControlQueue`
hands control requests from Zenoh threads to the service's own thread.
"""

from __future__ import annotations

import argparse
import contextlib
import faulthandler
import gc
import logging
import os
import queue
import signal
import sys
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Protocol, Sequence

from ilosa.errors import ConfigError, IlosaError

from .session import (Node, Reply, SessionOptions, add_session_arguments, check_session_options,
                      session_options_from_args)

#: the work is done, or the service stopped on request
EXIT_OK = 0
#: the work failed (a session not learned, a service that died, no device)
EXIT_FAILED = 1
#: bad input: an option, a file, an endpoint (argparse uses 2 as well)
EXIT_USAGE = 2
#: a command with an end of its own was interrupted by Ctrl-C (128 + SIGINT)
EXIT_INTERRUPTED = 130

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")

#: loggers of dependencies that talk at INFO on import (PyOpenGL: "No OpenGL_accelerate module loaded")
QUIET_LOGGERS = ("OpenGL", "OpenGL.acceleratesupport", "matplotlib", "PIL", "numexpr")


def resolve_argv(argv: Sequence[str] | None) -> list[str]:
    """The words a program reads: ``argv``, or ``sys.argv[1:]`` when it is None."""
    return list(sys.argv[1:] if argv is None else argv)


def _no_default(value: Any) -> bool:
    return value is None or value is False or value is argparse.SUPPRESS or (isinstance(value, list) and not value)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Shows each option's default (unless its help already does) and keeps the description's lines."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "%(default)" in text or "default" in text.lower() or _no_default(action.default):
            return text
        if not action.option_strings:
            return text
        return text + " (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line on stderr (exit 2), not the usage block."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: {message} (see {self.prog} --help)\n")


def make_parser(prog: str, doc: str | None, **kwargs: Any) -> argparse.ArgumentParser:
    """An argument parser with the first paragraph of ``doc`` as its description."""
    return Parser(prog=prog, description=(doc or "").strip().split("\n\n")[0].replace("``", ""),
                  formatter_class=HelpFormatter, **kwargs)


def add_log_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--log-level", default="INFO", type=str.upper, choices=LOG_LEVELS,
                        help="logging threshold (default: %(default)s)")


def quiet_dependencies() -> None:
    """Silence start-up chatter of dependencies that says nothing about ILoSA."""
    for name in QUIET_LOGGERS:
        logging.getLogger(name).setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=".*OpenGL_accelerate.*")
    warnings.filterwarnings("ignore", category=DeprecationWarning, module="OpenGL")


def setup_logging(level: str = "INFO") -> None:
    """One format for every process: ``time LEVEL logger: message`` on stderr."""
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    quiet_dependencies()


def stop_on_signals(stop: threading.Event | None = None) -> threading.Event:
    """Set ``stop`` (a new Event when None) on SIGINT or SIGTERM; returns it."""
    stop = stop or threading.Event()

    def handler(signum: int, _frame: object) -> None:
        logging.getLogger("ilosa").info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    # a service that does not stop: `kill -USR1 <pid>` writes every thread's stack to its log (stderr)
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    return stop


def error_line(exc: BaseException) -> str:
    """One line for a bad input: the message of an IlosaError, or an OSError with the file it names."""
    if isinstance(exc, OSError) and not isinstance(exc, IlosaError):
        where = f" {exc.filename}" if exc.filename else ""
        return f"cannot use{where}: {exc.strerror or exc}"
    return " ".join(str(exc).split()) or type(exc).__name__


def output_folder(path: str | os.PathLike, what: str = "output folder") -> Path:
    """Create the folder ``path`` (and parents) or raise ConfigError saying why it cannot be one."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{what} {p} is a file, not a folder; give a folder with --out")
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / f".ilosa-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(f"{what} {p} cannot be written: {exc.strerror or exc}") from None
    return p


def output_file(path: str | os.PathLike, what: str = "output file") -> Path:
    """Check that the file ``path`` can be created (its folder made if missing); ConfigError if not."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{what} {p} is a folder, not a file")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        existed = p.exists()
        with open(p, "ab"):
            pass
        if not existed:
            p.unlink()
    except OSError as exc:
        raise ConfigError(f"{what} {p} cannot be written: {exc.strerror or exc}") from None
    return p


# -- the template -------------------------------------------------------------------------------------
class Runnable(Protocol):
    def run(self, stop: threading.Event) -> int | None: ...


@dataclass(frozen=True)
class Plan:
    """What a program's ``prepare`` hands back once its command line is valid.

    build: makes the service on the open Node (publishers, subscribers, queryables); may raise
      IlosaError (one line, exit 2). Runs on the main thread.
    lockstep_role: declare ``lockstep/<role>`` after ``build`` and before ``run`` (None: none).
    banner: logged once the service is built (what it is, where it listens).
    linger_s: after ``run``, keep the session this long so that the last messages leave [s].
    finish: called with the built service after ``run`` (even when it raised), e.g. to save a model.
    own_node: the service opens its own Node (the ROS 2 bridge): ``build`` gets the SessionOptions
      and the template opens none.
    """

    build: Callable[[Any], Runnable]
    lockstep_role: str | None = None
    banner: str = ""
    linger_s: float = 0.0
    finish: Callable[[Any], None] | None = None
    own_node: bool = False


def service_main(argv: Sequence[str] | None, *, name: str, prog: str, doc: str | None,
                 add_arguments: Callable[[argparse.ArgumentParser], None],
                 prepare: Callable[[argparse.Namespace, threading.Event], Plan | int],
                 session: bool = True) -> int:
    """Run one service program (see the module docstring for the rules it enforces).

    name: the liveliness name (``ilosa/<robot>/alive/<name>``) and logger ``ilosa.<name>``.
    add_arguments: the program's own options; the Zenoh session options and ``--log-level``
      are added here when ``session`` is true (``--log-level`` always).
    prepare: validates everything and returns a :class:`Plan`, or an exit code to end at once
      (commands that only print). An IlosaError or OSError from it is one line and exit 2.
    """
    words = resolve_argv(argv)
    parser = make_parser(prog, doc)
    add_arguments(parser)
    if session and not any(a.dest == "robot" for a in parser._actions):
        add_session_arguments(parser)
    if not any(a.dest == "log_level" for a in parser._actions):
        add_log_argument(parser)
    return run_service(parser.parse_args(words), name=name, prog=prog, prepare=prepare, session=session)


def run_service(args: argparse.Namespace, *, name: str, prog: str,
                prepare: Callable[[argparse.Namespace, threading.Event], Plan | int], session: bool = True) -> int:
    """The template after parsing (for a command line parsed elsewhere, e.g. by the plant's backend registry):
    logging, signals, the checks before any session, the Node, the lockstep token, run, exit code."""
    setup_logging(getattr(args, "log_level", "INFO"))
    log = logging.getLogger(f"ilosa.{name}")
    stop = stop_on_signals()
    try:
        opts: SessionOptions | None = None
        if session and "robot" in vars(args):
            opts = session_options_from_args(args)
            check_session_options(opts)
        plan = prepare(args, stop)
    except (IlosaError, OSError) as exc:
        log.error("%s", error_line(exc))
        return EXIT_USAGE
    if isinstance(plan, int):
        return plan
    if opts is None:
        raise ConfigError(f"{prog}: a Plan needs the session options")
    if getattr(args, "real_arm", False):  # a real arm's session: authenticated, or loopback only
        from .exposure import guard_real_arm
        try:
            opts = guard_real_arm(opts, args.insecure_loopback, prog)
        except IlosaError as exc:
            log.error("%s", error_line(exc))
            return EXIT_USAGE
    service = None
    try:
        with (contextlib.nullcontext() if plan.own_node else Node(name, opts, log, alive=False)) as node:
            service = plan.build(opts if plan.own_node else node)
            settle_heap()
            if node is not None:  # alive once its handlers exist: a request right after the token finds them
                node.declare_alive()
            if plan.lockstep_role:
                if node is None:
                    raise ConfigError(f"{prog}: a lockstep role needs the template's Node")
                node.declare_token(node.keys.lockstep(plan.lockstep_role))
            if plan.banner:
                log.info("%s", plan.banner)
            try:
                code = service.run(stop)
            finally:
                if plan.finish is not None:
                    plan.finish(service)
            if plan.linger_s > 0:
                time.sleep(plan.linger_s)
    except (IlosaError, OSError) as exc:
        log.error("%s", error_line(exc))
        return EXIT_USAGE if service is None else EXIT_FAILED
    except KeyboardInterrupt:  # a second Ctrl-C while stopping
        return EXIT_INTERRUPTED
    return EXIT_OK if code is None else int(code)


def settle_heap() -> None:
    """Collect once, then move every object alive now into the collector's permanent generation (``gc.freeze``).

    A service holds tens of thousands of objects from its imports and its build (about 50 000 after a policy
    server's imports); a full collection scans them all (measured 18-57 ms at load 5 on this 2-core machine,
    more than a 10 ms control period, and more than a 1 ms one at any load) and Python starts one whenever the
    objects that survived younger collections add up. Frozen, they are never scanned again, so a full
    collection while the service runs only looks at what it made since (< 0.01 ms right after). Objects stay
    reference-counted: what is released is freed as before. Called by the template after ``build``, before
    the service is alive.
    """
    gc.collect()
    gc.freeze()


def guarded(log: logging.Logger, body: Callable[[], int], stop: threading.Event | None = None) -> int:
    """Run a command's ``body``: bad input → one line and 2; Ctrl-C → 130 (also when ``stop`` got set by it)."""
    try:
        code = body()
    except KeyboardInterrupt:
        log.error("interrupted")
        return EXIT_INTERRUPTED
    except (IlosaError, OSError) as exc:
        log.error("%s", error_line(exc))
        return EXIT_USAGE
    return code


# -- pacing ---------------------------------------------------------------------------------------------
class Pacer:
    """Fixed-rate ticks against the monotonic clock.

    The first tick is due at once, tick ``k`` at ``start + k * period_s``. :meth:`wait` ends a
    tick: it sleeps (interruptibly) until the next one is due. A tick that ends after the next
    deadline is an overrun; when it is more than ``resync_after_s`` late the schedule restarts
    from now instead of catching up with a burst of back-to-back ticks (0: restart at once).

    period_s: [s], > 0. overruns: ticks that ended at or after the next deadline.
    """

    def __init__(self, period_s: float, resync_after_s: float = 0.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not period_s > 0:
            raise ConfigError(f"period_s={period_s} must be > 0")
        if not resync_after_s >= 0:
            raise ConfigError(f"resync_after_s={resync_after_s} must be >= 0")
        self.period_s = float(period_s)
        self.resync_after_s = float(resync_after_s)
        self._clock = clock
        self.next_at = clock()
        self.overruns = 0
        self.resyncs = 0

    def remaining(self) -> float:
        """Seconds until the next tick is due (<= 0: due now)."""
        return self.next_at - self._clock()

    def advance(self) -> float:
        """Move to the next deadline; returns the time to wait for it [s] (0 when already late)."""
        self.next_at += self.period_s
        delay = self.next_at - self._clock()
        if delay > 0:
            return delay
        self.overruns += 1
        if -delay > self.resync_after_s:
            self.resyncs += 1
            self.next_at = self._clock()
        return 0.0

    def wait(self, stop: threading.Event) -> None:
        """End the current tick: sleep until the next one is due, or until ``stop`` is set."""
        delay = self.advance()
        if delay > 0:
            stop.wait(delay)


class RateLimit:
    """At most ``rate_hz`` events per second in the long run, with bursts of up to ``burst`` (a token bucket).

    The bucket holds up to ``burst`` tokens and gains ``rate_hz`` of them per second; :meth:`take` spends
    one if there is one. Over any window of T seconds at most ``burst + rate_hz * T`` events pass, so a
    stream of events at ``rate_hz`` with jitter passes whole, and a faster one is thinned to ``rate_hz``.

    rate_hz: [1/s], > 0. burst: tokens, >= 1 (the bucket starts full).
    """

    def __init__(self, rate_hz: float, burst: float = 2.0, clock: Callable[[], float] = time.monotonic) -> None:
        if not rate_hz > 0:
            raise ConfigError(f"rate_hz={rate_hz} must be > 0")
        if not burst >= 1:
            raise ConfigError(f"burst={burst} must be >= 1")
        self.rate_hz, self.burst = float(rate_hz), float(burst)
        self._clock = clock
        self._tokens = self.burst
        self._at = clock()

    def _refill(self) -> float:
        now = self._clock()
        self._tokens = min(self.burst, self._tokens + (now - self._at) * self.rate_hz)
        self._at = now
        return now

    def take(self) -> bool:
        """Spend a token if one is there; whether it was."""
        self._refill()
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False

    def wait_s(self) -> float:
        """Seconds until a token is there (0: now)."""
        self._refill()
        return max(0.0, (1.0 - self._tokens) / self.rate_hz)


def paced(pacer: Pacer | float, stop: threading.Event) -> Iterator[int]:
    """Yield 0, 1, 2, ... once a period until ``stop`` is set; the loop body runs between yields.

    ``for k in paced(0.01, stop): body()`` runs ``body`` at 100 Hz. Pass a :class:`Pacer` to
    choose its resync and read its overruns.
    """
    p = pacer if isinstance(pacer, Pacer) else Pacer(float(pacer))
    k = 0
    while not stop.is_set():
        yield k
        k += 1
        p.wait(stop)


# -- control requests ----------------------------------------------------------------------------------
class ControlQueue:
    """Control requests from Zenoh threads, answered on the service's own thread.

    ``node.serve(key, controls.handler("reset"))`` queues each request with a :class:`Reply`;
    the service thread calls :meth:`drain` with its ``do(verb, request) -> reply map`` between
    ticks. ``notify`` (optional) is called after a request is queued, to wake a waiting loop.
    A handler waits ``timeout_s`` [s] for the answer, or a verb's own in ``timeouts`` (a long one's).
    """

    def __init__(self, notify: Callable[[], None] | None = None, timeout_s: float = 30.0,
                 name: str = "control", timeouts: Mapping[str, float] | None = None) -> None:
        self._queue: queue.Queue = queue.Queue()
        self._notify = notify
        self.timeout_s = float(timeout_s)
        self.timeouts = {verb: float(t) for verb, t in (timeouts or {}).items()}
        self.name = name  # how a request that timed out is named: "<name> '<verb>' was not handled ..."

    def handler(self, verb: str) -> Callable[[dict[str, Any]], Mapping[str, Any]]:
        timeout_s = self.timeouts.get(verb, self.timeout_s)

        def handle(request: dict[str, Any]) -> Mapping[str, Any]:
            return self.put(verb, request).wait(f"{self.name} {verb!r}", timeout_s)
        return handle

    def put(self, verb: str, request: dict[str, Any]) -> Reply:
        """Queue a request from anywhere (a Zenoh thread, a viewer's key) without waiting; its :class:`Reply`."""
        reply = Reply()
        self._queue.put((verb, request, reply))
        if self._notify is not None:
            self._notify()
        return reply

    def drain(self, do: Callable[[str, dict[str, Any]], Mapping[str, Any]],
              later: Mapping[str, Callable[[dict[str, Any], Reply], None]] | None = None,
              limit: int | None = None) -> int:
        """Answer every queued request with ``do`` (at most ``limit``, the oldest first); returns how many were
        taken. A verb in ``later`` is handed to its function with its :class:`Reply`, which answers it when it is
        done (on another thread, say)."""
        n = 0
        while limit is None or n < limit:
            try:
                verb, request, reply = self._queue.get_nowait()
            except queue.Empty:
                return n
            if later is not None and verb in later:
                later[verb](request, reply)
            else:
                reply.answer(lambda: do(verb, request))
            n += 1
        return n
