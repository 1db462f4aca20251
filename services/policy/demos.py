"""Demonstrations as data: the raw recordings a policy was trained on, in a versioned file beside the model.

A demonstration is what the policy server sampled while recording, at the recording rate (authors:
10 Hz) by the robot's clock:

- ``t`` (T,) robot time of each sample [s], increasing;
- ``x`` (T, 3) TCP position in the robot base frame [m];
- ``q`` (T, 7) joint angles [rad] (or (T, 0) where the plant gave none);
- ``quat`` (T, 4) TCP orientation (w, x, y, z) (or (T, 0)), for ``PolicyConfig.orientation="nearest_demo"``;
- ``width`` (T,) the hand's measured width [m], where the plant has a hand (else none), for the learned
  gripper (:mod:`ilosa.gripper`).

File (``<model>.demos.npz`` beside ``<model>``, written beside then renamed): an ``.npz`` without
pickles holding ``format`` = ``"ilosa-demos"``, ``version`` (1), ``seed`` (of the training restarts),
``policy_config`` (JSON of the :class:`ilosa.PolicyConfig` trained with) and per demonstration ``i``
the arrays ``t_i``, ``x_i``, ``q_i``, ``o_i`` (orientations) and, with a hand, ``w_i`` (widths), and the **edits** made to the trained policy
since, in the order they were applied: ``edit_kind`` (E,) (0 a correction, 1 a goal mark), ``edit_x`` (E, 3)
the TCP position [m] and ``edit_feedback`` (E, 3) the attractor increment [m] (zero for a goal mark), and
where any edit is a rotation (code 2, ``orientation="learned"``) ``edit_orientation`` (E, 8) (the journal
record's ``orientation``, zeros for the other kinds) with ``edit_feedback`` its rotation [rad]; a gripper
correction is code 3 with ``edit_feedback`` (1, 0, 0) where it asked closed, (0, 0, 0) open; a file
without them has none. ``ilosa train`` (:mod:`services.train`) trains from it offline and applies the edits
(:func:`services.policy.journal.replay`, what the server's journal replay does), to the same numbers as the server.

A demonstration is refused (not trained) when it has fewer than :data:`MIN_SAMPLES` samples or its
path, the summed length of its steps ``sum_k |x_{k+1} - x_k|``, is under :data:`MIN_PATH_M`: such a
"demonstration" is the arm standing still, and trains a policy with the kernel at its bounds.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ilosa import PolicyConfig
from ilosa.errors import IlosaError

from ..datadir import replacing
from .journal import Record

FORMAT = "ilosa-demos"
VERSION = 1
#: fewest samples of a demonstration that is trained (at 10 Hz: half a second)
MIN_SAMPLES = 5
#: shortest path of a demonstration that is trained [m]
MIN_PATH_M = 0.01
#: edit kinds by their code in the file (the journal's record kinds)
EDIT_KINDS = ("correct", "goal", "rotate", "gripper")


class DemoFileError(IlosaError):
    """A demonstrations file that cannot be read or written, or holds bad data."""


@dataclass(frozen=True)
class Demonstration:
    """One recorded demonstration: ``t`` (T,) [s], ``x`` (T, 3) [m], ``q`` (T, 7) or (T, 0) [rad],
    ``quat`` (T, 4) or (T, 0) (w, x, y, z; None: none recorded), ``width`` (T,) [m] or None (no hand)."""

    t: np.ndarray
    x: np.ndarray
    q: np.ndarray
    quat: np.ndarray | None = None
    width: np.ndarray | None = None

    def __post_init__(self) -> None:
        t, x, q = (np.asarray(a, dtype=np.float64) for a in (self.t, self.x, self.q))
        n = len(t)
        o = np.zeros((n, 0)) if self.quat is None else np.asarray(self.quat, dtype=np.float64)
        if t.ndim != 1 or x.shape != (n, 3) or q.ndim != 2 or q.shape[0] != n or q.shape[1] not in (0, 7) \
                or o.ndim != 2 or o.shape[0] != n or o.shape[1] not in (0, 4):
            raise DemoFileError(f"demonstration shapes t {t.shape}, x {x.shape}, q {q.shape}, quat {o.shape}; "
                                "need (T,), (T, 3), (T, 7) or (T, 0), (T, 4) or (T, 0)")
        if not all(np.all(np.isfinite(a)) for a in (t, x, q, o)):
            raise DemoFileError("demonstration holds a non-finite number")
        if n > 1 and not np.all(np.diff(t) > 0):
            raise DemoFileError("demonstration times must increase")
        for name, a in (("t", t), ("x", x), ("q", q), ("quat", o)):
            object.__setattr__(self, name, a)
        if self.width is not None:
            w = np.asarray(self.width, dtype=np.float64)
            if w.shape != (n,) or not np.all(np.isfinite(w)) or np.any(w < 0):
                raise DemoFileError(f"demonstration widths of shape {w.shape} need ({n},), finite and >= 0 [m]")
            object.__setattr__(self, "width", w)

    @property
    def path_length(self) -> float:
        """Summed length of the steps between samples [m]."""
        return float(np.sum(np.linalg.norm(np.diff(self.x, axis=0), axis=1))) if len(self.x) > 1 else 0.0


def demonstration_problem(x: np.ndarray) -> str | None:
    """Why the positions ``x`` (T, 3) [m] are not a demonstration to train on, or None if they are."""
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    if len(x) < MIN_SAMPLES:
        return f"{len(x)} sample(s), fewer than {MIN_SAMPLES}: record for longer"
    path = float(np.sum(np.linalg.norm(np.diff(x, axis=0), axis=1)))
    if path < MIN_PATH_M:
        return (f"the arm moved {path * 1000:.1f} mm along its path, less than {MIN_PATH_M * 1000:.0f} mm: "
                "it stood still; move it while recording")
    return None


def demos_path_for(model_path: str | os.PathLike) -> Path:
    """Where the demonstrations of the model at ``model_path`` are kept: ``<model>.demos.npz``."""
    return Path(f"{model_path}.demos.npz")


def save_demos(path: str | os.PathLike, demos: list[Demonstration], config: PolicyConfig, seed: int,
               edits: Sequence[Record] = ()) -> Path:
    """Write ``demos`` (with the config and seed they were trained with, and the ``edits`` applied to the policy
    trained on them, as :class:`services.policy.journal.Record`) to ``path``, atomically."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {
        "format": np.array(FORMAT), "version": np.array(VERSION, dtype=np.int64),
        "seed": np.array(int(seed), dtype=np.int64), "n": np.array(len(demos), dtype=np.int64),
        "policy_config": np.array(json.dumps(config.to_dict(), sort_keys=True)),
    }
    for i, d in enumerate(demos):
        arrays[f"t_{i}"], arrays[f"x_{i}"], arrays[f"q_{i}"], arrays[f"o_{i}"] = d.t, d.x, d.q, d.quat
        if d.width is not None:
            arrays[f"w_{i}"] = d.width
    arrays.update(_edit_arrays(edits))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with replacing(path) as f:  # a fresh random name beside it, never a planted link or FIFO
            np.savez(f, **arrays)
    except OSError as exc:
        raise DemoFileError(f"cannot write demonstrations {path}: {exc}") from None
    return path


