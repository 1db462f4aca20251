"""A careless user's inputs, each run as the real command in a subprocess: one line on stderr, no traceback,
a non-zero exit, and the line names what was wrong (issue 11, item 2)."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from services.launcher import free_ports

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def ilosa(*argv: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *argv], cwd=ROOT, env=ENV, capture_output=True,
                          text=True, timeout=timeout)


def one_line(proc: subprocess.CompletedProcess) -> str:
    """The single non-empty stderr line (and no traceback)."""
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert "Traceback" not in proc.stderr, proc.stderr
    assert len(lines) == 1, proc.stderr
    return lines[0]


def test_demo_out_that_cannot_be_made():
    proc = ilosa("demo", "--out", "/proc/forbidden")
    assert proc.returncode == 2
    line = one_line(proc)
    assert "/proc/forbidden" in line and "cannot be written" in line


def test_demo_out_that_is_a_file(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("keep me")
    proc = ilosa("demo", "--out", str(f))
    assert proc.returncode == 2
    line = one_line(proc)
    assert str(f) in line and "is a file" in line
    assert f.read_text() == "keep me"


def test_logger_out_that_cannot_be_written():
    proc = ilosa("logger", "--out", "/proc/forbidden/x.mcap")
    assert proc.returncode == 2
    line = one_line(proc)
    assert "/proc/forbidden/x.mcap" in line and "cannot be written" in line


def test_plant_zenoh_config_with_bad_json5_names_the_file(tmp_path):
    bad = tmp_path / "bad.json5"
    bad.write_text('{ mode: "peer", listen: { ')
    proc = ilosa("plant", "--zenoh-config", str(bad))
    assert proc.returncode == 2
    line = one_line(proc)
    assert str(bad) in line and "JSON5" in line and "line 1" in line
    assert ".cargo" not in line and ".rs" not in line


def test_missing_zenoh_config_file(tmp_path):
    proc = ilosa("policy", "--zenoh-config", str(tmp_path / "nope.json5"))
    assert proc.returncode == 2
    assert "nope.json5 not found" in one_line(proc)


@pytest.mark.parametrize("command, option, endpoint, word", [
    (["plant"], "--connect", "tcp/127.0.0.1:notaport", "'notaport'"),
    (["plant"], "--listen", "tcp/127.0.0.1:99999", "'99999'"),
    (["plant"], "--connect", "tpc/127.0.0.1:7447", "'tpc'"),
    (["policy"], "--listen", "tcp/127.0.0.1:http", "'http'"),
    (["logger"], "--connect", "tcp/127.0.0.1", "HOST:PORT"),
    (["teleop", "--task", "unplug"], "--connect", "tcp/127.0.0.1:notaport", "'notaport'"),
    (["teleop", "--device", "hidraw"], "--connect", "tcp/127.0.0.1:0", "'0'"),
    (["plant", "--backend", "ros2"], "--connect", "tcp/127.0.0.1:notaport", "'notaport'"),
])
def test_every_endpoint_is_checked_before_the_session_opens(command, option, endpoint, word):
    proc = ilosa(*command, option, endpoint)
    assert proc.returncode == 2
    line = one_line(proc)
    assert endpoint in line and word in line and option in line


@pytest.mark.parametrize("argv, word", [
    (("experiment", "unplug", "--runs", "abc"), "--runs"),
    (("experiment", "unplug", "--runs", "0"), "--runs"),
    (("experiment", "nonsense"), "nonsense"),
    (("experiment", "unplug", "--log-level", "loud"), "--log-level"),
])
def test_experiment_options(argv, word):
    proc = ilosa(*argv)
    assert proc.returncode == 2
    assert word in one_line(proc)


def test_teleop_unknown_task():
    proc = ilosa("teleop", "--task", "nosuch")
    assert proc.returncode == 2
    line = one_line(proc)
    assert "'nosuch'" in line and "unplug" in line


def test_bare_teleop_says_what_to_choose():
    proc = ilosa("teleop", timeout=20)
    assert proc.returncode == 2
    line = one_line(proc)
    assert "--device" in line and "--task" in line


def test_teacher_without_a_plant_says_so_after_its_wait():
    port, = free_ports(1)
    proc = ilosa("teleop", "--task", "unplug", "--wait-plant", "1", "--listen", f"tcp/127.0.0.1:{port}",
                 "--log-level", "WARNING")
    assert proc.returncode == 2
    line = one_line(proc)
    assert "no plant answered" in line and "ilosa plant" in line


def test_echo_without_a_device_exits_1_saying_where_it_looked(tmp_path):
    proc = ilosa("teleop", "--device", "hidraw", "--echo", "--sysfs-root", str(tmp_path), timeout=20)
    assert proc.returncode == 1
    line = one_line(proc)
    assert "no SpaceNavigator found" in line and f"{tmp_path}/class/hidraw" in line and "--wait" in line


def test_echo_with_wait_waits_for_the_device(tmp_path):
    path = tmp_path / "hidraw0"
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "teleop", "--device", f"hidraw:{path}", "--echo",
                             "--wait", "--count", "1", "--retry", "0.02"], cwd=ROOT, env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # the node appears once the echo has said it is waiting (its first failed open): it waited, not exited
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=lambda: [lines.put(x) for x in iter(proc.stderr.readline, "")] + [lines.put("")],
                         daemon=True).start()
        seen = []
        for _ in range(20):  # start-up on a loaded machine is slow; EOF ("") if it exited instead
            seen.append(lines.get(timeout=120))
            if "retrying" in seen[-1] or not seen[-1]:
                break
        assert "retrying" in seen[-1] and str(path) in seen[-1], seen
        os.mkfifo(path)
        proc.wait(timeout=60)  # the echo exits after its one line
        out = proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
    assert proc.returncode == 0
    assert '"event": "connected"' in out.splitlines()[0]


def _children(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.parametrize("runs", [["--runs", "1"], ["--runs", "2", "--jobs", "2"]], ids=["one", "two-side-by-side"])
def test_ctrl_c_on_experiment_stops_the_children_and_exits_130(runs, tmp_path):
    # Ctrl-C as a terminal gives it: a shell without job control starts background jobs with SIGINT ignored,
    # which Python (and so this command) then keeps; a CI runner may have started us that way
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "experiment", "unplug", *runs,
                             "--out", str(tmp_path)], cwd=ROOT, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    sessions = int(runs[1])
    try:
        deadline = time.monotonic() + 60 * sessions
        children: list[int] = []
        while time.monotonic() < deadline and len(children) < 4 * sessions:  # logger, plant, policy, teacher
            children = _children(proc.pid)
            time.sleep(0.1)
        assert len(children) >= 4 * sessions, children
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert "interrupted" in err.strip().splitlines()[-1]
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_alive(c) for c in children):
        time.sleep(0.1)
    assert not [c for c in children if _alive(c)]


@pytest.mark.parametrize("device", ["keyboard", "keyboard:/dev/pts/999", "keyboard:/dev/null"])
def test_keyboard_without_a_terminal_exits_2_at_once(device):
    """A keyboard is not hot-plugged: no terminal is bad input (one line, 2), not a device to wait for."""
    proc = subprocess.run([sys.executable, "-m", "services.cli", "teleop", "--device", device, "--connect",
                           "tcp/127.0.0.1:9"], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60,
                          stdin=subprocess.DEVNULL)
    assert proc.returncode == 2
    assert "terminal" in one_line(proc)


def test_demo_checks_rate_and_live_port_before_starting_anything(tmp_path):
    proc = ilosa("demo", "--rate", "7", "--out", str(tmp_path / "a"))
    assert proc.returncode == 2 and "--rate 7" in one_line(proc)
    assert not (tmp_path / "a" / "logs").exists()  # nothing was started
    import socket
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        proc = ilosa("demo", "--live", str(port), "--out", str(tmp_path / "b"))
    assert proc.returncode == 2 and f"--live port {port}" in one_line(proc)
    assert not (tmp_path / "b" / "logs").exists()


def test_viz_on_a_busy_port_and_bad_arguments_are_one_line_and_2():
    import socket
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        zport, = free_ports(1)
        proc = ilosa("viz", "--port", str(port), "--listen", f"tcp/127.0.0.1:{zport}")
    assert proc.returncode == 2 and f"{port}" in one_line(proc)
    for argv in (["viz", "--port", "abc"], ["viz", "--version"], ["train"], ["keys"],
                 ["viz", "--allow-origin", "evil.com"]):
        proc = ilosa(*argv)
        assert proc.returncode == 2, (argv, proc.stderr)
        one_line(proc)


def _interrupt(argv: list[str], when, tmp_path, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Run ``ilosa argv``, send SIGINT (what Ctrl-C in a terminal sends) once ``when(stderr so far)`` holds or the
    bounded wait ends, and return what it did."""
    err = tmp_path / "stderr.txt"
    with open(err, "w") as stream:
        proc = subprocess.Popen([sys.executable, "-m", "services.cli", *argv], cwd=ROOT, env=ENV,
                                stdout=subprocess.PIPE, stderr=stream, text=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        try:
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline and proc.poll() is None and not when(err.read_text(), proc.pid):
                time.sleep(0.05)
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
            out, _ = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=5)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err.read_text())


