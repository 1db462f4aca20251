"""The policy server's model store: the model file, the journal of corrections against it, the demonstrations.

The model is saved (atomically: written beside, then renamed) on ``save``, after training when ``--model``
is given, and at shutdown. Every correction and goal mark is written to an append-only journal
(``--journal``, default ``<model>.journal``; :mod:`.journal`) before it is applied, against the last saved
or loaded model file (its *base*); every save, load or training starts the journal afresh against the new
base. Started with ``--load M``, the server replays a journal whose base is M (:func:`open_journal`), so a
server killed at any moment comes back with every applied correction, a save's included (the journal against
the new file is written beside the old one before the file is renamed into place, :meth:`ModelStore._saved`,
and taken at start-up if the kill came between the two renames, :func:`take_staged`). A journal for another model, or one
not replayed because ``--load`` was not given, is never applied and never overwritten: the server warns and
writes no journal in that run. The demonstrations the model was trained on are kept beside it
(:mod:`.demos`), with the edits made since.

:class:`ModelStore` runs on the server's control thread. Under the realtime clock it is handed the
server's background runner: a save copies the policy (O(n)) and writes it off the control thread, a load
reads and checks the file there; the file is renamed into place, and the policy installed, back on the
control thread. ``save`` and ``load`` requests name files inside ``--data-dir`` only
(:class:`services.datadir.DataDir`).
"""

from __future__ import annotations

import logging
import os
import stat
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ilosa import Policy, PolicyConfig
from ilosa.errors import ConfigError, IlosaError
from ilosa.model_file import write_snapshot

from ..datadir import DataDir, create_temp, discard
from ..session import Reply
from .config import ServerConfig
from .demos import DemoFileError, demos_path_for, load_demos, save_demos
from .journal import Journal, JournalCorrupt, JournalError, file_digest, quarantine, read_journal, replay
from .teaching import TeachingSession, policy_or_error

log = logging.getLogger("ilosa.policy")

#: ``background(job, done, failed, what, timeout_s=None, late=None)``: run ``job()`` off the control thread,
#: then ``done(result)`` or ``failed(error)`` on it (the server's :class:`services.policy.background.Jobs`)
Background = Callable[..., None]


