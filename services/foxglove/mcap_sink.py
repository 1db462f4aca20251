"""An MCAP file that the standard reader opens at every moment, even after the writing process was killed.

Foxglove's :class:`foxglove.mcap.MCAPWriter` (``foxglove-sdk`` 0.30.3, ``open_mcap`` accepts a file-like
object with ``write``/``seek``/``flush``; ``python/foxglove-sdk/python/foxglove/_foxglove_py/mcap.pyi`` at
foxglove/foxglove-sdk ca8a1ced) writes into a :class:`CrashSafeFile`. That object keeps what the writer hands
it in memory and puts it on disk only in :meth:`CrashSafeFile.commit`, which the owner calls right after
``MCAPWriter.flush()`` (the writer has then finished its chunk, so the bytes end on a record boundary):

- one ``pwrite`` at the end of the committed bytes puts the new records there, followed by a provisional
  trailer ``DataEnd(crc 0) + Footer(summary_start 0) + magic``;
- the next commit writes over that trailer (the new bytes are always longer than it).

A footer whose ``summary_start`` is 0 says "no summary": ``mcap.reader.make_reader`` (mcap 1.6,
``SeekingReader.iter_messages``) then streams the file from the start, so everything committed is read back.
A SIGKILL between commits loses only the messages since the last commit; one that lands inside the single
``pwrite`` of a commit (microseconds for a few tens of kB) may tear that commit. After :meth:`finish` the file
is the writer's own, complete one, with chunk indexes and statistics.

The writer is opened with ``disable_seeking=True``: it never seeks except ``seek(0, SEEK_CUR)``.
"""

from __future__ import annotations

import io
import os
import threading
from pathlib import Path

from mcap.data_stream import RecordBuilder
from mcap.records import DataEnd, Footer

from ilosa.errors import ConfigError

MAGIC = b"\x89MCAP0\r\n"


def provisional_trailer() -> bytes:
    """``DataEnd`` + a ``Footer`` announcing no summary + the closing magic, as the mcap package writes them."""
    rb = RecordBuilder()
    DataEnd(data_section_crc=0).write(rb)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(rb)
    rb.write(MAGIC)
    return bytes(rb.end())


_TRAILER = provisional_trailer()


class CrashSafeFile(io.RawIOBase):
    """A write-only, append-only file for an MCAP writer; readable by the standard reader after every commit."""

    def __init__(self, path: str | Path) -> None:
        super().__init__()
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        except OSError as exc:
            raise ConfigError(f"cannot write recording {self.path}: {exc.strerror}") from None
        self._committed = 0
        self._pending = bytearray()
        self._lock = threading.Lock()
        self.commits = 0

    # -- what the writer calls -----------------------------------------------------------------------
    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True  # tell() only; see seek()

    def write(self, data) -> int:  # type: ignore[override]
        with self._lock:
            self._pending += data
        return len(data)

    def tell(self) -> int:
        with self._lock:
            return self._committed + len(self._pending)

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        """Only the no-op seeks a writer with ``disable_seeking`` makes; anything else is a bug."""
        here = self.tell()
        target = offset if whence == io.SEEK_SET else here + offset if whence == io.SEEK_CUR else None
        if target != here:
            raise io.UnsupportedOperation(f"CrashSafeFile is append-only (seek {offset}, {whence} at {here})")
        return here

    def flush(self) -> None:
        """Nothing: bytes reach the disk in :meth:`commit`, at a record boundary the owner vouches for."""

    # -- what the owner calls ------------------------------------------------------------------------
    def commit(self, final: bool = False) -> int:
        """Write the pending bytes, then (unless ``final``) the provisional trailer; returns bytes committed."""
        with self._lock:
            return self._commit(final)

    def _commit(self, final: bool) -> int:
        if self._fd < 0:
            return 0
        n = len(self._pending)
        if n == 0 and not final:
            return 0
        data = bytes(self._pending) + (b"" if final else _TRAILER)
        view, at = memoryview(data), self._committed
        while view:
            done = os.pwrite(self._fd, view, at)
            view, at = view[done:], at + done
        self._committed += n
        self._pending.clear()
        if final:
            os.ftruncate(self._fd, self._committed)
        self.commits += 1
        return n

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1
        super().close()
