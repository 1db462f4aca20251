"""The policy file format, version 3 (version 4 with a gripper; no pickle), O(n) in size.

A NumPy ``.npz`` archive (a zip of ``.npy`` members) holding plain float64 arrays and one uint8
array ``header``, the UTF-8 JSON text

    {"format": "ilosa-policy", "version": 3,
     "config": {...PolicyConfig.to_dict()...},
     "hyperparameters": {...}, "alpha_stable": float (or 3 floats, per axis), "counters": {"n_corrections", "n_appended"},
     "n_fit": int, "blas_threads": {library: int}, "arrays": {name: [dtype, shape]}, "sha256": hex digest}

Arrays: X (n, 3) inputs [m] in the order they entered the GP; Y (n, d) targets (Δx [m],
K − K_mean [N/m], q − q̄ [rad]); alpha (n, d) = (K+σ²I)⁻¹Y as the writing process held it;
kernel (5,) = [s², l_x, l_y, l_z, σn²]; nullspace_mean (7,) or (0,) without null space.
A policy with ``orientation="learned"`` adds its rotation GP (:mod:`ilosa.rotation`): rot_X (m, 3) [m],
rot_Y and rot_alpha (m, 6) (rotation vector [rad], K_r − K_r,mean [N m/rad]), rot_reference (4,) wxyz or (0,),
and the header entry ``"rotation": {"n_fit", "n_corrections", "n_appended"}``; without it the file is exactly
what it was before (every earlier file reads as a policy without a learned orientation).
The SHA-256 (version 3) runs over the header's own JSON text without its ``sha256`` entry (keys sorted,
``json.dumps(..., sort_keys=True)``), then, for each array name in sorted order, the name, dtype, shape
and raw bytes: a changed config, counter or array table is refused like a changed array. Version 2
differs only there: its SHA-256 covered the arrays alone, so its header is not checked (such files
are still read; saving writes version 3).

Version 4 is version 3 plus the learned gripper (:mod:`ilosa.gripper`), written only when the policy has one,
so a policy without a gripper writes the same version-3 bytes as before and an older reader refuses a
gripper file by its version rather than misreading it. It adds the header entry ``"gripper": {...
GripperConfig.to_dict()...}`` and two arrays, ``gripper_X`` (m, 3) [m] and ``gripper_widths`` (m,) [m]
(m ≤ :data:`MAX_POINTS`), covered by the SHA-256 like the others; the gripper's lengthscales are the kernel's.

What is not stored, and why a restart is still bit-identical. The Cholesky factor and the
low-rank variance cache depend on X and the kernel only, never on the targets. The writer built
them by one ``fit`` of X[:n_fit] (LAPACK dpotrf) followed by one block update per appended point
X[n_fit:], in order; the reader does exactly the same computations on the same inputs, so it gets
the same bits. OpenBLAS is deterministic for a given kernel, input, leading dimension and thread
count; the buffer grows by the same doublings in the reader (``fit`` sizes it from n_fit), so every call
sees the leading dimension the writer's did (some kernels, e.g. Sandybridge, change the last bits with
it). Across machines (another kernel) only rounding-level agreement holds. OpenBLAS's threaded dpotrf
sums in a thread-count-dependent order, so the header records the writer's OpenBLAS thread counts
(``blas_threads``, :func:`ilosa.lapack.blas_threads`) and the reader rebuilds under the same ones
(tested with a writer on 1 thread and a reader on the default). A factorisation of
all n points at once would *not* be bit-identical to the incrementally grown factor (the sums run in
another order), which is why ``n_fit`` is stored. Y and α are stored because corrections change them
by rank-one terms whose rounding a recomputation would not repeat. The file is then
(3 + 2d)·8·n bytes plus the zip overhead (≈ 1.1 MB at n = 5000, d = 13), where version 1 stored
the factor (≈ 100 MB at n = 5000). A load costs one fit of n_fit points plus O(n²) per appended point.

Writing: :func:`write_snapshot` writes to an open binary file, or to a path through a new file under a
random name beside it, created with ``O_CREAT | O_EXCL | O_NOFOLLOW | O_NONBLOCK`` (no existing name,
link or FIFO is ever opened) and renamed onto the path when complete.

Version 1 files (the factor and the cache stored, O(n²)) are still read: their factor is recomputed
from their X in one fit (n_fit = n), so the loaded policy predicts what its writer did to rounding
(≈ 1e-15 relative), not bit for bit; saving it writes the current version. A version-1 journal replays onto it.

Limits, checked before any array is allocated: at most :data:`MAX_POINTS` points and
:data:`MAX_OUTPUTS` outputs; members stored uncompressed, as ``np.savez`` writes them (so no member
can expand beyond the file); every member exactly the size its own ``.npy`` header and the policy
header imply (a 2 KiB member whose ``.npy`` header claims 10¹⁰ rows is refused before anything of
that size is allocated), and never more bytes read from a member than it declares.
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import stat
import zipfile
from pathlib import Path

import numpy as np

from .config import PolicyConfig
from .errors import IlosaError, ModelFileError
from .gripper import GripperConfig, GripperModel
from .snapshot import PolicySnapshot, RotationSnapshot

FORMAT = "ilosa-policy"
VERSION = 3
VERSION_GRIPPER = 4  # version 3 plus the gripper's header entry and arrays (module docstring)
READS = (1, 2, 3, 4)
#: largest database a file may hold: the factor rebuilt on load is n²/2 doubles (1.6 GB at 20 000)
MAX_POINTS = 20_000
MAX_OUTPUTS = 13
MAX_HEADER_BYTES = 1 << 20
_NPY_HEADER_MAX = 4096  # bytes of a .npy member before its data (numpy writes 128)
_ALLOWED_DTYPES = {"float64": np.float64, "int64": np.int64, "uint8": np.uint8}


def _digest(arrays: dict[str, np.ndarray], header: dict | None = None) -> str:
    """SHA-256 of ``header`` (version 3: its JSON without ``sha256``; None: version 2, arrays only) and the arrays."""
    h = hashlib.sha256()
    if header is not None:
        h.update(json.dumps({k: v for k, v in header.items() if k != "sha256"}, sort_keys=True).encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _header_and_arrays(snap: PolicySnapshot) -> tuple[dict, dict[str, np.ndarray]]:
    """The file's header (without its digest) and arrays of a snapshot."""
    arrays = {
        "X": snap.X, "Y": snap.Y, "alpha": snap.alpha, "kernel": snap.kernel,
        "nullspace_mean": np.zeros(0) if snap.nullspace_mean is None else snap.nullspace_mean,
    }
    if snap.gripper is not None:
        arrays["gripper_X"], arrays["gripper_widths"] = snap.gripper.X, snap.gripper.widths
    header = {
        "format": FORMAT, "version": VERSION if snap.gripper is None else VERSION_GRIPPER,
        "config": snap.config.to_dict(),
        "hyperparameters": dict(snap.hyperparameters), "alpha_stable": snap.alpha_stable,
        "counters": {"n_corrections": snap.n_corrections, "n_appended": snap.n_appended},
        "n_fit": snap.n_fit, "blas_threads": dict(snap.blas_threads),
    }
    if snap.gripper is not None:
        header["gripper"] = snap.gripper.config.to_dict()
    r = snap.rotation
    if r is not None:
        arrays.update(rot_X=r.X, rot_Y=r.Y, rot_alpha=r.alpha,
                      rot_reference=np.zeros(0) if r.reference is None else r.reference)
        header["rotation"] = {"n_fit": int(r.n_fit), "n_corrections": int(r.n_corrections),
                              "n_appended": int(r.n_appended)}
    header["arrays"] = {k: [str(v.dtype), list(v.shape)] for k, v in arrays.items()}
    return header, arrays