class ModelStore:
    """Where the server's policy is saved and loaded from, and the journal and demonstrations beside it.

    ``session``: the teaching session whose policy, demonstrations, edits and journal this keeps;
    ``publish``: sends the session's pending events (after a save or a load); ``background``: the server's
    background runner (realtime), None to do everything on the calling thread (lockstep).
    """

    def __init__(self, cfg: ServerConfig, session: TeachingSession, publish: Callable[[], None],
                 background: Background | None = None) -> None:
        self.cfg, self.session, self.publish, self.background = cfg, session, publish, background
        self.data = DataDir(cfg.data_dir)
        self.model_file: str | None = None  # the file the current policy was loaded from or last saved to
        self.saving: str | None = None  # realtime: the path a background save is writing
        self._save_next: str | None = None  # a save asked for after training while one was running
        self.saves_started = self.saves_failed = 0  # realtime: background saves begun, and failed
        self.checkpoints = 0  # realtime: saves made because the journal reached journal_checkpoint records

    def target(self, name: str) -> str:
        """The file a ``save`` request's ``path`` names inside the data dir; DataPathError if it is outside."""
        return str(self.data.target(name, (".npz",)))

    def load(self, request: dict[str, Any]) -> Policy:
        """``load`` on this thread: read the request's file (or ``--model``), install it; returns the policy."""
        name, path = self.load_path(request)
        policy = self.read_model(path, name)
        self.install(policy, path)
        return policy

    def load_path(self, request: dict[str, Any]) -> tuple[object, str]:
        """(the request's name, the file to read) of a ``load``; DataPathError if it is not in the data dir."""
        name = request.get("path")
        if name is None:
            if not self.cfg.model_path:
                raise ConfigError("load needs a 'path' (no --model given)")
            return None, self.cfg.model_path
        return name, str(self.data.source(name, (".npz",)))

    def load_in_background(self, request: dict[str, Any], reply: Reply) -> None:
        """Realtime ``load``: the file is read and checked off the control thread, installed on it."""
        try:
            name, path = self.load_path(request)
        except IlosaError as exc:
            reply.fail(exc)
            return

        def done(policy: Policy) -> None:
            self.install(policy, path)
            reply.answer(lambda: {"n_points": policy.size})

        self.background(lambda: self.read_model(path, name), done, lambda exc: reply.fail(exc), "load")

    @staticmethod
    def read_model(path: str, name: object = None) -> Policy:
        """Load the model file ``path``; a request's ``name`` stands in for the path in the error."""
        try:
            return policy_or_error(path)
        except IlosaError as exc:
            if name is None:
                raise
            raise IlosaError(str(exc).replace(path, "<data>/" + str(name))) from None

    def install(self, policy: Policy, path: str) -> None:
        """Make the policy loaded from ``path`` the current one, journaled against that file."""
        self.session.load(policy, str(path))
        self.model_file = str(path)
        self.load_demonstrations(str(path))
        self.start_journal(str(path))
        self.publish()

    def save(self, path: str | None = None) -> str:
        """Save the policy to ``path`` (default ``--model``) on this thread and journal against it; returns the path."""
        path = self.save_path(path)
        tmp, digest = self._write_beside(self.session.policy.to_snapshot(), list(self.session.trained_demos),
                                         self.session.policy.config, path, list(self.session.edits))
        self._saved(path, tmp, digest, self.session.policy, [])
        return path

    def save_path(self, path: str | None) -> str:
        path = path or self.cfg.model_path
        if not path:
            raise ConfigError("save needs a 'path' (no --model given)")
        if self.session.policy is None:
            raise IlosaError("nothing to save: no trained policy yet")
        return str(path)

    def _write_beside(self, snapshot, demos: list, config: PolicyConfig, path: str,
                      edits: list = ()) -> tuple[str, str]:
        """Write the model next to ``path`` (``<path>.tmp``) and the demonstrations beside it; any thread.

        Returns the temporary file and its SHA-256. The rename onto ``path`` is :meth:`_saved`'s, on the
        control thread, just before the journal moves to it: a crash in between loses nothing that a
        save on one thread would have kept.
        """
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fh, tmp = create_temp(path)  # a fresh random name: a link or FIFO planted beside is never opened
        try:
            with fh:
                write_snapshot(snapshot, fh)
                fh.flush()
                digest = file_digest(fh)  # of the bytes written, read back through the same descriptor
        except BaseException:
            discard(tmp)
            raise
        if demos:  # the raw data beside the model, for `ilosa train` (services.policy.demos)
            try:
                save_demos(demos_path_for(path), demos, config, self.cfg.seed, edits)
            except DemoFileError as exc:
                log.error("%s", exc)
        return str(tmp), digest

    def _saved(self, path: str, tmp: str, digest: str, policy: Policy, since: list) -> None:
        """Control thread: put the written file in place and journal against it, with the records ``since``
        the snapshot was taken (they are in the old journal, not in the file).

        Killed at any moment, nothing applied is lost: the new journal is written first, beside the old one
        (:func:`staged_path`), then the model file is renamed into place, then the new journal onto the old
        one. Killed before the first rename, the old file and the old journal (which has every record) stand;
        between the two, the new file stands with the staged journal, whose base it is, and
        :func:`open_journal` takes that one."""
        current = policy is self.session.policy  # else trained anew meanwhile: that policy is saved on its own
        staged = self._stage_journal(path, digest, since) if current else None
        try:
            os.replace(tmp, path)  # a crash mid-save leaves the previous file (and its journal) whole
        except OSError:
            discard(Path(tmp))
            if staged is not None:
                staged.close()
                discard(staged.path)
            raise
        if not current:
            log.info("model saved to %s (a policy trained since then is not in it)", path)
            return
        # the file reads back bit-identical to this policy (ilosa.model_file), so a replay onto it rebuilds
        # what the corrections journaled from here on make of this one
        if staged is None:
            self.start_journal(path, digest, since)
        else:
            self._install_staged(staged, path)
        self.model_file = str(path)
        self.session.events.append(("model_saved", {"path": str(path), "n_points": policy.size}))
        self.publish()  # after "trained" when training asked for this save

    def save_in_background(self, path: str | None, reply: Reply | None = None, name: object = None) -> None:
        """Realtime ``save``: the policy is copied here (O(n)) and written on the background thread, while
        this thread goes on commanding; the file is renamed into place here when it is written. One save
        at a time: a request meanwhile is refused, a save after training waits for the running one."""
        try:
            path = self.save_path(path)
            if self.saving is not None:
                if reply is None:
                    self._save_next = path
                    return
                raise IlosaError("a save is running; ask again when it is done")
        except IlosaError as exc:
            if reply is not None:
                reply.fail(exc)
            else:
                log.error("could not save the model: %s", exc)
            return
        policy, since = self.session.policy, []
        if self.session.journal is not None:  # what is applied while the file is written: in the next journal too
            self.session.journal = _Recording(self.session.journal, since)
        self.saving = path
        self.saves_started += 1
        snapshot, demos, edits = policy.to_snapshot(), list(self.session.trained_demos), list(self.session.edits)

        def done(result: tuple[str, str]) -> None:
            self.end_recording()
            try:
                self._saved(path, *result, policy, since)
            except OSError as exc:
                failed(exc)
                return
            if reply is not None:
                reply.answer(lambda: {"path": name if name is not None else path})
            self._save_queued()

        def failed(exc: BaseException) -> None:
            self.end_recording()
            self.saves_failed += 1
            log.error("could not save the model to %s: %s", path, exc)
            if reply is not None:
                reply.fail(exc if isinstance(exc, IlosaError) else IlosaError(f"save failed: {exc}"))
            self._save_queued()

        self.background(lambda: self._write_beside(snapshot, demos, policy.config, path, edits), done, failed,
                            "save", late=lambda result: discard(Path(result[0])))  # an abandoned save's file

    def end_recording(self) -> None:
        self.saving = None
        if isinstance(self.session.journal, _Recording):
            self.session.journal = self.session.journal.journal

    def _save_queued(self) -> None:
        path, self._save_next = self._save_next, None
        if path is not None:
            self.save_in_background(path)

    def load_demonstrations(self, model_path: str) -> None:
        """Take the demonstrations kept beside a loaded model, so that another recording trains on them too."""
        path = demos_path_for(model_path)
        if not path.exists():
            return
        if not path.is_file():  # a FIFO would block the start-up for ever
            log.warning("demonstrations not loaded: %s is not a regular file", path.name)
            return
        try:
            kept = load_demos(path)
        except DemoFileError as exc:
            log.warning("demonstrations not loaded: %s", exc)
            return
        self.session.set_demonstrations(kept.demos, kept.edits)
        log.info("%d demonstration(s) and %d edit(s) loaded from %s", len(kept.demos), len(kept.edits), path)

    def _stage_journal(self, base_path: str, digest: str, since: list) -> Journal | None:
        """The journal against ``base_path`` (not yet in place) at :func:`staged_path`, holding the records
        ``since``; None without a journal, or when it cannot be written (then it is started after the rename)."""
        if not self.cfg.journal_path:
            return None
        try:
            journal = Journal.create(staged_path(self.cfg.journal_path), base_path, fsync=self.cfg.journal_fsync,
                                     base_digest=digest)
            for name, args in since:
                getattr(journal, name)(*args)
        except JournalError as exc:
            log.warning("journal not staged before the save (started after it instead): %s", exc)
            return None
        return journal

    def _install_staged(self, journal: Journal, base_path: str) -> None:
        """Move the staged journal onto the journal's path and record into it from now on."""
        try:
            journal.move_to(self.cfg.journal_path)
        except JournalError as exc:
            journal.close()
            self.session.attach_journal(None)
            log.error("corrections are not journaled from now on: %s", exc)
            return
        self.session.attach_journal(journal)
        log.info("journal %s started against %s", self.cfg.journal_path, base_path)

    def start_journal(self, base_path: str, digest: str | None = None, since: list = ()) -> None:
        """A fresh journal against ``base_path``, the file the current policy was just saved to or loaded from
        (``digest``: its SHA-256 when known), holding first the records ``since`` (see :class:`_Recording`)."""
        if not self.cfg.journal_path:
            return
        try:
            journal = Journal.create(self.cfg.journal_path, base_path, fsync=self.cfg.journal_fsync,
                                     base_digest=digest)
            for name, args in since:
                getattr(journal, name)(*args)
        except JournalError as exc:
            self.session.attach_journal(None)
            log.error("corrections are not journaled from now on: %s", exc)
            return
        self.session.attach_journal(journal)
        log.info("journal %s started against %s", self.cfg.journal_path, base_path)

    def after_training(self) -> None:
        """A new policy has no base file yet: save it (with --model), so that the journal has one."""
        if not self.cfg.model_path:
            if self.cfg.journal_path:
                log.warning("corrections to the trained policy are not journaled: no --model to save it to")
            return
        if self.background is not None:  # realtime: written off the control thread
            self.save_in_background(None)
            return
        try:
            self.save()
        except (IlosaError, OSError) as exc:
            log.error("could not save the trained model (corrections are not journaled): %s", exc)

    def checkpoint(self) -> None:
        """Realtime: a journal of ``journal_checkpoint`` records is folded into the model file (a background save)."""
        journal = self.session.journal
        if (self.background is None or not self.cfg.model_path or self.saving is not None or journal is None
                or getattr(journal, "next_seq", 0) < self.cfg.journal_checkpoint):
            return
        self.checkpoints += 1
        log.info("journal holds %d records: saving the model to %s to start it afresh", journal.next_seq,
                 self.cfg.model_path)
        self.save_in_background(None)


