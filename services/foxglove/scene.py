"""The 3D scene of a session in Foxglove's well-known message types, built from the messages on the wire.

One :class:`SceneBuilder` is fed every decoded message (``feed(key, kind, msg, log_time_ns)``) by the logger
(its channels go to the MCAP file) and by ``ilosa viz`` (its channels go to the WebSocket server); what it
shows is the same in both. Channels (``foxglove-sdk`` 0.30.3 typed channels, protobuf-encoded with the schema
embedded; message definitions in ``schemas/proto/foxglove/*.proto`` at foxglove/foxglove-sdk ca8a1ced):

====================  ==================  =========================================================================
topic                 type                what
====================  ==================  =========================================================================
``/viz/tf``           FrameTransforms     ``world`` → ``panda_link0`` → … ``panda_link7`` → ``panda_hand`` →
                                          ``panda_tcp`` from the measured ``q`` (modified-DH forward kinematics,
                                          :func:`link_poses`); ``world`` → ``attractor``
``/viz/robot``        SceneUpdate         the capsules the simulator is built from (``sim_bridge.panda_mjcf``),
                                          frame-locked to the link frames; sent every ``ROBOT_PERIOD_S``
``/viz/command``      SceneUpdate         attractor arrow from the TCP, stiffness ellipsoid (semi-axes
                                          ``K_i / K_SCALE`` [m]), stabilising-force arrow, goal marker
``/viz/gripper``      SceneUpdate         a plant with an actuated hand (the state's ``gripper_width``): the two
                                          finger pads (``sim_bridge.gripper``'s boxes) at the measured width,
                                          frame-locked to ``panda_tcp``; the commanded width (the impedance
                                          command's ``gripper_width``) as translucent pads, and a label with both
                                          (``grasp`` when the command grasps)
``/viz/demos``        SceneUpdate         the demonstrations as polylines
``/viz/field``        SceneUpdate         the learned field on the horizontal slice through the TCP: arrows along
                                          ``K_s Δx`` (one length) coloured by normalised variance; refreshed when the
                                          policy changes (training, load, save, corrections)
``/viz/log``          Log                 every event
====================  ==================  =========================================================================

Geometry is computed once, in plain numpy (:class:`Primitive` lists), and converted to Foxglove messages by
:func:`to_scene_update`; :mod:`services.foxglove.scene_png` draws the same primitives with matplotlib.
Scene messages are throttled by robot time (``SCENE_HZ``); the field is refreshed at most once every
``FIELD_MIN_PERIOD_S`` of robot time and of wall time (a lockstep session runs faster than real time).
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ilosa.orientation import mat_to_quat, quat_from_to
from sim_bridge.kinematics import DH_TABLE, FLANGE_D, joint_transform, rot_z, trans
from sim_bridge.gripper import PAD_HALF
from sim_bridge.panda_mjcf import HAND_YAW, LINK_RADII, TCP_OFFSET, link_segments

log = logging.getLogger("ilosa.viz")

WORLD = "world"
LINK_FRAMES = tuple(f"panda_link{i}" for i in range(8))  # link0 (the base) .. link7
HAND_FRAME, TCP_FRAME, ATTRACTOR_FRAME = "panda_hand", "panda_tcp", "attractor"

SCENE_HZ = 10.0  # scene and transform messages per second of robot time
DEMO_HZ = 2.0  # the growing demonstration polyline is re-sent this often while recording
ROBOT_PERIOD_S = 2.0  # the (frame-locked) robot geometry is repeated this often, for seeking in a recording
K_SCALE = 4000.0  # stiffness ellipsoid semi-axis [m] = K [N/m] / K_SCALE (0.25 m at 1000 N/m)
FORCE_SCALE = 0.02  # arrow length [m] per newton
FIELD_N = 13  # field arrows per side of the slice
FIELD_MARGIN = 0.08  # slice extent beyond the demonstrations [m]
FIELD_MIN_PERIOD_S = 1.0  # at most one field refresh per second of robot time after corrections
FIELD_ARROW_M = 0.03  # every field arrow has this length [m]: the direction of K_s Δx; colour is the variance

ARM_RGBA = (0.92, 0.92, 0.94, 1.0)
DARK_RGBA = (0.25, 0.25, 0.28, 1.0)


# -- kinematics ------------------------------------------------------------------------------------
def link_poses(q: np.ndarray) -> dict[str, np.ndarray]:
    """World poses (4, 4) of every frame of the tree for joint angles ``q`` (7,) [rad].

    ``panda_link{i}`` is the frame of joint ``i`` (MuJoCo body ``link{i}``): the product of the modified-DH
    transforms ``RotX(α) TransX(a) RotZ(q) TransZ(d)`` of joints 1..i; ``panda_hand`` sits ``FLANGE_D`` along
    link 7's z, turned by ``HAND_YAW``; ``panda_tcp`` is ``TCP_OFFSET`` beyond it. The base is at the origin.
    """
    q = np.asarray(q, dtype=float).reshape(7)
    poses = {LINK_FRAMES[0]: np.eye(4)}
    t = np.eye(4)
    for i, ((a, d, alpha), qi) in enumerate(zip(DH_TABLE, q)):
        t = t @ joint_transform(a, d, alpha, qi)
        poses[LINK_FRAMES[i + 1]] = t
    poses[HAND_FRAME] = t @ trans(0.0, 0.0, FLANGE_D) @ rot_z(HAND_YAW)
    poses[TCP_FRAME] = poses[HAND_FRAME] @ trans(0.0, 0.0, TCP_OFFSET)
    return poses


_HAND_IN_LINK7 = trans(0.0, 0.0, FLANGE_D) @ rot_z(HAND_YAW)
_TCP_IN_HAND = trans(0.0, 0.0, TCP_OFFSET)
_HAND_QUAT = mat_to_quat(_HAND_IN_LINK7[:3, :3])


def parent_of(frame: str) -> str:
    if frame == LINK_FRAMES[0]:
        return WORLD
    if frame in LINK_FRAMES:
        return LINK_FRAMES[LINK_FRAMES.index(frame) - 1]
    return {HAND_FRAME: LINK_FRAMES[-1], TCP_FRAME: HAND_FRAME}[frame]


def relative_transforms(q: np.ndarray) -> list[tuple[str, str, np.ndarray]]:
    """(parent, child, pose of child in parent (4, 4)) for every edge of the robot's tree."""
    q = np.asarray(q, dtype=float).reshape(7)
    out = [(WORLD, LINK_FRAMES[0], np.eye(4))]
    for i, ((a, d, alpha), qi) in enumerate(zip(DH_TABLE, q)):
        out.append((LINK_FRAMES[i], LINK_FRAMES[i + 1], joint_transform(a, d, alpha, qi)))
    out.append((LINK_FRAMES[-1], HAND_FRAME, _HAND_IN_LINK7))
    out.append((HAND_FRAME, TCP_FRAME, _TCP_IN_HAND))
    return out