#: a new file only, never through a link, never waiting on a FIFO
_NEW_FILE = os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)


def write_snapshot(snapshot: PolicySnapshot, target) -> None:
    """Write a :class:`~ilosa.snapshot.PolicySnapshot` (:meth:`ilosa.Policy.to_snapshot`) to ``target``: an open
    binary file (written from its position), or a path (a .npz file; the suffix is not added), replaced
    atomically through a fresh random name beside it."""
    header, arrays = _header_and_arrays(snapshot)
    text = json.dumps({**header, "sha256": _digest(arrays, header)}, sort_keys=True).encode()
    if hasattr(target, "write"):
        np.savez(target, header=np.frombuffer(text, dtype=np.uint8), **arrays)
        return
    path = Path(target)
    for _ in range(8):  # 64 random bits a name: a clash is a planted file, and the next name is tried
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(8)}.tmp")
        try:
            fd = os.open(tmp, _NEW_FILE, 0o666)
        except FileExistsError:
            continue
        break
    else:
        raise OSError(f"no free temporary name beside {path}")
    try:
        os.set_blocking(fd, True)
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(f"{tmp} is not a regular file")
        with os.fdopen(fd, "wb") as fh:
            fd = -1
            np.savez(fh, header=np.frombuffer(text, dtype=np.uint8), **arrays)
        os.replace(tmp, path)
    except BaseException:
        if fd >= 0:
            os.close(fd)
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


