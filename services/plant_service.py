"""The plant service: the simulated Panda behind the same keys a real arm bridge speaks.

It publishes the robot ``state`` and applies the newest valid ``impedance``
command (zero-order hold between commands), the teacher's virtual ``hand`` in
simulation, and the ``sim/ctl/*`` controls (reset, remove_box, disturbance,
info, render).

Safety: every command is clamped and checked by :class:`sim_bridge.PandaSim`
(non-finite values refused). If no valid command arrives within
``--cmd-timeout`` (wall clock) or the policy's liveliness token disappears, the
plant holds compliantly at its current pose, says so in its state and status,
and resumes when commands return.

Clocks: ``realtime`` paces 1 kHz physics to the wall clock. ``lockstep`` makes
the plant the clock: it publishes state ``k``, waits for the command (policy)
and hand (teacher) answering ``k`` from every participant holding a
``lockstep/<role>`` token, then steps one policy period. Before all the
expected participants have joined, simulated time does not move (a ``logger``
participant only joins, so that the recording holds every message from t = 0).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ilosa.errors import ConfigError, IlosaError

from .config_files import load_json_config
from .datadir import DEFAULT as DEFAULT_DATA_DIR, DataDir
from .disturbance import RandomForce
from .keys import LOCKSTEP_ROLES
from .runtime import Pacer, Plan, paced, run_service
from .session import Node, Reply

log = logging.getLogger("ilosa.plant")

#: lockstep: a state still unanswered after this much wall time is published again [s]
RESEND_S = 5.0


@dataclass(frozen=True)
class PlantConfig:
    """Settings of the plant process.

    rate_hz: state messages per second; under lockstep also the policy period
      (physics substeps per tick = 1000 / rate_hz).
    cmd_timeout_s: safe hold after this long without a valid command [s].
    participants: lockstep roles that must join before simulated time starts.
    disturbance_*: the N(mean, std) N per-axis force re-drawn every period [s].
    lockstep_timeout_s: under lockstep, simulated time is frozen while the plant waits, so a late
      answer harms nothing; the plant enters safe hold after this long without one (a hung
      policy), or at once when the policy's token disappears.
    max_time_s: stop after this much robot time (0 = run until stopped).
    data_dir: the only folder ``render`` requests may write pictures in (:mod:`services.datadir`).
    """

    scene: str = "unplug"
    clock: str = "realtime"
    rate_hz: float = 100.0
    cmd_timeout_s: float = 0.05
    participants: tuple[str, ...] = ("policy",)
    seed: int = 0
    disturbance_mean: float = 10.0
    disturbance_std: float = 5.0
    disturbance_period_s: float = 0.2
    lockstep_timeout_s: float = 60.0
    max_time_s: float = 0.0
    data_dir: str = DEFAULT_DATA_DIR

    def __post_init__(self) -> None:
        if self.clock not in ("realtime", "lockstep"):
            raise ConfigError(f"clock {self.clock!r} unknown; valid: realtime, lockstep")
        if not 1.0 <= self.rate_hz <= 1000.0 or abs(1000.0 / self.rate_hz - round(1000.0 / self.rate_hz)) > 1e-9:
            raise ConfigError(f"rate_hz={self.rate_hz} must divide 1000 Hz physics (e.g. 10, 100, 500, 1000)")
        if not 0.001 <= self.cmd_timeout_s <= 10.0:
            raise ConfigError(f"cmd_timeout_s={self.cmd_timeout_s} outside [0.001, 10] s")
        if not 0.01 <= self.lockstep_timeout_s <= 600.0:
            raise ConfigError(f"lockstep_timeout_s={self.lockstep_timeout_s} outside [0.01, 600] s")
        for role in self.participants:
            if role not in LOCKSTEP_ROLES:
                raise ConfigError(f"participant {role!r} unknown; valid: {', '.join(LOCKSTEP_ROLES)}")
        if self.disturbance_std < 0 or self.disturbance_period_s <= 0:
            raise ConfigError("disturbance_std must be >= 0 and disturbance_period_s > 0")
        if self.max_time_s < 0:
            raise ConfigError(f"max_time_s={self.max_time_s} must be >= 0")

    @property
    def substeps(self) -> int:
        return int(round(1000.0 / self.rate_hz))


class PlantService:
    """Wraps one :class:`sim_bridge.PandaSim`; all sim calls happen on the thread running :meth:`run`."""

    def __init__(self, node: Node, sim: Any, cfg: PlantConfig) -> None:
        self.node, self.sim, self.cfg = node, sim, cfg
        self.keys = node.keys
        self._lock = threading.Lock()
        self._cmds: dict[int, dict] = {}
        self._latest_cmd: dict | None = None
        self._latest_cmd_at = -math.inf
        self._hands: dict[int, dict] = {}
        self._ctl: queue.Queue = queue.Queue()
        self._participants: set[str] = set()
        self._joined = threading.Event()
        self._wake = threading.Condition(self._lock)
        self.policy_alive = False
        self.safe_hold = True
        self.hold_reason = "no command yet"
        self.counters = {"commands": 0, "commands_refused": 0, "safe_holds": 0, "ticks": 0}
        self.disturbance = RandomForce(cfg.disturbance_mean, cfg.disturbance_std, cfg.disturbance_period_s, cfg.seed)
        self._rtf = 0.0
        self._t_offset = 0.0  # robot time keeps running across scene resets
        self.info = sim.scene_info()
        lockstep = cfg.clock == "lockstep"
        self.state_port = node.sender(self.keys.state, "state", block=lockstep)
        self.status_port = node.sender(self.keys.plant_status, "plant_status")
        self.events = node.sender(self.keys.events("plant"), "event", block=True)
        node.subscribe(self.keys.cmd_impedance, "impedance", self._on_cmd)
        node.subscribe(self.keys.sim_hand, "hand", self._on_hand)
        node.watch_liveliness(self.keys.alive("policy"), self._on_policy_alive)
        node.watch_liveliness(self.keys.lockstep_all, self._on_participant)
        for verb in ("reset", "remove_box", "disturbance", "info", "render"):
            node.serve(self.keys.sim_ctl(verb), self._ctl_handler(verb))
        self.sim.command(self.sim.state().tcp_pos, np.zeros(3), mode="hold")
        self.viewer = None  # services.plant_viewer.ViewerHook with --viewer

    # -- zenoh threads --------------------------------------------------------------------------
    def _on_cmd(self, _key: str, msg: dict) -> None:
        with self._wake:
            self._latest_cmd, self._latest_cmd_at = msg, time.monotonic()
            if self.cfg.clock == "lockstep":
                self._cmds[msg["state_seq"]] = msg
            self._wake.notify_all()

    def _on_hand(self, _key: str, msg: dict) -> None:
        with self._wake:
            self._hands[msg["state_seq"]] = msg
            self._wake.notify_all()

    def _on_policy_alive(self, _key: str, alive: bool) -> None:
        with self._wake:
            self.policy_alive = alive
            self._wake.notify_all()

    def _on_participant(self, key: str, alive: bool) -> None:
        role = self.keys.last_chunk(key)
        with self._wake:
            (self._participants.add if alive else self._participants.discard)(role)
            self._wake.notify_all()

    def _ctl_handler(self, verb: str):
        def handle(request: dict[str, Any]) -> Mapping[str, Any]:
            reply = Reply()
            self._ctl.put((verb, request, reply))
            with self._wake:
                self._wake.notify_all()
            return reply.wait(f"plant control {verb!r}")
        return handle

    # -- plant thread -----------------------------------------------------------------------------
    def _run_ctl(self) -> None:
        while True:
            try:
                verb, request, reply = self._ctl.get_nowait()
            except queue.Empty:
                return
            reply.answer(lambda: self._do_ctl(verb, request))

    def _do_ctl(self, verb: str, request: dict[str, Any]) -> dict[str, Any]:
        if verb == "info":
            return {"scene": self.cfg.scene, "info": self.info}
        if verb == "reset":
            self._reset()
        elif verb == "remove_box":
            self.sim.remove_box()
            self._event("box_removed")
        elif verb == "disturbance":
            self._set_disturbance(bool(request.get("on", True)))
        elif verb == "render":
            return self._render(request)
        return {}

    def _render(self, request: dict[str, Any]) -> dict[str, Any]:
        """A PNG of the scene at ``path`` inside the data directory, ``width`` x ``height`` in [16, 4096] pixels."""
        name = request.get("path")
        size = [request.get("width", 640), request.get("height", 480)]
        if not all(isinstance(v, int) and not isinstance(v, bool) and 16 <= v <= 4096 for v in size):
            raise ConfigError(f"render width and height must be integers in [16, 4096], got {size}")
        path = DataDir(self.cfg.data_dir).target(name, (".png",))
        tmp = DataDir.tmp_beside(path)
        try:
            self.sim.render(str(tmp), *size)
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
        return {"path": name}

    @property
    def robot_time(self) -> float:
        """Robot time [s]: simulated time plus the time before every scene reset."""
        return float(self.sim.state().t) + self._t_offset

    def _reset(self) -> None:
        self._t_offset = self.robot_time
        self.sim.reset()
        self.sim.set_hand(None)
        self.sim.apply_force(np.zeros(3))
        self.disturbance.stop()
        self.sim.command(self.sim.state().tcp_pos, np.zeros(3), mode="hold")
        self._event("scene_reset")

    def _set_disturbance(self, on: bool) -> None:
        if on:
            self.disturbance.start(self.robot_time)
        else:
            self.disturbance.stop()
            self.sim.apply_force(np.zeros(3))
        self._event("disturbance_on" if on else "disturbance_off")

    def _event(self, name: str, **detail: Any) -> None:
        self.events.send({"t": self.robot_time, "source": "plant", "name": name, "detail": detail})

    def _enter_hold(self, reason: str) -> None:
        if not self.safe_hold:
            log.warning("safe hold: %s", reason)
            self.counters["safe_holds"] += 1
            self.sim.command(self.sim.state().tcp_pos, np.zeros(3), mode="hold")
            self._event("safe_hold_entered", reason=reason)
        self.safe_hold, self.hold_reason = True, reason

    def _apply_cmd(self, msg: dict) -> None:
        ok = self.sim.command(msg["attractor"], msg["stiffness"], attractor_quat=msg["attractor_quat"],
                              nullspace_q=msg["nullspace_q"], nullspace_stiffness=msg["nullspace_stiffness"],
                              mode=msg["mode"])
        self.counters["commands"] += 1
        if not ok:
            self.counters["commands_refused"] += 1
            return
        if self.safe_hold:
            if self.hold_reason != "no command yet":
                log.info("commands are back: leaving safe hold")
            self._event("safe_hold_left")
        self.safe_hold, self.hold_reason = False, ""

    def _apply_hand(self, msg: dict) -> None:
        action = msg["action"]
        if action == "reset":
            self._reset()
        elif action == "remove_box":
            self.sim.remove_box()
            self._event("box_removed")
        elif action in ("disturbance_on", "disturbance_off"):
            self._set_disturbance(action == "disturbance_on")
        if msg["active"]:
            self.sim.set_hand(msg["target"], stiffness=msg["stiffness"], damping=msg["damping"])
        else:
            self.sim.set_hand(None)

    def publish_state(self) -> int:
        st = self.sim.state()
        task = dict(st.task)
        if self.info.get("goal") is not None:
            task["goal"] = [float(v) for v in self.info["goal"]]
        return self.state_port.send({
            "t": float(st.t) + self._t_offset, "tcp_pos": st.tcp_pos, "tcp_quat": st.tcp_quat, "twist": st.twist, "q": st.q,
            "dq": st.dq, "f_ext": st.f_ext, "mode": "hold" if self.safe_hold else st.mode,
            "safe_hold": self.safe_hold, "hold_reason": self.hold_reason, "scene": self.cfg.scene,
            "clock": self.cfg.clock, "task": task,
        })

    def _status(self) -> None:
        self.status_port.send({
            "t": self.robot_time, "safe_hold": self.safe_hold, "hold_reason": self.hold_reason,
            "scene": self.cfg.scene, "clock": self.cfg.clock, "rtf": float(self._rtf),
            "counters": {**self.counters, "sim_refused": int(getattr(self.sim, "refused_commands", 0)),
                         **self.node.dropped.snapshot()},
        })

    def _step(self) -> None:
        t0 = time.perf_counter()
        t = self.robot_time
        for i in range(self.cfg.substeps):
            force = self.disturbance.update(t + i * 0.001) if self.disturbance.on else None
            if force is not None:
                self.sim.apply_force(force)
            self.sim.step(1)
        took = time.perf_counter() - t0
        if took > 0:
            self._rtf = 0.9 * self._rtf + 0.1 * (self.cfg.substeps * 0.001 / took)
        self.counters["ticks"] += 1
        if self.viewer is not None:
            self.viewer.after_step(self.robot_time, self.cfg.clock == "realtime")

    def _done(self) -> bool:
        return self.cfg.max_time_s > 0 and self.robot_time >= self.cfg.max_time_s

    def run(self, stop: threading.Event) -> None:
        (self._run_lockstep if self.cfg.clock == "lockstep" else self._run_realtime)(stop)

    def _run_realtime(self, stop: threading.Event) -> None:
        period = self.cfg.substeps * 0.001
        seen_cmd = None
        status_every = max(1, int(self.cfg.rate_hz / 10))
        for _ in paced(Pacer(period, resync_after_s=0.5), stop):
            if self._done():
                break
            self._run_ctl()
            with self._lock:
                cmd, at, alive = self._latest_cmd, self._latest_cmd_at, self.policy_alive
                hands, self._hands = self._hands, {}
            for seq in sorted(hands):
                self._apply_hand(hands[seq])
            if not alive and cmd is not None:
                self._enter_hold("policy liveliness token lost")
            elif cmd is not None and time.monotonic() - at > self.cfg.cmd_timeout_s:
                self._enter_hold(f"no command for more than {self.cfg.cmd_timeout_s * 1000:.0f} ms")
            elif cmd is not None and cmd is not seen_cmd:
                self._apply_cmd(cmd)
            seen_cmd = cmd
            self._step()
            self.publish_state()
            if self.counters["ticks"] % status_every == 0:
                self._status()

    def _run_lockstep(self, stop: threading.Event) -> None:
        expected = set(self.cfg.participants)
        started = False
        status_every = max(1, int(self.cfg.rate_hz / 10))
        while not stop.is_set() and not self._done():
            self._run_ctl()
            with self._lock:
                present = set(self._participants)
            if not started:
                if not expected <= present:
                    with self._wake:
                        self._wake.wait(0.05)
                    continue
                started = True
                log.info("lockstep participants joined: %s", ", ".join(sorted(present)))
            k = self.publish_state()
            if self.counters["ticks"] % status_every == 0:
                self._status()
            waited_from = resent_at = time.monotonic()
            while not stop.is_set():
                self._run_ctl()
                with self._wake:
                    now_present = set(self._participants)
                    need_cmd = "policy" in now_present and k not in self._cmds
                    need_hand = "teacher" in now_present and k not in self._hands
                    if not (need_cmd or need_hand):
                        cmd, hand = self._cmds.pop(k, None), self._hands.pop(k, None)
                        self._cmds = {s: c for s, c in self._cmds.items() if s > k}
                        self._hands = {s: h for s, h in self._hands.items() if s > k}
                        break
                    if now_present - present:  # somebody (re)joined: give them a state to answer
                        present = now_present
                        k = self.publish_state()
                        continue
                    present = now_present
                    self._wake.wait(0.01)
                if time.monotonic() - resent_at > RESEND_S:  # an answer may have been lost on a dropped link
                    resent_at = time.monotonic()
                    self.counters["states_resent"] = self.counters.get("states_resent", 0) + 1
                    k = self.publish_state()
                if time.monotonic() - waited_from > self.cfg.lockstep_timeout_s and need_cmd:
                    self._enter_hold(f"no command for state {k} within {self.cfg.lockstep_timeout_s:.1f} s")
            else:
                break
            if "policy" not in present:
                self._enter_hold("policy liveliness token lost")
            if hand is not None:
                self._apply_hand(hand)
            if cmd is not None:
                self._apply_cmd(cmd)
            self._step()
            if not present:  # nobody to lock to: hold in real time like a real arm
                stop.wait(self.cfg.substeps * 0.001)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The simulator backend's own options (the registry adds the session options, --backend, --log-level)."""
    from sim_bridge.scenes import SCENES

    g = parser.add_argument_group("sim backend")
    g.add_argument("--scene", default="unplug", choices=tuple(SCENES), metavar="SCENE",
                   help=f"scene of the simulated plant: {', '.join(SCENES)} (default: %(default)s)")
    g.add_argument("--clock", default="realtime", choices=("realtime", "lockstep"),
                   help="realtime: physics paced to the wall clock; lockstep: the plant is the clock and "
                        "waits for every participant's answer (default: %(default)s)")
    g.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                   help="state / policy rate [Hz], a divisor of the 1000 Hz physics (default: %(default)s)")
    g.add_argument("--cmd-timeout", type=float, default=0.05, metavar="S",
                   help="realtime: safe hold after this long without commands [s] (default: %(default)s)")
    g.add_argument("--lockstep-timeout", type=float, default=60.0, metavar="S",
                   help="lockstep: safe hold after this much wall time without an answer [s] (default: %(default)s)")
    g.add_argument("--participants", default="policy", metavar="ROLES",
                   help="comma-separated lockstep roles to wait for before time starts (default: %(default)s)")
    g.add_argument("--seed", type=int, default=0, help="seed of the simulator and its disturbance forces (default: %(default)s)")
    g.add_argument("--sim-config", default=None, metavar="FILE",
                   help="JSON file of SimConfig fields (default: none, SimConfig's defaults)")
    g.add_argument("--max-time", type=float, default=0.0, metavar="S",
                   help="stop after this much robot time [s] (default: 0, never)")
    g.add_argument("--data-dir", default=DEFAULT_DATA_DIR, metavar="DIR",
                   help="the only folder remote render requests may write in (default: %(default)s)")
    g.add_argument("--viewer", action="store_true",
                   help="open MuJoCo's viewer on the plant (needs a display; see services/plant_viewer.py)")