def edge_quaternions(q: np.ndarray) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """(parent, child, translation (3,), quaternion wxyz (4,)) of every edge, in closed form.

    Joint ``i``: ``RotX(α) TransX(a) RotZ(q) TransZ(d)`` is the translation ``(a, −d sin α, d cos α)`` and the
    rotation ``qx(α) ⊗ qz(q)``, i.e. ``(cα cq, sα cq, −sα sq, cα sq)`` with half angles.
    """
    q = np.asarray(q, dtype=float).reshape(7)
    out = [(WORLD, LINK_FRAMES[0], np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))]
    for i, ((a, d, alpha), qi) in enumerate(zip(DH_TABLE, q)):
        ca, sa, cq, sq = math.cos(alpha / 2), math.sin(alpha / 2), math.cos(qi / 2), math.sin(qi / 2)
        out.append((LINK_FRAMES[i], LINK_FRAMES[i + 1], np.array([a, -d * math.sin(alpha), d * math.cos(alpha)]),
                    np.array([ca * cq, sa * cq, -sa * sq, ca * sq])))
    out.append((LINK_FRAMES[-1], HAND_FRAME, _HAND_IN_LINK7[:3, 3], _HAND_QUAT))
    out.append((HAND_FRAME, TCP_FRAME, _TCP_IN_HAND[:3, 3], np.array([1.0, 0.0, 0.0, 0.0])))
    return out


