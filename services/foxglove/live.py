"""``ilosa viz``: the session live in Foxglove, over the Foxglove WebSocket protocol on a loopback port.

It subscribes to ``ilosa/<robot>/**`` like the logger (callbacks only enqueue; nothing waits for it: it joins
no lockstep clock and its queue drops, and counts, what it cannot keep up with) and serves, through
``foxglove.start_server`` (``foxglove-sdk`` 0.30.3; ``python/foxglove-sdk/python/foxglove/__init__.py`` and
``websocket.py`` at foxglove/foxglove-sdk ca8a1ced):

- every key as a JSON channel (the Plot and Raw Messages panels), and the 3D scene of
  :mod:`services.foxglove.scene` (the same channels the logger records);
- **services** ``record``, ``train``, ``execute``, ``stop``, ``goal``, ``save``, forwarded to
  ``policy/ctl/<verb>`` (``save`` writes the policy's own ``--model`` file: a client names no path), and
  ``reset_scene``, forwarded to the simulated plant's ``sim/ctl/reset`` (arm and scene back at the start). Request
  and response are JSON; the response is the policy's reply map;
- **parameters**: the policy's status (``policy.mode``, ``policy.n_points``, ...), its hyperparameters and
  the configuration stored in the model it saved (``policy.config.*``), and this server's counters
  (``viz.*``). Only the execution-only settings (``ilosa.Policy.EXECUTION_FIELDS``) can be set: they go to
  ``policy/ctl/configure``; every other set changes nothing (counted) and is answered with the current value;
- **client publish**: a client channel of schema ``geometry_msgs/Twist`` (Foxglove's Teleop panel) becomes
  ``teleop/feedback`` with source ``device``: ``linear`` and ``angular`` are read as normalised deflections
  in [-1, 1] (clipped, with the device dead band), scaled like a SpaceNavigator by
  :class:`teleop.mapping.MappingConfig` (``translation_scale`` [m], ``rotation_scale`` [rad]), validated
  against the ``feedback`` schema and sent at most ``rate_hz`` times a second (more are dropped and counted).
  Anything else a client sends (other schemas, not JSON, missing or non-finite fields) is counted
  (``viz.malformed_client``) and dropped.

The port is printed on stdout (``viz: ws://127.0.0.1:PORT``) once the server listens; ``--port 0`` lets
the system choose.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import queue
import threading
import time
from typing import Any

import foxglove
import numpy as np
from foxglove.websocket import (Capability, Client, ClientChannel, MessageSchema, Parameter, Service,
                                ServiceRequest, ServiceSchema, StatusLevel)

from ilosa import Policy
from ilosa.errors import IlosaError
from teleop.mapping import MappingConfig, dead_band

from ..launcher import check_port_free
from ..runtime import Plan, add_log_argument, service_main
from ..session import Node, add_session_arguments
from .channels import JsonChannels, json_ready
from .gate import Gate, GateConfig, inner_tls
from .scene import SceneBuilder, load_policy

log = logging.getLogger("ilosa.viz")

NODE_NAME = "viz"
SERVICES = ("record", "train", "execute", "stop", "goal", "save", "reset_scene")  # policy/ctl/<verb>, but:
SIM_SERVICES = {"reset_scene": "reset"}  # service -> sim/ctl/<verb> (the simulated plant's scene)
TWIST_SCHEMAS = ("geometry_msgs/Twist", "geometry_msgs/msg/Twist")
QUEUE_MAX = 20_000
EXECUTION_FIELDS = Policy.EXECUTION_FIELDS  # the settings a learned policy can change without retraining
CTL_TIMEOUT_S = 60.0

_REQUEST_SCHEMA = json.dumps({"type": "object", "properties": {}, "additionalProperties": False}).encode()
_RESPONSE_SCHEMA = json.dumps({"type": "object", "properties": {"ok": {"type": "boolean"},
                                                                 "error": {"type": "string"}}}).encode()


def twist_to_feedback(data: bytes, cfg: MappingConfig) -> tuple[np.ndarray, np.ndarray]:
    """Translation [m] and rotation [rad] of one Twist JSON message; IlosaError when it is not one."""
    try:
        msg = json.loads(data)
    except (ValueError, UnicodeDecodeError) as exc:
        raise IlosaError(f"not JSON: {exc}") from None
    if not isinstance(msg, dict):
        raise IlosaError(f"a Twist is an object, got {type(msg).__name__}")
    out = []
    for part in ("linear", "angular"):
        vec = msg.get(part, {})
        if not isinstance(vec, dict):
            raise IlosaError(f"Twist.{part} must be an object with x, y, z")
        row = []
        for axis in "xyz":
            v = vec.get(axis, 0.0)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
                raise IlosaError(f"Twist.{part}.{axis} must be a finite number, got {v!r}")
            row.append(float(v))
        out.append(np.clip(np.asarray(row), -1.0, 1.0))
    lin, ang = (dead_band(v, cfg.dead_band) + 0.0 for v in out)
    return lin * cfg.translation_scale, ang * cfg.rotation_scale


class VizServer:
    """The live server; its state is touched from the worker thread, the SDK's threads and Zenoh's (locked)."""

    def __init__(self, node: Node, host: str = "127.0.0.1", port: int = 8765,
                 mapping: MappingConfig | None = None, gate: GateConfig | None = None) -> None:
        self.node, self.keys = node, node.keys
        self.mapping = mapping or MappingConfig()
        self.context = foxglove.Context()
        self.json = JsonChannels(self.context)
        self.scene = SceneBuilder(self.context, load_policy)
        self._queue: queue.Queue = queue.Queue(maxsize=QUEUE_MAX)
        self._lock = threading.Lock()
        self.counters = {"malformed_client": 0, "rate_limited": 0, "teleop_sent": 0, "backlog_dropped": 0,
                         "service_calls": 0, "parameter_sets_refused": 0, "scene_errors": 0}
        self._status: dict[str, Any] = {}
        self._twist_channels: set[tuple[int, int]] = set()
        self._config_override: dict[str, Any] = {}  # execution settings the policy confirmed since its last save
        self._next_feedback = 0.0
        self._last_t = 0.0
        self.feedback = node.sender(self.keys.teleop_feedback, "feedback")
        node.subscribe(self.keys.all, None, self._on_message)
        # a policy that loaded or saved its model before this server listened: ask it which file (once it is there)
        node.watch_liveliness(self.keys.alive("policy"), self._on_policy_alive)
        services = [Service(name=verb, handler=self._service(verb),
                            schema=ServiceSchema(
                                name=f"ilosa.ctl.{verb}",
                                request=MessageSchema(encoding="json", schema=foxglove.Schema(
                                    name=f"ilosa.ctl.{verb}.request", encoding="jsonschema", data=_REQUEST_SCHEMA)),
                                response=MessageSchema(encoding="json", schema=foxglove.Schema(
                                    name=f"ilosa.ctl.{verb}.response", encoding="jsonschema",
                                    data=_RESPONSE_SCHEMA))))
                    for verb in SERVICES]
        cert, key, trust = inner_tls()
        self.server = foxglove.start_server(
            name=f"ilosa {self.keys.robot}", host="127.0.0.1", port=0, context=self.context,
            capabilities=[Capability.ClientPublish, Capability.Services, Capability.Parameters],
            supported_encodings=["json"], services=services, server_listener=self, tls_cert=cert, tls_key=key)
        try:
            self.gate = Gate(gate or GateConfig(served_host=host), host, port, self.server.port, trust)
        except BaseException:
            self.server.stop()
            raise
        self.port = self.gate.port
        log.info("the SDK's server listens on 127.0.0.1:%d behind TLS that only this process trusts; "
                 "clients come in through the gate on port %d", self.server.port, self.port)

    # -- from Zenoh ------------------------------------------------------------------------------------
    def _on_message(self, key: str, msg: Any) -> None:
        kind = self.keys.kind_of(key)
        if kind is None:
            return
        try:
            self._queue.put_nowait((key, kind, msg, time.time_ns()))
        except queue.Full:
            with self._lock:
                self.counters["backlog_dropped"] += 1

    def _on_policy_alive(self, _key: str, alive: bool) -> None:
        if alive:
            threading.Thread(target=self._ask_model, name="viz-model", daemon=True).start()

    def _ask_model(self) -> None:
        """The policy's current model file (``policy/ctl/status``), adopted by the scene on the worker thread."""
        try:
            reply = self.node.request(self.keys.policy_ctl("status"), {}, timeout=10.0)
        except (ConnectionError, IlosaError) as exc:
            log.debug("no model from the policy: %s", exc)
            return
        path = reply.get("model")
        if isinstance(path, str) and path:
            self._queue_call(lambda ns: self.scene.adopt_model(path, ns))

    def _queue_call(self, job) -> None:
        """Run ``job(ns)`` on the worker thread, the one that owns the scene."""
        try:
            self._queue.put_nowait((None, "job", job, time.time_ns()))
        except queue.Full:
            with self._lock:
                self.counters["backlog_dropped"] += 1

    def run(self, stop: threading.Event) -> None:
        """Feed the channels from the queue until ``stop``."""
        while not stop.is_set():
            try:
                key, kind, msg, ns = self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
            if key is None:  # a job for this thread (see _queue_call)
                try:
                    msg(ns)
                except Exception as exc:
                    with self._lock:
                        self.counters["scene_errors"] += 1
                    log.debug("not shown: %s", exc)
                continue
            if kind == "state":
                self._last_t = float(msg["t"])
            elif kind == "policy_status":
                with self._lock:
                    self._status = msg
            try:
                self.json.log(key, kind, msg, ns)
                self.scene.feed(key, kind, msg, ns)
            except Exception as exc:  # one message must not stop the view
                with self._lock:
                    self.counters["scene_errors"] += 1
                log.debug("not shown: %s %s", kind, exc)

    # -- services ----------------------------------------------------------------------------------------
    def _service(self, verb: str):
        def handle(request: ServiceRequest) -> bytes:
            with self._lock:
                self.counters["service_calls"] += 1
            try:
                reply = self.call(verb)
            except (IlosaError, ConnectionError) as exc:
                reply = {"ok": False, "error": str(exc)}
            log.info("service %s from client %s: %s", verb, request.client_id, reply)
            if not reply.get("ok", True):
                self.tell(f"{verb}: {reply.get('error')}")
            return json.dumps(json_ready(reply), allow_nan=False).encode()
        return handle

    def tell(self, text: str) -> None:
        """A warning for the operator: in this log and, as a status message, in every connected Foxglove client."""
        log.warning("%s", text)
        try:
            self.server.publish_status(text[:1000], StatusLevel.Warning)
        except Exception as exc:  # a client that cannot be told must not break the call
            log.debug("status not sent: %s", exc)

    def call(self, verb: str) -> dict[str, Any]:
        """Do what service ``verb`` does; returns the reply map."""
        key = self.keys.sim_ctl(SIM_SERVICES[verb]) if verb in SIM_SERVICES else self.keys.policy_ctl(verb)
        return self.node.request(key, {}, timeout=CTL_TIMEOUT_S)

    # -- parameters --------------------------------------------------------------------------------------
    def parameters(self) -> list[Parameter]:
        with self._lock:
            status, counters = dict(self._status), dict(self.counters)
        values: dict[str, Any] = {f"viz.{k}": int(v) for k, v in counters.items()}
        with self.gate.lock:
            values.update({f"viz.handshakes_{k}": int(v) for k, v in self.gate.counters.items()})
        for k in ("mode", "n_points", "n_corrections", "n_appended", "rate_hz", "overruns", "variance"):
            if k in status:
                values[f"policy.{k}"] = status[k]
        for k in ("training_runs_done", "training_runs", "training_log_likelihood"):
            if k in (status.get("counters") or {}):
                values[f"policy.{k}"] = status["counters"][k]
        for k, v in (status.get("hyperparameters") or {}).items():
            values[f"policy.hyperparameters.{k}"] = float(v)
        policy = self.scene.s.policy
        if policy is not None:
            for k, v in dataclasses.asdict(policy.config).items():
                if isinstance(v, (bool, int, float, str)):
                    values[f"policy.config.{k}"] = v
        with self._lock:
            values.update({f"policy.config.{k}": v for k, v in self._config_override.items()})
        out = []
        for name, v in sorted(values.items()):
            if isinstance(v, float) and not math.isfinite(v):
                continue
            out.append(Parameter(name, value=v))
        return out

    def on_get_parameters(self, client: Client, param_names: list[str], request_id: str | None = None):
        params = self.parameters()
        return params if not param_names else [p for p in params if p.name in set(param_names)]

    def on_set_parameters(self, client: Client, parameters: list[Parameter], request_id: str | None = None):
        """Execution-only settings go to ``policy/ctl/configure``; every other parameter stays as it is."""
        changes: dict[str, Any] = {}
        for p in parameters:
            field = p.name.removeprefix("policy.config.")
            value = p.get_value()
            if p.name.startswith("policy.config.") and field in EXECUTION_FIELDS and \
                    isinstance(value, (bool, int, float)):
                changes[field] = bool(value) if field == "use_stabilisation" else float(value)
            else:
                with self._lock:
                    self.counters["parameter_sets_refused"] += 1
                self.tell(f"parameter {p.name} is read-only (a change would need retraining, or it is a reading); "
                          f"settable: {', '.join('policy.config.' + f for f in EXECUTION_FIELDS)}")
        if changes:
            try:
                reply = self.node.request(self.keys.policy_ctl("configure"), changes, timeout=CTL_TIMEOUT_S)
            except ConnectionError as exc:
                reply = {"ok": False, "error": str(exc)}
            if reply.get("ok"):
                with self._lock:
                    self._config_override.update(reply["config"])
            else:
                with self._lock:
                    self.counters["parameter_sets_refused"] += 1
                self.tell(f"the policy refused {changes}: {reply.get('error')}")
        names = {p.name for p in parameters}
        return [p for p in self.parameters() if p.name in names]

    # -- subscriptions -----------------------------------------------------------------------------------
    def on_subscribe(self, client: Client, channel) -> None:
        """A client that subscribes to the demonstrations gets them now, not at the next recording."""
        if channel.topic == self.scene.demos.topic():
            self._queue_call(self.scene.republish_demos)

    def on_unsubscribe(self, client: Client, channel) -> None:
        return None

    # -- client publish (Teleop panel) ---------------------------------------------------------------
    def on_client_advertise(self, client: Client, channel: ClientChannel) -> None:
        if channel.schema_name in TWIST_SCHEMAS and channel.encoding == "json":
            with self._lock:
                self._twist_channels.add((client.id, channel.id))
            log.info("client %s teleop channel %s (%s)", client.id, channel.topic, channel.schema_name)

    def on_client_unadvertise(self, client: Client, client_channel_id: int) -> None:
        with self._lock:
            self._twist_channels.discard((client.id, client_channel_id))

    def on_message_data(self, client: Client, client_channel_id: int, data: bytes) -> None:
        with self._lock:
            known = (client.id, client_channel_id) in self._twist_channels
        try:
            if not known:
                raise IlosaError(f"client channel {client_channel_id} is not a {TWIST_SCHEMAS[0]} channel")
            translation, rotation = twist_to_feedback(bytes(data), self.mapping)
            now = time.monotonic()
            with self._lock:
                if now < self._next_feedback:
                    self.counters["rate_limited"] += 1
                    return
                self._next_feedback = now + self.mapping.period
            self.feedback.send({"t": self._last_t, "state_seq": -1, "translation": translation,
                                "rotation": rotation, "source": "device", "buttons_seq": -1})
            with self._lock:
                self.counters["teleop_sent"] += 1
        except IlosaError as exc:
            with self._lock:
                self.counters["malformed_client"] += 1
                first = self.counters["malformed_client"] == 1
            if first:
                log.warning("dropped a client message (logged once): %s", exc)

    def close(self) -> None:
        self.gate.close()
        self.server.stop()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_session_arguments(parser)
    g = parser.add_argument_group("viz")
    g.add_argument("--host", default="127.0.0.1", help="address to serve on (default: %(default)s, loopback)")
    g.add_argument("--port", type=int, default=8765, help="WebSocket port; 0 lets the system choose "
                                                          "(default: %(default)s)")
    g.add_argument("--allow-origin", action="append", default=[], metavar="ORIGIN",
                   help="also accept web pages of ORIGIN, e.g. https://app.foxglove.dev for Foxglove in a "
                        "browser (repeatable; default: programs, file:// and loopback pages only)")
    g.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                   help="also accept the Host name NAME (repeatable; default: loopback names and --host)")
    add_log_argument(parser)


