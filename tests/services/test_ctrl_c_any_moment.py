"""Ctrl-C at any moment of ``ilosa up``, ``demo``, ``train`` and ``ctl``: one line, exit 130, no traceback.

Issue #26 item 10: a Ctrl-C in the first ~0.1 s of ``ilosa up`` printed a KeyboardInterrupt traceback (Python
raised it in the middle of an import, before the command's own handling). The test runs the command as a person
does, through the ``ilosa`` console script (``python -m services.cli`` where that is not installed), and sends
SIGINT (what Ctrl-C in a terminal sends) after each of several delays from 0 on, and at moments of its start
told by what it has loaded (numpy's core, Zenoh, MuJoCo: ``/proc/<pid>/maps``), which a busy machine's slow
start-up would otherwise push past every delay; no assert depends on how long anything took: whatever the moment,
the outcome is one of

- killed by SIGINT before the interpreter had its own handler (the kernel's default action: nothing printed, the
  shell reports 130), or
- exit 130 with one line saying it was interrupted last (``ilosa <command>: interrupted`` while the command's
  modules load, the command's own line after), and no traceback;
- for ``up`` once it is up (it has said ``Ctrl-C stops everything``): Ctrl-C is its documented stop, exit 0.

What ILoSA cannot answer is a Ctrl-C inside the interpreter's own start-up, before any line of ILoSA runs
(CPython's ``site``, the ``.pth`` files of the environment, the console script's first import): CPython prints its
traceback there. Such a run is told by its traceback, which then holds no frame of ILoSA's files; it is counted
and printed, not failed. A traceback through any ILoSA file fails.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from services.launcher import free_ports

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
DELAYS_S = (0.0, 0.03, 0.1, 0.3, 1.0)
#: shared libraries whose loading marks a moment of each command's start (a path fragment of the library)
LOADED = {"up": ("_multiarray_umath", "zenoh", "mujoco"), "demo": ("_multiarray_umath", "zenoh", "mujoco"),
          "train": ("_multiarray_umath", "scipy"), "ctl": ("_multiarray_umath", "zenoh")}
SCRIPT = Path(sys.executable).with_name("ilosa")


def launcher() -> list[str]:
    return [str(SCRIPT)] if SCRIPT.is_file() else [sys.executable, "-m", "services.cli"]


def loaded(pid: int, library: str) -> bool:
    try:
        return library in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def interrupted_after(argv: list[str], when: float | str, tmp_path: Path) -> tuple[int, str]:
    """Run ``ilosa argv`` and SIGINT it ``when`` s after the start, or once it has mapped the library ``when``
    (at most 120 s); (exit code, stderr). Bounded: 120 s more to stop."""
    err = tmp_path / f"stderr-{when}.txt"
    with open(err, "w") as stream:
        # SIGINT as a terminal gives it (a shell without job control would start us with it ignored)
        proc = subprocess.Popen([*launcher(), *argv], cwd=tmp_path, env=ENV, stdout=subprocess.DEVNULL, stderr=stream,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        try:
            if isinstance(when, str):
                deadline = time.monotonic() + 120.0
                while time.monotonic() < deadline and proc.poll() is None and not loaded(proc.pid, when):
                    time.sleep(0.002)
            else:
                time.sleep(when)
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
    return proc.returncode, err.read_text()


#: ILoSA's own packages: a virtual environment may live inside the checkout (CI's ``.venv-ci``), and its files
#: (``site``, the editable install's finder) are the interpreter's start-up, not ILoSA
PACKAGES = tuple(f"{ROOT / name}{os.sep}" for name in ("ilosa", "services", "sim_bridge", "teleop"))


def ilosa_frames(stderr: str) -> list[str]:
    """The traceback lines that name a file of ILoSA's packages."""
    return [line for line in stderr.splitlines()
            if line.strip().startswith("File ") and any(pkg in line for pkg in PACKAGES)]


def commands(tmp_path: Path) -> dict[str, list[str]]:
    from ilosa import PolicyConfig
    from services.policy.demos import Demonstration, save_demos

    x = np.linspace([0.4, 0.0, 0.3], [0.5, 0.1, 0.3], 60)
    demos = save_demos(tmp_path / "d.demos.npz", [Demonstration(t=np.arange(60) * 0.1, x=x, q=np.zeros((60, 7)))],
                       PolicyConfig(n_restarts=200), 0)  # long enough not to end by itself
    port, = free_ports(1)
    return {"up": ["up", "--services", "plant,policy", "--scene", "free", "--out", str(tmp_path / "up")],
            "demo": ["demo", "--out", str(tmp_path / "demo")],
            "train": ["train", str(demos), "--out", str(tmp_path / "m.npz")],
            "ctl": ["ctl", "status", "--connect", f"tcp/127.0.0.1:{port}", "--wait", "60"]}


@pytest.mark.slow
@pytest.mark.parametrize("command", ["up", "demo", "train", "ctl"])
def test_ctrl_c_at_any_moment_is_one_line_and_130(command, tmp_path):
    argv = commands(tmp_path)[command]
    outcomes, in_interpreter = [], []
    for delay in (*DELAYS_S, *LOADED[command]):
        code, stderr = interrupted_after(argv, delay, tmp_path)
        lines = [line for line in stderr.splitlines() if line.strip()]
        if "Traceback" in stderr and not ilosa_frames(stderr):
            in_interpreter.append(delay)  # CPython's own start-up: before any line of ILoSA (module docstring)
            continue
        outcomes.append((delay, code))
        assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, (delay, stderr[-3000:])
        if code == -signal.SIGINT:  # before the interpreter's handler: the kernel ended it, nothing printed
            assert not lines, (delay, stderr[-2000:])
        elif command == "up" and "Ctrl-C stops everything" in stderr:
            assert code == 0, (delay, code, stderr[-2000:])
        else:
            assert code == 130, (delay, code, stderr[-2000:])
            assert lines and "interrupted" in lines[-1], (delay, lines[-3:])
    print(f"{command}: (delay, exit code) {outcomes}; in the interpreter's own start-up at {in_interpreter}")
    assert outcomes  # at least one Ctrl-C reached ILoSA or the kernel's default: the test looked at something


#: a command registered through the CLI's own registry whose main is interrupted by a real SIGINT before it has a
#: handler of its own: where ``ilosa demo`` was, at load 15, inside argparse's lazy ``import shutil``
LATE_COMMAND = """
import os, signal, sys, time
from services import cli
cli.command("late", "tests.services.test_ctrl_c_any_moment", "interrupted in its own first lines", "interrupted_main")
sys.exit(cli.main(["late"]))
"""


def interrupted_main(_argv: list[str]) -> int:
    """The ``late`` command: SIGINT to itself, then ordinary Python that the interrupt lands in (bounded)."""
    os.kill(os.getpid(), signal.SIGINT)
    for _ in range(500):
        time.sleep(0.01)
    return 0


def test_a_ctrl_c_in_a_commands_first_lines_is_one_line_and_130():
    """After its modules are in, the CLI gives Python's handler back; until the command installs its own (demo's
    argument parsing comes first), a Ctrl-C is still one line and 130, not a KeyboardInterrupt traceback."""
    r = subprocess.run([sys.executable, "-c", LATE_COMMAND], cwd=ROOT, env=ENV, capture_output=True, text=True,
                       timeout=120, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert r.returncode == 130, (r.returncode, r.stderr[-2000:])
    assert r.stderr.splitlines() == ["ilosa late: interrupted"], r.stderr[-2000:]