def test_ctrl_c_while_training_is_one_line_and_130(tmp_path):
    from ilosa import PolicyConfig
    from services.policy.demos import Demonstration, save_demos

    x = np.linspace([0.4, 0.0, 0.3], [0.5, 0.1, 0.3], 60)
    path = save_demos(tmp_path / "d.demos.npz", [Demonstration(t=np.arange(60) * 0.1, x=x, q=np.zeros((60, 7)))],
                      PolicyConfig(n_restarts=200), 0)  # long enough to be caught in the middle
    r = _interrupt(["train", str(path), "--out", str(tmp_path / "m.npz")],
                   lambda text, _pid: "optimiser runs done" in text, tmp_path)
    assert r.returncode == 130 and "Traceback" not in r.stderr, r.stderr
    assert "interrupted" in r.stderr and not (tmp_path / "m.npz").exists()


def test_ctrl_c_while_ctl_waits_is_one_line_and_130(tmp_path):
    port, = free_ports(1)
    r = _interrupt(["ctl", "status", "--connect", f"tcp/127.0.0.1:{port}", "--wait", "60"],
                   lambda text, _pid: False, tmp_path, timeout=3.0)
    assert r.returncode == 130 and "Traceback" not in r.stderr, r.stderr
    assert one_line(r) == "ilosa ctl: interrupted"


