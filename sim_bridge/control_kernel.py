"""One compiled call a physics step for the whole control side of :class:`sim_bridge.sim.PandaSim`.

The call replaces what the plant's step did in Python, in the same order and with the same arithmetic:

1. ``mj_jacSite`` (TCP Jacobian ``J`` (6, nv)) and ``mj_solveM`` (``X = J M^-1``), MuJoCo's own C functions
   (:mod:`sim_bridge.mjc`);
2. the rotation error ``err[3:]``: ``mju_mat2Quat`` of the TCP's frame, ``mju_subQuat`` of the attractor's
   quaternion against it, ``mju_rotVecQuat`` into the base frame (again MuJoCo's C functions, so the same bits);
3. the impedance law :func:`sim_bridge.controller.control_step` (which writes the arm's ``ctrl``);
4. when a force or the virtual hand is on, the TCP wrench :func:`sim_bridge.hand.hand_wrench` into
   ``xfrc_applied`` of the TCP's body.

Everything it reads and writes lives in three arrays made once, so numba's dispatch converts four arguments a
step instead of ~25 (each numpy array costs it ~0.1 us):

- ``ints`` (:data:`INTS`,) int64: the ``MjModel``/``MjData`` addresses, the TCP site, ``nv``/``nq``/``nu``,
  the addresses of ``qpos``, ``qvel``, ``qfrc_bias``, ``ctrl``, the site's ``site_xpos``/``site_xmat`` rows, the
  TCP body's ``xipos``/``xfrc_applied`` rows, then the arm's (3, 7) qpos / dof / actuator addresses;
- ``buf`` (:func:`buf_size`,) float64, the plant's own buffers (:func:`views` names them);
- ``cmd`` (:data:`CMD`,) float64: the command's gains (:func:`sim_bridge.controller.pack_gains`) and the
  attractor's quaternion (4,) wxyz.

numba's on-disk cache (``cache=True``) tracks only the source file of the function it compiles, not the files of
the compiled functions it calls (numba/numba#1833): edited there, they would be loaded stale from
``__pycache__``. So :func:`plant_control` is made by a factory closing over :data:`SOURCES_DIGEST`, the SHA-256 of
those files and the MuJoCo version, which numba hashes into the cache's key: an edit of any of them compiles anew.

The status returned is the law's (0: fine; else :func:`sim_bridge.controller.raise_for`), or
:data:`HAND_CAPPED` when the hand's force exceeds its cap (then nothing was written to ``xfrc_applied``: the
caller scales it back).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import mujoco
import numba
import numpy as np

from . import controller, hand, mjc
from .controller import GAINS, WORKSPACE, control_step
from .hand import HAND, hand_wrench
from .mjc import f64_at, mj_jacSite, mj_solveM, mju_mat2Quat, mju_rotVecQuat, mju_subQuat


def _digest() -> str:
    h = hashlib.sha256(mujoco.__version__.encode())
    for module in (controller, hand, mjc):
        h.update(Path(module.__file__).read_bytes())
    return h.hexdigest()


SOURCES_DIGEST = _digest()
"""SHA-256 of the MuJoCo version and the sources of the compiled code :func:`plant_control` calls (module docstring)."""

HAND_CAPPED = 3.0
"""Status of :func:`plant_control` when the hand's force is over its cap (the law's own statuses are
negative, under 1e-6, or 2)."""

I_MODEL, I_DATA, I_SITE, I_NV, I_NQ, I_NU = 0, 1, 2, 3, 4, 5
I_QPOS, I_QVEL, I_BIAS, I_CTRL, I_XPOS, I_XMAT, I_XIPOS, I_XFRC = 6, 7, 8, 9, 10, 11, 12, 13
I_IDX = 14
INTS = I_IDX + 21
CMD = GAINS + 4
_NAMES = (("jac", 6, True), ("x", 6, True), ("err", 6, False), ("twist", 6, False), ("wrench", 6, False),
          ("tau0", 1, True), ("jtf", 1, True), ("tau", 7, False), ("quat", 4, False), ("dquat", 3, False),
          ("force", 3, False), ("hand", HAND, False), ("f_out", 3, False), ("cap2", 1, False),
          ("ws", WORKSPACE, False))
"""``buf``'s parts in order: name, length, and whether the length is that times ``nv``."""


def buf_size(nv: int) -> int:
    """Length of ``buf`` for a model of ``nv`` dofs."""
    return sum(k * nv if per_dof else k for _, k, per_dof in _NAMES)


def views(buf: np.ndarray, nv: int) -> dict[str, np.ndarray]:
    """``buf``'s parts as named views: jac, x (6, nv); err, twist, wrench (6,); tau0, jtf (nv,); tau (7,);
    quat (4,); dquat (3,); force (3,) [N]; hand (HAND,); f_out (3,) [N]; cap2 (1,) [N^2]; ws (WORKSPACE,) the
    law's scratch."""
    out, o = {}, 0
    for name, k, per_dof in _NAMES:
        n = k * nv if per_dof else k
        out[name] = buf[o:o + n].reshape(6, nv) if name in ("jac", "x") else buf[o:o + n]
        o += n
    return out


