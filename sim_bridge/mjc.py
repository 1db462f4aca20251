"""MuJoCo's own C functions, callable from numba-compiled code (no Python binding in between).

The Python bindings convert and check every argument of every call (about 0.5-1 us each on this machine,
``python -m sim_bridge.bench``): five of them a control step (``mj_jacSite``, ``mj_solveM`` and the rotation
error's ``mju_mat2Quat``, ``mju_subQuat``, ``mju_rotVecQuat``) cost more than their arithmetic. Here the same
functions of the same library the bindings loaded (``libmujoco`` of the installed ``mujoco`` wheel, made
visible to numba's linker with ``llvmlite.binding.load_library_permanently``) are declared as numba external
functions by symbol name, with their C signatures from the wheel's ``include/mujoco/mujoco.h`` (MuJoCo 4.2.0):

    void mj_jacSite(const mjModel* m, const mjData* d, mjtNum* jacp, mjtNum* jacr, int site);
    void mj_solveM(const mjModel* m, mjData* d, mjtNum* x, const mjtNum* y, int n);
    void mju_mat2Quat(mjtNum quat[4], const mjtNum mat[9]);
    void mju_subQuat(mjtNum res[3], const mjtNum qa[4], const mjtNum qb[4]);
    void mju_rotVecQuat(mjtNum res[3], const mjtNum vec[3], const mjtNum quat[4]);
    void mj_contactForce(const mjModel* m, const mjData* d, int id, mjtNum result[6]);

(``mjtNum`` is double). Being the same machine code, they give the same bits as the bindings' calls. Every pointer
is passed as an address (``intp``; the x86-64 and AArch64 ABIs pass pointers and 64-bit integers alike):
``MjModel._address`` / ``MjData._address`` for the structs, ``a.ctypes.data`` for numpy arrays, and
:func:`f64_at` turns an address back into a pointer numba can view (``numba.carray``). The symbol is
resolved by name when the compiled code is linked, so ``cache=True`` keeps working.

None of these functions allocates on MuJoCo's arena or raises ``mju_error`` for valid indices: ``mj_jac``, which
``mj_jacSite`` calls (``src/engine/engine_core_util.c``, google-deepmind/mujoco at 600f0f2), and
``mj_contactForce`` (which checks its index itself) only read ``mjData`` and write the arrays given; ``mj_solveM``
and the three ``mju_*`` functions are arithmetic on the arrays given. That matters: the bindings turn a
``mju_error`` into ``mujoco.FatalError`` only while one of their own calls runs (a thread-local log handler set
around each, ``python/mujoco/errors.h``, google-deepmind/mujoco at 0ede4e2); called from here, MuJoCo's default
handler would end the process. So ``mj_step1``/``mj_step2``, which can raise (an arena overflow), stay behind the
bindings. Callers pass valid indices (a site of the model, ``n`` rows of buffers of ``nv`` columns, a contact
under ``ncon``). The structs and arrays must outlive the call: ``PandaSim`` holds its ``MjModel``/``MjData`` for
its whole life, and their arrays never move.
"""

from __future__ import annotations

import glob
import os

import mujoco
from llvmlite import binding
from numba import types
from numba.extending import intrinsic

from .errors import SimulationError


def _library() -> str:
    """Path of the ``libmujoco`` shared library inside the installed ``mujoco`` package."""
    here = os.path.dirname(mujoco.__file__)
    for pattern in (f"libmujoco.so.{mujoco.__version__}", "libmujoco.so*", "libmujoco*.dylib", "mujoco.dll"):
        found = sorted(glob.glob(os.path.join(here, pattern)))
        if found:
            return found[0]
    raise SimulationError(f"no libmujoco shared library in {here} (mujoco {mujoco.__version__})")


LIBRARY = _library()
binding.load_library_permanently(LIBRARY)

_P = types.intp
_I = types.int32
mj_jacSite = types.ExternalFunction("mj_jacSite", types.void(_P, _P, _P, _P, _I))
mj_solveM = types.ExternalFunction("mj_solveM", types.void(_P, _P, _P, _P, _I))
mju_mat2Quat = types.ExternalFunction("mju_mat2Quat", types.void(_P, _P))
mju_subQuat = types.ExternalFunction("mju_subQuat", types.void(_P, _P, _P))
mju_rotVecQuat = types.ExternalFunction("mju_rotVecQuat", types.void(_P, _P, _P))
mj_contactForce = types.ExternalFunction("mj_contactForce", types.void(_P, _P, _I, _P))


@intrinsic
def f64_at(typingctx, addr):
    """``double*`` at the integer address ``addr`` (inside compiled code; view it with ``numba.carray``)."""
    if not isinstance(addr, types.Integer):
        return None
    ptr = types.CPointer(types.float64)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(ptr))

    return ptr(addr), codegen
