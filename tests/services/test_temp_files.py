"""Temporary files cannot be redirected or blocked (issue 32, items 3 and 5).

Every file a service writes and renames into place is first created under a fresh random name with
O_CREAT|O_EXCL|O_NOFOLLOW|O_NONBLOCK (``services.datadir.create_temp``). The attack of the findings is a
symbolic link (to a file outside the data directory) or a FIFO planted at the temporary name: here one is
planted at every name the writers used before (``<name>.tmp``, ``.<stem>.<pid>.tmp.png``,
``<model>.demos.npz.tmp``) and, through the random source, at the very names the writers now draw. The
oracle is the file system: the victim outside is unchanged, each saved file is a regular file of its own,
and no write waits. Real processes on 127.0.0.1 for the policy server; the functions for the rest.
"""

import itertools
import os
import signal
import stat
import threading

import numpy as np
import pytest

from ilosa import Policy
from ilosa.errors import IlosaError
from services import datadir
from services.policy.background import Jobs, JobTimeout
from services.datadir import create_temp, replacing

from .test_journal_crash import X, command_after, policy_session

VICTIM = b"outside, never to be written\n"


def plant(where, victim):
    """A link to ``victim`` at ``where`` if its random part ends in 'l' (``...0l.tmp``), else a FIFO."""
    if "0l." in where.name:
        os.symlink(victim, where)
    else:
        os.mkfifo(where)


@pytest.fixture
def hostile(tmp_path, monkeypatch):
    """(data dir, victim outside it, a function planting a link and a FIFO at the next names drawn)."""
    data, outside = tmp_path / "data", tmp_path / "outside"
    data.mkdir()
    outside.mkdir()
    victim = outside / "victim.txt"
    victim.write_bytes(VICTIM)
    return data, victim


def drawn_names(monkeypatch, data, victim, names):
    """Make the random source give ``names`` first (each planted as a link or FIFO beforehand), then fresh ones."""
    fresh = (f"{i:016x}" for i in itertools.count(1))
    queue = list(names)
    monkeypatch.setattr(datadir.secrets, "token_hex", lambda _n: queue.pop(0) if queue else next(fresh))
    return queue


def test_create_temp_never_opens_a_planted_link_or_fifo(hostile, monkeypatch):
    data, victim = hostile
    target = data / "m.npz"
    names = ["000000000000000l", "000000000000000f"]
    for n in names:
        plant(data / f".m.npz.{n}.tmp.npz", victim)
    drawn_names(monkeypatch, data, victim, names)
    with replacing(target) as fh:  # a FIFO opened for writing would block here; a link would write the victim
        fh.write(b"model")
    assert target.read_bytes() == b"model" and stat.S_ISREG(os.lstat(target).st_mode)
    assert victim.read_bytes() == VICTIM
    assert os.path.islink(data / f".m.npz.{names[0]}.tmp.npz")  # left as it was, never opened
    assert stat.S_ISFIFO(os.lstat(data / f".m.npz.{names[1]}.tmp.npz").st_mode)


def test_every_name_planted_is_an_error_not_a_write(hostile, monkeypatch):
    data, victim = hostile
    monkeypatch.setattr(datadir.secrets, "token_hex", lambda _n: "000000000000000l")
    plant(data / ".m.npz.000000000000000l.tmp.npz", victim)
    with pytest.raises(OSError, match="no free temporary name"):
        create_temp(data / "m.npz")
    assert victim.read_bytes() == VICTIM and not (data / "m.npz").exists()


def test_a_failed_write_leaves_no_temporary_file(hostile):
    data, _ = hostile
    with pytest.raises(ZeroDivisionError):
        with replacing(data / "m.npz") as fh:
            fh.write(b"half")
            1 / 0
    assert list(data.iterdir()) == []


