"""The external wrench at the TCP, one compiled call a step: a persistent force plus the virtual hand.

    f = f_dist + k_h (target - p) - c_h v,        w = (f, (p - x_com) x f)

with ``f_dist`` (3,) [N] the force set by ``PandaSim.apply_force``, the hand's spring ``k_h`` [N/m] and
damper ``c_h`` [N s/m] pulling the TCP at ``p`` (3,) [m], moving at ``v`` (3,) [m/s], toward ``target``
(3,) [m], and ``w`` (6,) [N, N m] the wrench at the centre of mass ``x_com`` of the TCP's body that MuJoCo
applies (``xfrc_applied``). Every entry is computed in the order the Python-float code it replaces used
(left to right, the cross product as multiply then subtract), so trajectories keep their bits. A hand
force above ``max_hand_force`` is not handled here: :func:`hand_wrench` returns True and the caller scales
it back with ``math.hypot``, as before.

The mouse's pull (:func:`pull_wrench`, the viewer's Ctrl + right-drag) is evaluated here too, every physics step,
so in robot time whatever the window's frame rate. A person's hand does not teleport: the hand's point ``h`` (3,)
[m] walks toward the mouse point ``g`` (3,) [m] at most ``v_h dt`` a step (dt [s] the physics step), and pulls the
grabbed point ``s`` of the link (its ``xpos + xmat @ localpos``), moving at ``v_s`` (its displacement over the
last step over dt), with a spring of force at most ``F_max`` [N] and a damper ``c`` [N s/m]:

    h <- h + min(1, v_h dt / |g - h|) (g - h),
    f = sat(k (h - s), F_max) - c v_s,        w = (f, (s - x_com) x f),     sat(u, F) = u min(1, F / |u|)

The pull does work on the arm only while ``|v_s| < F_max / c``: from rest the grabbed point never moves faster
than ``F_max / c`` however far and however suddenly the mouse point jumps (a frame drawn a second late on a busy
machine, when the robot's clock runs slower than the wall's, moves it a long way at once), whatever else damps the
arm. When the mouse lets go, the hand goes on to the last mouse point and lets go ``settle`` [s] of robot time
after reaching it, so the arm is moved along the whole drag however little robot time the drag itself took.
:mod:`sim_bridge.viewer` sets ``F_max / c`` and ``v_h`` under the envelope's TCP speed limit.
"""

from __future__ import annotations

import numba
import numpy as np

HAND = 6
"""Length of the hand vector: target (3,) [m], stiffness [N/m], damping [N s/m], 1.0 when held else 0.0."""
PULL = 19
"""Length of the pull vector: mouse point g (3,) [m], the grabbed point in the link's frame (3,) [m], stiffness
k [N/m], damping c [N s/m], F_max [N], the grabbed point at the last step (3,) [m], 1.0 once that is set, the
hand's point h (3,) [m], its speed v_h [m/s], 1.0 once the mouse let go, the robot time left before the hand lets
go once h is at g [s]."""


@numba.njit(cache=True, nogil=True, error_model="numpy")
def hand_wrench(force: np.ndarray, hand: np.ndarray, pos: np.ndarray, twist: np.ndarray, xipos: np.ndarray,
                cap2: float, f_out: np.ndarray, xfrc: np.ndarray) -> bool:
    """Write ``f`` into ``f_out`` (3,) and ``w`` into ``xfrc`` (6,); True (nothing written) if the hand's
    force squared exceeds ``cap2`` [N^2]. force (3,); hand (:data:`HAND`,); pos, xipos (3,); twist (6,)."""
    fx = force[0]
    fy = force[1]
    fz = force[2]
    px = pos[0]
    py = pos[1]
    pz = pos[2]
    if hand[5] != 0.0:
        tx = hand[0]
        ty = hand[1]
        tz = hand[2]
        kh = hand[3]
        ch = hand[4]
        vx = twist[0]
        vy = twist[1]
        vz = twist[2]
        hx = kh * (tx - px) - ch * vx
        hy = kh * (ty - py) - ch * vy
        hz = kh * (tz - pz) - ch * vz
        if hx * hx + hy * hy + hz * hz > cap2:
            return True
        fx = fx + kh * (tx - px) - ch * vx
        fy = fy + kh * (ty - py) - ch * vy
        fz = fz + kh * (tz - pz) - ch * vz
    f_out[0] = fx
    f_out[1] = fy
    f_out[2] = fz
    rx = px - xipos[0]
    ry = py - xipos[1]
    rz = pz - xipos[2]
    xfrc[0] = fx
    xfrc[1] = fy
    xfrc[2] = fz
    xfrc[3] = ry * fz - rz * fy
    xfrc[4] = rz * fx - rx * fz
    xfrc[5] = rx * fy - ry * fx
    return False


