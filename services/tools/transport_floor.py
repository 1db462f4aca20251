"""The floors beneath the control loop's latency: a 1 kHz ping-pong between two Python processes on loopback.

``ping_pong(kind, rate_hz, seconds)`` starts a second process that sends back every message it gets, sends
one message of ``SIZE`` bytes (a state is 418) every 1/``rate_hz`` s for ``seconds``, and times each echo
from just before its send to its arrival:

- ``"zenoh"``: bare zenoh-python, peers on 127.0.0.1 with multicast scouting off, *express* publishers at
  ``Priority.REAL_TIME`` as our control keys use, the echo sent from the subscriber's callback; no msgpack,
  no schema, no Node. What the Zenoh binding itself costs on this machine.
- ``"zenoh-shm"``: the same with Zenoh's shared-memory transport optimisation for every message
  (``transport/shared_memory/transport_optimization/message_size_threshold`` lowered from its default 3072
  bytes to 1, so a 418-byte message goes through a shared-memory buffer between the two same-host peers
  instead of the TCP link; shared memory is on by default in zenoh 1.10, ``mode`` lazy).
- ``"tcp"``: one TCP connection (``TCP_NODELAY``), the echo sent from a blocking ``recv`` loop. What the
  operating system and Python cost without Zenoh.

``services.tools.bench`` table 2 prints both beside the policy server and the echo process (which add our
messages and schemas), so each layer's share of the latency is read off one run. Returns
``{"sent", "answered", "q"}`` with latency quantiles in ms (:func:`quantiles`, which table 2 uses for every row).
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from typing import Any, Callable

from ..keys import FLOOR_PING, FLOOR_PONG

#: bytes per message: about a state's size on the wire
SIZE = 418
KINDS = ("zenoh", "zenoh-shm", "tcp")


def quantiles(lat: list[float]) -> dict[str, float]:
    """p50, p99, p99.9 and max of latencies [s], in ms."""
    lat = sorted(lat)
    q = lambda f: lat[min(len(lat) - 1, int(f * len(lat)))] * 1e3  # noqa: E731
    return {"p50": q(0.5), "p99": q(0.99), "p99.9": q(0.999), "max": lat[-1] * 1e3}


#: the sequence number of the readiness probe, never a timed message's
_PROBE = 2**64 - 1
#: how long the echo process may take to start and answer its first probe [s]
READY_TIMEOUT_S = 120.0
#: the message size from which Zenoh moves a put through shared memory, for ``"zenoh-shm"`` [bytes]
SHM_THRESHOLD = 1


def _zenoh_session(listen: str, connect: str | None, shm: bool = False):
    import zenoh

    c = zenoh.Config()
    if shm:
        c.insert_json5("transport/shared_memory/enabled", "true")
        c.insert_json5("transport/shared_memory/transport_optimization/enabled", "true")
        c.insert_json5("transport/shared_memory/transport_optimization/message_size_threshold", str(SHM_THRESHOLD))
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps([listen]))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps([connect]))
    return zenoh.open(c)


def _congestion(reliable: bool):
    """Zenoh's congestion control for the floor's publishers: DROP as our control keys use (a put is dropped
    when the link's queue is full), BLOCK when every message must come back (the tests)."""
    import zenoh

    return zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP


def _pong(kind: str, ports: list[int], seconds: float, reliable: bool = False) -> int:
    """The echoing side, for ``seconds`` at most."""
    if kind in ("zenoh", "zenoh-shm"):
        import zenoh

        s = _zenoh_session(f"tcp/127.0.0.1:{ports[1]}", f"tcp/127.0.0.1:{ports[0]}", shm=kind == "zenoh-shm")
        pub = s.declare_publisher(FLOOR_PONG, express=True, priority=zenoh.Priority.REAL_TIME,
                                  congestion_control=_congestion(reliable))
        s.declare_subscriber(FLOOR_PING, lambda sample: pub.put(sample.payload.to_bytes()))
        time.sleep(seconds)
        s.close()
        return 0
    c = socket.create_connection(("127.0.0.1", ports[0]), timeout=seconds)
    c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    buf, deadline = b"", time.monotonic() + seconds
    while time.monotonic() < deadline:
        data = c.recv(65536)
        if not data:
            break
        buf += data
        whole = len(buf) - len(buf) % SIZE
        if whole:
            c.sendall(buf[:whole])
            buf = buf[whole:]
    c.close()
    return 0


def ping_pong(kind: str, rate_hz: float = 1000.0, seconds: float = 10.0, reliable: bool = False) -> dict[str, Any]:
    """Echo latencies of ``kind`` (one of :data:`KINDS`) at ``rate_hz`` for ``seconds`` (see the module).

    reliable: Zenoh's publishers block instead of dropping when a queue is full, and the last answers are
    waited for until none has come for 10 s instead of 2 s, so that every message comes back however loaded
    the machine is (TCP always is)."""
    from ..launcher import free_ports

    if kind not in KINDS:
        raise ValueError(f"kind {kind!r} is not one of {', '.join(KINDS)}")
    sent: dict[int, float] = {}
    lat: list[float] = []
    lock = threading.Lock()
    echoing = threading.Event()

    def arrived(msg: bytes) -> None:
        now = time.perf_counter()
        seq = int.from_bytes(msg[:8], "little")
        if seq == _PROBE:
            echoing.set()
            return
        with lock:
            t0 = sent.pop(seq, None)
        if t0 is not None:
            lat.append(now - t0)

    ports = free_ports(2)
    argv = [sys.executable, "-m", "services.tools.transport_floor", kind, str(ports[0]), str(ports[1]),
            str(seconds + (30 if reliable else 10)), "block" if reliable else "drop"]
    send: Callable[[bytes], None]
    if kind in ("zenoh", "zenoh-shm"):
        import zenoh

        session = _zenoh_session(f"tcp/127.0.0.1:{ports[0]}", None, shm=kind == "zenoh-shm")
        session.declare_subscriber(FLOOR_PONG, lambda sample: arrived(sample.payload.to_bytes()))
        pub = session.declare_publisher(FLOOR_PING, express=True, priority=zenoh.Priority.REAL_TIME,
                                        congestion_control=_congestion(reliable))
        proc = subprocess.Popen(argv)
        send, close = pub.put, session.close
    else:
        server = socket.create_server(("127.0.0.1", ports[0]))
        server.settimeout(READY_TIMEOUT_S)
        proc = subprocess.Popen(argv)
        conn, _ = server.accept()
        server.close()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.settimeout(0.5)

        def receive() -> None:
            buf = b""
            while True:
                try:
                    data = conn.recv(65536)
                except socket.timeout:  # a stalled echo on a loaded machine is late, not gone
                    continue
                except OSError:  # closed
                    return
                if not data:
                    return
                buf += data
                while len(buf) >= SIZE:
                    arrived(buf[:SIZE])
                    buf = buf[SIZE:]

        reader = threading.Thread(target=receive, daemon=True)
        reader.start()
        send, close = conn.sendall, conn.close
    seq = 0
    try:
        period, pad = 1.0 / rate_hz, bytes(SIZE - 8)
        # the timed run starts once the echo answers: a process starting on a loaded machine takes seconds
        deadline = time.monotonic() + READY_TIMEOUT_S
        while not echoing.wait(0.05):
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError(f"the {kind} echo did not answer within {READY_TIMEOUT_S:.0f} s")
            send(_PROBE.to_bytes(8, "little") + pad)
        nxt = time.perf_counter()
        for _ in range(max(1, round(seconds * rate_hz))):  # a count, paced: a stall is caught up, not cut short
            with lock:
                sent[seq] = time.perf_counter()
            send(seq.to_bytes(8, "little") + pad)
            seq += 1
            nxt += period
            time.sleep(max(0.0, nxt - time.perf_counter()))
        # the last answers: until none is missing, or none has come for a while (Zenoh may have dropped some)
        last, n, quiet = time.monotonic(), -1, 10.0 if reliable else 2.0
        while time.monotonic() - last < quiet:
            with lock:
                missing = len(sent)
            if missing == 0:
                break
            if missing != n:
                last, n = time.monotonic(), missing
            time.sleep(0.02)
    finally:
        close()
        proc.terminate()
        proc.wait(timeout=20)
    return {"sent": seq, "answered": len(lat), "q": quantiles(lat) if lat else {}}


if __name__ == "__main__":  # the echoing process: KIND PORT_PING PORT_PONG SECONDS [block|drop]
    raise SystemExit(_pong(sys.argv[1], [int(sys.argv[2]), int(sys.argv[3])], float(sys.argv[4]),
                           len(sys.argv) > 5 and sys.argv[5] == "block"))