class _Recording:
    """A journal that also keeps every record it writes in ``since``: (method name, arguments) pairs.

    While a save writes the file off the control thread, feedback goes on; it is journaled against the old
    file as usual, and copied into the journal against the new file (:meth:`ModelStore._saved`). Every kind
    of record the session writes (corrections, goal marks, rotations, gripper states) is kept.
    """

    def __init__(self, journal: Journal, since: list) -> None:
        self.journal, self.since = journal, since

    def _both(self, name: str, *args: Any) -> None:
        getattr(self.journal, name)(*args)  # a JournalError: not applied, so not kept either
        self.since.append((name, args))

    def record_correction(self, x, feedback) -> None:
        self._both("record_correction", np.array(x, dtype=float), np.array(feedback, dtype=float))

    def record_goal(self, x) -> None:
        self._both("record_goal", np.array(x, dtype=float))

    def record_rotation(self, x, rotation, quat, held=None) -> None:
        self._both("record_rotation", np.array(x, dtype=float), np.array(rotation, dtype=float),
                   np.array(quat, dtype=float), None if held is None else np.array(held, dtype=float))

    def record_gripper(self, x, closed: bool) -> None:
        self._both("record_gripper", np.array(x, dtype=float), closed)

    def close(self) -> None:
        self.journal.close()


