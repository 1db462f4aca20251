"""Loop-rate figures of the franka backend against franky-sim: ``python -m services.franka.bench [--cycles N]``.

Three rows, same run, same machine, each against a fresh franky-sim process on its own loopback address:

- ``bare pylibfranka``: the baseline, ``readOnce`` then ``writeOnce(Torques(0))``, nothing else;
- ``torque loop``: :class:`services.franka.loop.TorqueLoop` in hold (model terms, the impedance law, limits,
  snapshot), without the Zenoh side;
- ``law only``: one :meth:`FrankaLaw.torque` call on fixed libfranka arrays, no robot (the compute budget).

- ``backend: loop + Zenoh side``: the whole backend in one process (the loop's thread, state at 100 Hz and
  status on a loopback Node), so the cost of sharing the interpreter with the Zenoh side shows;

Columns: cycles, wall rate [Hz], late cycles (robot-time period > 1.5 ms: packets the loop missed), worst
robot-time period [ms], mean wall time per cycle [ms], mean CPU time of this process per cycle [ms] (every
thread; the difference between wall and CPU time is waiting: for franky-sim's packet, or for a core). franky-sim is a Python server: its own step rate is
the ceiling of the first two rows (the README's table says what this machine measured).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .config import FrankaConfig
from .law import FrankaLaw, Setpoint
from .loop import TorqueLoop

ROOT = Path(__file__).resolve().parents[2]


class _Sim:
    def __init__(self) -> None:
        env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen([sys.executable, "-m", "services.franka.simulator"], env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline().split()
        if not line or line[0] != "ready":
            self.close()
            raise RuntimeError("franky-sim did not start")
        self.host = line[1]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)


def _timed(fn) -> tuple[float, float]:
    """Wall and CPU time (this process, every thread) [s] of ``fn()``."""
    w, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w, time.process_time() - c


def bare(host: str, cycles: int) -> dict:
    import pylibfranka as plf

    robot = plf.Robot(host, plf.RealtimeConfig.kIgnore)
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    ctrl = robot.start_torque_control()
    zero = plf.Torques([0.0] * 7)
    late, worst = 0, 0.0

    def body() -> None:
        nonlocal late, worst
        for _ in range(cycles):
            _state, period = ctrl.readOnce()
            p = period.to_sec()
            late += p > 0.0015
            worst = max(worst, p)
            ctrl.writeOnce(zero)

    wall, cpu = _timed(body)
    fin = plf.Torques([0.0] * 7)
    fin.motion_finished = True
    ctrl.readOnce()
    ctrl.writeOnce(fin)
    return {"cycles": cycles, "hz": cycles / wall, "late": late, "worst_ms": worst * 1e3, "ms": wall / cycles * 1e3,
            "cpu_ms": cpu / cycles * 1e3}


def ours(host: str, cycles: int) -> dict:
    loop = TorqueLoop(FrankaConfig(robot_ip=host, realtime=False), max_cycles=cycles)
    wall, cpu = _timed(loop.run)
    return _loop_row(loop, wall, cpu)


def backend(host: str, cycles: int) -> dict:
    """The whole backend in one process: the loop's thread plus the Zenoh side (state at 100 Hz, status at
    10 Hz, a Node on loopback with no peer), as ``ilosa plant --backend franka`` runs it."""
    import threading

    from ..session import SessionOptions
    from .backend import FrankaBackend
    from ..launcher import free_ports

    cfg = FrankaConfig(robot_ip=host, realtime=False)
    loop = TorqueLoop(cfg, max_cycles=cycles)
    be = FrankaBackend(SessionOptions(listen=(f"tcp/127.0.0.1:{free_ports(1)[0]}",)), cfg, loop=loop)
    try:
        wall, cpu = _timed(lambda: be.run(threading.Event()))
    finally:
        be.close()
    return _loop_row(loop, wall, cpu)


def _loop_row(loop: TorqueLoop, wall: float, cpu: float) -> dict:
    s = loop.stats
    n = max(s["cycles"], 1)
    return {"cycles": s["cycles"], "hz": s["cycles"] / wall, "late": s["late_cycles"],
            "worst_ms": s["worst_period_ms"], "ms": wall / n * 1e3, "cpu_ms": cpu / n * 1e3}


def law_only(reps: int) -> dict:
    from sim_bridge import PandaSim

    sim = PandaSim("free")
    m, d = sim.model, sim.data
    import mujoco

    jp, jr = np.zeros((3, 7)), np.zeros((3, 7))
    mujoco.mj_jacSite(m, d, jp, jr, sim._h.site)
    mass = np.zeros((7, 7))
    mujoco.mj_fullM(m, d, mass)
    st = sim.state()
    law = FrankaLaw()
    law.install(Setpoint("impedance", st.tcp_pos + 0.01, st.tcp_quat, np.full(3, 500.0), st.q, 5.0))
    args = (st.q, st.dq, st.tcp_pos, st.tcp_quat, np.vstack([jp, jr]), mass, np.asarray(d.qfrc_bias))
    def body() -> None:
        for _ in range(reps):
            law.torque(*args)

    wall, cpu = _timed(body)
    return {"cycles": reps, "hz": reps / wall, "late": "-", "worst_ms": "-", "ms": wall / reps * 1e3,
            "cpu_ms": cpu / reps * 1e3}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.franka.bench", description=__doc__.split("\n")[0])
    parser.add_argument("--cycles", type=int, default=3000, help="cycles per row (default %(default)s)")
    args = parser.parse_args(argv)
    rows = []
    for name, fn in (("bare pylibfranka (baseline)", bare), ("torque loop (ours)", ours),
                     ("backend: loop + Zenoh side", backend)):
        sim = _Sim()
        try:
            rows.append((name, fn(sim.host, args.cycles)))
        finally:
            sim.close()
    rows.append(("law only (ours, no robot)", law_only(args.cycles)))
    print(f"| {'row':28s} | cycles | wall Hz | late > 1.5 ms | worst period ms | ms / cycle | CPU ms / cycle |")
    print(f"|{'-' * 30}|-------:|--------:|--------------:|----------------:|-----------:|---------------:|")
    for name, r in rows:  # the command's product
        worst = r["worst_ms"] if isinstance(r["worst_ms"], str) else f"{r['worst_ms']:.1f}"
        print(f"| {name:28s} | {r['cycles']:6d} | {r['hz']:7.0f} | {str(r['late']):>13s} | {worst:>15s} "
              f"| {r['ms']:10.3f} | {r['cpu_ms']:14.3f} |")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
