"""LAPACK/BLAS on the leading n×n block of a larger Fortran-ordered buffer, without copying it.

A Cholesky factor that grows in place lives in a (cap, cap) Fortran array of which only the
leading (n, n) block is used. scipy's f2py wrappers (``cho_solve``, ``solve_triangular``,
``cholesky``) accept only contiguous arrays and would copy that non-contiguous view on every
call, O(n²) each time. The functions here call the very routines those wrappers call
(``dpotrf``; ``dtrsm``, which ``dtrtrs`` and ``dpotrs`` use for the solves) through the function
pointers scipy exports in ``scipy.linalg.cython_lapack`` / ``cython_blas``, passing the buffer's
leading dimension ``lda = cap``. For ``cap = n`` these are scipy's own calls, so the bits are
scipy's. For ``cap > n`` the results agree with scipy's to round-off, and on some OpenBLAS kernels
(Haswell, SkylakeX) bit for bit, since they pack A into their own panels; others (Sandybridge) change the
last bits with the leading dimension (tests/ilosa/test_lapack.py). Nothing here relies on it: a model
file's reader repeats its writer's buffer history (one fit, then the appends in order), so the same
calls see the same leading dimensions.

OpenBLAS's threaded dpotrf sums in an order that depends on its thread count (measured: the factor of
250 points differs in its last bits between 1 and 2 threads), so :func:`blas_threads` and
:func:`using_blas_threads` let a model file record the writer's setting and the reader repeat it.

Shapes: ``a`` (cap, cap) float64 Fortran-ordered, lower triangle of its (n, n) block used;
``b`` (n,) or (n, k) float64 Fortran-ordered (contiguous), solved in place.
"""

from __future__ import annotations

import contextlib
import ctypes
import re
from pathlib import Path

import numpy as np
from scipy.linalg import cython_blas, cython_lapack

from .errors import NumericalError

_P = ctypes.c_void_p


def _function(module, name: str, nargs: int):
    capsule = module.__pyx_capi__[name]
    get_name = ctypes.pythonapi.PyCapsule_GetName
    get_name.restype, get_name.argtypes = ctypes.c_char_p, [ctypes.py_object]
    get_pointer = ctypes.pythonapi.PyCapsule_GetPointer
    get_pointer.restype, get_pointer.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
    return ctypes.CFUNCTYPE(None, *([_P] * nargs))(get_pointer(capsule, get_name(capsule)))


_dtrsm = _function(cython_blas, "dtrsm", 11)
_dpotrf = _function(cython_lapack, "dpotrf", 5)
_dtrtrs = _function(cython_lapack, "dtrtrs", 10)
_CHARS = {c: ctypes.create_string_buffer(c) for c in (b"L", b"N", b"T")}
_ONE = ctypes.c_double(1.0)


def _check(a: np.ndarray, n: int) -> None:
    if a.dtype != np.float64 or not a.flags.f_contiguous or a.ndim != 2 or not (0 <= n <= min(a.shape)):
        raise ValueError(f"need a Fortran-ordered float64 (cap, cap) buffer with n <= cap, got "
                         f"{a.dtype} {a.shape} n={n}")


def cholesky_inplace(a: np.ndarray, n: int) -> None:
    """Overwrite the lower triangle of a[:n, :n] with its Cholesky factor L (L Lᵀ = A); the upper is not read."""
    _check(a, n)
    if n == 0:
        return
    nn, lda, info = ctypes.c_int(n), ctypes.c_int(a.shape[0]), ctypes.c_int(0)
    _dpotrf(ctypes.addressof(_CHARS[b"L"]), ctypes.addressof(nn), a.ctypes.data, ctypes.addressof(lda),
            ctypes.addressof(info))
    if info.value != 0:
        raise NumericalError(f"Cholesky factorisation failed: leading minor {info.value} of {n} is not "
                             "positive definite (dpotrf info > 0)")


def _rhs(b: np.ndarray, n: int) -> int:
    if b.dtype != np.float64 or not b.flags.f_contiguous or b.shape[0] != n or b.ndim not in (1, 2):
        raise ValueError(f"right-hand side must be Fortran-ordered float64 with {n} rows, got {b.dtype} {b.shape}")
    return 1 if b.ndim == 1 else b.shape[1]


