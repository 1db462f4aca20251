"""The simulated plant: a MuJoCo Panda under Cartesian impedance control, in a task scene.

Each physics step (``SimConfig.timestep``, default 1 ms) runs the controller on the
state after ``mj_step1`` (kinematics, mass-matrix factor and bias forces are
current), writes the motor torques and the external wrench, runs ``mj_step2``,
lets the scene read constraint and contact forces (current only now), snapshots
the constraint forces for the external-force estimate, and runs the next
``mj_step1`` so that positions read between steps are consistent with ``qpos``.
The last command is held between policy updates (zero-order hold).
"""

from __future__ import annotations

import logging
import math
from typing import Any, Callable

import mujoco
import numpy as np

from ilosa.errors import ConfigError

from .command import MODES, Command, sanitize
from .config import SimConfig
from . import control_kernel
from .control_kernel import HAND_CAPPED, plant_control
from .controller import clip_torque, pack_gains, raise_for
from .errors import SceneError, SimulationError
from .gripper import Fingers, finger_control
from .hand import PULL, pull_wrench
from .ik import solve_ik
from .kinematics import READY_Q
from .model import build_model
from .scenes import SCENES, Scene, make_scene
from .state import PlantState

log = logging.getLogger(__name__)


def _slice_or(adr: np.ndarray) -> slice | np.ndarray:
    """The 7 addresses ``adr`` as a slice when contiguous (a cheaper index), else themselves."""
    first = int(adr[0])
    return slice(first, first + 7) if np.array_equal(adr, np.arange(first, first + 7)) else adr