def prepare(args: argparse.Namespace, _stop: threading.Event) -> Plan:
    """Check the options before any session or server starts (one line, exit 2); the Plan serves them."""
    if not 0 <= args.port <= 65535:
        raise IlosaError(f"--port {args.port} outside [0, 65535]")
    gate = GateConfig(served_host=args.host, allow_origins=tuple(args.allow_origin),
                      allow_hosts=tuple(args.allow_host))
    if args.port:  # before the session and the SDK's server start
        check_port_free(args.host, args.port, "--port", "choose another --port")

    def build(node: Node) -> VizServer:
        try:
            viz = VizServer(node, args.host, args.port, gate=gate)
        except OSError as exc:  # the port is taken, say: one line, exit 2
            raise IlosaError(f"cannot serve on {args.host}:{args.port}: {exc.strerror or exc}; "
                             "choose another --port") from None
        print(f"viz: ws://{args.host}:{viz.port}", flush=True)  # the address, for a program that started us
        log.info("viz up on ws://%s:%d (open it in Foxglove: Open connection > Foxglove WebSocket); "
                 "web pages of other sites are refused (--allow-origin)", args.host, viz.port)
        return viz

    return Plan(build, finish=lambda viz: viz.close())


def main(argv: list[str] | None = None) -> int:
    return service_main(argv, name=NODE_NAME, prog="ilosa viz", doc=__doc__, add_arguments=add_arguments,
                        prepare=prepare)


if __name__ == "__main__":
    raise SystemExit(main())