def test_the_model_file_writer_never_opens_a_planted_name(hostile, monkeypatch, model_file):
    """ilosa's own writer (it may not import services): the same rule, through its own random names."""
    from ilosa import model_file as mf

    data, victim = hostile
    policy = Policy.load(model_file)
    names = iter(["000000000000000l", "000000000000000f"] + [f"{i:016x}" for i in range(1, 9)])
    monkeypatch.setattr(mf.secrets, "token_hex", lambda _n: next(names))
    plant(data / ".m.npz.000000000000000l.tmp", victim)
    plant(data / ".m.npz.000000000000000f.tmp", victim)
    policy.save(data / "m.npz")
    assert victim.read_bytes() == VICTIM
    assert np.array_equal(Policy.load(data / "m.npz").query(X).attractor, policy.query(X).attractor)
    monkeypatch.setattr(mf.secrets, "token_hex", lambda _n: "000000000000000l")
    plant(data / ".n.npz.000000000000000l.tmp", victim)
    with pytest.raises(OSError):
        policy.save(data / "n.npz")
    assert victim.read_bytes() == VICTIM and not (data / "n.npz").exists()


def test_a_render_writes_a_file_object_beside_never_the_planted_name(hostile, monkeypatch):
    """The plant's render: the drawing goes to an open file (sim_bridge.render_png takes one), renamed into place."""
    from services.plant.service import PlantService

    data, victim = hostile
    names = ["000000000000000l", "000000000000000f"]
    for n in names:
        plant(data / f".pic.png.{n}.tmp.png", victim)
    plant(data / f".pic.{os.getpid()}.tmp.png", victim)  # the name the render used before
    drawn_names(monkeypatch, data, victim, names)
    got = []

    def draw(fh, width, height):
        got.append(fh)
        fh.write(b"\x89PNG" + bytes([width % 256, height % 256]))

    PlantService._write_png(draw, data / "pic.png", [32, 16])
    assert hasattr(got[0], "write")
    assert (data / "pic.png").read_bytes() == b"\x89PNG\x20\x10" and not os.path.islink(data / "pic.png")
    assert victim.read_bytes() == VICTIM


def test_the_policy_server_saves_past_links_and_fifos_and_stops_on_sigint(hostile, model_file, tmp_path):
    """The findings' commands against a real policy server: a link at ``t.npz.tmp`` and a FIFO at ``h.npz.tmp``,
    ``u.npz.demos.npz.tmp`` and the model's own ``<model>.tmp``. Every save answers ok, writes a regular file
    and nothing outside; then SIGINT stops the server, which saves the model at exit."""
    from services.policy.demos import Demonstration, demos_path_for, save_demos
    from ilosa import PolicyConfig

    data, victim = hostile
    model = data / "model.npz"
    model.write_bytes(model_file.read_bytes())
    n = 10
    save_demos(demos_path_for(model), [Demonstration(np.linspace(0, 1, n), np.tile(X, (n, 1)), np.zeros((n, 0)))],
               PolicyConfig(), 0)  # loaded with the model: every save writes them beside it too
    os.symlink(victim, data / "t.npz.tmp")
    os.symlink(victim, data / "t.npz.demos.npz.tmp")
    for name in ("h.npz.tmp", "h.npz.demos.npz.tmp", "u.npz.demos.npz.tmp", "model.npz.tmp",
                 "model.npz.demos.npz.tmp", "model.npz.journal.tmp"):
        os.mkfifo(data / name)
    original = os.open(model, os.O_RDONLY)  # held open, so that its inode number is not freed and reused
    before = os.fstat(original).st_ino
    args = ("services.policy.server", "--clock", "realtime", "--load", str(model), "--execute", "--model",
            str(model), "--data-dir", str(data))
    with policy_session(*args, log=tmp_path / "policy.log") as (mesh, server, node, status, cmds):
        base = Policy.load(model_file)
        command_after(cmds, status, base.n_corrections)
        for name in ("t.npz", "h.npz", "u.npz"):
            reply = node.request(node.keys.policy_ctl("save"), {"path": name}, timeout=30)
            assert reply.get("ok"), (name, reply)
            assert stat.S_ISREG(os.lstat(data / name).st_mode)
            assert stat.S_ISREG(os.lstat(data / (name + ".demos.npz")).st_mode)
            assert Policy.load(data / name).size == base.size
        reply = node.request(node.keys.policy_ctl("save"), {}, timeout=30)
        assert reply.get("ok"), reply
        server.send_signal(signal.SIGINT)
        assert server.wait(timeout=60) == 0
    assert victim.read_bytes() == VICTIM
    assert "model saved to" in (tmp_path / "policy.log").read_text()
    try:
        assert os.stat(model).st_ino != before and Policy.load(model).size == base.size  # a new file renamed in
    finally:
        os.close(original)
    for name in ("h.npz.tmp", "u.npz.demos.npz.tmp", "model.npz.tmp", "model.npz.journal.tmp"):
        assert stat.S_ISFIFO(os.lstat(data / name).st_mode)  # planted things are left as they were
    leftovers = [p.name for p in data.iterdir() if ".tmp" in p.name and not os.path.islink(p)
                 and not stat.S_ISFIFO(os.lstat(p).st_mode)]
    assert leftovers == []


