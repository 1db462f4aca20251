"""``box``: a box on the table pushed along +y by a paddle on the hand.

The box (``box_size`` cube, ``box_mass``, Coulomb friction ``box_friction`` with
the table, taking priority over the table's own coefficient; the paddle is smooth,
mu 0.1 against the box) starts at
``box_pos`` and should end at ``box_goal``. The paddle is a plate centred at the
TCP, its faces normal to base y, starting 1 cm behind the box. It touches the box
through a 3 x 3 grid of small pads whose fronts form its push face: a box-box
contact between two flat faces gives MuJoCo only one or two points at an edge as
soon as the paddle tilts a fraction of a degree, and the box then rocks and yaws
off the push line; nine points spread over the face push it square. Friction uses
elliptic cones, so a sliding box slides straight. ``remove_box`` parks the box far
off the table to reproduce the contact-loss experiment (the scene's one action).
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from .base import DOWN_QUAT, TOOL, WORLD, Scene, add_geom, tolist

NO_CONTACT = {"contype": 0, "conaffinity": 0}

PADDLE_HALF = (0.06, 0.005, 0.03)  # half sizes along TCP x, y, z [m]
PAD_RADIUS = 0.004  # contact pads on the paddle's push face [m]
PAD_X = (-0.03, 0.0, 0.03)  # pad centres along TCP x (across the push) [m]
PAD_Z = (-0.022, 0.0, 0.022)  # ... and along TCP z (height) [m]
PARK = np.array([2.0, 2.0])  # where a removed box waits, far from the arm [m]
GAP = 0.01  # paddle to box at the start [m]
PADDLE_FRICTION = 0.1  # smooth paddle; its priority makes it the paddle-box coefficient
BOX_SOLREF = (0.01, 1.0)  # stiffer contacts than MuJoCo's 0.02 s: a box at rest sinks < 0.03 mm into the table
PUSH_AXIS = np.array([0.0, 1.0, 0.0])


class BoxScene(Scene):
    """Box pushing; the goal is the box position ``box_goal``."""

    name = "box"
    start_quat = DOWN_QUAT
    actions = {"remove_box": ("remove", "box_removed")}
    #: the paddle's lowest pads: their centres 22 mm below the TCP, radius 4 mm (PAD_Z, PAD_RADIUS)
    tool_reach = -min(PAD_Z) + PAD_RADIUS

    def __init__(self, config) -> None:
        super().__init__(config)
        self.present = True

    @property
    def half(self) -> float:
        return self.config.box_size / 2

    @property
    def box_start(self) -> np.ndarray:
        """Start centre of the box this reset [m]."""
        x, y = self.config.box_pos
        return np.array([x, y, self.half]) + self.offset

    def start_pose(self) -> tuple[np.ndarray, np.ndarray]:
        pos = self.box_start - PUSH_AXIS * (self.half + PADDLE_HALF[1] + GAP)
        pos[2] = self.half
        return pos, self.start_quat.copy()

    def build(self, spec: mujoco.MjSpec, tool: mujoco.MjsBody) -> None:
        # Elliptic friction cones: the pyramidal default resists sliding unequally by direction, which
        # steers a sliding box sideways off the push line (about 3 cm over the push).
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        box = spec.worldbody.add_body(name="box", pos=self.box_start.tolist())
        box.add_freejoint(name="box_free")
        add_geom(box, "box_geom", "box", [self.half] * 3, rgba=(0.8, 0.55, 0.25, 1), bits=WORLD,
                 mass=self.config.box_mass, priority=1, solref=list(BOX_SOLREF),
                 friction=[self.config.box_friction, 0.005, 0.0001])
        add_geom(tool, "paddle", "box", list(PADDLE_HALF), rgba=(0.2, 0.4, 0.8, 1), bits=NO_CONTACT, mass=0.1)
        face = -(PADDLE_HALF[1] - PAD_RADIUS)  # TCP y of the pads' centres: their fronts are the push face
        for i, x in enumerate(PAD_X):
            for j, z in enumerate(PAD_Z):
                add_geom(tool, f"paddle_pad{3 * i + j}", "sphere", [PAD_RADIUS], pos=(x, face, z),
                         rgba=(0.2, 0.4, 0.8, 1), bits=TOOL, mass=0.001, priority=2,
                         friction=[PADDLE_FRICTION, 0.005, 0.0001])
        goal = spec.worldbody.add_site(name="box_goal", pos=[*self.config.box_goal, 0.001],
                                       size=[self.half, self.half, 0.001], rgba=[0.2, 0.8, 0.2, 0.4])
        goal.type = mujoco.mjtGeom.mjGEOM_BOX

    def bind(self, model: mujoco.MjModel) -> None:
        self.body_id = model.body("box").id
        jnt = model.joint("box_free")
        self.qadr = jnt.qposadr[0]
        self.vadr = jnt.dofadr[0]

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        data.qpos[self.qadr:self.qadr + 3] = self.box_start
        data.qpos[self.qadr + 3:self.qadr + 7] = (1, 0, 0, 0)
        data.qvel[self.vadr:self.vadr + 6] = 0
        self.present = True

    def remove(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Park the box far away, at rest (contact loss for the pusher)."""
        data.qpos[self.qadr:self.qadr + 3] = (*PARK, self.half)
        data.qpos[self.qadr + 3:self.qadr + 7] = (1, 0, 0, 0)
        data.qvel[self.vadr:self.vadr + 6] = 0
        self.present = False

    def task(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, Any]:
        vel = data.qvel[self.vadr:self.vadr + 3]
        return {"box_pos": tolist(data.qpos[self.qadr:self.qadr + 3]), "box_vel": tolist(vel),
                "box_present": self.present}

    def info(self) -> dict[str, Any]:
        out = super().info()
        goal = np.array([*self.config.box_goal, self.half])
        out.update({"goal": tolist(goal), "box_start": tolist(self.box_start), "box_size": self.config.box_size,
                    "box_mass": self.config.box_mass, "box_friction": self.config.box_friction,
                    "push_axis": tolist(PUSH_AXIS),
                    "tcp_goal": tolist(goal - PUSH_AXIS * (self.half + PADDLE_HALF[1])),
                    "goal_tolerance": 0.03})
        return out