def staged_path(journal_path: str | os.PathLike) -> Path:
    """Where a save writes the journal against the new model file before it is in place (``<journal>.next``)."""
    return Path(f"{journal_path}.next")


def take_staged(path: str, load: str) -> None:
    """At start-up, before the journal at ``path`` is read: a staged journal (:func:`staged_path`) whose base is
    the model ``load`` means the last save was killed between its two renames, so it replaces the journal
    (whose base is the file before); one of another base is from a save killed before its model was in place,
    and is removed (the journal has every record it holds). One that does not read is left as it is."""
    staged = staged_path(path)
    try:
        if not stat.S_ISREG(os.lstat(staged).st_mode):  # a link or FIFO planted there is never opened nor moved
            log.warning("staged journal %s left as it is: not a regular file", staged)
            return
    except FileNotFoundError:
        return
    try:
        contents = read_journal(staged)
    except JournalError as exc:
        log.warning("staged journal %s left as it is: %s", staged, exc)
        return
    if contents.base_sha256 == file_digest(load):
        try:
            os.replace(staged, path)
        except OSError as exc:
            raise JournalError(f"cannot put the staged journal {staged} in place of {path}: {exc}") from exc
        log.warning("journal %s: the last save was stopped before its journal was in place; taking %s "
                    "(%d record(s) against %s)", path, staged, len(contents.records), load)
    else:
        discard(staged)