class _Owner:
    """The owner's side of :class:`Jobs`: a list of posted jobs and a clock the test moves."""

    def __init__(self):
        self.now, self.posted, self.lock = 0.0, [], threading.Lock()

    def post(self, job):
        with self.lock:
            self.posted.append(job)


def test_a_stuck_job_is_abandoned_at_its_deadline_and_the_next_runs():
    owner = _Owner()
    jobs = Jobs(owner.post, clock=lambda: owner.now)
    gate = threading.Event()
    results, failures, tidied = [], [], []
    jobs.submit(lambda: gate.wait(60) and "late", results.append, failures.append, timeout_s=5.0, what="save",
                late=tidied.append)
    jobs.submit(lambda: "second", results.append, failures.append, timeout_s=5.0, what="load")
    owner.now = 4.9
    jobs.poll()
    assert failures == [] and jobs.running.what == "save"
    owner.now = 5.0
    jobs.poll()  # the stuck save: abandoned, and the load starts
    assert len(failures) == 1 and isinstance(failures[0], JobTimeout) and "save" in str(failures[0])
    for _ in range(200):  # the load's thread posts it within a bounded number of waits
        if owner.posted:
            break
        threading.Event().wait(0.05)
    jobs.finish(owner.posted.pop(0))
    assert results == ["second"] and jobs.running is None
    gate.set()  # the abandoned save ends now: its late result is dropped
    for _ in range(200):
        if owner.posted:
            break
        threading.Event().wait(0.05)
    jobs.finish(owner.posted.pop(0))
    assert results == ["second"] and len(failures) == 1 and jobs.abandoned == 1
    assert tidied == ["late"]  # handed to its tidy-up, not to done


def test_close_waits_a_bounded_time_and_refuses_new_jobs():
    owner = _Owner()
    jobs = Jobs(owner.post, clock=lambda: owner.now)
    gate = threading.Event()
    failures = []
    jobs.submit(lambda: gate.wait(60), lambda _v: None, failures.append, timeout_s=5.0, what="save")
    jobs.submit(lambda: None, lambda _v: None, failures.append, timeout_s=5.0, what="train")
    assert jobs.close(wait_s=0.0) is False  # still stuck: left behind, the caller goes on
    assert len(failures) == 1 and "shutdown" in str(failures[0])  # the waiting one is dropped
    jobs.submit(lambda: None, lambda _v: None, failures.append, timeout_s=5.0)
    assert len(failures) == 2 and isinstance(failures[1], IlosaError)
    gate.set()


