"""An append-only journal of the feedback a policy server applied, so corrections survive a crash.

A saved model file is the *base*; the journal holds every feedback input applied to it since, in
order. Loading the base and calling the same :class:`ilosa.Policy` methods with the same arguments in
the same order rebuilds, bit for bit, the policy the server had (``Policy.correct`` and
``Policy.mark_goal`` are deterministic). Pure file I/O: no Zenoh, no clock.

File format, version 1 (big-endian)::

    magic   8 bytes  b"ILOSAJL1"
    frame   header:  {"format": "ilosa-journal", "version": 1,
                      "base_sha256": hex SHA-256 of the base model file's bytes,
                      "base_path": the path it was saved to (informative only)}
    frame   record:  {"seq": 0, "kind": "correct", "x": [3 floats, m], "feedback": [3 floats, m]}
    frame   record:  {"seq": 1, "kind": "goal", "x": [3 floats, m]}
    frame   record:  {"seq": 2, "kind": "gripper", "x": [3 floats, m], "closed": bool}
    frame   record:  {"seq": 3, "kind": "rotate", "x": [3 floats, m], "feedback": [3 floats, rad],
                      "orientation": [8 floats: the TCP orientation wxyz, then the held one (zeros: none)]}
    ...

    frame = length (uint32, payload bytes) | CRC-32 of the payload (uint32) | payload (msgpack map)

A ``gripper`` record is a gripper correction (:meth:`ilosa.Policy.correct_gripper`: the hand asked closed or
open at x); a reader from before it existed refuses such a journal as corrupt rather than skipping it.
Floats are msgpack float64, so positions and increments come back bit-identical. ``seq`` counts the
records from 0 without gaps. A crash in the middle of writing leaves at most the last frame short or
with a wrong CRC; a reader drops that *torn tail* (and a writer reopening the file truncates it). It is
a torn tail only if what follows the last good frame is shorter than one record frame
(:data:`MAX_RECORD_FRAME` bytes) and holds no intact frame, or is all zeros. Anything else (a bad frame
followed by a good one, a length field flipped so that the rest of the file looks like one long torn
frame, a bad record, a gap in ``seq``) is corruption: :class:`JournalCorrupt`, which carries the intact
records before the damage. The file itself is never cut there; :func:`quarantine` copies it aside.

Durability: each record is handed to the operating system with one ``os.write`` before the correction
is applied. Without ``fsync`` (the default) a record then survives a crash of the process (SIGKILL,
a segfault, an exception) because it is in the kernel's page cache, but not a power loss or a kernel
crash. With ``fsync=True`` every record is also forced to the disk before the call returns, so it
survives a power loss too, at the cost of one disk flush (milliseconds on many disks) per correction.
"""

from __future__ import annotations

import hashlib
import logging
import os
import stat
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from ilosa.errors import IlosaError

from ..datadir import replacing

log = logging.getLogger("ilosa.journal")

MAGIC = b"ILOSAJL1"
FORMAT = "ilosa-journal"
VERSION = 1
KINDS = ("correct", "goal", "gripper", "rotate")
_FRAME = struct.Struct(">II")  # payload length, CRC-32 of the payload
MAX_FRAME = 1 << 16  # bytes; a record is under 100 bytes, a header under 1 KiB
#: longest record frame a writer makes [bytes]: header 8 + a msgpack map of seq, kind, two float64 triples and
#: (a rotation) eight more floats
MAX_RECORD_FRAME = 224


class JournalError(IlosaError):
    """A journal file is unreadable, corrupt, of another version, or for another base model."""


class JournalCorrupt(JournalError):
    """A journal damaged before its last record. ``contents``: its intact records before the damage
    (None when the header itself is damaged)."""

    def __init__(self, message: str, contents: "JournalContents | None" = None) -> None:
        super().__init__(message)
        self.contents = contents


@dataclass(frozen=True)
class Record:
    """One applied feedback input.

    seq: position in the journal, from 0.
    kind: ``correct`` (a teleoperated attractor increment), ``goal`` (a goal mark) or ``rotate`` (a teleoperated
      rotation of the learned orientation, ``PolicyConfig(orientation="learned")``, :mod:`ilosa.rotation`).
    x: (3,) measured TCP position where it was applied [m].
    feedback: (3,) attractor increment [m] for ``correct``, rotation [rad] for ``rotate``; None for ``goal`` and
      ``gripper``.
    closed: the state a ``gripper`` correction asked for (True closed, False open); None for the others.
    orientation: for ``rotate``, (8,): the measured TCP orientation (4,) wxyz, then the orientation held since
      execution started (4,), zeros where there was none; None otherwise.
    """

    seq: int
    kind: str
    x: np.ndarray
    feedback: np.ndarray | None = None
    closed: bool | None = None
    orientation: np.ndarray | None = None