def prepare(args: argparse.Namespace, _stop: threading.Event) -> Plan:
    from sim_bridge import PandaSim, SimConfig  # imported here so that --help stays fast

    cfg = PlantConfig(scene=args.scene, clock=args.clock, rate_hz=args.rate, cmd_timeout_s=args.cmd_timeout,
                      lockstep_timeout_s=args.lockstep_timeout,
                      participants=tuple(p for p in args.participants.split(",") if p), seed=args.seed,
                      max_time_s=args.max_time, data_dir=args.data_dir)
    scfg = SimConfig.from_dict(load_json_config(args.sim_config)) if args.sim_config else SimConfig()
    sim = PandaSim(scene=args.scene, config=scfg, seed=args.seed)

    def build(node: Node) -> PlantService:
        service = PlantService(node, sim, cfg)
        if args.viewer:
            from .plant_viewer import ViewerHook

            service.viewer = ViewerHook(node, sim, k_max=scfg.max_stiffness)  # IlosaError: one line, exit 2
        return service

    def finish(service: PlantService) -> None:
        if service.viewer is not None:
            service.viewer.close()

    return Plan(build, banner=f"plant up: scene {cfg.scene}, {cfg.clock} clock, {cfg.rate_hz:.0f} Hz", finish=finish)


def run(args: argparse.Namespace) -> int:
    """Run the simulator backend from parsed options (the service template); the exit code."""
    return run_service(args, name="plant", prog="ilosa plant", prepare=prepare)


def main(argv: list[str] | None = None) -> int:
    """``ilosa plant``: the backend chosen by ``--backend`` (see :mod:`services.plant.registry`)."""
    from .plant import registry

    backend, args = registry.parse_args(argv, description=__doc__.split("\n\n")[0])
    return backend.load().run(args)


if __name__ == "__main__":
    raise SystemExit(main())
