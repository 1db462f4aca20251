"""Stiffness as ROS 2 parameters: ``rcl_interfaces/srv/SetParameters`` calls over Zenoh, rate-limited.

Some controllers take their stiffness not on a topic but as node parameters that
they re-read every control update (CRISP's ``cartesian_impedance_controller``:
``task.k_pos_x`` ... ``nullspace.stiffness``, see the bridge README). Every ROS 2
node serves ``<node>/set_parameters``; both ways ROS 2 speaks Zenoh expose that
service as a Zenoh queryable, so a call is one ``session.get`` on the key of
:meth:`.profiles.Profile.service_key`:

- zenoh-bridge-ros2dds: the query payload is the request as CDR with its 4-byte
  encapsulation header; the bridge inserts the DDS request header itself and
  replies with the response as CDR with its header (``route_service_srv.rs``,
  ``route_zenoh_request_to_dds`` / ``route_dds_reply_to_zenoh``);
- rmw_zenoh: the same payload plus the 33-byte attachment of
  :func:`.rosnames.rmw_attachment` (sequence number from 1, source time, client GID).

:class:`ParameterSetter` is what the bridge's tick calls. It never blocks: at most
one call is in flight, sent with a callback; its answer is read on a later tick.
A new call goes out at most ``rate_hz`` times a second and only when a value moved
beyond the deadband (or to or from zero). A reply with ``successful: false``, a
reply that does not decode, no answer, or no answer within ``timeout_s`` on the
bridge's clock is a :class:`ParameterFault`, which the bridge reports and holds on.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import os
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence, TextIO

import numpy as np
import zenoh
from rosbags.typesys import get_types_from_msg

from . import cdr
from .profiles import Profile
from .rosnames import rmw_attachment

log = logging.getLogger("ilosa.ros2_bridge")

#: rosbags names a registered type package/msg/Name; these hold rcl_interfaces/srv/SetParameters' two halves
REQUEST_TYPE = "rcl_interfaces/msg/SetParameters_Request"
RESPONSE_TYPE = "rcl_interfaces/msg/SetParameters_Response"
#: rcl_interfaces/msg/ParameterType.PARAMETER_DOUBLE
PARAMETER_DOUBLE = 3
#: how long Zenoh keeps an unanswered query open, in units of the profile's timeout_s: longer, so that the
#: bridge's clock judges a slow answer first; a query Zenoh ends sooner found no service (``no_answer``)
ZENOH_TIMEOUT_FACTOR = 2.0

# rosbags' ROS 2 store holds the rcl_interfaces messages but not the service's request and response;
# their definitions are those of rcl_interfaces/srv/SetParameters.srv (ros2/rcl_interfaces 2.2.0)
cdr.TYPESTORE.register({
    **get_types_from_msg("rcl_interfaces/msg/Parameter[] parameters", REQUEST_TYPE),
    **get_types_from_msg("rcl_interfaces/msg/SetParametersResult[] results", RESPONSE_TYPE),
})
_T = cdr.TYPESTORE.types


# -- CDR -------------------------------------------------------------------------------------------
def encode_request(values: Sequence[tuple[str, float]]) -> bytes:
    """A ``SetParameters`` request setting each named parameter to a double, as CDR with its header."""
    value_type = _T["rcl_interfaces/msg/ParameterValue"]
    params = []
    for name, value in values:
        v = float(value)
        if not math.isfinite(v):
            raise cdr.CdrError(f"parameter {name!r} value {value!r} is not finite")
        pv = value_type(type=PARAMETER_DOUBLE, bool_value=False, integer_value=0, double_value=v, string_value="",
                        byte_array_value=_empty("uint8"), bool_array_value=_empty("bool"),
                        integer_array_value=_empty("int64"), double_array_value=_empty("float64"),
                        string_array_value=[])
        params.append(_T["rcl_interfaces/msg/Parameter"](name=str(name), value=pv))
    try:
        return bytes(cdr.TYPESTORE.serialize_cdr(_T[REQUEST_TYPE](parameters=params), REQUEST_TYPE))
    except Exception as exc:  # rosbags raises SerdeError, struct.error, ...
        raise cdr.CdrError(f"cannot serialise the SetParameters request: {exc}") from None


def _empty(dtype: str) -> np.ndarray:
    return np.zeros(0, dtype=dtype)


def decode_request(payload: bytes) -> list[tuple[str, int, float]]:
    """(name, type, double value) of each parameter of a ``SetParameters`` request (tests, dry runs)."""
    msg = _decode(payload, REQUEST_TYPE)
    return [(p.name, int(p.value.type), float(p.value.double_value)) for p in msg.parameters]


def encode_response(results: Sequence[tuple[bool, str]]) -> bytes:
    """A ``SetParameters`` response with one (successful, reason) per parameter, as CDR (tests)."""
    res = [_T["rcl_interfaces/msg/SetParametersResult"](successful=bool(ok), reason=str(why)) for ok, why in results]
    return bytes(cdr.TYPESTORE.serialize_cdr(_T[RESPONSE_TYPE](results=res), RESPONSE_TYPE))


def decode_response(payload: bytes) -> list[tuple[bool, str]]:
    """(successful, reason) of each result of a ``SetParameters`` response; CdrError if it does not decode."""
    msg = _decode(payload, RESPONSE_TYPE)
    return [(bool(r.successful), str(r.reason)) for r in msg.results]


def _decode(payload: bytes, typename: str) -> Any:
    if len(payload) < 4 or payload[0] != 0 or payload[1] not in (0, 1):
        raise cdr.CdrError(f"{typename} payload lacks a CDR encapsulation header (got {bytes(payload[:4]).hex()})")
    try:
        return cdr.TYPESTORE.deserialize_cdr(bytes(payload), typename)
    except Exception as exc:  # rosbags raises SerdeError, struct.error, UnicodeDecodeError, ...
        raise cdr.CdrError(f"cannot deserialise {typename}: {exc}") from None


# -- the calls -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ParameterFault:
    """A call whose parameters did not take effect: ``kind`` is ``rejected``, ``undecodable``, ``error``,
    ``no_answer`` or ``timeout``; ``detail`` says what the controller (or Zenoh) answered."""

    kind: str
    detail: str
    values: tuple[tuple[str, float], ...]

    @property
    def text(self) -> str:
        return f"set_parameters {self.kind}: {self.detail}"


@dataclass
class _Call:
    seq: int
    t_sent: float      # the caller's ``now`` [s]
    t_clock: float     # self.clock() when sent [s]: the Zenoh callbacks have no ``now``
    values: tuple[tuple[str, float], ...]
    done: bool = False


def changed(new: Mapping[str, float], old: Mapping[str, float] | None, deadband: float) -> bool:
    """Whether ``new`` differs from ``old`` enough for a call: any value moved by more than ``deadband``
    times the larger of the two magnitudes, or went to or from zero, or ``old`` is None (nothing set yet)."""
    if old is None or set(new) != set(old):
        return True
    for key, a in new.items():
        b = old[key]
        if (a == 0.0) != (b == 0.0) or abs(a - b) > deadband * max(abs(a), abs(b)):
            return True
    return False


class ParameterSetter:
    """Keeps the controller's stiffness parameters at the values the bridge offers, one call at a time.

    ``step(slots, now)`` every tick with the stiffness slot values (see
    :func:`.profiles.stiffness_slots`): it offers them (:meth:`offer`) and collects the faults
    found since the last tick (:meth:`poll`). ``now`` is the bridge's monotonic clock [s]. In
    dry-run mode the request is written as a JSON line to ``out`` instead and counts as applied.
    """

    def __init__(self, session: zenoh.Session | None, profile: Profile, dry_run: bool = False,
                 out: TextIO | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        if profile.parameters is None:
            raise ValueError(f"profile {profile.name!r} has no parameters section")
        self.spec = profile.parameters
        self.key = profile.service_key()
        self.rmw = profile.key_format == "rmw_zenoh"
        self.session = session
        self.dry_run = dry_run
        self.out = out or sys.stdout
        self.clock = clock
        self._lock = threading.Lock()  # guards what the Zenoh callbacks touch
        self._inflight: _Call | None = None
        self._faults: collections.deque[ParameterFault] = collections.deque(maxlen=64)
        self._applied: dict[str, float] | None = None  # the values the controller confirmed
        self._t_last = -math.inf
        self._seq = 0  # rmw_zenoh client sequence numbers start at 1
        self._gid = os.urandom(16)
        self.counts = collections.Counter()
        self._unresolved = ""
        self._ok_at_fault = 0
        self._closed = False

    # -- the tick's side ---------------------------------------------------------------------------
    def offer(self, slots: Mapping[str, float], now: float) -> bool:
        """Start a call if the values moved beyond the deadband and the rate allows; True if one was sent."""
        values = tuple((pname, float(slots[slot])) for slot, pname in self.spec.names)
        with self._lock:
            if self._closed or self._inflight is not None or now - self._t_last < 1.0 / self.spec.rate_hz:
                return False
            if not changed(dict(values), self._applied, self.spec.deadband):
                return False
            self._seq += 1
            call = _Call(self._seq, now, self.clock(), values)
            self._inflight, self._t_last = call, now
            self.counts["param_calls"] += 1
        try:
            payload = encode_request(values)
        except cdr.CdrError as exc:
            self._finish(call, ParameterFault("error", str(exc), values))
            return False
        if self.dry_run:
            print(json.dumps({"service": self.spec.service, "type": "rcl_interfaces/srv/SetParameters",
                              "key": self.key, "request": {"parameters": [
                                  {"name": n, "value": {"type": PARAMETER_DOUBLE, "double_value": v}}
                                  for n, v in values]}}), file=self.out, flush=True)  # the dry run's product
            self._finish(call, None)
            return True
        attachment = rmw_attachment(call.seq, time.time_ns(), self._gid) if self.rmw else None
        # Zenoh's timeout only ends a query nobody answers; poll() judges the call's timeout on the bridge's clock
        try:
            self.session.get(self.key, zenoh.handlers.Callback(lambda reply: self._on_reply(call, reply),
                                                               lambda: self._on_done(call)),
                             payload=payload, attachment=attachment,
                             timeout=ZENOH_TIMEOUT_FACTOR * self.spec.timeout_s)
        except Exception as exc:  # a closed session, a bad key: a fault, never a crash of the tick
            self._finish(call, ParameterFault("error", f"query not sent: {exc}", values))
        return True

    def poll(self, now: float) -> list[ParameterFault]:
        """Faults since the last poll; a call unanswered for longer than ``timeout_s`` becomes one here."""
        with self._lock:
            call = self._inflight
        if call is not None and now - call.t_sent > self.spec.timeout_s:
            self._finish(call, ParameterFault("timeout", f"no reply from {self.key} within "
                                              f"{1e3 * self.spec.timeout_s:.0f} ms", call.values))
        with self._lock:
            faults = list(self._faults)
            self._faults.clear()
        return faults

    def step(self, slots: Mapping[str, float] | None, now: float) -> tuple[ParameterFault | None, bool]:
        """One tick: offer ``slots`` (None: offer nothing, e.g. no pose is sent this tick), then poll.

        Returns the latest fault of this tick (None if none) and whether it is the first since the last
        success, i.e. the one to report; :attr:`unresolved` stays set until a later call succeeds.
        """
        if slots is not None:
            self.offer(slots, now)
        faults = self.poll(now)
        with self._lock:
            if not faults:
                if self._unresolved and self.counts["param_ok"] > self._ok_at_fault:
                    self._unresolved = ""
                    log.info("controller parameters set again on %s", self.key)
                return None, False
            first = not self._unresolved
            self._unresolved, self._ok_at_fault = faults[-1].text, self.counts["param_ok"]
        return faults[-1], first

    @property
    def unresolved(self) -> str:
        """The latest fault's text while no call has succeeded since it ("" otherwise)."""
        with self._lock:
            return self._unresolved

    @property
    def applied(self) -> dict[str, float] | None:
        """The parameter values the controller last confirmed (None before the first success)."""
        with self._lock:
            return None if self._applied is None else dict(self._applied)

    def counters(self) -> dict[str, int]:
        with self._lock:
            return {k: int(v) for k, v in self.counts.items()}

    def close(self) -> None:
        """Send no more calls (a query still open ends by its Zenoh timeout, 2 timeout_s at most)."""
        with self._lock:
            self._closed = True

    # -- the Zenoh side ------------------------------------------------------------------------------
    def _on_reply(self, call: _Call, reply: zenoh.Reply) -> None:
        if reply.ok is None:
            err = reply.err
            text = err.payload.to_string() if err is not None else "no payload"
            self._finish(call, ParameterFault("error", f"error reply: {text[:120]}", call.values))
            return
        try:
            results = decode_response(reply.ok.payload.to_bytes())
        except cdr.CdrError as exc:
            self._finish(call, ParameterFault("undecodable", str(exc)[:160], call.values))
            return
        if len(results) != len(call.values):
            self._finish(call, ParameterFault("undecodable", f"{len(results)} results for {len(call.values)} "
                                              "parameters", call.values))
            return
        refused = [f"{name}={value:g}: {why or 'no reason given'}"
                   for (name, value), (ok, why) in zip(call.values, results) if not ok]
        self._finish(call, ParameterFault("rejected", "; ".join(refused)[:200], call.values) if refused else None)

    def _on_done(self, call: _Call) -> None:
        if self.clock() - call.t_clock >= self.spec.timeout_s:  # ended by Zenoh's timeout: still a timeout
            self._finish(call, ParameterFault("timeout", f"no reply from {self.key} within "
                                              f"{1e3 * self.spec.timeout_s:.0f} ms", call.values))
        else:
            self._finish(call, ParameterFault("no_answer", f"no service answered on {self.key}", call.values))

    def _finish(self, call: _Call, fault: ParameterFault | None) -> None:
        """Close ``call`` with its outcome; only its first outcome counts (a late reply, the final callback
        after the reply, a timeout already reported are ignored)."""
        with self._lock:
            if call.done:
                return
            call.done = True
            if self._inflight is call:
                self._inflight = None
            if fault is None:
                self._applied = dict(call.values)
                self.counts["param_ok"] += 1
            else:
                self._faults.append(fault)
                self.counts[f"param_{fault.kind}"] += 1
