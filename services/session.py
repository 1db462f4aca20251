"""Zenoh sessions and the small runtime every service shares.

:class:`SessionOptions` is read once from the command line
(:func:`add_session_arguments`, :func:`session_options_from_args`) and turned
into a ``zenoh.Config`` by :func:`make_config`. Listening endpoints are always
explicit and multicast scouting is off unless asked for, so a test or a demo
never leaks beyond the addresses it names.

:class:`Node` owns one session, a liveliness token ``ilosa/<robot>/alive/<name>``,
its publishers, subscribers and queryables. Subscribers validate every payload
against its schema; a bad one is counted per kind, logged once per kind and
dropped (the callback is never called with it).
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import queue
import re
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import zenoh

from ilosa.errors import ConfigError, IlosaError, SchemaError

from . import schemas
from .keys import DEFAULT_ROBOT, Keys

log = logging.getLogger(__name__)

MODES = ("peer", "client", "router")


@dataclass(frozen=True)
class SessionOptions:
    """How a service joins the Zenoh mesh.

    robot: robot id, the second chunk of every key.
    mode: ``peer`` (default), ``client`` (through a router) or ``router``.
    listen / connect: endpoints such as ``tcp/127.0.0.1:7447``.
    multicast: multicast scouting; off by default.
    config_file: a Zenoh JSON5 config file read first; the options above override it.
    lease_ms: transport lease; a hung peer is noticed after about this long (a killed one at once,
      when its connection closes). 1 s proved too short on a loaded 2-core machine.
    """

    robot: str = DEFAULT_ROBOT
    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast: bool = False
    config_file: str | None = None
    lease_ms: int = 3000

    def __post_init__(self) -> None:
        Keys(self.robot)  # validates the id
        if self.mode not in MODES:
            raise ConfigError(f"session mode {self.mode!r} unknown; valid: {', '.join(MODES)}")
        for ep in self.listen:
            check_endpoint(ep, "listen")
        for ep in self.connect:
            check_endpoint(ep, "connect")
        if not 100 <= self.lease_ms <= 60_000:
            raise ConfigError(f"lease_ms={self.lease_ms} outside [100, 60000]")


#: Zenoh link protocols whose address is ``host:port``
IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
#: every link protocol an endpoint may name
PROTOCOLS = IP_PROTOCOLS + ("unixsock-stream", "unixpipe", "serial", "vsock")


def check_endpoint(endpoint: Any, role: str = "connect") -> None:
    """ConfigError unless ``endpoint`` is ``<protocol>/<address>`` with a valid port (before any session).

    ``role`` is ``listen`` (port 0: any free port) or ``connect`` (port 1..65535). Zenoh itself accepts
    ``tcp/127.0.0.1:notaport`` and then connects to nothing, silently.
    """
    example = "tcp/127.0.0.1:7447"
    if not isinstance(endpoint, str) or "/" not in endpoint:
        raise ConfigError(f"--{role} endpoint {endpoint!r} must look like {example}")
    proto, _, address = endpoint.partition("/")
    address = address.split("?", 1)[0].split("#", 1)[0]
    if proto not in PROTOCOLS:
        raise ConfigError(f"--{role} endpoint {endpoint!r}: protocol {proto!r} unknown; valid: {', '.join(PROTOCOLS)}")
    if not address:
        raise ConfigError(f"--{role} endpoint {endpoint!r} has no address after {proto}/")
    if proto not in IP_PROTOCOLS:
        return
    host, sep, port = address.rpartition(":")
    if not sep or not host or host in ("[]",):
        raise ConfigError(f"--{role} endpoint {endpoint!r} must be {proto}/HOST:PORT, e.g. {example}")
    low = 0 if role == "listen" else 1
    if not port.isdigit() or not low <= int(port) <= 65535:
        raise ConfigError(f"--{role} endpoint {endpoint!r}: port {port!r} is not a number in [{low}, 65535]")


def _zenoh_error_text(exc: BaseException) -> str:
    """A Zenoh error in one line, without the source paths of its Rust build."""
    text = str(exc)
    where = re.search(r"-->\s*(\d+):(\d+)", text)
    reason = re.search(r"=\s*(.+?)(?:\s+at\s+/\S+)?\.?\s*$", text, re.S)
    if reason:
        msg = " ".join(reason.group(1).split())
    else:
        msg = " ".join(re.sub(r"\s+at\s+/\S+", "", text).split())
    return f"line {where.group(1)}, column {where.group(2)}: {msg}" if where else msg


def check_session_options(opts: "SessionOptions") -> None:
    """Everything that can be checked before a session opens: the config file is read and merged.

    Raises ConfigError naming the file when it is missing or not valid JSON5.
    """
    if opts.config_file:
        path = Path(opts.config_file)
        if not path.is_file():
            raise ConfigError(f"zenoh config file {path} not found" if not path.exists()
                              else f"zenoh config file {path} is not a file")
    make_config(opts)


def add_session_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the session options shared by every service's command line."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--robot", default=DEFAULT_ROBOT, help="robot id in every key (default: %(default)s)")
    g.add_argument("--mode", default="peer", choices=MODES, help="zenoh session mode (default: %(default)s)")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; default: none)")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable; default: none)")
    g.add_argument("--multicast", action="store_true", help="enable multicast scouting (default: off)")
    g.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="zenoh JSON5 config file read first; the options above override it (default: none)")


def session_options_from_args(args: argparse.Namespace) -> SessionOptions:
    return SessionOptions(
        robot=args.robot, mode=args.mode, listen=tuple(args.listen), connect=tuple(args.connect),
        multicast=args.multicast, config_file=args.zenoh_config,
    )


def session_argv(opts: SessionOptions) -> list[str]:
    """The command-line words that reproduce ``opts`` (used by the launcher)."""
    argv = ["--robot", opts.robot, "--mode", opts.mode]
    for ep in opts.listen:
        argv += ["--listen", ep]
    for ep in opts.connect:
        argv += ["--connect", ep]
    if opts.multicast:
        argv.append("--multicast")
    if opts.config_file:
        argv += ["--zenoh-config", opts.config_file]
    return argv


def make_config(opts: SessionOptions) -> zenoh.Config:
    """Build the zenoh configuration (values are JSON5 text); ConfigError naming a bad config file."""
    try:
        conf = zenoh.Config.from_file(opts.config_file) if opts.config_file else zenoh.Config()
    except (zenoh.ZError, OSError) as exc:
        raise ConfigError(f"zenoh config file {opts.config_file} is not a valid Zenoh JSON5 config: "
                          f"{_zenoh_error_text(exc)}") from None
    conf.insert_json5("mode", json.dumps(opts.mode))
    if opts.listen or not opts.config_file:
        conf.insert_json5("listen/endpoints", json.dumps(list(opts.listen)))
    if opts.connect or not opts.config_file:
        conf.insert_json5("connect/endpoints", json.dumps(list(opts.connect)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(opts.multicast)))
    conf.insert_json5("scouting/delay", "0")
    conf.insert_json5("transport/link/tx/lease", str(int(opts.lease_ms)))
    if opts.mode == "client":  # wait for the router (a container may start first), and retry briskly
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/retry", '{"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}')
    return conf


def open_session(opts: SessionOptions) -> zenoh.Session:
    config = make_config(opts)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise ConfigError(f"cannot open a zenoh session (listen {', '.join(opts.listen) or 'none'}, connect "
                          f"{', '.join(opts.connect) or 'none'}): {_zenoh_error_text(exc)}") from None


class SendPort:
    """A publisher of one message kind that fills in ``seq`` and validates on send."""

    def __init__(self, publisher: zenoh.Publisher, kind: str) -> None:
        self._pub = publisher
        self.kind = kind
        self.seq = 0
        self._lock = threading.Lock()
        self._last: tuple[int, bytes] | None = None

    def send(self, message: Mapping[str, Any]) -> int:
        """Validate, pack and publish; returns the ``seq`` used. Raises SchemaError on a bad message."""
        with self._lock:
            seq = self.seq
            payload = schemas.encode(self.kind, {**message, "seq": seq})
            self._pub.put(payload)
            self._last = seq, payload
            self.seq = (seq + 1) % (schemas.SEQ_MAX + 1)  # a uint32 on the wire: wraps after 2**32 messages
            return seq

    def repeat(self) -> int | None:
        """Publish the last message sent again, the same bytes (the same ``seq``); returns that seq (None: none yet)."""
        with self._lock:
            if self._last is None:
                return None
            self._pub.put(self._last[1])
            return self._last[0]

    def undeclare(self) -> None:
        self._pub.undeclare()


@dataclass
class DropCounter:
    """Malformed messages, counted per kind; each kind is logged the first time only."""

    counts: collections.Counter = field(default_factory=collections.Counter)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def drop(self, kind: str, reason: str, logger: logging.Logger) -> None:
        with self.lock:
            first = self.counts[kind] == 0
            self.counts[kind] += 1
        if first:
            logger.warning("dropped a malformed %s message (logged once per kind): %s", kind, reason)

    def snapshot(self) -> dict[str, int]:
        with self.lock:
            return {f"malformed_{k}": int(v) for k, v in self.counts.items()}


class Node:
    """One service's presence on the mesh: session, liveliness token and declared entities.

    Use as a context manager; :meth:`close` undeclares everything.
    """

    def __init__(self, name: str, opts: SessionOptions, logger: logging.Logger | None = None,
                 alive: bool = True) -> None:
        """``alive``: declare ``alive/<name>`` now; False leaves it to :meth:`declare_alive`, once the
        service's subscribers and queryables exist (the service template does so)."""
        self.name = name
        self.opts = opts
        self.keys = Keys(opts.robot)
        self.log = logger or logging.getLogger(f"ilosa.{name}")
        self.session = open_session(opts)
        self.dropped = DropCounter()
        self._entities: list[Any] = []
        self._token = None
        if alive:
            self.declare_alive()

    def declare_alive(self) -> None:
        """Declare the ``alive/<name>`` token (once). A peer that sees it has seen every subscriber and
        queryable declared before it too (a session sends its declarations down each link in order), so a
        control request right after the token appears finds its handler."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(self.keys.alive(self.name))
            self._entities.append(self._token)

    # -- declaring ---------------------------------------------------------------------------
    def sender(self, key: str, kind: str, block: bool = False, express: bool = False,
               real_time: bool = False) -> SendPort:
        """A publisher for ``kind`` on ``key``; ``block`` for messages that must arrive.

        ``express``: every message leaves at once instead of waiting to be batched with others (Zenoh's
        express policy: lower latency, lower throughput), for the control loop's keys. ``real_time``: send
        at ``Priority.REAL_TIME``, a queue of its own in every Zenoh transport, so that a blocked or busy
        lower-priority queue (events, status) cannot hold the message back; messages of different
        priorities are no longer ordered with respect to each other.
        """
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        options: dict[str, Any] = {"express": True} if express else {}
        if real_time:
            options["priority"] = zenoh.Priority.REAL_TIME
        pub = self.session.declare_publisher(key, congestion_control=cc, **options)
        port = SendPort(pub, kind)
        self._entities.append(pub)
        return port

    def subscribe(self, key: str, kind: str | None, handler: Callable[[str, Any], None]) -> None:
        """Call ``handler(key, message)`` for every valid message on ``key``.

        With ``kind`` None the kind is looked up from the concrete key (for wildcards);
        keys without a schema are passed raw bytes. The handler runs on a zenoh thread.
        """

        def on_sample(sample: zenoh.Sample) -> None:
            concrete = str(sample.key_expr)
            k = kind or self.keys.kind_of(concrete)
            payload = sample.payload.to_bytes()
            if k is None:
                msg: Any = payload
            else:
                try:
                    msg = schemas.decode(k, payload)
                except SchemaError as exc:
                    self.dropped.drop(k, str(exc), self.log)
                    return
            try:
                handler(concrete, msg)
            except IlosaError as exc:
                self.dropped.drop(k or "raw", f"refused by handler: {exc}", self.log)
            except Exception:  # a bug in a handler must not kill the zenoh thread silently
                self.log.exception("handler for %s failed", concrete)

        self._entities.append(self.session.declare_subscriber(key, on_sample))

    def watch_liveliness(self, key: str, handler: Callable[[str, bool], None]) -> None:
        """Call ``handler(key, alive)`` for tokens matching ``key``, including existing ones."""

        def on_sample(sample: zenoh.Sample) -> None:
            handler(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._entities.append(self.session.liveliness().declare_subscriber(key, on_sample, history=True))

    def declare_token(self, key: str) -> Any:
        token = self.session.liveliness().declare_token(key)
        self._entities.append(token)
        return token

    def serve(self, key: str, handler: Callable[[dict[str, Any]], Mapping[str, Any]]) -> None:
        """A queryable: ``handler(request) -> reply`` maps; errors become ``{ok: False, error}``."""

        def on_query(query: zenoh.Query) -> None:
            try:
                request = schemas.unpack_plain(query.payload.to_bytes() if query.payload else b"")
                reply = {"ok": True, **handler(request)}
            except IlosaError as exc:  # the schema bounds a string at 256 characters
                text = str(exc)
                reply = {"ok": False, "error": text if len(text) <= 256 else text[:253] + "..."}
            except Exception as exc:  # reported to the caller, logged here
                self.log.exception("control %s failed", key)
                reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
            try:
                query.reply(query.key_expr, schemas.pack_plain(reply))
            except SchemaError as exc:
                query.reply(query.key_expr, schemas.pack_plain({"ok": False, "error": str(exc)}))
            finally:
                # finalise now: the asker's get() ends only when the query is dropped, and an error's
                # traceback keeps this frame (and the query) alive until the cyclic GC runs
                query.drop()

        self._entities.append(self.session.declare_queryable(key, on_query))

    def request(self, key: str, payload: Mapping[str, Any] | None = None, timeout: float = 5.0) -> dict[str, Any]:
        """Send a control request and return the first reply (ConnectionError when none arrives)."""
        return request(self.session, key, payload, timeout)

    def request_later(self, key: str, payload: Mapping[str, Any] | None = None,
                      timeout: float = 5.0) -> "PendingRequest":
        """Send a control request and return at once; its answer is :meth:`PendingRequest.poll`'s."""
        return PendingRequest(self.session, key, payload, timeout)

    # -- closing -----------------------------------------------------------------------------
    def close(self) -> None:
        undeclare_all(self._entities)
        try:
            self.session.close()
        except Exception:
            pass

    def __enter__(self) -> "Node":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Reply:
    """A one-shot answer to a control request: a Zenoh thread waits, the service's own thread answers.

    Services touch their state from one thread only, so a queryable hands the request over (with a
    Reply) and :meth:`wait` blocks until the service thread calls :meth:`answer`.
    """

    def __init__(self) -> None:
        self._slot: queue.Queue = queue.Queue(maxsize=1)

    def answer(self, fn: Callable[[], Mapping[str, Any]]) -> None:
        """Run ``fn`` (on the service thread) and pass its result, or its error, to the waiter."""
        try:
            self._slot.put((True, fn()))
        except IlosaError as exc:
            self._slot.put((False, exc))
        except Exception as exc:  # reported to the caller and logged here
            log.exception("control request failed")
            self._slot.put((False, IlosaError(f"{type(exc).__name__}: {exc}")))

    def fail(self, exc: BaseException) -> None:
        """Pass an error found elsewhere (for example on a background thread) to the waiter, as :meth:`answer` would."""
        self.answer(lambda: _reraise(exc))

    def wait(self, what: str, timeout: float = 30.0) -> Mapping[str, Any]:
        try:
            ok, value = self._slot.get(timeout=timeout)
        except queue.Empty:
            raise IlosaError(f"{what} was not handled within {timeout:.0f} s") from None
        if not ok:
            try:
                raise value
            finally:  # no cycle frame -> exception -> traceback -> frame: it kept the zenoh query (and
                del value  # its reply) alive until a garbage collection, so error replies timed out
        return value


