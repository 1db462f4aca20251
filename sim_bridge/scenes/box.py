"""``box``: a box on the table pushed along +y by a paddle on the hand.

The box (``box_size`` cube, ``box_mass``, Coulomb friction ``box_friction`` with
the table, taking priority over the table's own coefficient; the paddle is smooth,
mu 0.1 against the box) starts at
``box_pos`` and should end at ``box_goal``. The paddle is a plate centred at the
TCP, its faces normal to base y, starting 1 cm behind the box. ``remove_box``
parks the box far off the table to reproduce the contact-loss experiment.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from .base import DOWN_QUAT, TOOL, WORLD, Scene, add_geom, tolist

PADDLE_HALF = (0.06, 0.005, 0.03)  # half sizes along TCP x, y, z [m]
PARK = np.array([2.0, 2.0])  # where a removed box waits, far from the arm [m]
GAP = 0.01  # paddle to box at the start [m]
PADDLE_FRICTION = 0.1  # smooth paddle; its priority makes it the paddle-box coefficient
PUSH_AXIS = np.array([0.0, 1.0, 0.0])


class BoxScene(Scene):
    """Box pushing; the goal is the box position ``box_goal``."""

    name = "box"
    start_quat = DOWN_QUAT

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
        box = spec.worldbody.add_body(name="box", pos=self.box_start.tolist())
        box.add_freejoint(name="box_free")
        add_geom(box, "box_geom", "box", [self.half] * 3, rgba=(0.8, 0.55, 0.25, 1), bits=WORLD,
                 mass=self.config.box_mass, priority=1,
                 friction=[self.config.box_friction, 0.005, 0.0001])
        add_geom(tool, "paddle", "box", list(PADDLE_HALF), rgba=(0.2, 0.4, 0.8, 1), bits=TOOL, mass=0.1,
                 priority=2, friction=[PADDLE_FRICTION, 0.005, 0.0001])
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