# -- primitives ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Primitive:
    """One drawable in ``frame``: a sphere/ellipsoid (``size`` = diameters), a box (``size`` = edge lengths), a
    cylinder (axis along the pose's z, ``size`` = (diameter, diameter, length)), an arrow (from ``pos`` along
    the pose's x, ``size`` = (length, shaft diameter, head length)), a line strip (``points`` (n, 3)) or a
    text label (``text``, ``size[0]`` its height in screen pixels, facing the camera). Lengths in metres, rgba
    in [0, 1]; ``quat`` is wxyz."""

    kind: str
    frame: str
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rgba: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    points: tuple = ()
    text: str = ""

#: the axes of Foxglove's primitives: a cylinder's is +z, an arrow's +x
_Z, _X = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])


def robot_primitives() -> list[Primitive]:
    """The simulator's capsules (cylinder + two end spheres each), in the link frames they belong to."""
    prims = [Primitive("cylinder", LINK_FRAMES[0], (0, 0, 0.05), size=(0.18, 0.18, 0.10), rgba=DARK_RGBA)]
    for i in range(7):
        r = LINK_RADII[i]
        segs = link_segments(i)
        for k, (p0, p1) in enumerate(segs):
            rgba = DARK_RGBA if k == len(segs) - 1 else ARM_RGBA
            frame = LINK_FRAMES[i + 1]
            axis = p1 - p0
            mid = (p0 + p1) / 2
            prims.append(Primitive("cylinder", frame, tuple(mid), tuple(quat_from_to(_Z, axis)),
                                   (2 * r, 2 * r, float(np.linalg.norm(axis))), rgba))
            for end in (p0, p1):
                prims.append(Primitive("sphere", frame, tuple(end), size=(2 * r, 2 * r, 2 * r), rgba=rgba))
    prims.append(Primitive("cylinder", HAND_FRAME, (0, 0, 0.03), size=(0.06, 0.06, 0.06), rgba=ARM_RGBA))
    prims.append(Primitive("sphere", TCP_FRAME, size=(0.012, 0.012, 0.012), rgba=(1.0, 0.2, 0.2, 1.0)))
    return prims


def arrow(frame: str, start: np.ndarray, vector: np.ndarray, rgba, diameter: float = 0.008) -> Primitive | None:
    """An arrow from ``start`` (3,) along ``vector`` (3,) [m]; None when the vector is (near) zero."""
    length = float(np.linalg.norm(vector))
    if not length > 1e-6 or not math.isfinite(length):
        return None
    head = min(0.3 * length, 4 * diameter)
    return Primitive("arrow", frame, tuple(map(float, start)),
                     tuple(quat_from_to(_X, vector)), (length, diameter, head), tuple(rgba))