# ------------------------------------------------------------------------------------------ reading
def _expected_shapes(header: dict, version: int) -> dict[str, tuple]:
    """Array name → shape the header's own numbers imply, refused if out of limits."""
    arrays = header.get("arrays")
    if not isinstance(arrays, dict) or "X" not in arrays or "Y" not in arrays:
        raise ModelFileError("header has no array table with X and Y")
    try:
        n = int(arrays["X"][1][0])
        d = int(arrays["Y"][1][1])
    except (TypeError, ValueError, IndexError, KeyError):
        raise ModelFileError(f"header array table is malformed: X {arrays.get('X')!r}, Y {arrays.get('Y')!r}") from None
    if not 1 <= n <= MAX_POINTS:
        raise ModelFileError(f"header claims {n} points; valid: 1 to {MAX_POINTS}")
    if not 1 <= d <= MAX_OUTPUTS:
        raise ModelFileError(f"header claims {d} outputs; valid: 1 to {MAX_OUTPUTS}")
    shapes = {"X": (n, 3), "Y": (n, d), "alpha": (n, d), "kernel": (5,)}
    ns = arrays.get("nullspace_mean", [None, [0]])
    shapes["nullspace_mean"] = (7,) if isinstance(ns, list) and len(ns) == 2 and ns[1] == [7] else (0,)
    if version == 4:
        try:
            m = int(arrays["gripper_X"][1][0])
        except (TypeError, ValueError, IndexError, KeyError):
            raise ModelFileError(f"version-4 header has no valid gripper_X entry: {arrays.get('gripper_X')!r}") from None
        if not 1 <= m <= MAX_POINTS:
            raise ModelFileError(f"header claims {m} gripper points; valid: 1 to {MAX_POINTS}")
        shapes.update({"gripper_X": (m, 3), "gripper_widths": (m,)})
    if "rotation" in header:
        try:
            m = int(arrays["rot_X"][1][0])
        except (TypeError, ValueError, IndexError, KeyError):
            raise ModelFileError(f"header array table has no valid rot_X: {arrays.get('rot_X')!r}") from None
        if not 1 <= m <= MAX_POINTS:
            raise ModelFileError(f"header claims {m} rotation points; valid: 1 to {MAX_POINTS}")
        ref = arrays.get("rot_reference", [None, [0]])
        shapes.update({"rot_X": (m, 3), "rot_Y": (m, 6), "rot_alpha": (m, 6),
                       "rot_reference": (4,) if isinstance(ref, list) and len(ref) == 2 and ref[1] == [4] else (0,)})
    if version == 1:
        try:
            r = int(arrays["pivots"][1][0])
        except (TypeError, ValueError, IndexError, KeyError):
            raise ModelFileError("version-1 header has no valid pivots entry") from None
        if not 0 <= r <= n:
            raise ModelFileError(f"header claims {r} pivots for {n} points")
        shapes.update({"L_packed": (n * (n + 1) // 2,), "pivots": (r,), "phi": (n, r), "M": (r, r), "T": (r, r)})
    return shapes


def _read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, shape: tuple, limit: int) -> np.ndarray:
    """One .npy member, refused unless it holds exactly ``shape`` (≤ ``limit`` bytes of data)."""
    with zf.open(info) as fh:
        try:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                got, fortran, dtype = np.lib.format.read_array_header_1_0(fh, max_header_size=_NPY_HEADER_MAX)
            elif version in ((2, 0), (3, 0)):
                got, fortran, dtype = np.lib.format.read_array_header_2_0(fh, max_header_size=_NPY_HEADER_MAX)
            else:
                raise ValueError(f"npy version {version}")
        except ValueError as exc:
            raise ModelFileError(f"member {info.filename}: not a valid .npy header ({exc})") from None
        if dtype.str.lstrip("<=|") not in ("f8", "i8", "u1") or dtype.byteorder == ">" or dtype.hasobject:
            raise ModelFileError(f"member {info.filename}: dtype {dtype}; valid: little-endian float64, int64, uint8")
        if tuple(got) != tuple(shape):
            raise ModelFileError(f"member {info.filename}: shape {tuple(got)}, the header implies {tuple(shape)}")
        nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if nbytes > limit or info.file_size != fh.tell() + nbytes:
            raise ModelFileError(f"member {info.filename}: {info.file_size} bytes for {nbytes} bytes of data "
                                 f"(limit {limit})")
        raw = fh.read(nbytes + 1)  # at most one byte past the declared size, whatever the compression
    if len(raw) != nbytes:
        raise ModelFileError(f"member {info.filename}: {len(raw)} bytes of data, expected {nbytes}")
    return np.frombuffer(raw, dtype=dtype).reshape(shape, order="F" if fortran else "C")


def _read_archive(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """The header dict and the arrays of a policy file, every size checked before it is read."""
    try:
        if not path.is_file():
            raise ModelFileError(f"{path}: not a regular file")
        size = os.path.getsize(path)
        with zipfile.ZipFile(path) as zf:
            members = {i.filename: i for i in zf.infolist()}
            packed = sorted(i.filename for i in members.values() if i.compress_type != zipfile.ZIP_STORED)
            if packed:  # np.savez stores members uncompressed; a compressed one could expand without bound
                raise ModelFileError(f"{path}: compressed members {packed}; valid: stored (uncompressed) members")
            if "header.npy" not in members:
                raise ModelFileError(f"{path}: no header; not an ilosa policy file")
            hinfo = members["header.npy"]
            if hinfo.file_size > MAX_HEADER_BYTES:
                raise ModelFileError(f"{path}: header member is {hinfo.file_size} bytes, limit {MAX_HEADER_BYTES}")
            with zf.open(hinfo) as fh:
                try:
                    np.lib.format.read_magic(fh)
                    hshape, _, hdtype = np.lib.format.read_array_header_1_0(fh, max_header_size=_NPY_HEADER_MAX)
                except ValueError as exc:
                    raise ModelFileError(f"{path}: header member is not a valid .npy ({exc})") from None
            if hdtype != np.uint8 or len(hshape) != 1:
                raise ModelFileError(f"{path}: header member must be a 1-D uint8 array")
            text = _read_member(zf, hinfo, hshape, MAX_HEADER_BYTES).tobytes()
            try:
                header = json.loads(text.decode())
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise ModelFileError(f"{path}: header is not valid JSON ({exc})") from None
            if not isinstance(header, dict) or header.get("format") != FORMAT:
                got = header.get("format") if isinstance(header, dict) else None
                raise ModelFileError(f"{path}: format is {got!r}, expected {FORMAT!r}")
            version = header.get("version")
            if version not in READS:
                raise ModelFileError(f"{path}: file version {version!r}, this library reads versions "
                                     f"{', '.join(map(str, READS))}")
            try:
                shapes = _expected_shapes(header, version)
            except ModelFileError as exc:
                raise ModelFileError(f"{path}: {exc}") from None
            names = {f"{k}.npy" for k in shapes} | {"header.npy"}
            if set(members) != names:
                raise ModelFileError(f"{path}: members {sorted(members)} do not match the header's {sorted(names)}")
            limit = 8 * MAX_POINTS * (MAX_POINTS + 1) // 2
            total = sum(i.file_size for i in members.values())
            if total > size:
                raise ModelFileError(f"{path}: members claim {total} bytes, more than the {size}-byte file holds")
            data = {k: _read_member(zf, members[f"{k}.npy"], s, limit) for k, s in shapes.items()}
    except ModelFileError:
        raise
    except (OSError, EOFError, zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, KeyError, RuntimeError,
            NotImplementedError) as exc:
        raise ModelFileError(f"{path}: not a readable ilosa policy file ({exc})") from None
    return header, data


def read_snapshot(path) -> PolicySnapshot:
    """Read a policy file as a snapshot (:meth:`ilosa.Policy.from_snapshot` rebuilds the policy); ModelFileError
    if it is corrupt, truncated, oversized or of another version."""
    path = Path(path)
    header, data = _read_archive(path)
    expected = header.get("arrays", {})
    if set(expected) != set(data):
        raise ModelFileError(f"{path}: arrays {sorted(data)} do not match the header's {sorted(expected)}")
    if _digest(data, header if header["version"] >= 3 else None) != header.get("sha256"):
        raise ModelFileError(f"{path}: SHA-256 mismatch (header or arrays changed), the file is corrupt")
    try:
        config = PolicyConfig.from_dict(header["config"])
        X = data["X"]
        n = X.shape[0]
        n_fit = n if header["version"] == 1 else int(header["n_fit"])
        if not 1 <= n_fit <= n:
            raise ModelFileError(f"{path}: n_fit {n_fit} outside 1..{n}")
        threads = header.get("blas_threads", {})
        if not isinstance(threads, dict) or not all(isinstance(v, int) and 1 <= v <= 4096 for v in threads.values()):
            raise ModelFileError(f"{path}: blas_threads must map library names to 1..4096, got {threads!r}")
        c = header["counters"]
        gripper = None
        if header["version"] == 4:
            gripper = GripperModel(data["gripper_X"], data["gripper_widths"], data["kernel"][1:4],
                                   GripperConfig.from_dict(header["gripper"]))
        rotation = None
        if "rotation" in header:
            rh = header["rotation"]
            m_fit = int(rh["n_fit"])
            if not 1 <= m_fit <= data["rot_X"].shape[0]:
                raise ModelFileError(f"{path}: rotation n_fit {m_fit} outside 1..{data['rot_X'].shape[0]}")
            ref = data["rot_reference"]
            rotation = RotationSnapshot(data["rot_X"], data["rot_Y"], data["rot_alpha"], m_fit,
                                        np.array(ref) if ref.size else None, int(rh["n_corrections"]),
                                        int(rh["n_appended"]))
        return PolicySnapshot(config=config, X=X, Y=data["Y"], alpha=data["alpha"], kernel=data["kernel"],
                              n_fit=n_fit,
                              nullspace_mean=np.array(data["nullspace_mean"]) if data["nullspace_mean"].size else None,
                              alpha_stable=header["alpha_stable"], hyperparameters=header.get("hyperparameters", {}),
                              n_corrections=int(c["n_corrections"]), n_appended=int(c["n_appended"]),
                              blas_threads=threads, gripper=gripper, rotation=rotation)
    except ModelFileError:
        raise
    except (IlosaError, KeyError, TypeError, ValueError, IndexError) as exc:
        raise ModelFileError(f"{path}: invalid content ({exc})") from exc
