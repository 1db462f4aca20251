"""The metrics logger: records every message under ``ilosa/<robot>/**`` to MCAP and computes the metrics.

The MCAP file has one channel a key with a JSON Schema generated from (:mod:`.channels`)
``services.schemas``, so Foxglove opens it and shows every field, the ``metrics``
topic included. It is written by Foxglove's own MCAP writer (``foxglove-sdk``)
into a :class:`services.foxglove.mcap_sink.CrashSafeFile`: every ``COMMIT_PERIOD_S`` the
current chunk is finished and committed, so the file opens with the standard
reader at any moment and a SIGKILL loses at most that period.
Messages are written by one writer thread; Zenoh callbacks only enqueue. A message
the recorder or the metrics cannot take is counted (``refused_<kind>``) and
skipped; the logger keeps running.
The metrics, the same for every task (:mod:`services.session_metrics`), are answered on
``logger/ctl/metrics`` and published on ``metrics`` once a second; whether a round succeeded is each
experiment's own test, applied to the recording.
"""

from __future__ import annotations

import argparse
import logging
import queue
import threading
import time
from pathlib import Path
from typing import Any, Callable

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from ..runtime import Plan, output_file, service_main
from ..session import Node
from ..session_metrics import SessionMetrics
from .channels import JsonChannels, json_ready
from .mcap_sink import CrashSafeFile
from .scene import SceneBuilder, load_policy

log = logging.getLogger("ilosa.logger")

#: how long a flush (and so a metrics request) waits for the writer thread to drain its queue [s]: the
#: session's last events were missing from the metrics when 10 s were not enough on a loaded machine
FLUSH_WAIT_S = 60.0

#: scene messages waiting at most; beyond, the scene skips messages (the JSON channels never do)
SCENE_QUEUE_MAX = 2000

#: messages waiting for the recorder above which the scene thread pauses
SCENE_YIELD_BACKLOG = 50

#: how often the writer finishes its chunk and commits it to disk [s]: the most a SIGKILL can lose
COMMIT_PERIOD_S = 0.25


class McapRecorder:
    """Writes decoded messages to an MCAP file, one JSON channel a key.

    ``log_time`` is the wall-clock arrival time [ns]; a message's own ``t`` and ``seq`` stay in its JSON body
    (so no value a peer sends can overflow an MCAP header field).
    """

    def __init__(self, path: str | Path, backlog: Callable[[], int] = lambda: 0) -> None:
        """``backlog``: how many messages wait for :meth:`write`; the scene thread yields while it is large."""
        self.path = Path(path)
        self.backlog = backlog
        self.context = foxglove.Context()
        self.file = CrashSafeFile(self.path)
        # no size limit: the writer touches the file only in flush(), which this thread calls, so every commit
        # ends on a record boundary whatever the scene thread logs meanwhile
        options = MCAPWriteOptions(disable_seeking=True, compression=MCAPCompression.Zstd, compression_threads=0,
                                   chunk_size=None)
        self._writer = foxglove.open_mcap(self.file, context=self.context, writer_options=options)
        # One lock around every call into the writer: the writer calls back into this file object (it needs the
        # GIL) while it holds its own mutex, so a second thread entering it holding the GIL would deadlock.
        # Waiting for a Python lock releases the GIL.
        self.lock = threading.Lock()
        self.json = JsonChannels(self.context, self.lock)
        self.count = 0
        # the Foxglove-native channels, as ``ilosa viz``, built on a thread of their own so that the metrics and
        # the wire's JSON never wait for a field being computed; what it cannot keep up with is skipped (counted)
        self.scene = SceneBuilder(self.context, load_policy, lock=self.lock)
        self.scene_errors = 0
        self.scene_skipped = 0
        self._scene_queue: queue.Queue = queue.Queue(maxsize=SCENE_QUEUE_MAX)
        self._scene_thread = threading.Thread(target=self._scene_loop, name="scene", daemon=True)
        self._scene_thread.start()
        self._next_commit = time.monotonic() + COMMIT_PERIOD_S
        self.commit()  # the header: the file is a valid (empty) recording from the start

    def write(self, key: str, kind: str, msg: dict, log_time_ns: int) -> None:
        """Record one message (and its part of the 3D scene); raises on a message JSON cannot carry."""
        self.json.log(key, kind, msg, log_time_ns)
        if kind != "metrics":
            self.count += 1
        if kind in SceneBuilder.KINDS:
            try:
                self._scene_queue.put_nowait((key, kind, msg, log_time_ns))
            except queue.Full:
                self.scene_skipped += 1

    def _scene_loop(self) -> None:
        while True:
            item = self._scene_queue.get()
            if item is None:
                return
            for _ in range(200):  # the wire and the metrics first: wait (≤ 1 s, GIL released) while they are behind
                if self.backlog() <= SCENE_YIELD_BACKLOG:
                    break
                time.sleep(0.005)
            try:
                self.scene.feed(*item)
            except Exception as exc:  # a scene that cannot be drawn loses no message
                self.scene_errors += 1
                if self.scene_errors == 1:
                    log.warning("3D scene not updated for a %s message (logged once): %s: %s", item[1],
                                type(exc).__name__, exc)

    def maybe_commit(self) -> None:
        """Commit when ``COMMIT_PERIOD_S`` has passed since the last commit."""
        if time.monotonic() >= self._next_commit:
            self.commit()

    def commit(self) -> None:
        """Finish the current chunk and put it on disk with a provisional trailer."""
        with self.lock:
            self._writer.flush()
            self.file.commit()
        self._next_commit = time.monotonic() + COMMIT_PERIOD_S

    def close(self) -> None:
        self._scene_queue.put(None)  # after what is queued
        self._scene_thread.join(timeout=30.0)
        if self.scene_skipped:
            log.info("3D scene: %d messages skipped while it was behind", self.scene_skipped)
        with self.lock:
            self._writer.close()
            self.file.commit(final=True)
        self.file.close()


