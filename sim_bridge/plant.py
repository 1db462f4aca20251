"""The simulated plant as one object: the Panda, its disturbance, robot time across resets, named actions.

:class:`SimPlant` is what both the plant process (``services.plant.service``) and the in-process
harness (``services.experiments.inprocess``) step, so the two cannot drift. It imports no
middleware and satisfies ``services.plant.protocol.Plant``.

Time: :meth:`SimPlant.advance` runs ``dt / SimConfig.timestep`` physics steps (a whole number, else
ConfigError), so a policy period of ``dt`` [s] advances robot time by ``dt`` whatever the timestep.
Robot time :attr:`SimPlant.time` = simulated time + the time before every scene reset, so it never
goes back.

Actions (:meth:`SimPlant.act`), each returning the event name it makes:

==================  =================================================================  ===================
action              what it does                                                       event
==================  =================================================================  ===================
``reset``           arm and scene back at the start; hand and disturbance off; hold    ``scene_reset``
``disturbance_on``  a random force N(mean, std) N per axis, re-drawn every period      ``disturbance_on``
``disturbance_off`` the force off                                                      ``disturbance_off``
the scene's own     ``Scene.actions`` (``box``: ``remove_box``)                        the scene's
==================  =================================================================  ===================
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import numpy as np

from ilosa.errors import ConfigError

from .config import SimConfig
from .disturbance import RandomForce
from .errors import SimulationError
from .sim import PandaSim

#: actions every simulated scene offers (the scene may add its own)
PLANT_ACTIONS = ("reset", "disturbance_on", "disturbance_off")


class SimPlant:
    """A :class:`PandaSim` in ``scene`` with a seeded disturbance ``(mean [N], std [N], period [s])``."""

    clocks = ("realtime", "lockstep")
    #: robot time is the simulator's own: under the realtime clock the plant service lets it stand still for a
    #: late command instead of holding (services.plant.service, README "Clocks"); a real arm's time passes by itself
    owns_its_clock = True

    def __init__(self, scene: str = "unplug", config: SimConfig | None = None, seed: int = 0,
                 disturbance: tuple[float, float, float] = (10.0, 5.0, 0.2)) -> None:
        self.sim = PandaSim(scene=scene, config=config, seed=seed)
        self.scene = scene
        self.timestep = float(self.sim.config.timestep)
        self.force = RandomForce(*disturbance, seed=seed)
        self.t_offset = 0.0
        self.info = self.sim.scene_info()
        #: the lowest TCP height the scene's task needs [m] (``Scene.workspace_floor``); None: the scene has none
        self.workspace_floor = self.sim.workspace_floor()
        self.hold()

    # -- time ---------------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Robot time [s]: simulated time plus the time before every scene reset."""
        return float(self.sim.data.time) + self.t_offset

    def substeps(self, dt: float) -> int:
        """Physics steps in a period ``dt`` [s]; ConfigError unless ``dt`` is a whole number of timesteps."""
        n = int(round(dt / self.timestep))
        if n < 1 or abs(n * self.timestep - dt) > 1e-9 * max(1.0, dt):
            raise ConfigError(f"period {dt} s is not a whole number of physics steps of {self.timestep} s "
                              f"(SimConfig.timestep); choose a rate that divides {1.0 / self.timestep:g} Hz")
        return n

    def advance(self, dt: float) -> None:
        """Step ``dt`` [s] of physics, the disturbance re-drawn on its own period of robot time.

        If the physics diverges (non-finite state, or MuJoCo resetting an unstable simulation, which
        would send its clock back), the scene is reset at the robot time the period ends, hand and
        disturbance off, and SimulationError is raised: robot time never goes back.
        """
        n = self.substeps(dt)
        t, h = self.time, self.timestep
        t_end = t + n * h
        try:
            if not self.force.on:
                self.sim.step(n)
            else:  # the force changes only on its own period: step whole runs between two draws
                i = 0
                while i < n:
                    f = self.force.update(t + i * h)
                    if f is not None:
                        self.sim.apply_force(f)
                    j = i + 1
                    while j < n and not self.force.due(t + j * h):
                        j += 1
                    self.sim.step(j - i)
                    i = j
            diverged = abs(self.time - t_end) > 1e-9 * max(1.0, t_end)
            why = f"MuJoCo reset an unstable simulation at t = {t:.3f} s"
        except SimulationError as exc:
            diverged, why = True, str(exc)
        if diverged:
            self._restart(t_end)
            raise SimulationError(f"physics diverged ({why}); the scene was reset")

    def _restart(self, t: float) -> None:
        """Reset the scene so that robot time reads ``t`` [s]; hand and disturbance off, hold."""
        self.sim.reset()
        self.t_offset = t - float(self.sim.data.time)
        self.sim.set_hand(None)
        self.sim.apply_force(np.zeros(3))
        self.force.stop()
        self.hold()

    # -- state and commands ---------------------------------------------------------------------------
    def reading(self) -> dict[str, Any]:
        """The robot fields of a ``state`` message (``t`` is robot time; ``task`` carries the scene's goal)."""
        st = self.sim.state()
        task = dict(st.task)
        if self.info.get("goal") is not None:
            task["goal"] = [float(v) for v in self.info["goal"]]
        out = {"t": float(st.t) + self.t_offset, "tcp_pos": st.tcp_pos, "tcp_quat": st.tcp_quat,
               "twist": st.twist, "q": st.q, "dq": st.dq, "f_ext": st.f_ext, "mode": st.mode, "task": task}
        if st.gripper_width is not None:  # a scene with the hand's actuated fingers
            out["gripper_width"] = st.gripper_width
        return out

    def command(self, cmd: Mapping[str, Any]) -> bool:
        """Apply a decoded ``impedance`` message (zero-order hold); False if :meth:`PandaSim.command` refuses it.
        Its ``gripper_width`` [m], when given, commands the hand where the scene has actuated fingers (ignored
        where it has none): with ``gripper_grasp`` true a grasp (the fingers close onto the object, pressing with
        the grasp force), else a move to the width."""
        width = cmd.get("gripper_width")
        if width is not None and self.sim.fingers is not None:
            self.sim.set_gripper(0.0 if cmd.get("gripper_grasp") else float(width))
        return self.sim.command(cmd["attractor"], cmd["stiffness"], attractor_quat=cmd["attractor_quat"],
                                nullspace_q=cmd["nullspace_q"], nullspace_stiffness=cmd["nullspace_stiffness"],
                                mode=cmd["mode"], rotational_stiffness=cmd.get("rotational_stiffness"))

    def hold(self, pos: Any = None, quat: Any = None) -> None:
        """The compliant hold at the TCP pose of now, or at ``pos`` (3,) [m], ``quat`` (4,) wxyz when given (a pose
        the caller latched, see :meth:`PandaSim.hold_at`)."""
        if pos is not None:
            self.sim.hold_at(pos, quat)
            return
        self.sim.command(self.sim.state().tcp_pos, np.zeros(3), mode="hold")

    def hand(self, target: Any, stiffness: float | None = None, damping: float | None = None) -> bool:
        """The virtual hand (see :meth:`PandaSim.set_hand`); ``target`` None lets go."""
        if target is None:
            return self.sim.set_hand(None)
        return self.sim.set_hand(target, stiffness=stiffness, damping=damping)

    # -- actions ---------------------------------------------------------------------------------------
    def actions(self) -> tuple[str, ...]:
        """Every action name :meth:`act` accepts in this scene."""
        return PLANT_ACTIONS + self.sim.scene_actions()

    def check_action(self, name: str) -> str:
        """``name`` if it is one of :meth:`actions`, else ConfigError naming the valid ones."""
        if name not in self.actions():
            raise ConfigError(f"action {name!r} unknown in scene {self.scene!r}; valid: {', '.join(self.actions())}")
        return name

    def act(self, name: str, request: Mapping[str, Any] | None = None) -> str:
        """Perform action ``name``; returns the event it makes."""
        self.check_action(name)
        if name == "reset":
            self._restart(self.time)
            return "scene_reset"
        if name == "disturbance_on":
            self.force.start(self.time)
            return "disturbance_on"
        if name == "disturbance_off":
            self.force.stop()
            self.sim.apply_force(np.zeros(3))
            return "disturbance_off"
        return self.sim.scene_action(name)

    def render(self, path: str, width: int = 640, height: int = 480) -> str:
        return self.sim.render(path, width, height)

    def renderer_of_now(self) -> Callable[..., str]:
        """The scene as it is now, to render later on another thread (:meth:`PandaSim.renderer_of_now`)."""
        return self.sim.renderer_of_now()

    def close(self) -> None:
        """Nothing to release (the model goes with the object)."""