def replayed_records(path: str | None, load: str | None) -> list:
    """The records :func:`open_journal` replayed onto the model ``load`` (read again; [] when none or unreadable)."""
    if not path or not load or not Path(path).is_file():
        return []
    try:
        contents = read_journal(path)
    except JournalError as exc:  # recovered from a corrupt one: its intact records
        contents = getattr(exc, "contents", None)
        if contents is None:
            return []
    return list(contents.records) if contents.base_sha256 == file_digest(load) else []


def open_journal(path: str | None, load: str | None, policy: Policy | None,
                 fsync: bool, recover: bool = False) -> tuple[Journal | None, bool]:
    """The journal at start-up: replay it onto ``policy`` if its base is the file ``load``.

    Returns (the open journal or None, whether ``path`` may be written in this run). A journal of
    another base, or found without ``--load``, is left as it is (and not written) if it holds
    records; an empty one may be replaced. A corrupt journal (anything but a torn last record) is
    copied aside and left as it is; without ``recover`` that raises JournalError. With ``recover`` its
    intact records before the damage are replayed and written to a fresh journal at ``path`` (the
    copy keeps every byte of the old one).
    """
    if not path:
        return None, False
    if load is not None:
        take_staged(path, load)
    recovered = False
    try:
        contents = read_journal(path) if Path(path).exists() else None
    except JournalCorrupt as exc:
        copy = quarantine(path)
        if not recover or exc.contents is None:
            raise JournalError(f"{exc}; copied to {copy} and left as it is. Start with --journal-recover to "
                               f"apply its intact records, or move it away, or use --no-journal") from None
        contents, recovered = exc.contents, True
        log.warning("journal %s is corrupt (copied to %s): recovering its %d intact record(s); %s",
                    path, copy, len(contents.records), exc)
    except JournalError as exc:
        raise JournalError(f"{exc}; move it away, or start with --no-journal or another --journal") from None
    if contents is not None and load is not None and contents.base_sha256 == file_digest(load):
        n = replay(policy, contents.records)
        log.info("journal %s: replayed %d record(s) onto %s (%d points, %d corrections)",
                 path, n, load, policy.size, policy.n_corrections)
        if recovered:  # a fresh file with the intact records; the damaged one survives as the copy
            journal = Journal.create(path, load, fsync=fsync)
            for rec in contents.records:
                journal.write(rec)
            return journal, True
        return Journal.resume(path, contents, fsync=fsync), True
    if recovered:
        raise JournalError(f"journal {path} is corrupt and not for the model given; its copy is kept, "
                           f"nothing was replayed. Move it away or start with --load of its base model")
    if contents is not None and contents.records:
        log.warning("journal %s holds %d record(s) for model %s (sha256 %s), not %s: not replayed, left "
                    "as it is, and no journal is kept in this run (start with --load %s to replay it, "
                    "or move it away)", path, len(contents.records), contents.base_path or "?",
                    contents.base_sha256[:12], load or "the model given", contents.base_path or "its model")
        return None, False
    if load is None:
        return None, True
    log.info("journal %s started against %s", path, load)
    return Journal.create(path, load, fsync=fsync), True