class PandaSim:
    """A Panda in scene ``scene`` (one of :data:`SCENES`), reset to its start.

    Parameters
    ----------
    scene: scene name.
    config: plant configuration.
    seed: seed of the reset randomisation (only ``SimConfig.scene_jitter`` uses it).
    """

    def __init__(self, scene: str = "unplug", config: SimConfig | None = None, seed: int = 0) -> None:
        config = SimConfig() if config is None else config
        if not isinstance(config, SimConfig):
            raise ConfigError(f"config must be a SimConfig, got {type(config).__name__}")
        self.config = config
        self.scene_name = scene
        self._scene = make_scene(scene, config)
        self.model, self._h = build_model(self._scene, config)
        self.data = mujoco.MjData(self.model)
        #: the hand's actuated fingers (a scene with ``gripper = True``), else None
        self.fingers = Fingers(self.model) if self._scene.gripper else None
        self._zeta2 = 2.0 * float(config.damping_ratio)
        self._limits = np.asarray(config.torque_limits, dtype=float)
        nv = self.model.nv
        h = self._h
        self._dofs = _slice_or(h.dof_adr)
        self._qs = _slice_or(h.qpos_adr)
        self._idx = np.array([h.qpos_adr, h.dof_adr, h.actuators], dtype=np.int64).reshape(3, 7)
        # every buffer the compiled step reads or writes, views of one array made once (sim_bridge.control_kernel)
        self._buf = np.zeros(control_kernel.buf_size(nv))
        v = control_kernel.views(self._buf, nv)
        self._jac, self._x, self._err, self._twist = v["jac"], v["x"], v["err"], v["twist"]
        self._tau_buf, self._f_buf = v["tau"], v["f_out"]
        self._ws = v["ws"]
        self._force = v["force"]
        self._hand_vec = v["hand"]  # the hand as hand_wrench reads it (entry 5: 1.0 while held)
        self._hand_cap2 = float(config.max_hand_force) ** 2
        v["cap2"][0] = self._hand_cap2
        self._bind_views()
        self._f_applied = np.zeros(3)
        self._tau = np.zeros(7)
        self._xfrc_on = False
        self._has_force = False
        self._hand: tuple[np.ndarray, float, float] | None = None
        self.hand_force_capped = 0  # physics steps in which the hand's force was scaled back to max_hand_force
        self.hands_refused = 0
        self._pert_body = 0  # a person's push (the viewer's mouse): body id, 0 = none
        self._pert_wrench = np.zeros(6)
        self._pull = np.zeros(PULL)  # the mouse's pull on that body (sim_bridge.hand.pull_wrench), if on
        self._pull_on = False
        self._ik_cache: dict[tuple, np.ndarray] = {}
        self._seed = seed
        self.refused_commands = 0
        self.reset(seed)

    def _bind_views(self) -> None:
        """Views into ``data`` the 1 kHz loop reads and writes, made once (``data`` never moves)."""
        d, h = self.data, self._h
        after = self._scene.after_step
        self._after_step = None if getattr(after, "__func__", None) is Scene.after_step else after
        self._xpos, self._xipos_tcp = d.site_xpos[h.site], d.xipos[h.body]
        self._ints = control_kernel.pack_ints(self.model, d, h.site, h.body, self._idx)

    # ------------------------------------------------------------------ reset
    def reset(self, seed: int | None = None) -> PlantState:
        """Put arm and scene at the scene's start; ``seed=None`` reuses the last seed. Returns the state."""
        if seed is not None:
            self._seed = seed
        rng = np.random.default_rng(self._seed)
        self._scene.draw_offset(rng)
        pos, quat = self._scene.start_pose()
        key = tuple(np.round(self._scene.offset, 12))
        if key not in self._ik_cache:
            h = self._h
            self._ik_cache[key] = solve_ik(self.model, h.site, h.qpos_adr, h.dof_adr, pos, quat, READY_Q,
                                           h.q_lower, h.q_upper, qpos0=self.model.qpos0)
        q0 = self._ik_cache[key]
        self.start_q = q0.copy()
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._qs] = q0
        self._scene.reset(m, d)
        if self.fingers is not None:
            self.fingers.reset(d)
        self._force[:] = 0
        self._hand = None
        self._hand_vec[:] = 0.0
        self._has_force = False
        self._xfrc_on = False
        self._pert_body = 0
        self._pert_wrench = np.zeros(6)
        self._pull_on = False
        self._f_applied = np.zeros(3)
        self._tau = np.zeros(7)
        self._jac[:] = 0
        self._ws[:] = 0.0  # the law's warm start forgets the last run
        mujoco.mj_step1(m, d)
        tcp, tq = self._tcp_pose()
        self._set_command(Command(tcp, np.full(3, self.config.hold_stiffness), tq, q0.copy(),
                                  self.config.nullspace_stiffness, "hold"))
        return self.state()

    def _set_command(self, cmd: Command) -> None:
        """Install ``cmd`` and precompute the per-command gains the 1 kHz loop uses."""
        self._cmd = cmd
        k6 = np.empty(6)
        k6[3:] = self.config.rotational_stiffness if cmd.rotational_stiffness is None else cmd.rotational_stiffness
        if cmd.mode == "kinesthetic":
            k6[:3] = 0.0
            self._d_extra = np.array([self.config.kinesthetic_damping] * 3 + [0.0] * 3)
        else:
            k6[:3] = cmd.stiffness
            self._d_extra = None
        self._k6 = k6
        self._kn = cmd.nullspace_stiffness
        self._dn = max(2.0 * math.sqrt(cmd.nullspace_stiffness), self.config.nullspace_damping_min)
        gains = pack_gains(cmd.attractor, cmd.nullspace_q, k6, self._d_extra, self._kn, self._dn,
                           self.config.max_attractor_distance, self._zeta2)
        self._cmd_vec = np.concatenate([gains, np.asarray(cmd.attractor_quat, dtype=float)])

    # --------------------------------------------------------------- commands
    def command(
        self,
        attractor: Any,
        stiffness: Any,
        attractor_quat: Any = None,
        nullspace_q: Any = None,
        nullspace_stiffness: float = 0.0,
        mode: str = "impedance",
        rotational_stiffness: Any = None,
    ) -> bool:
        """Set the held command; returns False (and counts it) if refused.

        attractor: (3,) [m]; stiffness: (3,) [N/m], clamped to [0, max_stiffness];
        attractor_quat: (4,) wxyz or None to keep the current orientation target;
        nullspace_q: (7,) [rad] or None for the start configuration at the configured
        null-space stiffness; nullspace_stiffness [N m/rad] for a given ``nullspace_q``;
        mode: "impedance" | "kinesthetic" (zero translational stiffness, the hand moves
        the arm; attractor and stiffness are ignored; without ``nullspace_q`` the posture
        is only damped, not pulled) | "hold" (attractor at the TCP
        pose when hold was entered, ``hold_stiffness``; attractor and stiffness ignored);
        rotational_stiffness: (3,) [N m/rad] per base axis in impedance mode, clamped to
        [0, max_rotational_stiffness]; None (and always in hold and kinesthetic): the configured constant.
        """
        tcp, tq = self._tcp_pose()
        prev = self._cmd
        if mode in ("hold", "kinesthetic"):
            # the safe modes never depend on the attractor or stiffness sent with them
            attractor, stiffness, rotational_stiffness = tcp, np.zeros(3), None
            if mode == "hold" and prev.mode == "hold":
                attractor, attractor_quat = prev.attractor, prev.attractor_quat
            elif mode == "hold":
                attractor_quat = tq
        cmd = sanitize(
            attractor, stiffness, attractor_quat, nullspace_q, nullspace_stiffness, mode,
            tcp_pos=tcp, previous=prev, default_nullspace_q=self.start_q,
            default_nullspace_stiffness=self.config.nullspace_stiffness,
            max_stiffness=self.config.max_stiffness, max_distance=self.config.max_attractor_distance,
            max_nullspace_stiffness=self.config.max_nullspace_stiffness,
            q_lower=self._h.q_lower, q_upper=self._h.q_upper, rotational_stiffness=rotational_stiffness,
            max_rotational_stiffness=self.config.max_rotational_stiffness,
        )
        if cmd is None:
            self.refused_commands += 1
            n = self.refused_commands
            if n == 1 or n % 1000 == 0:  # a client sending garbage at 1 kHz must not flood the log
                log.warning("refused command #%d (mode %r): malformed or non-finite", n, mode)
            return False
        if mode == "hold":
            cmd = Command(cmd.attractor, np.full(3, self.config.hold_stiffness), cmd.attractor_quat,
                          cmd.nullspace_q, cmd.nullspace_stiffness, "hold")
        elif mode == "kinesthetic" and nullspace_q is None:
            # guided by hand: no posture pull toward the start (it would fight the person and,
            # through the J' q' coupling of null-space motion, make the released arm drift)
            cmd = Command(cmd.attractor, cmd.stiffness, cmd.attractor_quat, cmd.nullspace_q, 0.0, mode)
        self._set_command(cmd)
        return True

    def set_gripper(self, width: float, speed: float | None = None, force: float | None = None) -> bool:
        """Command the hand's width [m] (and optionally finger speed [m/s], grasp force [N]) in a scene with
        actuated fingers (:meth:`sim_bridge.gripper.Fingers.set_target`); False without fingers or for a bad value."""
        if self.fingers is None:
            return False
        try:
            self.fingers.set_target(width, speed, force)
        except ConfigError:
            return False
        return True

    def hold(self) -> None:
        """Enter the safe hold (compliant, at the TCP pose of now); never refused."""
        self.command(None, None, mode="hold")

    def hold_at(self, pos: Any, quat: Any) -> bool:
        """The hold (``hold_stiffness``) at ``pos`` (3,) [m], ``quat`` (4,) wxyz, a pose the caller latched (the
        plant service's envelope hold: the last pose inside the envelope); False (the hold of now) if refused."""
        self.hold()
        c = self._cmd
        cmd = sanitize(pos, c.stiffness, quat, c.nullspace_q, c.nullspace_stiffness, "hold",
                       tcp_pos=self._tcp_pose()[0], previous=c, default_nullspace_q=self.start_q,
                       default_nullspace_stiffness=self.config.nullspace_stiffness,
                       max_stiffness=self.config.max_stiffness, max_distance=self.config.max_attractor_distance,
                       max_nullspace_stiffness=self.config.max_nullspace_stiffness,
                       q_lower=self._h.q_lower, q_upper=self._h.q_upper)
        if cmd is None:
            return False
        self._set_command(Command(cmd.attractor, c.stiffness, cmd.attractor_quat, c.nullspace_q,
                                  c.nullspace_stiffness, "hold"))
        return True

    @property
    def current_command(self) -> Command:
        """The command in force (after clamping)."""
        return self._cmd

    def set_hand(self, target: Any, stiffness: float | None = None, damping: float | None = None) -> bool:
        """A virtual hand: spring [N/m] and damper [N s/m] pulling the TCP toward ``target`` (3,) [m].

        ``target=None`` lets go. Defaults from ``SimConfig.hand_stiffness`` / ``hand_damping``.
        Returns False if the values are malformed, or the damping is below
        ``2 * SimConfig.hand_damping_ratio_min * sqrt(stiffness * 1 kg)`` (an undamped spring pumps energy
        into the arm; the hand is then unchanged, and the refusal counted and logged). The hand's force
        ``k (target - x) - c v`` is scaled back onto ``SimConfig.max_hand_force`` [N] when larger (counted
        in ``hand_force_capped``, physics steps).
        """
        if target is None:
            self._hand = None
            self._hand_vec[:] = 0.0
            self._has_force = bool(self._force.any())
            return True
        k = self.config.hand_stiffness if stiffness is None else stiffness
        c = self.config.hand_damping if damping is None else damping
        try:
            t = np.asarray(target, dtype=float)
            k, c = float(k), float(c)
        except (TypeError, ValueError):
            return False
        if t.shape != (3,) or not np.all(np.isfinite(t)) or not (np.isfinite(k) and np.isfinite(c)) \
                or k < 0 or c < 0:
            return False
        c_min = 2.0 * self.config.hand_damping_ratio_min * math.sqrt(k * 1.0)
        if c < c_min:
            self.hands_refused += 1
            n = self.hands_refused
            if n == 1 or n % 1000 == 0:
                log.error("hand refused (#%d): damping %.3g N s/m is below %.3g N s/m, the least for a stiffness "
                          "of %.6g N/m (SimConfig.hand_damping_ratio_min = %g)", n, c, c_min, k,
                          self.config.hand_damping_ratio_min)
            return False
        self._hand = (t.copy(), k, c)
        self._hand_vec[:] = (*t, k, c, 1.0)
        self._has_force = True
        return True

    def apply_force(self, force: Any) -> bool:
        """A persistent external force (3,) [N] at the TCP, base frame, until changed. False if malformed."""
        try:
            f = np.asarray(force, dtype=float)
        except (TypeError, ValueError):
            return False
        if f.shape != (3,) or not np.all(np.isfinite(f)):
            return False
        self._force[:] = f
        self._has_force = self._hand is not None or bool(f.any())
        return True

    def set_perturbation(self, body: int, wrench: Any) -> bool:
        """A person's push: ``wrench`` (6,) [N, N m] at the centre of mass of ``body``, base frame, until changed.

        What MuJoCo's viewer does with the mouse (``xfrc_applied`` of the link), owned here so that it adds
        to the virtual hand's wrench on the same link instead of being overwritten, and so that
        :meth:`state` counts it in ``f_ext``. ``body`` 0 (or :meth:`clear_perturbation`) lets go.
        False (nothing changed) if malformed.
        """
        try:
            b, w = int(body), np.asarray(wrench, dtype=float)
        except (TypeError, ValueError):
            return False
        if not 0 <= b < self.model.nbody or w.shape != (6,) or not np.all(np.isfinite(w)):
            return False
        if self._pert_body and self._pert_body != b:
            self.clear_perturbation()
        if b == 0:
            return True
        self._pert_body, self._pert_wrench, self._pull_on = b, w.copy(), False
        self.data.xfrc_applied[b] = w
        return True

    def set_pull(self, body: int, localpos: Any, target: Any, stiffness: float, damping: float,
                 max_force: float, speed: float) -> bool:
        """A person's pull (:func:`sim_bridge.hand.pull_wrench`, every physics step until let go): the point
        ``localpos`` (3,) [m, the link's frame] of ``body`` pulled by a hand whose point walks toward ``target`` (3,)
        [m, base frame] at ``speed`` [m/s], with a spring ``stiffness`` [N/m] of at most ``max_force`` [N] and a
        damper ``damping`` [N s/m]. Counted in ``f_ext`` as a push is. A new target for the same point moves the
        same hand on (and takes back a :meth:`end_pull`); another body or point is a new hand, at the point,
        unstretched. False (nothing changed) if malformed."""
        try:
            b = int(body)
            lp, t = np.asarray(localpos, dtype=float), np.asarray(target, dtype=float)
            k, c, f, v = float(stiffness), float(damping), float(max_force), float(speed)
        except (TypeError, ValueError):
            return False
        if not 0 < b < self.model.nbody or lp.shape != (3,) or t.shape != (3,) \
                or not (np.all(np.isfinite(lp)) and np.all(np.isfinite(t)) and math.isfinite(k + c + f + v)) \
                or k < 0 or c < 0 or f <= 0 or v <= 0:
            return False
        same = self._pull_on and self._pert_body == b and np.array_equal(self._pull[3:6], lp)
        if self._pert_body and self._pert_body != b:
            self.clear_perturbation()
        if not same:
            self._pull[9:] = 0.0  # a new hand: placed at the grabbed point on the next step
            self._pert_wrench = np.zeros(6)
        self._pull[:9] = (*t, *lp, k, c, f)
        self._pull[16:18] = (v, 0.0)
        self._pull_views = (self.data.xpos[b], self.data.xmat[b], self.data.xipos[b], float(self.model.opt.timestep))
        self._pert_body, self._pull_on = b, True
        return True

    def end_pull(self, settle: float) -> bool:
        """The mouse let go: the hand goes on to its last target and lets go ``settle`` [s] of robot time after
        reaching it (see :mod:`sim_bridge.hand`). False (nothing done) when no pull is on."""
        if not self._pull_on:
            return False
        self._pull[17:19] = (1.0, max(float(settle), 0.0))
        return True

    def clear_perturbation(self) -> None:
        """Let go of the pushed link, if any."""
        if self._pert_body:
            self.data.xfrc_applied[self._pert_body] = 0.0
            self._pert_body, self._pert_wrench, self._pull_on = 0, np.zeros(6), False

    @property
    def perturbation(self) -> tuple[int, np.ndarray]:
        """The pushed link's body id (0: none) and its wrench (6,) [N, N m]."""
        return self._pert_body, self._pert_wrench.copy()

    def scene_actions(self) -> tuple[str, ...]:
        """Names of the actions the scene declares (``Scene.actions``), e.g. ``("remove_box",)`` in ``box``."""
        return tuple(self._scene.actions)

    def scene_action(self, name: str) -> str:
        """Perform the scene's action ``name``; returns the name of the event it makes.

        Unknown names raise SceneError naming the scene's actions.
        """
        actions = self._scene.actions
        if name not in actions:
            raise SceneError(f"scene {self.scene_name!r} has no action {name!r}; "
                             f"valid: {', '.join(actions) or 'none'}")
        method, event = actions[name]
        getattr(self._scene, method)(self.model, self.data)
        mujoco.mj_step1(self.model, self.data)
        return event

    # -------------------------------------------------------------- stepping
    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps, the controller running every step."""
        m, d, after_step, n = self.model, self.data, self._after_step, int(n)
        if not self._pert_body:
            self._steps(n)
        else:
            control = self._control
            for _ in range(n):
                control()
                mujoco.mj_step2(m, d)
                if after_step is not None:  # scenes without readouts of their own skip the call
                    after_step(m, d)
                mujoco.mj_step1(m, d)  # leaves qfrc_constraint of this step in place
        if not np.isfinite(d.qpos).all() or not np.isfinite(d.qvel).all():
            raise SimulationError(f"physics diverged at t = {d.time:.3f} s; reset the plant")

    def _steps(self, n: int) -> None:
        """``n`` steps of :meth:`_control` then physics, without a person's push: what :meth:`_control` does in
        Python per step that only changes when a command or the hand does is done once around the loop, so a step is
        the compiled call, the fingers' compiled servo if any, ``mj_step2``, the scene's readout if any, and
        ``mj_step1``."""
        m, d, after_step = self.model, self.data, self._after_step
        fingers = self.fingers
        if fingers is not None:
            servo, qpos, qvel, ctrl, adr, st = finger_control, d.qpos, d.qvel, d.ctrl, fingers.adr, fingers.st
        ints, buf, cmd, has_force = self._ints, self._buf, self._cmd_vec, self._has_force
        step1, step2 = mujoco.mj_step1, mujoco.mj_step2
        self._release_wrench(d)
        status = 0.0
        for i in range(n):
            status = plant_control(ints, buf, cmd, has_force)
            if status:
                if status != HAND_CAPPED:
                    if i:
                        self._tau = self._tau_buf
                    raise_for(status)
                self._capped_wrench(d, self._xpos, self._twist)
            if fingers is not None:
                servo(qpos, qvel, ctrl, adr, st)
            step2(m, d)
            if after_step is not None:
                after_step(m, d)
            step1(m, d)
        if n:
            self._tau = self._tau_buf
            if has_force:
                self._xfrc_on = True
                if not status:
                    self._f_applied = self._f_buf

    def _release_wrench(self, d: mujoco.MjData) -> None:
        """Zero the TCP's external wrench once the force or the hand that made it is let go (the law does not read
        ``xfrc_applied``, so before or after it in a step is the same)."""
        if not self._has_force and self._xfrc_on:
            d.xfrc_applied[self._h.body] = 0.0
            self._f_applied = np.zeros(3)
            self._xfrc_on = False

    def _control(self) -> None:
        # one compiled call (sim_bridge.control_kernel): MuJoCo's own C functions for the Jacobian, M^-1 and the
        # rotation error, the law (writes the arm's ctrl), and with a force or the hand on, the TCP's wrench
        has_force = self._has_force
        status = plant_control(self._ints, self._buf, self._cmd_vec, has_force)
        d = self.data
        if status:
            if status != HAND_CAPPED:
                raise_for(status)
            self._capped_wrench(d, self._xpos, self._twist)
        elif has_force:
            self._f_applied = self._f_buf
            self._xfrc_on = True
        self._tau = self._tau_buf
        if self.fingers is not None:
            self.fingers.control(d)
        self._release_wrench(d)
        pb = self._pert_body
        if pb:  # a person's push, on top of the hand's wrench when on the same link
            if self._pull_on and pull_wrench(self._pull, *self._pull_views, self._pert_wrench):
                self._pert_body, self._pull_on = 0, False  # the hand let go (its wrench, zero, is applied once)
            if pb == self._h.body and self._xfrc_on:
                d.xfrc_applied[pb] += self._pert_wrench
            else:
                d.xfrc_applied[pb] = self._pert_wrench

    def _capped_wrench(self, d: mujoco.MjData, pos: np.ndarray, twist: np.ndarray) -> None:
        """The external wrench when the hand's force exceeds ``max_hand_force``: scaled back onto it.

        On Python floats, entry by entry (as ``sim_bridge.hand``); ``math.hypot`` avoids the square's overflow.
        """
        fx, fy, fz = self._force.tolist()
        px, py, pz = pos.tolist()
        target, kh, ch = self._hand
        (tx, ty, tz), (vx, vy, vz) = target.tolist(), twist[:3].tolist()
        hx, hy, hz = kh * (tx - px) - ch * vx, kh * (ty - py) - ch * vy, kh * (tz - pz) - ch * vz
        s = math.sqrt(self._hand_cap2) / math.hypot(hx, hy, hz)
        fx, fy, fz = fx + s * hx, fy + s * hy, fz + s * hz
        self.hand_force_capped += 1
        ix, iy, iz = self._xipos_tcp.tolist()
        rx, ry, rz = px - ix, py - iy, pz - iz
        d.xfrc_applied[self._h.body] = (fx, fy, fz, ry * fz - rz * fy, rz * fx - rx * fz, rx * fy - ry * fx)
        self._f_applied = np.array((fx, fy, fz))
        self._xfrc_on = True

    # ------------------------------------------------------------- readouts
    def _tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.data
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, d.site_xmat[self._h.site])
        if quat[0] < 0:
            quat = -quat
        return d.site_xpos[self._h.site].copy(), quat

    def state(self) -> PlantState:
        """The plant's readout now (see :class:`PlantState`)."""
        m, d = self.model, self.data
        pos, quat = self._tcp_pose()
        jac = np.zeros((6, m.nv))
        mujoco.mj_jacSite(m, d, jac[:3], jac[3:], self._h.site)
        # constraint forces of the last step map to the TCP through that step's Jacobian
        jl = self._jac
        f_c = np.zeros(3)
        if d.qfrc_constraint.any() and jl.any():
            f_c = np.linalg.solve(jl @ jl.T, jl @ d.qfrc_constraint)[:3]
        if self._pert_body:  # a person's push on any link, as the TCP wrench that makes the same joint torques
            f_c = f_c + self._tcp_force_of(jac, self._pert_body, self._pert_wrench)
        return PlantState(
            t=float(d.time), tcp_pos=pos, tcp_quat=quat, twist=jac @ d.qvel,
            q=d.qpos[self._qs].copy(), dq=d.qvel[self._dofs].copy(),
            f_ext=np.asarray(self._f_applied, dtype=float) + f_c, tau=clip_torque(self._tau, self._limits),
            mode=self._cmd.mode, task=self._scene.task(m, d),
            gripper_width=None if self.fingers is None else self.fingers.width(d),
        )

    def _tcp_force_of(self, jac: np.ndarray, body: int, wrench: np.ndarray) -> np.ndarray:
        """The force part (3,) [N] of the TCP wrench equivalent to ``wrench`` (6,) at the centre of mass of ``body``.

        The joint torques of the push are ``tau = J_b^T w`` (``J_b`` the body's 6 x nv Jacobian at its centre
        of mass, where MuJoCo applies ``xfrc_applied``); the TCP wrench ``F`` with ``J^T F = tau`` in the
        least-squares sense is ``F = (J J^T)^-1 J tau`` (``J`` the TCP's 6 x nv Jacobian ``jac``): exact when
        the push is on the arm's chain and the arm is not singular, zero for a body the arm does not carry.
        """
        m, d = self.model, self.data
        jb = np.zeros((6, m.nv))
        mujoco.mj_jacBodyCom(m, d, jb[:3], jb[3:], body)
        tau = jb.T @ wrench
        if not tau.any():
            return np.zeros(3)
        return np.linalg.solve(jac @ jac.T, jac @ tau)[:3]

    def workspace_floor(self) -> float | None:
        """The lowest TCP height [m] the scene's task needs (:meth:`sim_bridge.scenes.base.Scene.workspace_floor`)."""
        return self._scene.workspace_floor()

    def scene_info(self) -> dict[str, Any]:
        """JSON-able description of the scene as a person sees it (goal, start pose, axes, ...)."""
        info = self._scene.info()
        info.update({"timestep": self.config.timestep, "max_stiffness": self.config.max_stiffness,
                     "rotational_stiffness": self.config.rotational_stiffness,
                     "max_attractor_distance": self.config.max_attractor_distance,
                     "start_q": self.start_q.tolist(), "modes": list(MODES), "scenes": list(SCENES)})
        return info

    def render(self, path: str, width: int = 640, height: int = 480, camera: str | int = -1) -> str:
        """Write an offscreen PNG of the current state to ``path``; returns the path."""
        return self.renderer_of_now()(path, width, height, camera)

    def renderer_of_now(self) -> Callable[..., str]:
        """A function that renders the state as it is now (a copy of ``data``), on any thread, later.

        So that a slow render (hundreds of ms for a large picture) need not stop physics: the caller takes
        the copy between two steps and renders it elsewhere. Returns ``render(path, width, height, camera)``.
        """
        import copy

        from .render import render_png

        model, frozen = self.model, copy.copy(self.data)
        return lambda path, width=640, height=480, camera=-1: render_png(model, frozen, path, width, height, camera)

    def view(self) -> None:
        """Open MuJoCo's passive viewer (needs a display); blocks until it is closed, stepping in real time."""
        from .render import open_viewer

        open_viewer(self.model, self.data, self.step, self.config.timestep)
