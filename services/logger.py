"""The metrics logger: records every message under ``ilosa/<robot>/**`` to MCAP and computes the metrics.

The MCAP file has one channel a key with a JSON Schema generated from
``services.schemas``, so Foxglove Studio opens it and shows every field.
Messages are written by one writer thread; Zenoh callbacks only enqueue.
The metrics (see :mod:`services.experiments.unplug.session_metrics`) are answered on
``logger/ctl/metrics`` and published on ``metrics`` once a second.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import queue
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import Writer

from ilosa.errors import IlosaError

from . import schemas
from .experiments.unplug.session_metrics import SessionMetrics
from .session import Node, add_session_arguments, session_options_from_args, setup_logging, stop_on_signals

log = logging.getLogger("ilosa.logger")

_JSON_TYPES = {"float": {"type": "number"}, "int": {"type": "integer"}, "bool": {"type": "boolean"},
               "str": {"type": "string"}, "map": {"type": "object"}}


def json_schema(kind: str) -> dict[str, Any]:
    """The JSON Schema of a message kind, derived from :data:`services.schemas.SCHEMAS`."""
    sch = schemas.SCHEMAS[kind]
    props: dict[str, Any] = {"v": {"type": "integer", "const": sch.version}}
    for f in sch.fields:
        if f.kind == "vec":
            p: dict[str, Any] = {"type": "array", "items": {"type": "number"}, "minItems": f.length,
                                 "maxItems": f.length}
        elif f.kind == "enum":
            p = {"type": "string", "enum": list(f.choices)}
        else:
            p = dict(_JSON_TYPES[f.kind])
        if f.optional:
            p = {"anyOf": [p, {"type": "null"}]}
        props[f.name] = p
    return {"title": f"ilosa.{kind}.v{sch.version}", "type": "object", "properties": props,
            "required": [f.name for f in sch.fields if not f.optional]}


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class McapRecorder:
    """Writes decoded messages to an MCAP file, one JSON channel a key."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="ilosa")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.count = 0

    def write(self, key: str, kind: str, msg: dict, log_time_ns: int) -> None:
        if kind not in self._schemas:
            self._schemas[kind] = self._writer.register_schema(
                name=f"ilosa.{kind}", encoding="jsonschema", data=json.dumps(json_schema(kind)).encode())
        if key not in self._channels:
            self._channels[key] = self._writer.register_channel(
                topic=key, message_encoding="json", schema_id=self._schemas[kind])
        data = json.dumps(_plain(msg), allow_nan=False).encode()
        self._writer.add_message(channel_id=self._channels[key], log_time=log_time_ns, data=data,
                                 publish_time=int(float(msg.get("t", 0.0)) * 1e9), sequence=int(msg.get("seq", 0)))
        self.count += 1

    def close(self) -> None:
        self._writer.finish()
        self._file.close()


class LoggerService:
    def __init__(self, node: Node, out: Path | None) -> None:
        self.node = node
        self.metrics = SessionMetrics()
        self.recorder = McapRecorder(out) if out else None
        self._queue: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        node.subscribe(node.keys.all, None, self._on_message)
        node.serve(node.keys.logger_ctl("metrics"), lambda _r: self.snapshot())
        node.serve(node.keys.logger_ctl("flush"), lambda _r: self._flush())
        self.metrics_port = node.sender(node.keys.metrics, "metrics")

    def _on_message(self, key: str, msg: Any) -> None:
        kind = self.node.keys.kind_of(key)
        if kind is not None and kind != "metrics":
            self._queue.put((key, kind, msg, time.time_ns()))

    def _flush(self) -> dict[str, Any]:
        done = threading.Event()
        self._queue.put(("", "__flush__", done, 0))
        done.wait(10.0)
        return {}

    def snapshot(self) -> dict[str, Any]:
        self._flush()
        with self._lock:
            res = self.metrics.result()
        res["messages"] = self.recorder.count if self.recorder else 0
        res["malformed"] = self.node.dropped.snapshot()
        return _plain(res)

    def run(self, stop: threading.Event) -> None:
        next_pub = time.monotonic() + 1.0
        while not stop.is_set() or not self._queue.empty():
            try:
                key, kind, msg, ns = self._queue.get(timeout=0.1)
            except queue.Empty:
                key = None
            if key is not None:
                if kind == "__flush__":
                    msg.set()
                else:
                    with self._lock:
                        self.metrics.feed(kind, msg)
                    if self.recorder:
                        self.recorder.write(key, kind, msg, ns)
            if time.monotonic() >= next_pub and not stop.is_set():
                next_pub += 1.0
                with self._lock:
                    values = _plain({k: v for k, v in self.metrics.result().items() if k != "round_details"})
                try:
                    self.metrics_port.send({"t": float(self.metrics.last_t), "values": values})
                except IlosaError as exc:
                    log.debug("metrics not published: %s", exc)
        if self.recorder:
            self.recorder.close()
            log.info("wrote %d messages to %s", self.recorder.count, self.recorder.path)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_session_arguments(parser)
    g = parser.add_argument_group("logger")
    g.add_argument("--out", default=None, help="MCAP file to write (default: none, metrics only)")
    g.add_argument("--lockstep", action="store_true",
                   help="join the lockstep clock, so that simulated time starts only once the logger records")
    g.add_argument("--log-level", default="INFO")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ilosa logger", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    stop = threading.Event()
    stop_on_signals(stop)
    try:
        opts = session_options_from_args(args)
    except IlosaError as exc:
        log.error("%s", exc)
        return 2
    with Node("logger", opts, log) as node:
        service = LoggerService(node, Path(args.out) if args.out else None)
        if args.lockstep:  # subscribed: the plant may start time now and nothing from t = 0 is missed
            node.declare_token(node.keys.lockstep("logger"))
        log.info("logger up%s", f", recording to {args.out}" if args.out else "")
        service.run(stop)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