def command_primitives(tcp: np.ndarray, impedance: dict | None, f_stable: np.ndarray | None,
                       goal: np.ndarray | None) -> list[Primitive]:
    """Attractor arrow (TCP → attractor), stiffness ellipsoid at the TCP, stabilising force, goal marker."""
    prims: list[Primitive] = []
    if impedance is not None and impedance.get("mode") == "impedance":
        att, k = np.asarray(impedance["attractor"], float), np.asarray(impedance["stiffness"], float)
        a = arrow(WORLD, tcp, att - tcp, (0.1, 0.5, 1.0, 1.0), 0.006)
        if a is not None:
            prims.append(a)
        prims.append(Primitive("sphere", WORLD, tuple(map(float, tcp)), size=tuple(float(2 * v / K_SCALE) for v in k),
                               rgba=(1.0, 0.6, 0.1, 0.35)))
        prims.append(Primitive("sphere", WORLD, tuple(map(float, att)), size=(0.015, 0.015, 0.015),
                               rgba=(0.1, 0.5, 1.0, 1.0)))
    if f_stable is not None:
        a = arrow(WORLD, tcp, np.asarray(f_stable, float) * FORCE_SCALE, (0.9, 0.1, 0.6, 1.0), 0.005)
        if a is not None:
            prims.append(a)
    if goal is not None:
        prims.append(Primitive("sphere", WORLD, tuple(map(float, goal)), size=(0.03, 0.03, 0.03),
                               rgba=(1.0, 0.84, 0.0, 0.95)))
    return prims


GRIPPER_RGBA = DARK_RGBA
GRIPPER_TARGET_RGBA = (0.1, 0.5, 1.0, 0.3)
GRIPPER_LABEL_POS = (0.0, 0.0, -0.09)  # above the hand, in the TCP frame (its z points along the approach) [m]


