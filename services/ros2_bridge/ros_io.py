"""The ROS side of the bridge: CDR samples in on a profile's state keys, controller messages out.

:class:`RosSide` owns the Zenoh subscribers and publishers on the ROS keys. A
subscriber's callback (on a Zenoh thread) only keeps the topic's newest payload
with its receipt time on the monotonic clock; :meth:`RosSide.snapshot`, on the
bridge's own tick, decodes that newest payload of each topic and nothing else
(a payload another overtook before the tick is counted, ``superseded_<topic>``,
and never decoded). So a 1 kHz topic costs one decode a tick, not a thousand a
second: decoding every sample of a 1 kHz joint topic (about 50 us of CPU each)
took the bridge's share of a loaded 2-core machine and delayed every topic's
samples behind them, which the stale limit then saw as old. A payload that does
not decode is counted per role and dropped, never raised. Every
sample's header stamp goes through the bridge's :class:`.safety.StateWatch`
first (per-topic freshness against the estimated robot clock): a refused one
(stamp backwards, or far ahead of the estimate) is counted there and dropped.
A ``state.robot_state`` sample (franka_ros2's ``FrankaRobotState``) sets the
watch's robot fault (:mod:`.franka_msgs`).

:meth:`RosSide.send` turns a :class:`~.safety.Output` into the profile's
messages and publishes them, or, in dry-run mode, writes them as JSON lines
(topic, type, key and the message as a readable dict) instead. An output
without a pose sends nothing at all (never a stiffness alone). rmw_zenoh
attachments number each publisher's samples 1, 2, 3, ... as rmw_zenoh does.
"""

from __future__ import annotations

import collections
import json
import logging
import os
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, TextIO

import numpy as np
import zenoh

from ilosa.orientation import quat_mul

from ..session import undeclare_all
from . import cdr, franka_msgs
from .profiles import Profile, stiffness_slots
from . import rosnames
from .rosnames import rmw_attachment
from .safety import Output, SafetyLimits, StateWatch

log = logging.getLogger("ilosa.ros2_bridge")

STATE_ROLES = ("state.joint_states", "state.pose", "state.wrench", "state.robot_state")
#: the bridge's node name on the ROS graph (rmw_zenoh profiles)
NODE_NAME = "ilosa_plant"
#: the TCP twist is the pose's finite difference over at least this span [s] (a few samples of a 1 kHz topic,
#: one of a 30 Hz one), so that receipt jitter does not trip the envelope's speed limit
TWIST_SPAN_S = 0.02
COMMAND_ROLES = ("command.equilibrium_pose", "command.stiffness", "command.nullspace")


@dataclass(frozen=True)
class RobotSample:
    """The latest robot state assembled from the state topics.

    pos (3,) [m], quat (4,) (w, x, y, z), twist (6,) [m/s, rad/s] (finite difference of successive poses,
    base frame), q, dq (7,) [rad, rad/s], force (3,) [N] (zeros without a wrench topic),
    t_pose, t_joint: receipt times on the monotonic clock [s]; count: pose samples received so far.
    (Freshness is the :class:`.safety.StateWatch`'s, from the header stamps; these are for the record.)
    """

    pos: np.ndarray
    quat: np.ndarray
    twist: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    force: np.ndarray
    t_pose: float
    t_joint: float
    count: int


def pose_twist(p0: np.ndarray, q0: np.ndarray, p1: np.ndarray, q1: np.ndarray, dt: float) -> np.ndarray:
    """Twist (6,) taking pose 0 to pose 1 in ``dt`` [s]: linear [m/s], then angular [rad/s] in the base frame.

    Angular: ω = 2·log(q1 ⊗ q0⁻¹)/dt, with the shorter of the two quaternion signs.
    """
    if dt <= 0:
        return np.zeros(6)
    dq = quat_mul(q1, np.array([q0[0], -q0[1], -q0[2], -q0[3]]))
    if dq[0] < 0:
        dq = -dq
    s = float(np.linalg.norm(dq[1:]))
    angle = 2.0 * np.arctan2(s, dq[0])
    axis = dq[1:] / s if s > 1e-12 else np.zeros(3)
    return np.concatenate([(p1 - p0) / dt, axis * angle / dt])


def _stamp_s(message: Any) -> float:
    st = message.header.stamp
    return st.sec + 1e-9 * st.nanosec


