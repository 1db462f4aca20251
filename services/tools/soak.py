"""``python -m services.tools.soak --minutes N``: run the realtime system for N minutes and record how it holds up.

Plant (unplug scene), policy server and logger run as processes on loopback, in realtime; the scripted
teacher teaches one session after another (restarted whenever it finishes, after a ``reset`` of the
policy, so that every session starts from nothing), so the policy trains, executes and saves again and again. Every ``--every`` seconds (default 30) one table row is printed:
the resident memory of each process [MiB] (``VmRSS`` in ``/proc/<pid>/status``), the plant's safe holds
so far, the policy's missed deadlines (``overruns``) so far, the teacher sessions started and the
machine's 1-minute load average (the realtime clock's holds and overruns depend on it).
"""

from __future__ import annotations

import argparse
import logging
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from ..launcher import Launcher, ServiceSpec
from ..session import session_argv

log = logging.getLogger("ilosa.soak")


def rss_mib(pid: int) -> float:
    """Resident set size of process ``pid`` [MiB] (Linux /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


class Latest:
    """The newest message of one subscription."""

    def __init__(self) -> None:
        self.msg: dict | None = None
        self._lock = threading.Lock()

    def __call__(self, _key: str, msg: dict) -> None:
        with self._lock:
            self.msg = msg

    def get(self) -> dict:
        with self._lock:
            return self.msg or {}


def soak(minutes: float, every_s: float, folder: Path) -> list[dict]:
    specs = [ServiceSpec("plant", "services.plant", ["--scene", "unplug", "--clock", "realtime",
                                                              "--data-dir", str(folder)]),
             ServiceSpec("policy", "services.policy.server", ["--clock", "realtime", "--model",
                                                               str(folder / "model.npz"), "--data-dir", str(folder)]),
             ServiceSpec("logger", "services.foxglove.logger", ["--out", str(folder / "soak.mcap")]),
             ServiceSpec("teacher", "services.experiments.teacher_service", ["--task", "unplug", "--clock", "realtime"],
                         oneshot=True)]
    rows: list[dict] = []
    with Launcher(specs, log_dir=folder / "logs") as launcher:
        launcher.start()
        launcher.wait_alive(["plant", "policy", "logger"], timeout=120)
        plant, policy = Latest(), Latest()
        launcher.node.subscribe(launcher.node.keys.plant_status, "plant_status", plant)
        launcher.node.subscribe(launcher.node.keys.policy_status, "policy_status", policy)
        teacher_argv = [sys.executable, "-m", specs[3].module, *specs[3].args, *session_argv(launcher.options_for(3))]
        teacher, sessions = launcher.running["teacher"].proc, 1
        start = time.monotonic()
        next_row = start + every_s
        print("| t [s] | " + " | ".join(f"{s.name} RSS [MiB]" for s in specs[:3])
              + " | safe holds | policy overruns | teacher sessions | load 1 min |")
        print("|---" * 8 + "|")
        while time.monotonic() - start < 60.0 * minutes:
            failed = launcher.poll_failures()
            if failed:
                raise RuntimeError(f"{failed[0]} died during the soak: {launcher.tail(failed[0])}")
            if teacher.poll() is not None:  # a session ended: forget it and teach the next one from scratch
                # (without the reset the policy keeps every demonstration and trains on all of them: the
                # model and the training time grow session by session, and RSS would measure that, not leaks)
                launcher.node.request(launcher.node.keys.policy_ctl("reset"), timeout=60.0)
                teacher = subprocess.Popen(teacher_argv, stdout=open(folder / "logs" / f"teacher{sessions}.log", "w"),
                                           stderr=subprocess.STDOUT)
                launcher.running["teacher"].proc = teacher
                sessions += 1
            if time.monotonic() >= next_row:
                next_row += every_s
                row = {"t_s": round(time.monotonic() - start, 1),
                       **{f"rss_{n}_mib": rss_mib(launcher.running[n].proc.pid) for n in ("plant", "policy", "logger")},
                       "safe_holds": plant.get().get("counters", {}).get("safe_holds"),
                       "overruns": policy.get().get("overruns"), "sessions": sessions, "load": os.getloadavg()[0]}
                rows.append(row)
                print(f"| {row['t_s']:.0f} | {row['rss_plant_mib']:.1f} | {row['rss_policy_mib']:.1f} | "
                      f"{row['rss_logger_mib']:.1f} | {row['safe_holds']} | {row['overruns']} | {sessions} | "
                      f"{row['load']:.1f} |", flush=True)
            time.sleep(0.2)
        # the logger finishes its 3D scene queue and the recording's index before it exits (tens of seconds
        # on a loaded machine after an hour): a short grace would kill it and leave the recording unindexed
        codes = launcher.stop(grace_s=120.0)
        if any(code not in (0, None) for name, code in codes.items() if name != "teacher"):  # (cut short: 1)
            log.warning("exit codes at the end of the soak: %s", codes)
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.tools.soak", description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="how long to run (default %(default)s)")
    parser.add_argument("--every", type=float, default=30.0, help="seconds between rows (default %(default)s)")
    parser.add_argument("--out", default=None, help="folder for logs, model and recording (default: a temp folder)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not (0 < args.minutes <= 24 * 60 and 1 <= args.every <= 3600):
        log.error("--minutes must be in (0, 1440] and --every in [1, 3600]")
        return 2
    folder = Path(args.out or tempfile.mkdtemp(prefix="ilosa-soak-"))
    folder.mkdir(parents=True, exist_ok=True)
    try:
        soak(args.minutes, args.every, folder)
    except RuntimeError as exc:
        log.error("%s", exc)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