def test_a_stuck_save_is_abandoned_the_next_save_runs_and_sigint_saves_the_model(model_file, tmp_path):
    """The findings' H5 with a job that never ends (``held_save_policy``: its first save waits at a gate nobody
    opens, as a hung file system would): at --job-timeout it is abandoned and reported failed, the next save
    succeeds, and SIGINT stops the server, which saves the model at exit."""
    data = tmp_path / "data"
    data.mkdir()
    model = data / "model.npz"
    model.write_bytes(model_file.read_bytes())
    os.mkfifo(data / "stuck.npz.gate")
    args = ("tests.services.held_save_policy", "--clock", "realtime", "--load", str(model), "--execute", "--model",
            str(model), "--data-dir", str(data), "--job-timeout", "2")
    with policy_session(*args, log=tmp_path / "policy.log") as (mesh, server, node, status, cmds):
        base = Policy.load(model_file)
        command_after(cmds, status, base.n_corrections)
        try:
            reply = node.request(node.keys.policy_ctl("save"), {"path": "stuck.npz"}, timeout=30)
        except ConnectionError as exc:  # however the refusal travels, it names the abandoned job
            reply = {"ok": False, "error": str(exc)}
        assert not reply.get("ok") and "abandoned" in str(reply.get("error")), reply
        _, st = status.wait_for(lambda k, m: m["counters"]["saves_failed"] == 1, timeout=20)
        reply = node.request(node.keys.policy_ctl("save"), {"path": "next.npz"}, timeout=30)
        assert reply.get("ok") and Policy.load(data / "next.npz").size == base.size, reply
        original = os.open(model, os.O_RDONLY)  # held open, so that its inode number is not freed and reused
        before = os.fstat(original).st_ino
        server.send_signal(signal.SIGINT)
        assert server.wait(timeout=60) == 0
    try:
        assert os.stat(model).st_ino != before and "model saved to" in (tmp_path / "policy.log").read_text()
    finally:
        os.close(original)
    assert not (data / "stuck.npz").exists()


def test_a_state_at_the_box_corner_with_an_outward_correction_never_kills_the_policy(model_file, tmp_path):
    """The findings' H4: a forged state at the workspace corner (1.5, 1.5, 2.0) plus feedback at the schema's
    bound outward. The command is clipped into the box; the server stays up and keeps answering."""
    from services import schemas

    corner = list(schemas.WORKSPACE_HI)
    hi = next(f.hi for f in schemas.SCHEMAS["feedback"].fields if f.name == "translation")
    where = {"x": list(X)}
    args = ("services.policy.server", "--clock", "realtime", "--load", str(model_file), "--execute")
    with policy_session(*args, log=tmp_path / "policy.log", where=where) as (mesh, server, node, status, cmds):
        base = Policy.load(model_file)
        command_after(cmds, status, base.n_corrections)
        where["x"] = corner
        start = len(cmds.snapshot())
        cmds.wait_for(lambda k, m: list(m["attractor"]) != [] and m["state_seq"] >= 0
                      and np.allclose(m["attractor"], corner, atol=0.2), timeout=20, start=start)
        feedback = node.sender(node.keys.teleop_feedback, "feedback", block=True)
        for i in range(3):
            feedback.send({"t": 0.0, "state_seq": -1, "translation": [hi] * 3, "rotation": [0.0] * 3,
                           "source": "device", "buttons_seq": -1})
            status.wait_for(lambda k, m: m["n_corrections"] >= base.n_corrections + i + 1, timeout=20)
        start = len(cmds.snapshot())
        _, last = status.wait_for(lambda k, m: m["counters"].get("attractor_clipped", 0) >= 1, timeout=20)
        got = [m for _k, m in cmds.wait_for(lambda k, m: True, timeout=20, start=start) and cmds.snapshot()[start:]]
        assert server.poll() is None, "the policy server ended"
        assert got and all(np.all(np.asarray(m["attractor"]) <= np.asarray(schemas.WORKSPACE_HI)) for m in got)
        assert all(np.all(np.asarray(m["attractor"]) >= np.asarray(schemas.WORKSPACE_LO)) for m in got)
    assert "Traceback" not in (tmp_path / "policy.log").read_text()


def test_a_fifo_at_the_journal_is_an_error_not_a_wait(tmp_path):
    """The journal is read at start-up (``--load``): a FIFO there is refused at once instead of blocking it."""
    from services.policy.journal import JournalError, read_journal

    fifo = tmp_path / "m.npz.journal"
    os.mkfifo(fifo)
    with pytest.raises(JournalError, match="not a regular file"):
        read_journal(fifo)