class RosSide:
    """Subscribers on the profile's state keys and publishers on its command keys (none in dry-run)."""

    def __init__(self, session: zenoh.Session, profile: Profile, dry_run: bool = False,
                 out: TextIO | None = None, clock: Callable[[], float] = time.monotonic,
                 watch: StateWatch | None = None) -> None:
        self.profile = profile
        self.watch = watch or StateWatch(profile, SafetyLimits(), STATE_ROLES)
        self.dry_run = dry_run
        self.out = out or sys.stdout
        self.clock = clock
        self.errors: collections.Counter = collections.Counter()
        self.sent: collections.Counter = collections.Counter()
        self._lock = threading.Lock()
        self._pose: tuple[np.ndarray, np.ndarray, float, float] | None = None  # pos, quat, t_rx, t_stamp
        self._twist = np.zeros(6)
        self._pose_hist: collections.deque = collections.deque()  # (pos, quat, t [s]) over TWIST_SPAN_S
        self._joint: tuple[np.ndarray, np.ndarray, float] | None = None
        self._force = np.zeros(3)
        self._count = 0
        self._seq: collections.Counter = collections.Counter()   # per publisher, as in rmw_zenoh
        self._gid = {role: os.urandom(16) for role in COMMAND_ROLES}  # one GID per publisher (rmw_zenoh: its token's)
        self._entities: list[Any] = []
        self._robot_samples = 0
        self._robot_broken = ""
        self._raw: dict[str, tuple[bytes, float]] = {}          # newest undecoded payload per role, its t_rx
        self.superseded: collections.Counter = collections.Counter()  # payloads overtaken before a tick decoded them
        self.rechecks: collections.Counter = collections.Counter(stale_rechecks=0, stale_cleared=0)  # :meth:`look`
        self._handlers: dict[str, Callable[[Any, float], None]] = {}
        handlers = {"state.joint_states": self._on_joint, "state.pose": self._on_pose,
                    "state.wrench": self._on_wrench, "state.robot_state": self._on_robot_state}
        for role in STATE_ROLES:
            key = profile.key(role)
            if key is not None:
                self._entities.append(session.declare_subscriber(key, self._guard(role, handlers[role])))
        self._pubs: dict[str, Any] = {}
        if not dry_run:
            for role in COMMAND_ROLES:
                key = profile.key(role)
                if key is not None:
                    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)
                    self._pubs[role] = pub
                    self._entities.append(pub)
        self.tokens: list[str] = []
        if profile.key_format == "rmw_zenoh":
            self._declare_graph(session)

    def _declare_graph(self, session: zenoh.Session) -> None:
        """rmw_zenoh's graph tokens (:func:`.rosnames.liveliness_token`): the node :data:`NODE_NAME`, one
        subscription per state topic, one publisher per command topic (none in dry-run); the publishers'
        attachment GIDs become their tokens' hashes, as in rmw_zenoh."""
        zid, domain = str(session.info.zid()), self.profile.domain_id
        self.tokens.append(rosnames.liveliness_token(domain, zid, 0, 0, "node", NODE_NAME))
        entities = [("subscription", r) for r in STATE_ROLES if self.profile.spec(r) is not None]
        entities += [("publisher", r) for r in COMMAND_ROLES if r in self._pubs]
        for entity_id, (kind, role) in enumerate(entities, start=1):
            spec = self.profile.topics[role]
            token = rosnames.liveliness_token(domain, zid, 0, entity_id, kind, NODE_NAME, topic=spec.topic,
                                              typename=spec.type, type_hash=spec.type_hash)
            self.tokens.append(token)
            if kind == "publisher":
                self._gid[role] = rosnames.entity_gid(token)
        for token in self.tokens:
            self._entities.append(session.liveliness().declare_token(token))

    # -- receiving ---------------------------------------------------------------------------
    def _guard(self, role: str, handler: Callable[[Any, float], None]) -> Callable[[zenoh.Sample], None]:
        """The subscriber's callback: keep the newest payload and its receipt time for :meth:`ingest`."""
        self._handlers[role] = handler

        def on_sample(sample: zenoh.Sample) -> None:
            t_rx = self.clock()
            payload = sample.payload.to_bytes()
            with self._lock:
                if role in self._raw:
                    self.superseded[role] += 1
                self._raw[role] = (payload, t_rx)

        return on_sample

    def ingest(self) -> None:
        """Decode the newest payload of each topic received since the last call (the caller's thread), through its
        handler (freshness, then the latest state); one that does not decode is counted and dropped."""
        with self._lock:
            raw, self._raw = self._raw, {}
        for role, (payload, t_rx) in raw.items():
            typename = self.profile.topics[role].type
            try:
                message = payload if role == "state.robot_state" else cdr.decode(payload, typename)
                self._handlers[role](message, t_rx)
            except cdr.CdrError as exc:
                with self._lock:
                    self.errors[role] += 1
                    first = self.errors[role] == 1
                if first:
                    log.warning("dropped a bad %s sample (logged once per topic): %s", role, exc)

    def _accepted(self, role: str, t_rx: float, stamp: float) -> bool:
        with self._lock:
            return self.watch.accept(role, t_rx, stamp)

    def _on_pose(self, message: Any, t_rx: float) -> None:
        pos, quat = cdr.parse_pose(message)
        t_stamp = _stamp_s(message)
        if not self._accepted("state.pose", t_rx, t_stamp):
            return
        with self._lock:
            # the twist over at least TWIST_SPAN_S: between two samples a few ms apart, the jitter of their
            # receipt times (a pose without a stamp) would make up speeds the arm never had
            t_now = t_stamp if t_stamp > 0.0 else t_rx
            hist = self._pose_hist
            while len(hist) > 1 and t_now - hist[1][2] >= TWIST_SPAN_S:
                hist.popleft()
            if hist and t_now > hist[0][2]:
                p0, q0, t0 = hist[0]
                self._twist = pose_twist(p0, q0, pos, quat, t_now - t0)
            hist.append((pos, quat, t_now))
            self._pose = (pos, quat, t_rx, t_stamp)
            self._count += 1

    def _on_joint(self, message: Any, t_rx: float) -> None:
        q, dq = cdr.parse_joint_state(message, self.profile.joint_names)
        if not self._accepted("state.joint_states", t_rx, _stamp_s(message)):
            return
        with self._lock:
            self._joint = (q, dq, t_rx)

    def _on_wrench(self, message: Any, t_rx: float) -> None:
        force = self.profile.f_ext_sign * cdr.parse_wrench(message)
        if not self._accepted("state.wrench", t_rx, _stamp_s(message)):
            return
        with self._lock:
            self._force = force

    def _on_robot_state(self, payload: bytes, t_rx: float) -> None:
        """Robot mode and errors from fixed places (:func:`.franka_msgs.peek`), checked against a full decode
        on the first sample and every ``FULL_CHECK_EVERY``-th. A disagreement means the robot's franka_msgs
        is not the one read here: the fault stays for good (the bridge holds until restarted)."""
        stamp, mode, errors = franka_msgs.peek(payload)
        n, self._robot_samples = self._robot_samples, self._robot_samples + 1
        if not self._robot_broken and n % franka_msgs.FULL_CHECK_EVERY == 0:
            full = franka_msgs.fields_of(franka_msgs.decode(payload))
            if full != (stamp, mode, errors):
                self._robot_broken = (f"robot_state fields differ between a full decode {full} and their fixed "
                                      f"places {(stamp, mode, errors)}: is the robot's franka_msgs another version?")
                log.error("%s", self._robot_broken)
        if self._robot_broken:
            with self._lock:
                self.watch.set_fault(self._robot_broken)
            return
        if not self._accepted("state.robot_state", t_rx, stamp):
            return
        with self._lock:
            self.watch.set_fault(franka_msgs.fault_text(mode, errors))

    def snapshot(self) -> RobotSample | None:
        """The latest robot state (:meth:`ingest` first), or None until both a pose and a joint state have arrived."""
        self.ingest()
        with self._lock:
            if self._pose is None or self._joint is None:
                return None
            pos, quat, t_pose, _ = self._pose
            q, dq, t_joint = self._joint
            return RobotSample(pos.copy(), quat.copy(), self._twist.copy(), q.copy(), dq.copy(),
                               self._force.copy(), t_pose, t_joint, self._count)

    def judge(self, now: float) -> tuple[str, str]:
        """(why a state topic is stale, why the robot cannot be commanded) at ``now``; "" each when all is well."""
        with self._lock:
            return self.watch.stale(now), self.watch.fault

    def look(self, recheck_s: float = 0.0,
             sleep: Callable[[float], None] = time.sleep) -> tuple[float, "RobotSample | None", str, str]:
        """One tick's view of the robot: (now [s], the latest sample, why stale, robot fault), as
        :meth:`snapshot` and :meth:`judge` at ``now = clock()``.

        A tick that runs late (its process descheduled on a loaded machine) can find a topic's newest sample
        older than its limit while newer samples are already in, waiting for the GIL in their subscriber
        callbacks. So when a topic is stale and ``recheck_s`` > 0, the tick lets them in (``sleep(recheck_s)``)
        and looks once more; a topic that is really stale is then held ``recheck_s`` [s] later, never not
        held. ``stale_rechecks`` / ``stale_cleared`` (in :meth:`counters`) count the second looks and those
        that found every topic fresh."""
        now = self.clock()
        sample = self.snapshot()
        stale, fault = self.judge(now)
        if stale and recheck_s > 0.0 and sample is not None:
            sleep(recheck_s)
            now = self.clock()
            sample = self.snapshot()
            stale, fault = self.judge(now)
            with self._lock:
                self.rechecks["stale_rechecks"] += 1
                self.rechecks["stale_cleared"] += int(not stale)
        return now, sample, stale, fault

    # -- sending -----------------------------------------------------------------------------
    def messages(self, output: Output, t_ns: int) -> list[tuple[str, Any]]:
        """The (role, message) pairs that carry ``output`` under this profile."""
        prof = self.profile
        out: list[tuple[str, Any]] = []
        if output.pose is None:  # nothing measured: nothing sent, never a stiffness alone
            return out
        pos, quat = output.pose
        out.append(("command.equilibrium_pose", cdr.pose_stamped(pos, quat, prof.frame_id, t_ns)))
        spec = prof.spec("command.stiffness")
        if spec is not None:
            slot = stiffness_slots(output)
            out.append(("command.stiffness", cdr.multi_array([slot[s] for s in spec.layout], spec.type)))
        spec = prof.spec("command.nullspace")
        if spec is not None and output.nullspace_q is not None:
            if spec.type in cdr.JOINT_TYPES:  # positions only, in the profile's joint order (CRISP's target_joint)
                out.append(("command.nullspace", cdr.joint_state(prof.joint_names, output.nullspace_q, [], [], t_ns,
                                                                 prof.frame_id)))
            else:
                out.append(("command.nullspace", cdr.multi_array(output.nullspace_q, spec.type)))
        return out

    def send(self, output: Output, t_ns: int | None = None) -> int:
        """Publish (or in dry-run print) the controller messages for ``output``, stamped ``t_ns`` [ns since
        the epoch, default now]; returns how many."""
        t_ns = time.time_ns() if t_ns is None else int(t_ns)
        pairs = self.messages(output, t_ns)
        for role, message in pairs:
            spec = self.profile.topics[role]
            self._seq[role] += 1  # rmw_zenoh numbers a publisher's samples from 1
            if self.dry_run:
                line = {"topic": spec.topic, "type": spec.type, "key": self.profile.key(role),
                        "message": cdr.to_plain(message)}
                print(json.dumps(line), file=self.out, flush=True)  # the dry run's product
            else:
                payload = cdr.encode(message, spec.type)
                if self.profile.key_format == "rmw_zenoh":
                    attachment = rmw_attachment(self._seq[role], t_ns, self._gid[role])
                    self._pubs[role].put(payload, attachment=attachment)
                else:
                    self._pubs[role].put(payload)
            self.sent[role] += 1
        return len(pairs)

    def counters(self) -> dict[str, int]:
        with self._lock:
            bad = {f"bad_{r.split('.', 1)[1]}": int(n) for r, n in self.errors.items()}
            bad.update({f"superseded_{r.split('.', 1)[1]}": int(n) for r, n in self.superseded.items()})
            refused = self.watch.counters()
            refused.update(self.rechecks)
        return {**bad, **refused, **{f"sent_{r.split('.', 1)[1]}": int(n) for r, n in self.sent.items()}}

    def close(self) -> None:
        undeclare_all(self._entities)