class LoggerService:
    def __init__(self, node: Node, out: Path | None) -> None:
        self.node = node
        self.metrics = SessionMetrics()
        self._queue: queue.Queue = queue.Queue()
        self.recorder = McapRecorder(out, backlog=self._queue.qsize) if out else None
        self._lock = threading.Lock()
        self._stopped = threading.Event()  # run() has written everything and closed the file
        node.subscribe(node.keys.all, None, self._on_message)
        node.serve(node.keys.logger_ctl("metrics"), lambda _r: self.snapshot())
        node.serve(node.keys.logger_ctl("flush"), lambda _r: self._flush())
        self.metrics_port = node.sender(node.keys.metrics, "metrics")

    def _on_message(self, key: str, msg: Any) -> None:
        kind = self.node.keys.kind_of(key)
        if kind is not None:
            self._queue.put((key, kind, msg, time.time_ns()))

    def _flush(self) -> dict[str, Any]:
        """Wait until everything received before this call is recorded and counted (at most FLUSH_WAIT_S, and not
        after the writer has stopped: a flush asked while the logger shuts down must not keep the process alive)."""
        deadline = time.monotonic() + FLUSH_WAIT_S
        done = threading.Event()
        if self._stopped.is_set():  # the writer has finished: everything it got is written; nobody would answer
            return {}
        self._queue.put(("", "__flush__", done, 0))
        while not done.wait(0.1):  # bounded: FLUSH_WAIT_S, or the writer finishing (which answers every flush)
            if self._stopped.is_set() or time.monotonic() > deadline:
                break
        if not done.is_set() and not self._stopped.is_set():
            log.warning("flush: %d messages still queued after %.0f s", self._queue.qsize(), FLUSH_WAIT_S)
        return {}

    def snapshot(self) -> dict[str, Any]:
        self._flush()
        with self._lock:
            res = self.metrics.result()
        res["messages"] = self.recorder.count if self.recorder else 0
        res["malformed"] = self.node.dropped.snapshot()
        return json_ready(res)

    def _take(self, key: str, kind: str, msg: Any, ns: int) -> None:
        """Feed the metrics and record one message; whatever either cannot take is counted and skipped."""
        if kind != "metrics":
            try:
                with self._lock:
                    self.metrics.feed(kind, msg)
            except Exception as exc:  # one message must never stop the logger
                self.node.dropped.drop(f"{kind}_unmeasurable", f"{type(exc).__name__}: {exc}", log)
        if self.recorder:
            try:
                self.recorder.write(key, kind, msg, ns)
            except Exception as exc:
                self.node.dropped.drop(f"{kind}_unrecordable", f"{type(exc).__name__}: {exc}", log)

    def run(self, stop: threading.Event) -> None:
        next_pub = time.monotonic() + 1.0
        while not stop.is_set() or not self._queue.empty():
            try:
                key, kind, msg, ns = self._queue.get(timeout=0.1)
            except queue.Empty:
                key = None
            if key is not None:
                if kind == "__flush__":
                    if self.recorder:
                        self.recorder.commit()
                    msg.set()
                else:
                    self._take(key, kind, msg, ns)
            if self.recorder:
                self.recorder.maybe_commit()
            if time.monotonic() >= next_pub and not stop.is_set():
                next_pub += 1.0
                try:
                    with self._lock:
                        values = json_ready({k: v for k, v in self.metrics.result().items() if k != "round_details"})
                    self.metrics_port.send({"t": float(self.metrics.last_t), "values": values})
                except Exception as exc:  # e.g. a session time outside the schema's range: not published
                    log.debug("metrics not published: %s", exc)
        if self.recorder:
            self.recorder.close()
            log.info("wrote %d messages to %s", self.recorder.count, self.recorder.path)
        self._stopped.set()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The logger's own options (the session options are the template's)."""
    g = parser.add_argument_group("logger")
    g.add_argument("--out", default=None, metavar="FILE",
                   help="MCAP file to write, its folder made if missing (default: none, metrics only)")
    g.add_argument("--lockstep", action="store_true",
                   help="join the lockstep clock, so that simulated time starts only once the logger records")


def prepare(args: argparse.Namespace, _stop: threading.Event) -> Plan:
    out = output_file(args.out, "recording") if args.out else None
    return Plan(lambda node: LoggerService(node, out), lockstep_role="logger" if args.lockstep else None,
                banner=f"logger up{f', recording to {out}' if out else ''}")


def main(argv: list[str] | None = None) -> int:
    return service_main(argv, name="logger", prog="ilosa logger", doc=__doc__, add_arguments=add_arguments,
                        prepare=prepare)


if __name__ == "__main__":
    raise SystemExit(main())