def solve_lower(a: np.ndarray, n: int, b: np.ndarray, transpose: bool = False) -> np.ndarray:
    """Solve L z = b (or Lᵀ z = b with transpose) in place for L = tril(a[:n, :n]) by ``dtrsm``; returns b.

    Two of these (plain, then transposed) are bit for bit ``cho_solve`` (LAPACK ``dpotrs``).
    b: (n,) or (n, k) float64, Fortran-contiguous (a 1-D array is); O(n² k).
    """
    _check(a, n)
    k = _rhs(b, n)
    if n == 0 or k == 0:
        return b
    m, nrhs, lda, ldb = ctypes.c_int(n), ctypes.c_int(k), ctypes.c_int(a.shape[0]), ctypes.c_int(n)
    _dtrsm(ctypes.addressof(_CHARS[b"L"]), ctypes.addressof(_CHARS[b"L"]),
           ctypes.addressof(_CHARS[b"T" if transpose else b"N"]), ctypes.addressof(_CHARS[b"N"]),
           ctypes.addressof(m), ctypes.addressof(nrhs), ctypes.addressof(_ONE), a.ctypes.data,
           ctypes.addressof(lda), b.ctypes.data, ctypes.addressof(ldb))
    return b


def solve_lower_trtrs(a: np.ndarray, n: int, b: np.ndarray, transpose: bool = False) -> np.ndarray:
    """:func:`solve_lower` by LAPACK ``dtrtrs``, bit for bit ``scipy.linalg.solve_triangular(lower=True)``.

    OpenBLAS implements ``dtrtrs`` itself (a triangular-vector kernel for one right-hand side), so
    its last bits differ from ``dtrsm``'s; both are kept so that each caller keeps the bits it had.
    """
    _check(a, n)
    k = _rhs(b, n)
    if n == 0 or k == 0:
        return b
    nn, nrhs, lda, ldb, info = ctypes.c_int(n), ctypes.c_int(k), ctypes.c_int(a.shape[0]), ctypes.c_int(n), ctypes.c_int(0)
    _dtrtrs(ctypes.addressof(_CHARS[b"L"]), ctypes.addressof(_CHARS[b"T" if transpose else b"N"]),
            ctypes.addressof(_CHARS[b"N"]), ctypes.addressof(nn), ctypes.addressof(nrhs), a.ctypes.data,
            ctypes.addressof(lda), b.ctypes.data, ctypes.addressof(ldb), ctypes.addressof(info))
    if info.value != 0:
        raise NumericalError(f"triangular solve failed: diagonal entry {info.value} of {n} is zero (dtrtrs)")
    return b


_THREAD_FUNCTIONS = (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
                     ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
                     ("openblas_get_num_threads", "openblas_set_num_threads"))


def _openblas_controls() -> list[tuple[str, object, object]]:
    """(library file name, get, set) for every OpenBLAS this process has loaded (numpy's, scipy's); Linux only."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return []
    controls = []
    for path in sorted(set(re.findall(r"(/\S*openblas\S*\.so[.\d]*)$", maps, flags=re.M))):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get, set_ in _THREAD_FUNCTIONS:
            if hasattr(lib, get) and hasattr(lib, set_):
                getter, setter = getattr(lib, get), getattr(lib, set_)
                getter.restype, getter.argtypes = ctypes.c_int, []
                setter.restype, setter.argtypes = None, [ctypes.c_int]
                controls.append((Path(path).name.split("-")[0], getter, setter))
                break
    return controls


def blas_threads() -> dict[str, int]:
    """Thread count of each loaded OpenBLAS, by library name (empty where it cannot be read)."""
    return {name: int(get()) for name, get, _ in _openblas_controls()}


@contextlib.contextmanager
def using_blas_threads(counts: dict[str, int] | None):
    """Run the block with the given OpenBLAS thread counts (those of :func:`blas_threads`), then restore."""
    controls = [(name, get, set_) for name, get, set_ in _openblas_controls() if counts and name in counts]
    before = [(set_, int(get())) for _, get, set_ in controls]
    try:
        for name, _, set_ in controls:
            set_(max(1, int(counts[name])))
        yield
    finally:
        for set_, n in before:
            set_(n)


_MADV_NOHUGEPAGE = 15  # Linux <sys/mman.h>


def zeros_buffer(cap: int) -> np.ndarray:
    """A (cap, cap) Fortran-ordered float64 zero buffer whose untouched pages stay out of resident memory.

    The zeros come lazily from the kernel (calloc of a large block maps zero pages), but numpy asks for
    2 MiB transparent huge pages on large arrays, and a 2 MiB page spans ~13 columns of a (2·10⁴)²
    buffer: writing only the lower triangle of the used block then made the whole buffer resident
    (measured: 1.7 GB instead of 0.4 GB at n = 10⁴). Huge pages are therefore declined for this
    buffer (madvise MADV_NOHUGEPAGE; Linux only, a no-op elsewhere).
    """
    buf = np.zeros((cap, cap), order="F")
    if buf.nbytes >= 1 << 22:
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            page = 4096
            start = buf.ctypes.data // page * page
            libc.madvise(ctypes.c_void_p(start), ctypes.c_size_t(buf.ctypes.data + buf.nbytes - start),
                         ctypes.c_int(_MADV_NOHUGEPAGE))
        except (OSError, AttributeError):
            pass
    return buf
