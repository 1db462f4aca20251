"""The 1 kHz torque loop: its own thread, libfranka on one side, two reference swaps on the other.

Each cycle (paced by the robot: ``readOnce`` returns when the next state packet arrives, every 1 ms
of robot time) the loop

1. reads the robot state and libfranka's model terms (``zero_jacobian``, ``mass``, ``coriolis``);
2. takes the newest :class:`Target` from its inbox (a plain attribute read: one atomic reference swap,
   no lock, no queue, so the Zenoh side can never block it) and installs it when it is new;
3. holds on its own, in robot time, when the target's command is older than ``cmd_timeout_s`` (so a dead
   or starved Zenoh side still ends in a hold), or when the target asks for a hold: the attractor is the
   TCP pose measured in the cycle the hold began, at the hold stiffness;
4. runs :class:`.law.FrankaLaw` (the simulator's impedance law), refuses a non-finite torque or a failed
   factorisation at a singularity (zero is sent instead, the robot still carrying its weight, and counted), clips to the torque limits and the torque-rate limit, and writes it;
5. publishes an immutable :class:`Snapshot` (another reference swap) for the state messages.

Nothing in a cycle logs, waits on a lock or touches Zenoh. Python still allocates small numpy temporaries;
they come from CPython's small-object pool and never block.

pylibfranka 0.21.3 holds the GIL inside ``readOnce`` (its bindings, ``pylibfranka/src/pylibfranka.cpp`` at
libfranka 6474466b, release it nowhere), so the Zenoh threads run between cycles; the backend lowers
``sys.setswitchinterval`` so that they get the interpreter once per cycle instead of once per 5 ms.

Robot errors: a ``ControlException`` (a reflex: libfranka names the errors in its message) stops torque
control and is reported with its reason; the loop then waits for :meth:`TorqueLoop.request_recovery`
(``automatic_error_recovery`` is only ever called on that explicit request) and restarts in hold. A
``NetworkException`` (connection lost) is reported and the loop reconnects once a second, again in hold.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ilosa.errors import NumericalError

from ..plant.equilibrium import HoldLatch, Pose
from .config import FrankaConfig
from .law import FrankaLaw, Setpoint, f_ext_from_franka, limit_torque, pose_from_franka

log = logging.getLogger("ilosa.franka.loop")

RECONNECT_S = 1.0
#: the first cycles of a connection (libfranka and the server warming up) do not count for the worst wall period
WARMUP_CYCLES = 100
_NAN7 = np.full(7, np.nan)


@dataclass(frozen=True)
class Target:
    """What the Zenoh side wants, swapped into the loop whole.

    setpoint: the setpoint to track, or None for a hold at the pose measured when the hold begins.
    hold_reason: "" when a policy command is forwarded, else why the arm holds.
    t_cmd: robot time [s] at which the forwarded command arrived (the loop's own timeout counts from it).
    hold_at: the pose a hold latches instead of the measured one (an envelope hold: the last pose inside), or None.
    """

    setpoint: Setpoint | None
    hold_reason: str
    t_cmd: float = -math.inf
    hold_at: Pose | None = None


@dataclass(frozen=True)
class Snapshot:
    """One cycle's measurement and what was sent (read by the Zenoh side). Units SI, quaternions wxyz."""

    t: float
    wall: float
    q: np.ndarray
    dq: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    twist: np.ndarray
    f_ext: np.ndarray
    tau_cmd: np.ndarray
    tau_sent: np.ndarray
    mode: str
    hold_reason: str
    hold_t: float
    equilibrium: Pose | None = None  # the pose the law pulls to (in a hold: the latched one)


def _connect(cfg: FrankaConfig) -> tuple[Any, Any]:
    import pylibfranka as plf  # only a process that drives a robot needs it

    rt = plf.RealtimeConfig.kEnforce if cfg.realtime else plf.RealtimeConfig.kIgnore
    robot = plf.Robot(cfg.robot_ip, rt)
    if not cfg.realtime:
        # libfranka raises the constructing thread to SCHED_FIFO 99 whenever it may, even with kIgnore
        # (src/robot_impl.cpp, Robot::Impl); a simulator on a shared machine must not starve it
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except (AttributeError, OSError):  # not Linux, or not allowed: nothing was raised then either
            pass
    t = list(cfg.collision_torque)
    f = list(cfg.collision_force)
    robot.set_collision_behavior(t, t, f, f)
    return robot, robot.load_model()


class TorqueLoop(threading.Thread):
    """Owns the robot connection; see the module docstring. ``inbox`` / ``snapshot`` are the two swaps."""

    def __init__(self, cfg: FrankaConfig, max_cycles: int | None = None) -> None:
        super().__init__(name="franka-torque-loop", daemon=True)
        self.cfg = cfg
        self.max_cycles = max_cycles
        self.inbox: Target = Target(None, "not_resumed: started in hold; waiting for resume")
        self.snapshot: Snapshot | None = None
        self.stop_event = threading.Event()
        self._recover = threading.Event()
        self.error = ""  # the robot error in force ("" when torque control runs)
        self.connected = False
        self.stats = {"cycles": 0, "late_cycles": 0, "worst_period_ms": 0.0, "worst_wall_period_ms": 0.0,
                      "torque_saturations": 0, "rate_limited": 0, "nonfinite_torques": 0, "targets_installed": 0,
                      "holds_entered": 0, "watchdog_holds": 0, "robot_errors": 0, "reconnects": 0,
                      "recoveries": 0}
        self.law = FrankaLaw(cfg.gains)
        self._lo, self._hi = cfg.joint_limits
        self._limits = np.asarray(cfg.torque_limits)
        self.start_q: np.ndarray | None = None
        self.computed_max = np.zeros(7)  # |tau| computed, per joint, over the run [N m] (--dry-run reports it)

    # -- requests from other threads -----------------------------------------------------------------
    def request_recovery(self) -> bool:
        """Ask for ``automatic_error_recovery`` (only meaningful while :attr:`error` is set)."""
        if not self.error:
            return False
        self._recover.set()
        return True

    def stop(self) -> None:
        self.stop_event.set()
        self._recover.set()

    # -- the thread ------------------------------------------------------------------------------------
    def run(self) -> None:
        robot = model = None
        while not self.stop_event.is_set():
            try:
                if robot is None:
                    robot, model = _connect(self.cfg)
                    self.connected, self.error = True, ""
                    log.info("connected to the robot at %s", self.cfg.robot_ip)
                self._torque_control(robot, model)
                if self.max_cycles is not None and self.stats["cycles"] >= self.max_cycles:
                    break
            except Exception as exc:  # libfranka's exceptions, by name (pylibfranka may be absent in tests)
                kind = type(exc).__name__
                self.stats["robot_errors"] += 1
                if kind == "ControlException":
                    self.error = f"robot_error: reflex: {exc}"[:250]
                    log.error("%s (send the 'recover' control verb to run automatic error recovery)", self.error)
                    self._recover.wait()
                    if self.stop_event.is_set():
                        break
                    self._recover.clear()
                    try:
                        robot.automatic_error_recovery()
                        self.stats["recoveries"] += 1
                        self.error = ""
                        log.info("automatic error recovery done; restarting in hold")
                    except Exception as exc2:
                        self.error = f"robot_error: recovery failed: {exc2}"[:250]
                        log.error("%s", self.error)
                else:
                    self.error = f"robot_error: {'network' if kind == 'NetworkException' else kind}: {exc}"[:250]
                    log.error("%s; reconnecting every %.0f s", self.error, RECONNECT_S)
                    robot = model = None
                    self.connected = False
                    self.stats["reconnects"] += 1
                    self.stop_event.wait(RECONNECT_S)
        self.connected = False

    def _torque_control(self, robot: Any, model: Any) -> None:
        import pylibfranka as plf

        cfg, law, stats = self.cfg, self.law, self.stats
        hold_k = np.full(3, cfg.gains.hold_stiffness)
        latch = HoldLatch(cfg.envelope.box)  # the one hold rule (services.plant.equilibrium): the pose at its start
        ctrl = robot.start_torque_control()
        active: Target | None = None
        holding, hold_reason, hold_t = False, "", -math.inf
        last = np.zeros(7)
        zeros = [0.0] * 7
        wall_prev = None
        done = False
        try:
            while not self.stop_event.is_set():
                state, period = ctrl.readOnce()
                wall = time.perf_counter()
                t = state.time.to_sec()
                p = period.to_sec()
                stats["cycles"] += 1
                if p > cfg.late_cycle_s:
                    stats["late_cycles"] += 1
                if p * 1e3 > stats["worst_period_ms"]:
                    stats["worst_period_ms"] = p * 1e3
                if wall_prev is not None and stats["cycles"] > WARMUP_CYCLES \
                        and (wall - wall_prev) * 1e3 > stats["worst_wall_period_ms"]:
                    stats["worst_wall_period_ms"] = (wall - wall_prev) * 1e3
                wall_prev = wall
                q = np.asarray(state.q, dtype=float)
                dq = np.asarray(state.dq, dtype=float)
                pos, quat = pose_from_franka(state.O_T_EE)
                if self.start_q is None:
                    self.start_q = q.copy()
                target = self.inbox
                if target is not active:
                    active = target
                    fresh = t - target.t_cmd <= cfg.cmd_timeout_s  # a setpoint already too old never moves the arm
                    if target.setpoint is not None and not cfg.hold_only and fresh:
                        law.install(target.setpoint)
                        latch.release()
                        holding, hold_reason = False, ""
                        stats["targets_installed"] += 1
                    elif target.setpoint is None and (not holding or hold_reason != target.hold_reason):
                        if not holding:
                            hold_t = t
                            stats["holds_entered"] += 1
                            held = latch.pose(pos, quat, q) if target.hold_at is None else latch.adopt(target.hold_at)
                            law.install(Setpoint("hold", held.pos, held.quat, hold_k, held.q,
                                                 cfg.gains.nullspace_stiffness))
                        holding = True
                        hold_reason = target.hold_reason  # "" for a hold the policy itself asked for
                if not holding and t - active.t_cmd > cfg.cmd_timeout_s:
                    holding, hold_t = True, t
                    hold_reason = (f"command_timeout: no command for {1e3 * (t - active.t_cmd):.0f} ms of robot "
                                   f"time (torque loop)")
                    stats["holds_entered"] += 1
                    stats["watchdog_holds"] += 1
                    held = latch.pose(pos, quat, q)
                    law.install(Setpoint("hold", held.pos, held.quat, hold_k, held.q, cfg.gains.nullspace_stiffness))
                jac = np.asarray(model.zero_jacobian(state), dtype=float).reshape(6, 7, order="F")
                mass = np.asarray(model.mass(state), dtype=float).reshape(7, 7, order="F")
                cor = np.asarray(model.coriolis(state), dtype=float).reshape(7)
                try:
                    tau = law.torque(q, dq, pos, quat, jac, mass, cor)
                except NumericalError:  # a singular Lambda: no torque from the law this cycle (counted below)
                    tau = _NAN7
                if not np.all(np.isfinite(tau)):
                    stats["nonfinite_torques"] += 1
                    tau = np.zeros(7)
                np.maximum(self.computed_max, np.abs(tau), out=self.computed_max)
                sent, sat, rl = limit_torque(tau, last, self._limits, cfg.max_torque_rate)
                stats["torque_saturations"] += sat
                stats["rate_limited"] += rl
                if cfg.dry_run:
                    ctrl.writeOnce(plf.Torques(zeros))
                    sent = np.zeros(7)
                else:
                    ctrl.writeOnce(plf.Torques(sent.tolist()))
                last = sent
                self.snapshot = Snapshot(
                    t, time.monotonic(), q, dq, pos, quat, jac @ dq, f_ext_from_franka(state.O_F_ext_hat_K),
                    tau, sent, "hold" if holding else law.setpoint.mode, hold_reason if holding else "",
                    hold_t if holding else math.nan, latch.held if holding else None)
                if self.max_cycles is not None and stats["cycles"] >= self.max_cycles:
                    break
            fin = plf.Torques(zeros)
            fin.motion_finished = True
            ctrl.writeOnce(fin)
            done = True
        finally:
            if not done:
                self.snapshot = None
