"""The one place a remote request may name a file: a data directory the user configured (``--data-dir``).

A control request (``policy/ctl/save``, ``policy/ctl/load``, ``sim/ctl/render``) names a file by a
*relative* path such as ``model.npz`` or ``run1/scene.png``. :meth:`DataDir.target` (for writing) and
:meth:`DataDir.source` (for reading) turn it into a path inside the directory, or refuse it with a
:class:`DataPathError` whose one-line message names the request's own words and nothing of the file
system (not the directory's location, not whether some other file exists).

The rule, for a name ``p`` and the directory's real path ``R``:

- ``p`` is a string of 1..255 characters, relative (no leading ``/``, ``\\`` or drive), and every
  ``/``-separated part matches ``[A-Za-z0-9_][A-Za-z0-9._-]*`` (so no ``..``, no ``.``, no hidden
  files, no empty parts), at most 8 parts;
- the suffix is one the verb allows (``.npz`` for models, ``.png`` for pictures);
- ``realpath(R/p)`` lies inside ``R``: a symbolic link that leads out of the directory is refused;
- the file, if it exists, is a regular file: a FIFO, socket, device or directory is refused, so
  opening it never blocks. A source must exist.

Temporary files (:func:`create_temp`, :func:`replacing`): every file the services write and then rename
into place is first created under a fresh random name beside its target, with
``O_CREAT | O_EXCL | O_NOFOLLOW | O_NONBLOCK``: an existing name (a symbolic link, a FIFO, a file
someone planted) is never opened, so a write can be neither redirected out of the directory nor
blocked; the name is then ``os.replace``-d onto the target (a link there is replaced, not followed).

Paths given on a service's own command line (``--model``, ``--load``, ``--out``) are the local
user's choice and are not confined.
"""

from __future__ import annotations

import os
import re
import secrets
import stat
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO, Iterator

from ilosa.errors import ConfigError

#: the default data directory, relative to the working directory
DEFAULT = "out"
_PART = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9._-]*$")
MAX_NAME = 255
MAX_PARTS = 8
#: how a temporary file is opened: a new file only, never through a link, never waiting on a FIFO
TEMP_FLAGS = os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
#: random names tried before giving up (each is 64 random bits: a clash is a planted file, not chance)
TEMP_TRIES = 8


class DataPathError(ConfigError):
    """A remote request named a path that is not a regular file inside the data directory."""


class DataDir:
    """A directory that remote requests may read and write in.

    root: the directory (created on the first write); resolved once, here.
    """

    def __init__(self, root: str | os.PathLike = DEFAULT) -> None:
        self.root = Path(os.path.realpath(os.fspath(root)))

    def __repr__(self) -> str:
        return f"DataDir({str(self.root)!r})"

    def _refuse(self, name: object, why: str) -> DataPathError:
        if not isinstance(name, str):
            shown = f"of type {type(name).__name__}"
        else:
            shown = repr(name) if len(name) <= 80 else repr(name[:40]) + "..."  # the request's own words
        return DataPathError(f"path {shown} refused: {why}")

    def _inside(self, name: object, suffixes: tuple[str, ...]) -> Path:
        if not isinstance(name, str) or not 0 < len(name) <= MAX_NAME:
            raise self._refuse(name, f"give a relative file name of 1 to {MAX_NAME} characters")
        parts = name.split("/")
        if len(parts) > MAX_PARTS or not all(_PART.match(p) for p in parts):
            raise self._refuse(name, "give a relative path inside the data directory: parts of letters, "
                                     "digits, '_', '-' and '.', not starting with '.', no '..'")
        if suffixes and not name.endswith(suffixes):
            raise self._refuse(name, f"the file name must end in {' or '.join(suffixes)}")
        path = self.root.joinpath(*parts)
        real = Path(os.path.realpath(path))
        if real != self.root and self.root not in real.parents:
            raise self._refuse(name, "not a regular file inside the data directory")
        return real

    def target(self, name: object, suffixes: tuple[str, ...] = ()) -> Path:
        """The path to write ``name`` to; its parent folders are created inside the directory.

        Refused: anything the module's rule refuses, and an existing file that is not regular.
        Write to a temporary name beside it and ``os.replace`` it into place (a link is then
        replaced, never followed).
        """
        path = self._inside(name, suffixes)
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            st = None
        except OSError:
            raise self._refuse(name, "not a regular file inside the data directory") from None
        if st is not None and not stat.S_ISREG(st.st_mode):
            raise self._refuse(name, "not a regular file inside the data directory")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError:
            raise self._refuse(name, "its folder cannot be created in the data directory") from None
        if Path(os.path.realpath(path.parent)) != path.parent:  # a folder swapped for a link meanwhile
            raise self._refuse(name, "not a regular file inside the data directory")
        return path

    def source(self, name: object, suffixes: tuple[str, ...] = ()) -> Path:
        """The path of the existing regular file ``name`` to read; refused if there is none."""
        path = self._inside(name, suffixes)
        try:
            st = os.stat(path)
        except OSError:
            st = None
        if st is None or not stat.S_ISREG(st.st_mode):
            raise self._refuse(name, "not a regular file inside the data directory")
        return path



def temp_name(beside: Path) -> Path:
    """A fresh random hidden name in ``beside``'s folder: ``.<name>.<16 hex>.tmp<suffix>`` (the suffix kept,
    so that writers that pick a format by it still do)."""
    return beside.with_name(f".{beside.name}.{secrets.token_hex(8)}.tmp{beside.suffix}")


def create_temp(beside: str | os.PathLike, mode: int = 0o666) -> tuple[BinaryIO, Path]:
    """A new, empty regular file under a random name beside ``beside``, open for writing and reading: (file, path).

    Opened with :data:`TEMP_FLAGS`, so no existing name is ever opened; a name that exists already is
    skipped (at most :data:`TEMP_TRIES` tried). ``mode`` is masked by the umask, as for ``open``. The
    caller writes, closes and ``os.replace``-s it onto ``beside``, or unlinks it (:func:`discard`).
    OSError if the folder is not writable or every name tried exists.
    """
    beside = Path(beside)
    for _ in range(TEMP_TRIES):
        tmp = temp_name(beside)
        try:
            fd = os.open(tmp, TEMP_FLAGS, mode)
        except FileExistsError:
            continue
        try:
            os.set_blocking(fd, True)  # a regular file: writes never wait anyway; the flag only guarded the open
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise OSError(f"{tmp.name} is not a regular file")
            return os.fdopen(fd, "w+b"), tmp
        except BaseException:
            os.close(fd)
            raise
    raise OSError(f"no free temporary name beside {beside.name} in {TEMP_TRIES} tries")


def discard(tmp: Path | None) -> None:
    """Remove a temporary file of :func:`create_temp` if it is still there (never follows a link)."""
    if tmp is not None:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass


@contextmanager
def replacing(path: str | os.PathLike, mode: int = 0o666) -> Iterator[BinaryIO]:
    """Write ``path`` atomically: yields a file on a fresh temporary name beside it (:func:`create_temp`);
    when the block ends without error the file is closed and renamed onto ``path``, else removed."""
    fh, tmp = create_temp(path, mode)
    try:
        with fh:
            yield fh
        os.replace(tmp, path)
        tmp = None
    finally:
        discard(tmp)