@dataclass(frozen=True)
class JournalContents:
    """What :func:`read_journal` found.

    base_sha256, base_path: the header's base model.
    records: the intact records, in order.
    valid_bytes: length of the intact prefix of the file [bytes]; torn_bytes: what follows it.
    """

    base_sha256: str
    base_path: str
    records: tuple[Record, ...]
    valid_bytes: int
    torn_bytes: int


def file_digest(path) -> str:
    """Hex SHA-256 of the bytes of the file at ``path`` (a model file: the journal's base), or of an open
    binary file read from its start."""
    h = hashlib.sha256()
    try:
        if hasattr(path, "read"):
            path.seek(0)
            for block in iter(lambda: path.read(1 << 20), b""):
                h.update(block)
            return h.hexdigest()
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    except OSError as exc:
        raise JournalError(f"cannot read base model {path}: {exc}") from exc
    return h.hexdigest()


def _vector(value: Any, name: str) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise JournalError(f"{name} must be 3 finite numbers [m], got {value!r}")
    return v


def _frame(payload: dict) -> bytes:
    body = msgpack.packb(payload, use_bin_type=True)
    return _FRAME.pack(len(body), zlib.crc32(body)) + body


def _encode(record: Record) -> bytes:
    fields: dict[str, Any] = {"seq": record.seq, "kind": record.kind, "x": [float(v) for v in record.x]}
    if record.kind in ("correct", "rotate"):
        fields["feedback"] = [float(v) for v in record.feedback]
    elif record.kind == "gripper":
        fields["closed"] = bool(record.closed)
    if record.kind == "rotate":
        fields["orientation"] = [float(v) for v in record.orientation]
    return _frame(fields)


def _orientation(value: Any, name: str) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.shape != (8,) or not np.all(np.isfinite(v)) or not np.linalg.norm(v[:4]) > 0.5:
        raise JournalError(f"{name} must be 8 finite numbers (two quaternions wxyz, the first unit), got {value!r}")
    return v


def _decode_record(payload: Any, where: str) -> Record:
    if not isinstance(payload, dict) or payload.get("kind") not in KINDS:
        raise JournalError(f"{where}: not a record (kind must be one of {', '.join(KINDS)})")
    kind = payload["kind"]
    extra = {"correct": {"feedback"}, "gripper": {"closed"}, "rotate": {"feedback", "orientation"}}.get(kind, set())
    expected = {"seq", "kind", "x"} | extra
    if set(payload) != expected:
        raise JournalError(f"{where}: fields {sorted(payload)}, expected {sorted(expected)}")
    seq = payload["seq"]
    if not isinstance(seq, int) or isinstance(seq, bool):
        raise JournalError(f"{where}: seq {seq!r} is not an integer")
    fb = _vector(payload["feedback"], f"{where} feedback") if kind in ("correct", "rotate") else None
    closed = payload.get("closed")
    if kind == "gripper" and not isinstance(closed, bool):
        raise JournalError(f"{where}: closed {closed!r} is not true or false")
    ori = _orientation(payload["orientation"], f"{where} orientation") if kind == "rotate" else None
    return Record(seq, kind, _vector(payload["x"], f"{where} x"), fb, closed, ori)


def _frames(data: bytes, start: int):
    """Yield (offset, payload bytes or None for a bad frame, end) from ``start``; stops at the first bad frame."""
    pos = start
    while pos < len(data):
        if len(data) - pos < _FRAME.size:
            yield pos, None, len(data)
            return
        length, crc = _FRAME.unpack_from(data, pos)
        end = pos + _FRAME.size + length
        body = data[pos + _FRAME.size:end]
        if not 0 < length <= MAX_FRAME or end > len(data) or zlib.crc32(body) != crc:
            yield pos, None, min(end, len(data)) if 0 < length <= MAX_FRAME else pos + _FRAME.size
            return
        yield pos, body, end
        pos = end


def _intact_frame_after(data: bytes, start: int) -> bool:
    """Whether any offset after ``start`` begins a frame whose length is plausible and whose CRC matches."""
    for pos in range(start + 1, len(data) - _FRAME.size + 1):
        length, crc = _FRAME.unpack_from(data, pos)
        end = pos + _FRAME.size + length
        if 0 < length <= MAX_FRAME and end <= len(data) and zlib.crc32(data[pos + _FRAME.size:end]) == crc:
            return True
    return False


