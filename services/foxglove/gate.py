"""The door of ``ilosa viz``: a WebSocket handshake check in front of the Foxglove SDK's server.

Why: a web page in the operator's browser may open ``ws://127.0.0.1:8765`` (cross-site WebSocket hijacking)
or reach it under its own name once its DNS points at 127.0.0.1 (DNS rebinding), and from there execute,
teleoperate and overwrite the model. The SDK (``foxglove-sdk`` 0.30.3) checks neither ``Origin`` nor
``Host`` (``rust/foxglove/src/websocket/handshake.rs`` at foxglove/foxglove-sdk 0186e317: only the
subprotocol), and it accepts only the subprotocol ``foxglove.sdk.v1``, where the protocol's own client
offers ``foxglove.websocket.v1`` (``FoxgloveClient.SUPPORTED_SUBPROTOCOL`` in @foxglove/ws-protocol 0.8.0;
the same protocol: docs/spec.md at foxglove/ws-protocol).

So the SDK's server listens on a loopback port of its own, behind TLS with a certificate made at start-up
that only this process trusts (a browser's page cannot complete that handshake, whatever port it finds),
and the public port is this gate. For each connection it reads the HTTP upgrade request (at most
:data:`HEAD_MAX` bytes within :data:`HEAD_TIMEOUT_S`) and applies, in order, the rules of
:func:`check_handshake`:

1. ``Host`` names this machine's loopback (``localhost``, ``127.0.0.1``, ``[::1]``, any port), the address
   served on, or a ``--allow-host`` name: anything else is a rebinding (403);
2. ``Origin`` is absent (a program, not a page), ``file://``, a loopback ``http(s)`` page, or one of the
   ``--allow-origin`` values exactly (for example ``https://app.foxglove.dev`` for Foxglove in a browser):
   anything else, ``null`` included (sandboxed frames send it), is another site (403);
3. ``Sec-WebSocket-Protocol`` offers ``foxglove.websocket.v1`` or ``foxglove.sdk.v1`` (400 otherwise).

A refused handshake gets one HTTP status line naming the rule, is counted by reason and logged (the first
:data:`LOG_FIRST` of each reason). An accepted one is forwarded to the SDK's server with the subprotocol it
takes, its answer goes back naming the subprotocol the client chose, and from then on bytes are copied
both ways unchanged (WebSocket frames do not depend on the subprotocol's name).
"""

from __future__ import annotations

import asyncio
import datetime
import enum
import ipaddress
import logging
import ssl
import threading
from dataclasses import dataclass, field
from typing import Mapping
from urllib.parse import urlsplit

from ilosa.errors import ConfigError

log = logging.getLogger("ilosa.viz")

#: the subprotocols a client may offer, in our order of preference; the SDK's server speaks the second
SUBPROTOCOLS = ("foxglove.websocket.v1", "foxglove.sdk.v1")
SDK_SUBPROTOCOL = "foxglove.sdk.v1"
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
HEAD_MAX = 16 * 1024  # [bytes] of request line and headers
HEAD_TIMEOUT_S = 10.0
MAX_CONNECTIONS = 32
LOG_FIRST = 5
CHUNK = 64 * 1024


class Refusal(enum.Enum):
    """Why a handshake was refused; the value is the HTTP status and text the client gets."""

    NOT_UPGRADE = "400 not a WebSocket upgrade request"
    HOST = "403 Host is not this machine's loopback (DNS rebinding?)"
    ORIGIN = "403 Origin is another site's page"
    SUBPROTOCOL = "400 Missing expected sec-websocket-protocol header: offer foxglove.websocket.v1"
    TOO_MANY = "503 too many connections"


@dataclass(frozen=True)
class Verdict:
    """The gate's decision on one handshake: ``refusal`` None and the chosen ``subprotocol``, or why not."""

    refusal: Refusal | None
    subprotocol: str | None = None
    detail: str = ""


