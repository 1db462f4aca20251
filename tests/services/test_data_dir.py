"""Remote save/load/render requests are confined to the data directory (real processes on loopback).

The oracle is the file system itself: a listing (names, types, sizes, SHA-256) of everything outside
the data directory before and after the hostile requests must be equal, and every refusal is one
line that names neither the data directory nor the victim's folder.
"""

from __future__ import annotations

import hashlib
import os
import shutil

import pytest

from services.datadir import DataDir, DataPathError

from .procs import Mesh, wait_alive


def tree(root) -> dict[str, tuple]:
    """Every entry under ``root``: its type and, for files, size and SHA-256 (links are not followed)."""
    out = {}
    for dirpath, dirs, files in os.walk(root):
        for name in dirs + files:
            p = os.path.join(dirpath, name)
            rel = os.path.relpath(p, root)
            if os.path.islink(p):
                out[rel] = ("link", os.readlink(p))
            elif os.path.isfile(p):
                with open(p, "rb") as fh:
                    out[rel] = ("file", os.path.getsize(p), hashlib.sha256(fh.read()).hexdigest())
            elif os.path.isdir(p):
                out[rel] = ("dir",)
            else:
                out[rel] = ("other",)
    return out


@pytest.fixture
def layout(tmp_path, model_file):
    """tmp/data (the data dir, holding a model, a FIFO and a link out) and tmp/victim (must not change)."""
    data, victim = tmp_path / "data", tmp_path / "victim"
    data.mkdir()
    victim.mkdir()
    (victim / "passwd").write_text("root:x:0:0\n")
    (victim / "old.png").write_bytes(b"not a picture")
    shutil.copy(model_file, victim / "secret.npz")
    shutil.copy(model_file, data / "model.npz")
    os.mkfifo(data / "pipe.npz")
    os.mkfifo(data / "pipe.png")
    os.symlink(victim, data / "out")  # a folder link leading out
    os.symlink(victim / "secret.npz", data / "linked.npz")  # a file link leading out
    os.symlink(victim / "old.png", data / "linked.png")
    return tmp_path, data, victim


HOSTILE = ["../victim/passwd.npz", "../victim/x.npz", "{victim}/x.npz", "{victim}/secret.npz", "out/x.npz",
           "out/secret.npz", "linked.npz", "pipe.npz", "./model.npz", "a//b.npz", "", ".hidden.npz", "..",
           "model.npz/../../victim/secret.npz", "a/b/c/d/e/f/g/h/i.npz", "model.txt"]


def _hostile(names, victim, suffix):
    return [n.replace("{victim}", str(victim)).replace(".npz", suffix) for n in names]


def _refused_cleanly(reply, name, tmp_path):
    """Refused in one line that adds nothing of the file system to the request's own words."""
    assert reply["ok"] is False, reply
    err = reply["error"]
    assert "\n" not in err and str(tmp_path) not in err.replace(repr(name), ""), err


def test_the_rule_refuses_escapes_and_accepts_plain_names(layout):
    tmp_path, data, victim = layout
    d = DataDir(data)
    for name in _hostile(HOSTILE, victim, ".npz"):
        with pytest.raises(DataPathError):
            d.source(name, (".npz",))
        with pytest.raises(DataPathError):
            d.target(name, (".npz",))
    for bad in (None, 3, ["model.npz"]):
        with pytest.raises(DataPathError):
            d.source(bad)
    assert d.source("model.npz", (".npz",)) == data / "model.npz"
    assert d.target("runs/1/new.npz", (".npz",)) == data / "runs" / "1" / "new.npz"
    assert (data / "runs" / "1").is_dir()


def test_remote_save_load_render_stay_in_the_data_dir(layout):
    tmp_path, data, victim = layout
    before = tree(victim)
    mesh = Mesh(2)
    try:
        mesh.start(0, "services.policy.server", "--clock", "realtime", "--load", str(data / "model.npz"),
                   "--data-dir", str(data), "--no-journal", log=tmp_path / "policy.log")
        mesh.start(1, "services.plant", "--scene", "free", "--clock", "realtime",
                   "--data-dir", str(data), log=tmp_path / "plant.log")
        with mesh.node() as node:
            wait_alive(node, ["policy", "plant"], timeout=120)
            k = node.keys
            for name in _hostile(HOSTILE, victim, ".npz"):
                _refused_cleanly(node.request(k.policy_ctl("save"), {"path": name}, timeout=10), name, tmp_path)
                _refused_cleanly(node.request(k.policy_ctl("load"), {"path": name}, timeout=10), name, tmp_path)
            for name in _hostile(HOSTILE, victim, ".png") + ["scene.svg", "scene.pdf"]:
                _refused_cleanly(node.request(k.sim_ctl("render"), {"path": name}, timeout=30), name, tmp_path)
            for size in ({"width": 10**6}, {"height": -1}, {"width": 1.5}):
                _refused_cleanly(node.request(k.sim_ctl("render"), {"path": "big.png", **size}, timeout=30),
                                 "big.png", tmp_path)
            # the load of a FIFO did not block the policy: it still answers, and plain names work
            assert node.request(k.policy_ctl("status"), timeout=10)["ok"]
            assert node.request(k.policy_ctl("save"), {"path": "saved/copy.npz"}, timeout=10)["ok"]
            assert node.request(k.policy_ctl("load"), {"path": "saved/copy.npz"}, timeout=10)["ok"]
            snap = node.request(k.sim_ctl("render"), {"path": "scene.png", "width": 64, "height": 48}, timeout=60)
            assert snap["ok"], snap
            assert (data / "scene.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
            assert (data / "saved" / "copy.npz").is_file()
            assert all(p.poll() is None for p in mesh.procs)
    finally:
        mesh.stop()
    assert tree(victim) == before
    assert os.path.islink(data / "linked.npz") and os.path.islink(data / "out")
