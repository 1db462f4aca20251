"""What every task scene provides to the plant.

A scene adds world objects and a tool (geoms held at the TCP) to the model spec,
says where the TCP starts, puts its objects back at reset, updates its task
state after every physics step (after ``mj_step2``, when constraint and contact
forces are current) and reports what a person can see (``info``) and what a
judge needs (``task``). Geometry is fixed at build time; only per-reset offsets
(``SimConfig.scene_jitter``) move objects, through mocap bodies or free joints.

Collision bits: static world geoms ``contype 1 / conaffinity 3``, movable objects
the same, fixtures that only the tool touches ``0 / 2``, tool geoms ``2 / 1``;
the arm and hand are visual only.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from ..config import SimConfig

# TCP orientation with the tool pointing down, hand x along base x (the "ready" orientation).
DOWN_QUAT = np.array([0.0, 1.0, 0.0, 0.0])

WORLD = {"contype": 1, "conaffinity": 3}
FIXTURE = {"contype": 0, "conaffinity": 2}
TOOL = {"contype": 2, "conaffinity": 1}
#: how far below the height at which a scene's tool touches the table its workspace floor lies [m]: room for a tool
#: pressed onto the table (contact penetration, a few mm at the task forces) and for an attractor set a little
#: below a surface to press on it, as a teacher does; the project's value (see Scene.workspace_floor)
CONTACT_ALLOWANCE = 0.01


def add_geom(body: mujoco.MjsBody, name: str, gtype: str, size, pos=(0, 0, 0), quat=(1, 0, 0, 0),
             rgba=(0.7, 0.7, 0.7, 1), bits: dict | None = None, **extra) -> mujoco.MjsGeom:
    """Add a geom to ``body`` (size in MuJoCo's convention: half sizes for boxes) [m]."""
    types = {"box": mujoco.mjtGeom.mjGEOM_BOX, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
             "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER, "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE}
    size3 = list(size) + [0.0] * (3 - len(size))
    g = body.add_geom(name=name, type=types[gtype], size=size3, pos=list(pos), quat=list(quat), rgba=list(rgba))
    bits = FIXTURE if bits is None else bits
    g.contype = bits["contype"]
    g.conaffinity = bits["conaffinity"]
    for key, value in extra.items():
        setattr(g, key, value)
    return g


class Scene:
    """Base class: the empty table. Subclasses override what they need."""

    name = "free"
    #: the actions a person or a teacher can take in this scene, by name: name -> (method of the
    #: scene called with (model, data), event the plant publishes after it); see PandaSim.scene_action
    actions: dict[str, tuple[str, str]] = {}
    #: start TCP position [m] (before jitter) and orientation wxyz
    start_pos = np.array([0.45, 0.0, 0.30])
    start_quat = DOWN_QUAT
    #: height of the table the scene's objects stand on, over the arm's mounting plane [m]
    table_height = 0.0
    #: how far the scene's tool (its colliding geoms) reaches below the TCP with the tool pointing down [m];
    #: None: no tool of this scene touches the table (the free scene: the hand is visual only)
    tool_reach: float | None = None
    #: the hand's fingers are actuated in this scene (sim_bridge.gripper); False: the hand is the fixed visual one
    gripper = False

    def __init__(self, config: SimConfig) -> None:
        self.config = config
        self.offset = np.zeros(3)

    # --- build time -----------------------------------------------------------------
    def build(self, spec: mujoco.MjSpec, tool: mujoco.MjsBody) -> None:
        """Add world objects to ``spec`` and tool geoms to ``tool`` (a body at the TCP frame)."""

    def bind(self, model: mujoco.MjModel) -> None:
        """Look up ids once after compilation."""

    def workspace_floor(self) -> float | None:
        """The lowest TCP height [m] over the mounting plane that this scene's task needs: the height at which
        its tool touches the table, ``table_height + tool_reach``, less :data:`CONTACT_ALLOWANCE`; None when
        the scene has no tool that touches the table (then the robot's own floor applies, 5 cm,
        :mod:`services.plant.envelope`). The plant service's envelope uses it as its workspace floor
        (:func:`services.plant.simulated.scene_envelope`): a TCP under it holds ``workspace`` and an attractor
        under it is lifted onto it, so the arm never drives its tool into the table."""
        if self.tool_reach is None:
            return None
        return self.table_height + self.tool_reach - CONTACT_ALLOWANCE

    # --- reset ----------------------------------------------------------------------
    def draw_offset(self, rng: np.random.Generator) -> None:
        """Draw this reset's xy offset of the scene's object from ``rng``."""
        j = self.config.scene_jitter
        self.offset = np.zeros(3)
        if j > 0:
            self.offset[:2] = rng.uniform(-j, j, size=2)

    def start_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Start TCP position (3,) [m] and orientation (4,) wxyz for this reset."""
        return self.start_pos.copy(), self.start_quat.copy()

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Put the scene's objects at their start state (the arm is already placed)."""

    # --- every step -----------------------------------------------------------------
    def after_step(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Update task state; called right after ``mj_step2``."""

    # --- readouts ---------------------------------------------------------------------
    def task(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, Any]:
        """JSON-able task state."""
        return {}

    def info(self) -> dict[str, Any]:
        """JSON-able description of what a person can see of the scene."""
        pos, quat = self.start_pose()
        return {"scene": self.name, "start_tcp_pos": pos.tolist(), "start_tcp_quat": quat.tolist(),
                "goal": None, "table_height": self.table_height}


def tolist(v) -> list[float]:
    """A JSON-able list of floats from an array-like."""
    return [float(x) for x in np.asarray(v).ravel()]
