"""``pick``: a block on the table at A, to be grasped with the hand's actuated fingers, carried and placed at B.

The scene is the one that sets ``gripper = True``: the model gets the Franka Hand's two actuated fingers
(:mod:`sim_bridge.gripper`), pads centred on the TCP along the approach axis. The block (:data:`BLOCK_SIZE`
cube, :data:`BLOCK_MASS`, friction :data:`BLOCK_FRICTION` with the table; the pads' 1.0 takes priority against
it) starts at ``A`` (:data:`BLOCK_A` plus the reset's jitter) and should end resting at ``B`` (:data:`BLOCK_B`,
the same jitter). The TCP starts 10 cm behind A (−x) and 12 cm up with the hand open, tool pointing down.

Task state (``task``): ``block_pos`` (3,) [m], ``block_vel`` (3,) [m/s], ``held`` (both pads touch the block
and it is off the table), ``placed`` (resting on the table within :data:`PLACE_TOLERANCE` of B in xy, let
go: not between both pads). What a person sees (``info``): A, B (``goal``), the block's size and the tolerance.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from .base import DOWN_QUAT, WORLD, Scene, add_geom, tolist

BLOCK_SIZE = 0.04  # edge [m]: inside the hand's 0.08 m stroke
BLOCK_MASS = 0.2  # [kg]
BLOCK_FRICTION = 0.6
BLOCK_A = (0.50, -0.12)  # start centre (x, y) [m]
BLOCK_B = (0.50, 0.12)  # goal centre (x, y) [m]
PLACE_TOLERANCE = 0.02  # [m] in xy
APPROACH_HEIGHT = 0.12  # TCP height of the start [m]
APPROACH_BACK = 0.10  # the start is this far behind A along −x [m]: the hand comes down onto A on a slant
BLOCK_SOLREF = (0.01, 1.0)


class PickScene(Scene):
    """Pick and place with the actuated hand; the goal is the block resting at B."""

    name = "pick"
    gripper = True
    start_quat = DOWN_QUAT
    #: the pads reach 2 cm below the TCP (sim_bridge.gripper.PAD_HALF)
    tool_reach = 0.02

    @property
    def half(self) -> float:
        return BLOCK_SIZE / 2

    @property
    def block_start(self) -> np.ndarray:
        return np.array([*BLOCK_A, self.half]) + self.offset

    @property
    def block_goal(self) -> np.ndarray:
        return np.array([*BLOCK_B, self.half]) + self.offset

    def start_pose(self) -> tuple[np.ndarray, np.ndarray]:
        pos = self.block_start + np.array([-APPROACH_BACK, 0.0, 0.0])
        pos[2] = APPROACH_HEIGHT
        return pos, self.start_quat.copy()

    def build(self, spec: mujoco.MjSpec, tool: mujoco.MjsBody) -> None:
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        block = spec.worldbody.add_body(name="block", pos=self.block_start.tolist())
        block.add_freejoint(name="block_free")
        add_geom(block, "block_geom", "box", [self.half] * 3, rgba=(0.85, 0.3, 0.25, 1), bits=WORLD,
                 mass=BLOCK_MASS, priority=1, solref=list(BLOCK_SOLREF), friction=[BLOCK_FRICTION, 0.005, 0.0001])
        for name, c in (("pick_a", (0.3, 0.3, 0.9, 0.4)), ("pick_b", (0.2, 0.8, 0.2, 0.4))):
            xy = BLOCK_A if name == "pick_a" else BLOCK_B
            s = spec.worldbody.add_site(name=name, pos=[*xy, 0.001], size=[self.half, self.half, 0.001], rgba=list(c))
            s.type = mujoco.mjtGeom.mjGEOM_BOX

    def bind(self, model: mujoco.MjModel) -> None:
        jnt = model.joint("block_free")
        self.qadr, self.vadr = jnt.qposadr[0], jnt.dofadr[0]
        self.block_geom = model.geom("block_geom").id
        self.pads = {model.geom("finger_left_pad").id, model.geom("finger_right_pad").id}
        self.sites = (model.site("pick_a").id, model.site("pick_b").id)

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        data.qpos[self.qadr:self.qadr + 3] = self.block_start
        data.qpos[self.qadr + 3:self.qadr + 7] = (1, 0, 0, 0)
        data.qvel[self.vadr:self.vadr + 6] = 0
        model.site_pos[self.sites[0]][:2] = self.block_start[:2]
        model.site_pos[self.sites[1]][:2] = self.block_goal[:2]

    def _touching(self, data: mujoco.MjData) -> set[int]:
        pads = set()
        for i in range(data.ncon):
            c = data.contact[i]
            pair = {int(c.geom1), int(c.geom2)}
            if self.block_geom in pair:
                pads |= pair & self.pads
        return pads

    def task(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, Any]:
        pos = data.qpos[self.qadr:self.qadr + 3]
        vel = data.qvel[self.vadr:self.vadr + 3]
        gripped = len(self._touching(data)) == 2
        held = gripped and pos[2] > self.half + 0.005
        resting = abs(pos[2] - self.half) < 0.003 and float(np.linalg.norm(vel)) < 0.01
        placed = (not gripped and resting and
                  float(np.linalg.norm(pos[:2] - self.block_goal[:2])) <= PLACE_TOLERANCE)
        return {"block_pos": tolist(pos), "block_vel": tolist(vel), "held": bool(held), "placed": bool(placed)}

    def info(self) -> dict[str, Any]:
        out = super().info()
        out.update({"goal": tolist(self.block_goal), "block_start": tolist(self.block_start),
                    "block_size": BLOCK_SIZE, "block_mass": BLOCK_MASS, "place_tolerance": PLACE_TOLERANCE,
                    "approach_height": APPROACH_HEIGHT, "grasp_height": self.half + 0.005})
        return out