@dataclass(frozen=True)
class GateConfig:
    """Who may open the live view.

    served_host: the address the gate listens on (its literal form is an allowed ``Host``).
    allow_origins: ``Origin`` values accepted besides the local ones, compared exactly (scheme://host[:port]).
    allow_hosts: host names accepted in ``Host`` besides the loopback ones (and ``served_host``).
    """

    served_host: str = "127.0.0.1"
    allow_origins: tuple[str, ...] = ()
    allow_hosts: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        for o in self.allow_origins:
            parts = urlsplit(o)
            if parts.scheme not in ("http", "https") or not parts.hostname or parts.path not in ("", "/") \
                    or parts.query or parts.fragment:
                raise ConfigError(f"--allow-origin {o!r} must look like https://app.foxglove.dev "
                                  "(scheme http or https, a host, an optional port, no path)")
        for h in self.allow_hosts:
            if not h or any(c in h for c in "/: @"):
                raise ConfigError(f"--allow-host {h!r} must be a bare host name such as myhost.local")

    def hosts(self) -> frozenset[str]:
        extra = () if self.served_host in ("0.0.0.0", "::", "") else (self.served_host.strip("[]").lower(),)
        return frozenset(LOOPBACK_NAMES + extra + tuple(h.lower() for h in self.allow_hosts))


def _host_name(value: str) -> str | None:
    """The host of a ``Host`` header value (without port, brackets, trailing dot), lower case; None if malformed."""
    v = value.strip().lower()
    if v.startswith("["):
        end = v.find("]")
        if end < 0 or (v[end + 1:] and not (v[end + 1] == ":" and v[end + 2:].isdigit())):
            return None
        return v[1:end]
    name, _, port = v.partition(":")
    if port and not port.isdigit():
        return None
    return name.rstrip(".") or None


def _is_loopback(name: str) -> bool:
    if name == "localhost":
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


