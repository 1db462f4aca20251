"""The policy file format, version 1 (no pickle).

A NumPy ``.npz`` archive (read with ``allow_pickle=False``) holding plain float64/int64
arrays and one uint8 array ``header``, the UTF-8 JSON text

    {"format": "ilosa-policy", "version": 1,
     "config": {...PolicyConfig.to_dict()...},
     "hyperparameters": {...}, "alpha_stable": float, "counters": {"n_corrections", "n_appended"},
     "arrays": {name: [dtype, shape]}, "sha256": hex digest}

Arrays: X (n, 3) inputs [m]; Y (n, d) targets (Δx [m], K − K_mean [N/m], q − q̄ [rad]);
alpha (n, d) = (K+σ²I)⁻¹Y; L_packed (n(n+1)/2,) lower Cholesky factor, row-major
``tril_indices`` order; kernel (5,) = [s², l_x, l_y, l_z, σn²]; pivots (r,), phi (n, r),
M (r, r), T (r, r) the low-rank variance cache; nullspace_mean (7,) or (0,) without null space.
The SHA-256 runs over, for each array name in sorted order, the name, dtype, shape and
raw bytes. The factorisation is stored (not recomputed) so a loaded policy predicts
bit-identically to the saved one; the file is O(n²) in size (about 100 MB at n = 5000).
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from pathlib import Path

import numpy as np

from .config import PolicyConfig
from .errors import IlosaError, ModelFileError
from .gp import GaussianProcess
from .lowrank import LowRankVariance

FORMAT = "ilosa-policy"
VERSION = 1


def _digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_policy(policy, path) -> None:
    """Write ``policy`` to ``path`` (a .npz file; the suffix is not added)."""
    g = policy.gp
    lr = policy._lr
    n = g.n
    arrays = {
        "X": g.X, "Y": g.Y, "alpha": g.alpha,
        "L_packed": g.L[np.tril_indices(n)],
        "kernel": np.r_[g.signal_variance, g.lengthscales, g.noise_variance],
        "pivots": lr.pivots.astype(np.int64), "phi": lr.phi, "M": lr.M, "T": lr.T,
        "nullspace_mean": np.zeros(0) if policy._q_mean is None else policy._q_mean,
    }
    header = {
        "format": FORMAT, "version": VERSION, "config": policy.config.to_dict(),
        "hyperparameters": policy.hyperparameters, "alpha_stable": policy.stabilising_gain,
        "counters": {"n_corrections": policy.n_corrections, "n_appended": policy.n_appended},
        "arrays": {k: [str(v.dtype), list(v.shape)] for k, v in arrays.items()},
        "sha256": _digest(arrays),
    }
    text = json.dumps(header, sort_keys=True).encode()
    with open(Path(path), "wb") as fh:
        np.savez(fh, header=np.frombuffer(text, dtype=np.uint8), **arrays)


def load_policy(path):
    """Read a policy file; ModelFileError if it is corrupt, truncated or of another version."""
    from .policy import Policy

    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise ModelFileError(f"{path}: not a readable ilosa policy file ({exc})") from exc
    if "header" not in data:
        raise ModelFileError(f"{path}: no header; not an ilosa policy file")
    try:
        header = json.loads(data.pop("header").tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{path}: header is not valid JSON ({exc})") from exc
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise ModelFileError(f"{path}: format is {header.get('format') if isinstance(header, dict) else None!r}, "
                             f"expected {FORMAT!r}")
    if header.get("version") != VERSION:
        raise ModelFileError(f"{path}: file version {header.get('version')!r}, this library reads version {VERSION}")
    expected = header.get("arrays", {})
    if set(expected) != set(data):
        raise ModelFileError(f"{path}: arrays {sorted(data)} do not match the header's {sorted(expected)}")
    if _digest(data) != header.get("sha256"):
        raise ModelFileError(f"{path}: SHA-256 mismatch, the file is corrupt")
    try:
        config = PolicyConfig.from_dict(header["config"])
        s2, lx, ly, lz, sn2 = (float(v) for v in data["kernel"])
        gp = GaussianProcess([lx, ly, lz], s2, sn2, config.jitter)
        X, Y, alpha = data["X"], data["Y"], data["alpha"]
        n = X.shape[0]
        if X.shape != (n, 3) or Y.shape[0] != n or alpha.shape != Y.shape or data["L_packed"].shape != (n * (n + 1) // 2,):
            raise ModelFileError(f"{path}: inconsistent array shapes")
        L = np.zeros((n, n), order="F")  # the layout ilosa.gp keeps
        L[np.tril_indices(n)] = data["L_packed"]
        gp.X, gp.Y, gp.alpha, gp.L = X, Y, alpha, L
        lr = LowRankVariance.from_arrays(gp, config.lowrank_tolerance, data["pivots"], data["phi"], data["M"], data["T"])
        q_mean = data["nullspace_mean"] if data["nullspace_mean"].size else None
        c = header["counters"]
        return Policy(gp, config, q_mean, lowrank=lr, alpha_stable=float(header["alpha_stable"]),
                      n_corrections=int(c["n_corrections"]), n_appended=int(c["n_appended"]))
    except ModelFileError:
        raise
    except (IlosaError, KeyError, TypeError, ValueError, IndexError) as exc:
        raise ModelFileError(f"{path}: invalid content ({exc})") from exc