def _edit_arrays(edits: Sequence[Record]) -> dict[str, np.ndarray]:
    kinds = np.array([EDIT_KINDS.index(e.kind) for e in edits], dtype=np.int64)
    xs = np.array([np.asarray(e.x, dtype=np.float64) for e in edits]).reshape(len(edits), 3)
    fbs = np.array([np.array([float(bool(e.closed)), 0.0, 0.0]) if e.kind == "gripper" else
                    np.zeros(3) if e.feedback is None else np.asarray(e.feedback, dtype=np.float64)
                    for e in edits]).reshape(len(edits), 3)
    out = {"edit_kind": kinds, "edit_x": xs, "edit_feedback": fbs}
    if any(e.kind == "rotate" for e in edits):
        out["edit_orientation"] = np.array([np.zeros(8) if e.orientation is None else e.orientation
                                            for e in edits], dtype=np.float64).reshape(len(edits), 8)
    return out


def _edits_from(z) -> tuple[Record, ...]:
    if "edit_kind" not in z:
        return ()
    kinds, xs, fbs = z["edit_kind"], z["edit_x"], z["edit_feedback"]
    n = len(kinds)
    ori = z["edit_orientation"] if "edit_orientation" in z else np.zeros((n, 8))
    valid = (0, 1, 2, 3) if "edit_orientation" in z else (0, 1, 3)
    if kinds.shape != (n,) or xs.shape != (n, 3) or fbs.shape != (n, 3) or not np.all(np.isin(kinds, valid)) \
            or ori.shape != (n, 8) or not (np.all(np.isfinite(xs)) and np.all(np.isfinite(fbs))
                                         and np.all(np.isfinite(ori))):
        raise DemoFileError(f"edits of shapes {kinds.shape}, {xs.shape}, {fbs.shape} (need (E,), (E, 3), (E, 3)) "
                            f"or with a kind not in {valid}, or not finite")
    return tuple(Record(i, EDIT_KINDS[int(k)], xs[i].copy(), fbs[i].copy() if k in (0, 2) else None,
                        closed=bool(fbs[i][0]) if k == 3 else None, orientation=ori[i].copy() if k == 2 else None)
                 for i, k in enumerate(kinds))


@dataclass(frozen=True)
class DemoFile:
    """What a demonstrations file holds; ``edits`` the corrections and goal marks applied after training."""

    demos: list[Demonstration]
    config: PolicyConfig
    seed: int
    edits: tuple[Record, ...] = ()


def load_demos(path: str | os.PathLike) -> DemoFile:
    """Read a file written by :func:`save_demos`; DemoFileError naming the file and what is wrong."""
    try:
        with open(path, "rb") as f:  # numpy reads anything else as a pickle, and says so (misleading here)
            if f.read(4) != b"PK\x03\x04":
                raise DemoFileError(f"{path} is not a demonstrations file (not an .npz archive)")
        with np.load(path, allow_pickle=False) as z:
            fmt = str(z["format"]) if "format" in z else "?"
            if fmt != FORMAT:
                raise DemoFileError(f"{path} is not a demonstrations file (format {fmt!r}, need {FORMAT!r})")
            version = int(z["version"])
            if version != VERSION:
                raise DemoFileError(f"{path} has version {version}; this program reads version {VERSION}")
            n = int(z["n"])
            demos = [Demonstration(z[f"t_{i}"], z[f"x_{i}"], z[f"q_{i}"], z[f"o_{i}"] if f"o_{i}" in z else None,
                                   z[f"w_{i}"] if f"w_{i}" in z else None)
                     for i in range(n)]
            config = PolicyConfig.from_dict(json.loads(str(z["policy_config"])))
            seed = int(z["seed"])
            edits = _edits_from(z)
    except DemoFileError as exc:
        raise DemoFileError(f"{path}: {exc}" if str(path) not in str(exc) else str(exc)) from None
    except IlosaError as exc:
        raise DemoFileError(f"{path}: {exc}") from None
    except (OSError, KeyError, ValueError) as exc:
        raise DemoFileError(f"cannot read demonstrations {path}: {exc}") from None
    return DemoFile(demos, config, seed, edits)