def _loaded(library: str):
    """A ``when`` that holds once the process has mapped a shared library whose path contains ``library``."""
    def when(_text: str, pid: int) -> bool:
        try:
            return library in Path(f"/proc/{pid}/maps").read_text()
        except OSError:
            return False
    return when


@pytest.mark.parametrize("phase", ["zenoh", "mujoco", "started"])
def test_ctrl_c_in_the_first_second_of_up_is_no_traceback(phase, tmp_path):
    """Ctrl-C while up imports Zenoh (the command's modules), while it imports MuJoCo (its options), or just
    after it started the services: no traceback on the console or in a service log."""
    when = (lambda text, _pid: "started policy" in text) if phase == "started" else _loaded(phase)
    r = _interrupt(["up", "--services", "plant,policy", "--scene", "free", "--out", str(tmp_path / "up")],
                   when, tmp_path, timeout=120)
    assert "Traceback" not in r.stderr and r.returncode in (0, 130), r.stderr
    for log in (tmp_path / "up" / "logs").glob("*.log") if (tmp_path / "up" / "logs").exists() else ():
        assert "Traceback" not in log.read_text(), (log.name, log.read_text()[-2000:])


def test_ctrl_c_during_the_demos_start_leaves_no_traceback_in_the_service_logs(tmp_path):
    out = tmp_path / "demo"
    r = _interrupt(["demo", "--out", str(out)], lambda text, _pid: "started teacher" in text, tmp_path)
    assert r.returncode == 130 and "Traceback" not in r.stderr, r.stderr
    logs = list((out / "logs").glob("*.log"))
    assert len(logs) == 4
    for log in logs:
        assert "Traceback" not in log.read_text(), (log.name, log.read_text()[-2000:])


def test_up_and_policy_check_their_files_and_display_before_starting(tmp_path):
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(np.random.default_rng(2).bytes(3000))
    proc = ilosa("up", "--load", str(corrupt), "--out", str(tmp_path / "a"))
    assert proc.returncode == 2 and "corrupt.npz" in one_line(proc)
    assert not (tmp_path / "a" / "logs").exists()  # nothing was started
    env = {k: v for k, v in ENV.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    proc = subprocess.run([sys.executable, "-m", "services.cli", "up", "--viewer", "--out", str(tmp_path / "b")],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "DISPLAY" in one_line(proc)
    (tmp_path / "adir").mkdir()
    port, = free_ports(1)
    proc = ilosa("policy", "--model", str(tmp_path / "adir"), "--listen", f"tcp/127.0.0.1:{port}")
    assert proc.returncode == 2 and "is a folder" in one_line(proc)


def test_ctrl_c_mid_demo_stops_every_service_within_its_grace_and_says_what_was_kept(tmp_path):
    """Ctrl-C after training: every service ends by itself (none is killed after the launcher's grace: the logger
    used to wait on a flush nobody would answer), exit 130, and the message does not claim nothing was written."""
    out = tmp_path / "demo"
    r = _interrupt(["demo", "--out", str(out)], lambda text, _pid: " trained " in text, tmp_path, timeout=300)
    assert r.returncode == 130 and "Traceback" not in r.stderr, r.stderr
    assert "did not stop in time" not in r.stderr, r.stderr
    assert "nothing written" not in r.stderr and str(out) in r.stderr.splitlines()[-1]
    for log in (out / "logs").glob("*.log"):
        assert "Traceback" not in log.read_text(), (log.name, log.read_text()[-2000:])


def test_ctrl_c_while_the_demo_writes_its_report_is_130(tmp_path):
    """README: Ctrl-C on a demo is 130, also once the session is over and the report is being drawn."""
    out = tmp_path / "demo"
    r = _interrupt(["demo", "--out", str(out)], lambda text, _pid: "drawing the learned attractor field" in text,
                   tmp_path, timeout=300)
    assert r.returncode == 130 and "Traceback" not in r.stderr, r.stderr
    assert "SUCCESS" not in r.stderr
