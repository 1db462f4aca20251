"""Build the compiled MuJoCo model for a scene: the robot (generated or a user MJCF) plus the scene.

The robot's end-effector site and 7 arm joints are looked up by name; a model
missing them is refused with the names it does have. A body ``tool`` is added
at the end-effector site's frame for the scene's tool geoms, and the arm gets
torque motors with the configured limits (a user model's own actuators on the
arm joints are replaced, since the impedance controller commands torque).
A scene with ``gripper = True`` also gets the hand's two actuated fingers on the tool body
(:mod:`sim_bridge.gripper`; the DH hand's fixed visual fingers are then hidden); no other scene does.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import mujoco
import numpy as np

from .config import SimConfig
from .gripper import add_fingers
from .errors import ModelError
from .kinematics import JOINT_LOWER, JOINT_UPPER
from .panda_mjcf import panda_mjcf
from .scenes import Scene

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RobotHandles:
    """Ids looked up once after compilation.

    site: end-effector site id; body: the body carrying it; tool: the tool body id.
    qpos_adr, dof_adr: (7,) addresses of the arm joints in qpos / qvel.
    actuators: (7,) motor ids driving the arm joints in order.
    q_lower, q_upper: (7,) joint limits [rad].
    """

    site: int
    body: int
    tool: int
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    actuators: np.ndarray
    q_lower: np.ndarray
    q_upper: np.ndarray


def _load_spec(config: SimConfig) -> mujoco.MjSpec:
    if config.model_path is None:
        return mujoco.MjSpec.from_string(panda_mjcf(config.joint_armature, config.timestep, config.torque_limits))
    if not os.path.isfile(config.model_path):
        raise ModelError(f"SimConfig.model_path {config.model_path!r} is not a file")
    try:
        spec = mujoco.MjSpec.from_file(config.model_path)
    except Exception as exc:  # mujoco raises a bare Exception/ValueError on parse errors
        raise ModelError(f"cannot read MJCF {config.model_path!r}: {exc}") from exc
    spec.option.timestep = config.timestep
    return spec


def _check_names(spec: mujoco.MjSpec, config: SimConfig) -> None:
    sites = [s.name for s in spec.sites]
    joints = [j.name for j in spec.joints]
    if config.ee_site not in sites:
        raise ModelError(f"model has no site {config.ee_site!r} (SimConfig.ee_site); its sites are {sites}")
    missing = [j for j in config.arm_joints if j not in joints]
    if missing:
        raise ModelError(f"model has no joints {missing} (SimConfig.arm_joints); its joints are {joints}")
    for name in config.arm_joints:
        if spec.joint(name).type != mujoco.mjtJoint.mjJNT_HINGE:
            raise ModelError(f"arm joint {name!r} is not a hinge")


def _add_tool(spec: mujoco.MjSpec, config: SimConfig) -> mujoco.MjsBody:
    """A massless-frame body at the end-effector site's pose in its parent body."""
    probe = spec.compile()
    site = probe.site(config.ee_site)
    parent = spec.site(config.ee_site).parent
    return parent.add_body(name="tool", pos=site.pos.tolist(), quat=site.quat.tolist())


def _replace_arm_actuators(spec: mujoco.MjSpec, config: SimConfig) -> None:
    for act in list(spec.actuators):
        if act.trntype == mujoco.mjtTrn.mjTRN_JOINT and act.target in config.arm_joints:
            spec.delete(act)
    for i, name in enumerate(config.arm_joints):
        lim = config.torque_limits[i]
        spec.add_actuator(name=f"arm_motor{i + 1}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                          gainprm=[1.0] + [0.0] * 9, ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
                          ctrlrange=[-lim, lim])


def build_model(scene: Scene, config: SimConfig) -> tuple[mujoco.MjModel, RobotHandles]:
    """Compile the robot plus ``scene``; returns the model and the robot's ids."""
    spec = _load_spec(config)
    _check_names(spec, config)
    if config.model_path is not None:
        _replace_arm_actuators(spec, config)
    tool = _add_tool(spec, config)
    scene.build(spec, tool)
    if getattr(scene, "gripper", False):
        from .scenes.base import TOOL
        add_fingers(spec, tool, TOOL)
        for name in ("finger_left", "finger_right"):  # the DH hand's fixed visual fingers give way
            geom = spec.geom(name)
            if geom is not None:
                geom.rgba = [0.0, 0.0, 0.0, 0.0]
    try:
        model = spec.compile()
    except Exception as exc:
        raise ModelError(f"model for scene {scene.name!r} does not compile: {exc}") from exc
    jids = [model.joint(n).id for n in config.arm_joints]
    acts = []
    for jid in jids:
        found = [a for a in range(model.nu)
                 if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and model.actuator_trnid[a, 0] == jid]
        if not found:
            raise ModelError(f"no motor drives joint {model.joint(jid).name!r}")
        acts.append(found[0])
    if config.model_path is None:
        lower, upper = JOINT_LOWER.copy(), JOINT_UPPER.copy()
    else:
        lower = np.array([model.jnt_range[j, 0] if model.jnt_limited[j] else -np.pi for j in jids])
        upper = np.array([model.jnt_range[j, 1] if model.jnt_limited[j] else np.pi for j in jids])
    site = model.site(config.ee_site).id
    handles = RobotHandles(
        site=site,
        body=int(model.site_bodyid[site]),
        tool=model.body("tool").id,
        qpos_adr=np.array([model.jnt_qposadr[j] for j in jids]),
        dof_adr=np.array([model.jnt_dofadr[j] for j in jids]),
        actuators=np.array(acts),
        q_lower=lower,
        q_upper=upper,
    )
    scene.bind(model)
    log.debug("built scene %s: nq=%d nv=%d ngeom=%d", scene.name, model.nq, model.nv, model.ngeom)
    return model, handles
