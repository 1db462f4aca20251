"""A real arm is never unauthenticated by default (issue 32, 'What to do' item 6; the findings' H6).

The rule (:mod:`services.exposure`) on the session options a real backend would open, with configs that
``ilosa keys init`` really writes; then the real command lines: ``ilosa plant --backend franka|ros2`` and
``ilosa up --backend franka`` without authentication exit 2 in one line before any session opens, and with
``--insecure-loopback`` the ROS 2 bridge listens on 127.0.0.1 only, read from the kernel's socket table.
"""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ilosa.errors import ConfigError
from services import identity
from services.exposure import LOOPBACK_LISTEN, authentication, guard_real_arm
from services.session import SessionOptions

from .test_cli_errors import ENV, ROOT, ilosa, one_line


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    root = tmp_path_factory.mktemp("keys")
    identity.init(root)
    plain = root / "plain.json5"
    plain.write_text('{mode: "peer", transport: {link: {protocols: ["tcp"]}}}')
    no_acl = root / "no_acl.json5"
    no_acl.write_text('{transport: {link: {protocols: ["tls"], tls: {enable_mtls: true}}}}')
    return root


def test_only_an_authenticating_config_with_access_control_opens_a_real_arm(keys):
    assert authentication(SessionOptions(config_file=str(keys / "plant.mtls.json5"))) == "mtls"
    assert authentication(SessionOptions(mode="client", config_file=str(keys / "plant.usrpwd.json5"))) == "usrpwd"
    for unauthenticated in (None, keys / "plain.json5", keys / "no_acl.json5"):
        opts = SessionOptions(config_file=None if unauthenticated is None else str(unauthenticated))
        assert authentication(opts) is None
        with pytest.raises(ConfigError, match="refuses to start unauthenticated"):
            guard_real_arm(opts, insecure_loopback=False)
    opts = SessionOptions(config_file=str(keys / "plant.mtls.json5"), listen=("tls/0.0.0.0:7447",))
    assert guard_real_arm(opts, insecure_loopback=False) is opts  # authenticated: any interface is the user's choice


def test_insecure_loopback_means_loopback_only(keys):
    assert guard_real_arm(SessionOptions(), True).listen == (LOOPBACK_LISTEN,)  # not zenoh's default of [::]
    ok = SessionOptions(listen=("tcp/127.0.0.1:7447",), connect=("tcp/localhost:7448", "tcp/[::1]:7449"))
    assert guard_real_arm(ok, True) == ok
    for bad, word in [(SessionOptions(listen=("tcp/0.0.0.0:7447",)), "0.0.0.0"),
                      (SessionOptions(listen=("tcp/[::]:7447",)), "[::]"),
                      (SessionOptions(connect=("tcp/10.0.0.2:7447",)), "10.0.0.2"),
                      (SessionOptions(multicast=True), "multicast"),
                      (SessionOptions(config_file=str(keys / "plain.json5")), "does not authenticate")]:
        with pytest.raises(ConfigError, match=word.replace("[", r"\[").replace("]", r"\]")):
            guard_real_arm(bad, True)


@pytest.mark.parametrize("argv", [
    ("plant", "--backend", "franka", "--robot-ip", "127.0.0.1", "--no-realtime"),
    ("plant", "--backend", "ros2", "--profile", "human_friendly"),
    ("up", "--backend", "franka", "--robot-ip", "127.0.0.1", "--services", "plant"),
])
def test_a_real_backend_without_authentication_exits_2_in_one_line(argv, tmp_path):
    proc = ilosa(*argv, "--listen" if argv[0] == "plant" else "--out", "tcp/127.0.0.1:0" if argv[0] == "plant"
                 else str(tmp_path / "up"))
    assert proc.returncode == 2, proc.stderr
    line = one_line(proc)
    assert "unauthenticated" in line and "--insecure-loopback" in line, line


def test_up_refuses_insecure_loopback_on_another_host(tmp_path):
    proc = ilosa("up", "--backend", "franka", "--robot-ip", "127.0.0.1", "--services", "plant", "--insecure-loopback",
                 "--host", "0.0.0.0", "--out", str(tmp_path / "up"))
    assert proc.returncode == 2 and "loopback only" in one_line(proc)


def _listening(pid: int) -> list[str]:
    """Hex local addresses of the TCP sockets process ``pid`` listens on (state 0A in /proc/net/tcp{,6})."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:
                out.append(f[1].split(":")[0])
    return out


def test_insecure_loopback_bridge_listens_on_127_0_0_1_only(tmp_path):
    log = open(tmp_path / "bridge.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "services.ros2_bridge", "--insecure-loopback", "--profile",
                             "human_friendly", "--dry-run"], cwd=ROOT, env=ENV, stdout=log, stderr=subprocess.STDOUT)
    try:
        listening = []
        for _ in range(300):  # bounded: the session is open within a few seconds
            if proc.poll() is not None:
                break
            listening = _listening(proc.pid)
            if listening and "bridge up" in (tmp_path / "bridge.log").read_text():
                break
            time.sleep(0.1)
        assert proc.poll() is None, (tmp_path / "bridge.log").read_text()
        assert listening and set(listening) == {"0100007F"}, listening  # 127.0.0.1, little-endian hex
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        log.close()


@pytest.mark.parametrize("command", ["demo", "up"])
def test_keys_must_be_a_keys_init_folder_and_exclude_a_zenoh_config(command, keys, tmp_path):
    proc = ilosa(command, "--keys", str(tmp_path / "none"), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "ilosa keys init" in one_line(proc)
    proc = ilosa(command, "--keys", str(keys), "--zenoh-config", str(keys / "plant.mtls.json5"), "--out",
                 str(tmp_path / "o"))
    assert proc.returncode == 2 and "exclude each other" in one_line(proc)