def pack_ints(model: mujoco.MjModel, data: mujoco.MjData, site: int, body: int, idx: np.ndarray) -> np.ndarray:
    """``ints`` for ``model``/``data``, the TCP ``site`` and its ``body``, and the arm's addresses ``idx`` (3, 7)."""
    ints = np.zeros(INTS, dtype=np.int64)
    ints[I_MODEL], ints[I_DATA], ints[I_SITE] = model._address, data._address, site
    ints[I_NV], ints[I_NQ], ints[I_NU] = model.nv, model.nq, model.nu
    for i, a in ((I_QPOS, data.qpos), (I_QVEL, data.qvel), (I_BIAS, data.qfrc_bias), (I_CTRL, data.ctrl),
                 (I_XPOS, data.site_xpos[site]), (I_XMAT, data.site_xmat[site]), (I_XIPOS, data.xipos[body]),
                 (I_XFRC, data.xfrc_applied[body])):
        if a.dtype != np.float64 or not a.flags.c_contiguous:
            raise TypeError("MjData arrays are C-contiguous float64")
        ints[i] = a.ctypes.data
    ints[I_IDX:] = np.asarray(idx, dtype=np.int64).reshape(21)
    return ints


def _make_plant_control(digest: str):
    """:func:`plant_control`, compiled under a cache key that includes ``digest`` (module docstring)."""

    @numba.njit(cache=True, nogil=True, error_model="numpy")
    def plant_control(ints, buf, cmd, with_force):
        """One control step (module docstring); returns the status. with_force: compute the TCP wrench."""
        digest  # noqa: B018 (a closure variable, so that numba's cache key holds it)
        return _control(ints, buf, cmd, with_force)

    return plant_control


@numba.njit(nogil=True, error_model="numpy")
def _control(ints, buf, cmd, with_force):
    nv = ints[I_NV]
    m = ints[I_MODEL]
    d = ints[I_DATA]
    o = 0
    jac = buf[o:o + 6 * nv].reshape(6, nv)
    o += 6 * nv
    x = buf[o:o + 6 * nv].reshape(6, nv)
    o += 6 * nv
    err = buf[o:o + 6]
    twist = buf[o + 6:o + 12]
    wrench = buf[o + 12:o + 18]
    o += 18
    tau0 = buf[o:o + nv]
    jtf = buf[o + nv:o + 2 * nv]
    o += 2 * nv
    tau = buf[o:o + 7]
    quat = buf[o + 7:o + 11]
    dquat = buf[o + 11:o + 14]
    force = buf[o + 14:o + 17]
    hand = buf[o + 17:o + 17 + HAND]
    o += 17 + HAND
    f_out = buf[o:o + 3]
    cap2 = buf[o + 3]
    ws = buf[o + 4:o + 4 + WORKSPACE]
    qpos = numba.carray(f64_at(ints[I_QPOS]), (ints[I_NQ],))
    qvel = numba.carray(f64_at(ints[I_QVEL]), (nv,))
    bias = numba.carray(f64_at(ints[I_BIAS]), (nv,))
    ctrl = numba.carray(f64_at(ints[I_CTRL]), (ints[I_NU],))
    pos = numba.carray(f64_at(ints[I_XPOS]), (3,))
    idx = ints[I_IDX:I_IDX + 21].reshape(3, 7)
    gains = cmd[:GAINS]
    aquat = cmd[GAINS:GAINS + 4]
    n6 = np.int32(6)
    mj_jacSite(m, d, jac.ctypes.data, jac[3:].ctypes.data, np.int32(ints[I_SITE]))
    mj_solveM(m, d, x.ctypes.data, jac.ctypes.data, n6)
    mju_mat2Quat(quat.ctypes.data, ints[I_XMAT])
    mju_subQuat(dquat.ctypes.data, aquat.ctypes.data, quat.ctypes.data)
    mju_rotVecQuat(err[3:].ctypes.data, dquat.ctypes.data, quat.ctypes.data)
    status = control_step(jac, x, err, twist, wrench, tau0, tau, jtf, gains, idx, qpos, qvel, bias, ctrl, pos, ws)
    if status != 0.0:
        return status
    if with_force:
        xipos = numba.carray(f64_at(ints[I_XIPOS]), (3,))
        xfrc = numba.carray(f64_at(ints[I_XFRC]), (6,))
        if hand_wrench(force, hand, pos, twist, xipos, cap2, f_out, xfrc):
            return HAND_CAPPED
    return 0.0


plant_control = _make_plant_control(SOURCES_DIGEST)