def finger_centres(width: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The two finger pads' centres in the TCP frame [m] at the hand's ``width`` w [m]: each finger slides
    along the TCP's ±y by w/2 and its pad's inner face is at the finger's origin, so the centres are at
    y = ±(w/2 + ``PAD_HALF[1]``) (``sim_bridge.gripper.add_fingers``)."""
    y = 0.5 * float(width) + PAD_HALF[1]
    return (0.0, y, 0.0), (0.0, -y, 0.0)


def gripper_primitives(width: float, target: float | None = None, grasp: bool = False) -> list[Primitive]:
    """The hand in the TCP frame: its two pads at the measured ``width`` [m], the commanded width ``target``
    [m] (None: none commanded yet) as translucent pads unless the command grasps (a grasp closes onto the
    object, whatever its width), and a label "hand W mm → T mm" (or "→ grasp")."""
    size = tuple(2.0 * h for h in PAD_HALF)
    prims = [Primitive("box", TCP_FRAME, c, size=size, rgba=GRIPPER_RGBA) for c in finger_centres(width)]
    if target is not None and not grasp:
        prims += [Primitive("box", TCP_FRAME, c, size=size, rgba=GRIPPER_TARGET_RGBA) for c in finger_centres(target)]
    goal = "" if target is None else " → grasp" if grasp else f" → {1000 * target:.1f} mm"
    prims.append(Primitive("text", TCP_FRAME, GRIPPER_LABEL_POS, size=(14.0, 0.0, 0.0), rgba=(1.0, 1.0, 1.0, 1.0),
                           text=f"hand {1000 * width:.1f} mm{goal}"))
    return prims


def variance_rgba(v: float) -> tuple[float, float, float, float]:
    """Normalised variance in [0, 1] → colour: green (certain) → yellow → red (unsure)."""
    v = min(max(float(v), 0.0), 1.0)
    return (min(1.0, 2 * v), min(1.0, 2 * (1 - v)), 0.1, 1.0)


def field_slice(policy, z: float, demos: list[np.ndarray], n: int = FIELD_N) -> tuple[np.ndarray, Any]:
    """Grid points (n*n, 3) on the plane ``z`` [m] over the demonstrations' xy extent, and the policy's batch."""
    pts = np.vstack(demos) if demos else np.asarray(policy.inputs, float) if hasattr(policy, "inputs") else None
    if pts is None or len(pts) == 0:
        lo, hi = np.array([0.2, -0.3]), np.array([0.7, 0.3])
    else:
        lo, hi = pts[:, :2].min(axis=0) - FIELD_MARGIN, pts[:, :2].max(axis=0) + FIELD_MARGIN
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n), indexing="ij")
    grid = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, float(z))])
    return grid, policy.query_batch(grid)


def field_primitives(grid: np.ndarray, batch) -> list[Primitive]:
    """One arrow per grid point along ``K_s Δx`` (all ``FIELD_ARROW_M`` long), coloured by normalised variance;
    a dot where the force is zero."""
    force = np.asarray(batch.stiffness) * np.asarray(batch.attractor_distance)
    prims = []
    for p, f, v in zip(grid, force, np.asarray(batch.variance)):
        n = float(np.linalg.norm(f))
        a = arrow(WORLD, p, f / n * FIELD_ARROW_M, variance_rgba(v), 0.003) if n > 1e-9 else None
        prims.append(a if a is not None else
                     Primitive("sphere", WORLD, tuple(map(float, p)), size=(0.006,) * 3, rgba=variance_rgba(v)))
    return prims


def demo_primitives(demos: list[np.ndarray]) -> list[Primitive]:
    return [Primitive("line", WORLD, rgba=(0.9, 0.1, 0.1, 1.0), size=(0.004, 0, 0),
                      points=tuple(map(tuple, np.asarray(d, float)))) for d in demos if len(d) > 1]


# -- to Foxglove ------------------------------------------------------------------------------------
def _fg():
    import foxglove.messages as m
    return m


def timestamp(ns: int):
    m = _fg()
    ns = max(0, int(ns))
    return m.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _pose(pos, quat):
    m = _fg()
    w, x, y, z = quat
    return m.Pose(position=m.Vector3(x=float(pos[0]), y=float(pos[1]), z=float(pos[2])),
                  orientation=m.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w)))


def _color(rgba):
    return _fg().Color(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))


def to_entity(entity_id: str, frame: str, prims: list[Primitive], ns: int, frame_locked: bool = False):
    """A ``foxglove.SceneEntity`` of the primitives (all in ``frame``)."""
    m = _fg()
    arrows, spheres, cylinders, lines, cubes, texts = [], [], [], [], [], []
    for p in prims:
        if p.kind == "sphere":
            spheres.append(m.SpherePrimitive(pose=_pose(p.pos, p.quat), size=m.Vector3(x=p.size[0], y=p.size[1],
                                                                                      z=p.size[2]),
                                             color=_color(p.rgba)))
        elif p.kind == "box":
            cubes.append(m.CubePrimitive(pose=_pose(p.pos, p.quat), size=m.Vector3(x=p.size[0], y=p.size[1],
                                                                                   z=p.size[2]),
                                         color=_color(p.rgba)))
        elif p.kind == "text":
            texts.append(m.TextPrimitive(pose=_pose(p.pos, p.quat), billboard=True, font_size=p.size[0],
                                         scale_invariant=True, color=_color(p.rgba), text=p.text))
        elif p.kind == "cylinder":
            cylinders.append(m.CylinderPrimitive(pose=_pose(p.pos, p.quat),
                                                 size=m.Vector3(x=p.size[0], y=p.size[1], z=p.size[2]),
                                                 bottom_scale=1.0, top_scale=1.0, color=_color(p.rgba)))
        elif p.kind == "arrow":
            length, dia, head = p.size
            arrows.append(m.ArrowPrimitive(pose=_pose(p.pos, p.quat), shaft_length=max(length - head, 0.0),
                                           shaft_diameter=dia, head_length=head, head_diameter=2.5 * dia,
                                           color=_color(p.rgba)))
        elif p.kind == "line":
            lines.append(m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip, pose=_pose((0, 0, 0), (1, 0, 0, 0)),
                                         thickness=p.size[0], scale_invariant=False,
                                         points=[m.Point3(x=float(a), y=float(b), z=float(c)) for a, b, c in p.points],
                                         color=_color(p.rgba)))
    return m.SceneEntity(timestamp=timestamp(ns), frame_id=frame, id=entity_id, frame_locked=frame_locked,
                         arrows=arrows, spheres=spheres, cylinders=cylinders, lines=lines, cubes=cubes,
                         texts=texts)


def to_scene_update(entities: list[tuple[str, str, list[Primitive], bool]], ns: int):
    """``foxglove.SceneUpdate`` replacing the entities (id, frame, primitives, frame_locked)."""
    m = _fg()
    return m.SceneUpdate(entities=[to_entity(i, f, p, ns, locked) for i, f, p, locked in entities])


def to_frame_transforms(q: np.ndarray, attractor: np.ndarray | None, attractor_quat: np.ndarray | None, ns: int):
    m = _fg()
    out = []
    stamp = timestamp(ns)
    for parent, child, tr, (w, x, y, z) in edge_quaternions(q):
        out.append(m.FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                                    translation=m.Vector3(x=float(tr[0]), y=float(tr[1]), z=float(tr[2])),
                                    rotation=m.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))))
    if attractor is not None:
        w, x, y, z = attractor_quat if attractor_quat is not None else (1.0, 0.0, 0.0, 0.0)
        out.append(m.FrameTransform(timestamp=timestamp(ns), parent_frame_id=WORLD, child_frame_id=ATTRACTOR_FRAME,
                                    translation=m.Vector3(x=float(attractor[0]), y=float(attractor[1]),
                                                          z=float(attractor[2])),
                                    rotation=m.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))))
    return m.FrameTransforms(transforms=out)


_LOG_LEVELS = {"safe_hold_entered": "Warning", "session_finished": "Info"}


# -- the builder ------------------------------------------------------------------------------------
@dataclass
class SceneState:
    """What the builder knows of the session (robot time ``t`` [s])."""

    q: np.ndarray | None = None
    tcp: np.ndarray | None = None
    impedance: dict | None = None
    goal: np.ndarray | None = None
    demos: list[list[np.ndarray]] = field(default_factory=list)
    recording: bool = False
    policy: Any = None
    f_stable: np.ndarray | None = None
    last_scene_t: float = -math.inf
    last_robot_t: float = -math.inf
    last_field_t: float = -math.inf
    last_demo_t: float = -math.inf
    last_field_wall: float = -math.inf
    field_dirty: bool = False
    field_z: float | None = None
    gripper_target: float | None = None  # the hand's commanded width [m], from the last command carrying one
    gripper_grasp: bool = False


class SceneBuilder:
    """Turns the session's messages into the Foxglove channels listed in the module docstring.

    context: the ``foxglove.Context`` the channels belong to (an MCAP writer's or a WebSocket server's).
    lock: held around every log call, when other threads log into the same context (see the logger).
    policy_loader: ``path -> (policy, journal_records_applied)`` for the model the policy server announced
      (default :func:`load_policy`); None shows no field and no stabilising force.
    """

    #: the message kinds the scene is built from
    KINDS = frozenset({"state", "impedance", "event", "policy_status"})

    def __init__(self, context, policy_loader: Callable[[str], Any] | None = None, lock=None) -> None:
        from foxglove.channels import FrameTransformsChannel, LogChannel, SceneUpdateChannel

        self.s = SceneState()
        self.loader = policy_loader
        self._lock = lock if lock is not None else contextlib.nullcontext()
        self.model_path: str | None = None
        self._journal_applied = 0
        self._n_corrections = -1
        self.tf = FrameTransformsChannel("/viz/tf", context=context)
        self.robot = SceneUpdateChannel("/viz/robot", context=context)
        self.command = SceneUpdateChannel("/viz/command", context=context)
        self.gripper = SceneUpdateChannel("/viz/gripper", context=context)
        self.demos = SceneUpdateChannel("/viz/demos", context=context)
        self.field = SceneUpdateChannel("/viz/field", context=context)
        self.log = LogChannel("/viz/log", context=context)
        self._robot_prims = robot_primitives()
        self.published = 0

    # what is fed -----------------------------------------------------------------------------------
    def feed(self, key: str, kind: str, msg: dict, ns: int) -> None:
        if kind == "state":
            self._state(msg, ns)
        elif kind == "impedance":
            self.s.impedance = msg
            if msg.get("gripper_width") is not None:  # absent: the hand keeps what it was told last
                self.s.gripper_target = float(msg["gripper_width"])
                self.s.gripper_grasp = bool(msg.get("gripper_grasp"))
        elif kind == "event":
            self._event(msg, ns)
        elif kind == "policy_status":
            n = int(msg.get("n_corrections", 0))
            if n != self._n_corrections and self._n_corrections >= 0 and self.model_path:
                self.s.field_dirty = True
            self._n_corrections = n

    def _state(self, msg: dict, ns: int) -> None:
        s = self.s
        t = float(msg["t"])
        if s.recording and s.demos:
            s.demos[-1].append(np.asarray(msg["tcp_pos"], float))
        if t - s.last_robot_t >= ROBOT_PERIOD_S or t < s.last_robot_t:
            s.last_robot_t = t
            self._log(self.robot, to_scene_update(self._robot_entities(), ns), ns)
        if t - s.last_scene_t < 1.0 / SCENE_HZ - 1e-9 and t >= s.last_scene_t:
            return
        s.last_scene_t = t
        s.q, s.tcp = np.asarray(msg["q"], float), np.asarray(msg["tcp_pos"], float)
        imp = s.impedance if s.impedance is not None and s.impedance.get("mode") == "impedance" else None
        self._log(self.tf, to_frame_transforms(s.q, None if imp is None else np.asarray(imp["attractor"], float),
                                               None if imp is None or imp.get("attractor_quat") is None
                                               else np.asarray(imp["attractor_quat"], float), ns), ns)
        s.f_stable = None
        if s.policy is not None and imp is not None:
            try:
                s.f_stable = np.asarray(s.policy.query(s.tcp).f_stable, float)
            except Exception as exc:  # a field we cannot show must not stop the scene
                log.debug("no stabilising force: %s", exc)
        self._log(self.command, to_scene_update(
            [("command", WORLD, command_primitives(s.tcp, s.impedance, s.f_stable, s.goal), False)], ns), ns)
        if msg.get("gripper_width") is not None:  # a plant with an actuated hand
            self._log(self.gripper, to_scene_update(
                [("gripper", TCP_FRAME, gripper_primitives(float(msg["gripper_width"]), s.gripper_target,
                                                           s.gripper_grasp), True)], ns), ns)
        if s.recording and s.demos and t - s.last_demo_t >= 1.0 / DEMO_HZ - 1e-9:
            s.last_demo_t = t
            self._publish_demos(ns)
        due = t - s.last_field_t >= FIELD_MIN_PERIOD_S and \
            time.monotonic() - s.last_field_wall >= FIELD_MIN_PERIOD_S
        off_slice = s.field_z is not None and abs(s.tcp[2] - s.field_z) > 0.03
        if due and s.field_dirty:
            self._refresh_policy()
        if due and s.policy is not None and (s.field_dirty or off_slice):
            self._publish_field(t, ns)

    def _robot_entities(self):
        by_frame: dict[str, list[Primitive]] = {}
        for p in self._robot_prims:
            by_frame.setdefault(p.frame, []).append(p)
        return [(f"robot/{f}", f, prims, True) for f, prims in by_frame.items()]

    def _event(self, msg: dict, ns: int) -> None:
        s, name, detail = self.s, msg["name"], msg.get("detail", {})
        m = _fg()
        level = getattr(m.LogLevel, _LOG_LEVELS.get(name, "Info"))
        text = f"[t={float(msg['t']):.2f} s] {name} {detail}" if detail else f"[t={float(msg['t']):.2f} s] {name}"
        self._log(self.log, m.Log(timestamp=timestamp(ns), level=level, message=text[:2000],
                                  name=str(msg.get("source", ""))), ns)
        if name == "recording_started":
            s.recording = True
            s.demos.append([])
        elif name == "recording_stopped":
            s.recording = False
            self._publish_demos(ns)
        elif name == "goal_marked" and isinstance(detail.get("position"), list) and len(detail["position"]) == 3:
            s.goal = np.asarray(detail["position"], float)
        elif name in ("trained", "model_saved", "model_loaded"):
            path = detail.get("path")
            if isinstance(path, str) and path:
                self.model_path = path
                self._journal_applied = 0
                if name == "model_loaded":  # its demonstrations are in the file beside it, not in this session
                    self._load_demos(path, ns)
            s.field_dirty = True
            self._refresh_policy()
            if s.policy is not None and s.tcp is not None:
                self._publish_field(float(msg["t"]), ns)
        elif name == "session_reset":
            s.policy, s.demos = None, []
            s.gripper_target, s.gripper_grasp = None, False

    def _refresh_policy(self) -> None:
        if self.loader is None or not self.model_path:
            return
        try:
            self.s.policy, self._journal_applied = self.loader(self.model_path, self.s.policy, self._journal_applied)
        except Exception as exc:  # the file may be mid-replace or gone: keep what we have
            log.debug("model %s not loaded: %s", self.model_path, exc)

    def adopt_model(self, path: str, ns: int) -> None:
        """The policy's model file, learned late (a viewer started after the policy loaded it): the field and the
        demonstrations kept beside it, unless an event has told of a model already."""
        if self.model_path:
            return
        self.model_path, self._journal_applied = path, 0
        self.s.field_dirty = True
        self._refresh_policy()
        if not self.s.demos:
            self._load_demos(path, ns)

    def _load_demos(self, model_path: str, ns: int) -> None:
        """Show the demonstrations kept beside a loaded model (``<model>.demos.npz``), when there are any."""
        from ..policy.demos import demos_path_for, load_demos

        path = demos_path_for(model_path)
        if not path.is_file():
            return
        try:
            self.s.demos = [list(np.asarray(d.x, float)) for d in load_demos(path).demos]
        except Exception as exc:  # a file we cannot read must not stop the scene
            log.debug("demonstrations %s not shown: %s", path, exc)
            return
        self._publish_demos(ns)

    def republish_demos(self, ns: int) -> None:
        """Publish the demonstrations again (for a client that subscribed after the last change)."""
        if self.s.demos:
            self._publish_demos(ns)

    def _publish_demos(self, ns: int) -> None:
        demos = [np.asarray(d) for d in self.s.demos]
        self._log(self.demos, to_scene_update([("demos", WORLD, demo_primitives(demos), False)], ns), ns)

    def _publish_field(self, t: float, ns: int) -> None:
        s = self.s
        try:
            grid, batch = field_slice(s.policy, float(s.tcp[2]), [np.asarray(d) for d in s.demos if len(d) > 1])
        except Exception as exc:
            log.debug("no field: %s", exc)
            return
        s.field_z, s.last_field_t, s.field_dirty = float(s.tcp[2]), t, False
        s.last_field_wall = time.monotonic()
        self._log(self.field, to_scene_update([("field", WORLD, field_primitives(grid, batch), False)], ns), ns)

    def _log(self, channel, message, ns: int) -> None:
        with self._lock:
            channel.log(message, log_time=max(0, int(ns)))
        self.published += 1


def load_policy(path: str, current=None, applied: int = 0):
    """The policy saved at ``path`` with the corrections of its journal ``<path>.journal`` replayed.

    ``current``/``applied``: the policy loaded before and how many journal records it has; only newer records
    are replayed onto it (the journal of a newer save starts afresh and the file is then read anew).
    Returns ``(policy, records applied)``.
    """
    from ilosa import Policy

    from ..policy.journal import file_digest, read_journal, replay

    journal = Path(f"{path}.journal")
    records: tuple = ()
    if journal.exists():
        contents = read_journal(journal)
        if contents.base_sha256 == file_digest(path):
            records = contents.records
    if current is None or applied > len(records) or applied == 0:
        current, applied = Policy.load(path), 0
    replay(current, records[applied:])
    return current, len(records)