def _read_regular(path: Path) -> bytes:
    """The bytes of the regular file at ``path``; OSError for anything else (a FIFO is never waited on)."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    with os.fdopen(fd, "rb") as fh:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(f"{path.name} is not a regular file")
        os.set_blocking(fd, True)
        return fh.read()


def read_journal(path: str | os.PathLike) -> JournalContents:
    """Read and check a journal file; a torn last frame is ignored (and counted in ``torn_bytes``).

    Raises JournalError when the file is unreadable or not a version-1 journal, and JournalCorrupt
    (a JournalError) when it is damaged anywhere but in a torn last record (see the module docstring).
    """
    path = Path(path)
    try:
        data = _read_regular(path)
    except OSError as exc:
        raise JournalError(f"cannot read journal {path}: {exc}") from exc
    if data[:len(MAGIC)] != MAGIC:
        raise JournalError(f"{path}: not an ilosa journal (starts with {data[:len(MAGIC)]!r}, "
                           f"expected {MAGIC!r})")
    frames = _frames(data, len(MAGIC))
    first = next(frames, None)
    if first is None or first[1] is None:
        raise JournalCorrupt(f"{path}: the header frame is missing or damaged")
    try:
        header = msgpack.unpackb(first[1], raw=False)
    except (ValueError, TypeError, msgpack.UnpackException) as exc:
        raise JournalError(f"{path}: the header is not msgpack ({exc})") from exc
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise JournalError(f"{path}: header format {header.get('format') if isinstance(header, dict) else None!r},"
                           f" expected {FORMAT!r}")
    if header.get("version") != VERSION:
        raise JournalError(f"{path}: journal version {header.get('version')!r}, this reads version {VERSION}")
    base = header.get("base_sha256")
    if not isinstance(base, str) or len(base) != 64:
        raise JournalError(f"{path}: header base_sha256 {base!r} is not a hex SHA-256")
    records: list[Record] = []
    valid = first[2]

    def corrupt(why: str) -> JournalCorrupt:
        prefix = JournalContents(base, str(header.get("base_path", "")), tuple(records), valid, len(data) - valid)
        return JournalCorrupt(f"{path}: {why}; the journal is corrupt after {len(records)} intact record(s) "
                              f"(not a torn last write)", prefix)

    for pos, body, end in frames:
        if body is None:
            rest = data[pos:]
            if any(rest) and (len(rest) > MAX_RECORD_FRAME or _intact_frame_after(data, pos)):
                raise corrupt(f"damaged frame at byte {pos} with {len(rest)} bytes from there")
            break  # a torn last write, or the zero-filled tail a power loss can leave
        try:
            payload = msgpack.unpackb(body, raw=False)
            rec = _decode_record(payload, f"byte {pos}")
        except (ValueError, TypeError, msgpack.UnpackException, JournalError) as exc:
            raise corrupt(f"frame at byte {pos} is not a record ({exc})") from None
        if rec.seq != len(records):
            raise corrupt(f"record seq {rec.seq} at byte {pos}, expected {len(records)}")
        records.append(rec)
        valid = end
    return JournalContents(base, str(header.get("base_path", "")), tuple(records), valid, len(data) - valid)


def quarantine(path: str | os.PathLike) -> Path:
    """Copy the journal at ``path`` aside, byte for byte, to ``<path>.corrupt-<first 12 hex of its SHA-256>``.

    The original stays where it is; the copy is what a person inspects or recovers from later.
    """
    path = Path(path)
    try:
        data = _read_regular(path)
        copy = path.with_name(f"{path.name}.corrupt-{hashlib.sha256(data).hexdigest()[:12]}")
        if not copy.exists():
            with replacing(copy) as fh:  # a fresh random name: nothing planted is opened
                fh.write(data)
    except OSError as exc:
        raise JournalError(f"cannot copy the corrupt journal {path} aside: {exc}") from exc
    return copy


class Journal:
    """An open journal, appending records for one base model. Use :meth:`create` or :meth:`resume`.

    path: the journal file. fsync: force every record to the disk (see the module docstring).
    """

    def __init__(self, path: Path, fd: int, base_sha256: str, next_seq: int, fsync: bool) -> None:
        self.path, self._fd, self.base_sha256, self.next_seq, self.fsync = path, fd, base_sha256, next_seq, fsync

    @classmethod
    def create(cls, path: str | os.PathLike, base_path: str | os.PathLike, fsync: bool = False,
               base_digest: str | None = None) -> "Journal":
        """Start an empty journal against the model file ``base_path``, replacing ``path`` atomically.

        base_digest: the file's SHA-256 when the caller has it already (None: read the file)."""
        path = Path(path)
        digest = base_digest or file_digest(base_path)
        header = _frame({"format": FORMAT, "version": VERSION, "base_sha256": digest, "base_path": str(base_path)})
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with replacing(path) as fh:  # a fresh random name beside it (services.datadir)
                fh.write(MAGIC + header)
                fh.flush()
                if fsync:
                    os.fsync(fh.fileno())
            if fsync:
                _fsync_dir(path.parent)
            fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_NOFOLLOW | os.O_NONBLOCK)
        except OSError as exc:
            raise JournalError(f"cannot create journal {path}: {exc}") from exc
        return cls(path, fd, digest, 0, fsync)

    @classmethod
    def resume(cls, path: str | os.PathLike, contents: JournalContents, fsync: bool = False) -> "Journal":
        """Reopen a journal read with :func:`read_journal` for appending, cutting off its torn tail."""
        path = Path(path)
        try:
            fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_NONBLOCK)
            if contents.torn_bytes:
                os.ftruncate(fd, contents.valid_bytes)
                log.warning("journal %s: dropped a torn last record (%d bytes)", path, contents.torn_bytes)
        except OSError as exc:
            raise JournalError(f"cannot reopen journal {path}: {exc}") from exc
        return cls(path, fd, contents.base_sha256, len(contents.records), fsync)

    def record_correction(self, x, feedback) -> None:
        """Append a correction: feedback (3,) [m] applied at x (3,) [m]. Call it before applying it."""
        self._append(Record(self.next_seq, "correct", _vector(x, "x"), _vector(feedback, "feedback")))

    def record_rotation(self, x, rotation, quat, held=None) -> None:
        """Append a rotation (3,) [rad] applied at x (3,) [m] with the TCP orientation ``quat`` (4,) and the held
        one ``held`` (4,) or None. Call it before applying it."""
        ori = np.r_[np.asarray(quat, dtype=float), np.zeros(4) if held is None else np.asarray(held, dtype=float)]
        self._append(Record(self.next_seq, "rotate", _vector(x, "x"), _vector(rotation, "rotation"),
                            orientation=_orientation(ori, "orientation")))

    def record_goal(self, x) -> None:
        """Append a goal mark at x (3,) [m]. Call it before applying it."""
        self._append(Record(self.next_seq, "goal", _vector(x, "x")))

    def record_gripper(self, x, closed: bool) -> None:
        """Append a gripper correction at x (3,) [m] to the state ``closed``. Call it before applying it."""
        if not isinstance(closed, bool):
            raise JournalError(f"closed must be True or False, got {closed!r}")
        self._append(Record(self.next_seq, "gripper", _vector(x, "x"), closed=closed))

    def _append(self, record: Record) -> None:
        if self._fd < 0:
            raise JournalError(f"journal {self.path} is closed")
        data = memoryview(_encode(record))
        try:
            while data:  # one write for a small frame on a regular file; the loop covers short writes
                data = data[os.write(self._fd, data):]
            if self.fsync:
                os.fsync(self._fd)
        except OSError as exc:
            raise JournalError(f"cannot append to journal {self.path}: {exc}") from exc
        self.next_seq += 1

    def write(self, record: Record) -> None:
        """Append a copy of ``record`` (read from another journal) under this journal's own numbering."""
        if record.kind == "correct":
            self.record_correction(record.x, record.feedback)
        elif record.kind == "gripper":
            self.record_gripper(record.x, record.closed)
        elif record.kind == "rotate":
            held = record.orientation[4:]
            self.record_rotation(record.x, record.feedback, record.orientation[:4], held if np.any(held) else None)
        else:
            self.record_goal(record.x)

    def move_to(self, path: str | os.PathLike) -> None:
        """Rename this journal onto ``path`` (atomically, replacing what is there); it stays open for appending."""
        path = Path(path)
        try:
            os.replace(self.path, path)
            if self.fsync:
                _fsync_dir(path.parent)
        except OSError as exc:
            raise JournalError(f"cannot move journal {self.path} to {path}: {exc}") from exc
        self.path = path

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def replay(policy, records) -> int:
    """Apply ``records`` to ``policy`` (an :class:`ilosa.Policy`) in order; returns how many were applied."""
    for rec in records:
        try:
            if rec.kind == "correct":
                policy.correct(rec.x, rec.feedback)
            elif rec.kind == "gripper":
                policy.correct_gripper(rec.x, rec.closed)
            elif rec.kind == "rotate":
                if policy.rotation is None:
                    raise IlosaError("the policy learns no orientation (its config's orientation is "
                                     f"{policy.config.orientation!r}, not 'learned')")
                held = rec.orientation[4:]
                policy.rotation.correct(rec.x, rec.feedback, rec.orientation[:4], held if np.any(held) else None)
            else:
                policy.mark_goal(rec.x)
        except IlosaError as exc:
            raise JournalError(f"journal record {rec.seq} ({rec.kind}) cannot be applied: {exc}") from exc
    return len(records)