def _reraise(exc: BaseException):
    raise exc


def undeclare_all(entities: list[Any]) -> None:
    """Undeclare Zenoh entities (subscribers, publishers, queryables, tokens), the newest first, and forget them;
    one already gone with a closed session is passed over."""
    for ent in reversed(entities):
        try:
            ent.undeclare()
        except Exception:  # already gone with a closed session
            pass
    entities.clear()


def request(session: zenoh.Session, key: str, payload: Mapping[str, Any] | None = None,
            timeout: float = 5.0) -> dict[str, Any]:
    """Send a control request on ``key`` and return the first reply as a map."""
    for reply in session.get(key, payload=schemas.pack_plain(payload or {}), timeout=timeout):
        return _reply_map(key, reply)
    raise ConnectionError(f"no service answered control {key} within {timeout} s")


def _reply_map(key: str, reply: zenoh.Reply) -> dict[str, Any]:
    """A control reply's map; ConnectionError for Zenoh's error reply (a timeout, or the service's own)."""
    if reply.ok is not None:
        return schemas.unpack_plain(reply.ok.payload.to_bytes())
    raise ConnectionError(f"control {key} answered with an error: {reply.err.payload.to_bytes()!r}")


class PendingRequest:
    """A control request sent without waiting for its answer: :meth:`poll` never blocks.

    For a thread that must not stop (the realtime control thread): a service whose queryable exists but does
    not answer would hold a blocking :func:`request` for its whole ``timeout``.
    """

    def __init__(self, session: zenoh.Session, key: str, payload: Mapping[str, Any] | None = None,
                 timeout: float = 5.0) -> None:
        self.key, self.timeout = key, timeout
        self._replies = session.get(key, payload=schemas.pack_plain(payload or {}), timeout=timeout)

    def poll(self) -> dict[str, Any] | None:
        """The first reply as a map once it has come, None until then; ConnectionError once the request has
        ended without a reply (no service, or none within ``timeout`` [s]) or with an error reply."""
        try:
            reply = self._replies.try_recv()
        except zenoh.ZError:  # the channel is closed: every service that could answer has, with no reply
            raise ConnectionError(f"no service answered control {self.key} within {self.timeout} s") from None
        return None if reply is None else _reply_map(self.key, reply)