def check_handshake(method: str, headers: Mapping[str, str], cfg: GateConfig) -> Verdict:
    """The rules of the module docstring, in order; ``headers`` has lower-case names."""
    if method != "GET" or headers.get("upgrade", "").lower() != "websocket":
        return Verdict(Refusal.NOT_UPGRADE, detail=f"{method} upgrade={headers.get('upgrade')!r}")
    host = _host_name(headers.get("host", ""))
    if host is None or not (host in cfg.hosts() or _is_loopback(host)):
        return Verdict(Refusal.HOST, detail=f"Host {headers.get('host')!r}")
    origin = headers.get("origin")
    if origin is not None and origin.strip() not in cfg.allow_origins:
        o = origin.strip()
        parts = urlsplit(o)
        local = parts.scheme == "file" or (parts.scheme in ("http", "https") and parts.hostname is not None
                                           and _is_loopback(parts.hostname))
        if not local:
            return Verdict(Refusal.ORIGIN, detail=f"Origin {origin!r}")
    offered = [p.strip() for p in headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
    chosen = next((p for p in offered if p in SUBPROTOCOLS), None)
    if chosen is None:
        return Verdict(Refusal.SUBPROTOCOL, detail=f"offered {offered}")
    return Verdict(None, chosen)


def parse_head(head: bytes) -> tuple[str, list[tuple[str, str]]]:
    """Request method and headers (name as sent, value) of an HTTP request head; ValueError if malformed."""
    lines = head.decode("latin-1").split("\r\n")
    parts = lines[0].split(" ")
    if len(parts) != 3 or not parts[2].startswith("HTTP/1."):
        raise ValueError(f"bad request line {lines[0][:80]!r}")
    headers = []
    for line in lines[1:]:
        if not line:
            continue
        name, sep, value = line.partition(":")
        if not sep or not name.strip():
            raise ValueError(f"bad header line {line[:80]!r}")
        headers.append((name.strip(), value.strip()))
    return parts[0], headers


def inner_tls() -> tuple[bytes, bytes, ssl.SSLContext]:
    """A self-signed certificate for 127.0.0.1 made now: (cert PEM, PKCS#8 key PEM, a client context trusting it)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "ilosa viz (inner, this process only)")])
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=30))
            .add_extension(x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                           critical=False)
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .sign(key, hashes.SHA256()))
    pem = cert.public_bytes(serialization.Encoding.PEM)
    key_pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                serialization.NoEncryption())
    ctx = ssl.create_default_context(cadata=pem.decode())
    return pem, key_pem, ctx


class Gate:
    """The public port: checks each handshake, then splices the connection to the SDK's TLS port.

    Runs its own asyncio loop on a daemon thread; ``counters`` (refusals by :class:`Refusal` name, ``accepted``)
    are read under ``lock``.
    """

    def __init__(self, cfg: GateConfig, host: str, port: int, inner_port: int, inner_ctx: ssl.SSLContext) -> None:
        self.cfg, self.inner_port, self.inner_ctx = cfg, inner_port, inner_ctx
        self.lock = threading.Lock()
        self.counters: dict[str, int] = {"accepted": 0, **{r.name.lower(): 0 for r in Refusal}}
        self._open = 0
        self._loop = asyncio.new_event_loop()
        self._server = self._loop.run_until_complete(
            asyncio.start_server(self._handle, host, port, limit=HEAD_MAX, reuse_address=True))
        self.port = self._server.sockets[0].getsockname()[1]
        self._thread = threading.Thread(target=self._loop.run_forever, name="viz-gate", daemon=True)
        self._thread.start()

    def _count(self, name: str) -> int:
        with self.lock:
            self.counters[name] += 1
            return self.counters[name]

    async def _refuse(self, writer: asyncio.StreamWriter, verdict: Verdict, peer) -> None:
        n = self._count(verdict.refusal.name.lower())
        if n <= LOG_FIRST:
            log.warning("refused a WebSocket handshake from %s: %s (%s)%s", peer, verdict.refusal.value[4:],
                        verdict.detail, " (further ones of this kind are only counted)" if n == LOG_FIRST else "")
        body = verdict.refusal.value[4:].encode()
        writer.write(f"HTTP/1.1 {verdict.refusal.value}\r\nContent-Type: text/plain\r\nContent-Length: {len(body)}\r\n"
                     "Connection: close\r\n\r\n".encode() + body)
        try:
            await writer.drain()
        except ConnectionError:
            pass

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = writer.get_extra_info("peername")
        inner_writer = None
        with self.lock:
            self._open += 1
            crowded = self._open > MAX_CONNECTIONS
        try:
            if crowded:
                await self._refuse(writer, Verdict(Refusal.TOO_MANY), peer)
                return
            try:
                head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), HEAD_TIMEOUT_S)
                method, headers = parse_head(head[:-4])
            except (asyncio.TimeoutError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, ValueError,
                    ConnectionError) as exc:
                await self._refuse(writer, Verdict(Refusal.NOT_UPGRADE, detail=type(exc).__name__), peer)
                return
            lower = {}
            for name, value in headers:  # repeated headers are joined, as HTTP allows
                k = name.lower()
                lower[k] = f"{lower[k]}, {value}" if k in lower else value
            verdict = check_handshake(method, lower, self.cfg)
            if verdict.refusal is not None:
                await self._refuse(writer, verdict, peer)
                return
            inner_reader, inner_writer = await asyncio.open_connection(
                "127.0.0.1", self.inner_port, ssl=self.inner_ctx, server_hostname="127.0.0.1")
            request_line = head.split(b"\r\n", 1)[0].decode("latin-1")
            out = [request_line] + [f"{n}: {v}" for n, v in headers if n.lower() != "sec-websocket-protocol"]
            out.append(f"Sec-WebSocket-Protocol: {SDK_SUBPROTOCOL}")
            inner_writer.write(("\r\n".join(out) + "\r\n\r\n").encode("latin-1"))
            answer = await asyncio.wait_for(inner_reader.readuntil(b"\r\n\r\n"), HEAD_TIMEOUT_S)
            lines = answer[:-4].decode("latin-1").split("\r\n")
            lines = [f"sec-websocket-protocol: {verdict.subprotocol}"
                     if ln.lower().startswith("sec-websocket-protocol:") else ln for ln in lines]
            writer.write(("\r\n".join(lines) + "\r\n\r\n").encode("latin-1"))
            await writer.drain()
            self._count("accepted")
            await asyncio.gather(self._copy(reader, inner_writer), self._copy(inner_reader, writer))
        except (ConnectionError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, asyncio.TimeoutError,
                ssl.SSLError, OSError) as exc:
            log.debug("connection from %s ended: %s", peer, exc)
        finally:
            with self.lock:
                self._open -= 1
            for w in (writer, inner_writer):
                if w is not None:
                    w.close()

    @staticmethod
    async def _copy(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
        try:
            while True:
                data = await src.read(CHUNK)
                if not data:
                    break
                dst.write(data)
                await dst.drain()
        except (ConnectionError, ssl.SSLError, OSError):
            pass
        finally:
            dst.close()

    def close(self) -> None:
        def _stop() -> None:
            self._server.close()
            self._loop.stop()
        if self._loop.is_running():
            self._loop.call_soon_threadsafe(_stop)
            self._thread.join(timeout=5.0)