@numba.njit(cache=True, nogil=True, error_model="numpy")
def pull_wrench(pull: np.ndarray, xpos: np.ndarray, xmat: np.ndarray, xipos: np.ndarray, dt: float,
                wrench: np.ndarray) -> bool:
    """One physics step of the mouse's pull (see the module docstring): write its wrench ``w`` (6,) [N, N m] at the
    link's centre of mass ``xipos`` (3,) into ``wrench``, and move the hand's point; True (and a zero wrench) when
    the hand lets go. pull (:data:`PULL`,), updated; the link's frame: ``xpos`` (3,) [m], ``xmat`` (9,)
    row-major; dt [s] the physics step."""
    lx = pull[3]
    ly = pull[4]
    lz = pull[5]
    sx = xpos[0] + xmat[0] * lx + xmat[1] * ly + xmat[2] * lz
    sy = xpos[1] + xmat[3] * lx + xmat[4] * ly + xmat[5] * lz
    sz = xpos[2] + xmat[6] * lx + xmat[7] * ly + xmat[8] * lz
    vx = 0.0
    vy = 0.0
    vz = 0.0
    if pull[12] != 0.0:
        vx = (sx - pull[9]) / dt
        vy = (sy - pull[10]) / dt
        vz = (sz - pull[11]) / dt
    else:  # a new grab: the hand's point where the grabbed point is, the spring unstretched
        pull[13] = sx
        pull[14] = sy
        pull[15] = sz
    pull[9] = sx
    pull[10] = sy
    pull[11] = sz
    pull[12] = 1.0
    ex = pull[0] - pull[13]
    ey = pull[1] - pull[14]
    ez = pull[2] - pull[15]
    e = np.sqrt(ex * ex + ey * ey + ez * ez)
    step = pull[16] * dt
    if e <= step:
        pull[13] = pull[0]
        pull[14] = pull[1]
        pull[15] = pull[2]
        if pull[17] != 0.0:  # the mouse let go and the hand is at its last point: let go after the settle time
            pull[18] -= dt
            if pull[18] <= 0.0:
                for i in range(6):
                    wrench[i] = 0.0
                return True
    else:
        r = step / e
        pull[13] += ex * r
        pull[14] += ey * r
        pull[15] += ez * r
    k = pull[6]
    c = pull[7]
    f_max = pull[8]
    ux = k * (pull[13] - sx)
    uy = k * (pull[14] - sy)
    uz = k * (pull[15] - sz)
    u2 = ux * ux + uy * uy + uz * uz
    if u2 > f_max * f_max:
        r = f_max / np.sqrt(u2)
        ux = ux * r
        uy = uy * r
        uz = uz * r
    fx = ux - c * vx
    fy = uy - c * vy
    fz = uz - c * vz
    rx = sx - xipos[0]
    ry = sy - xipos[1]
    rz = sz - xipos[2]
    wrench[0] = fx
    wrench[1] = fy
    wrench[2] = fz
    wrench[3] = ry * fz - rz * fy
    wrench[4] = rz * fx - rx * fz
    wrench[5] = rx * fy - ry * fx
    return False
