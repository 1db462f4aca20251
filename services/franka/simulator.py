"""franky-sim's MuJoCo FR3 serving libfranka's protocol on a loopback address, with a hand to push it.

``python -m services.franka.simulator [--host 127.0.0.1] [--initial-q ...] [--base-z 0.2]``

franky-sim (1.0.4, github.com/TimSchneider42/franky-sim c24ae82) implements the FCI wire protocol in
Python: TCP command port 1337 (``franka_robot_server.py``; libfranka always connects to 1337, so parallel
simulators differ by address, not port), UDP state at 1 kHz of simulated time, gravity added to every
torque command (``base_simulator.py`` ``torque_control``), as the real robot does.

Without ``--host`` a free address is drawn from 127.0.0.0/8 (franky-sim tries the candidates in turn and
binds the first free one), so concurrent runs never collide. The chosen address is printed as the first
stdout line, ``ready <address>``. Commands on stdin, one a line:

- ``force FX FY FZ``: a constant force [N] on the TCP, base frame, from the next physics step on (applied in
  franky-sim's pre-step hook through ``xfrc_applied`` on the hand body, with the moment of acting at the TCP);
- ``tcp``: print ``tcp X Y Z T`` (the simulator's own TCP position [m] in the robot base frame and its
  simulated time [s]);
- ``quit``.

This is a test and bench tool: it imports franky-sim, which the ``test`` extra installs.
"""

from __future__ import annotations

import argparse
import random
import sys
import threading

import numpy as np

#: the TCP in franky-sim's hand body frame [m] (RobotParameters.ee_tcp_xyz; the hand body carries the -45 deg yaw)
TCP_IN_HAND = np.array([0.0, 0.0, 0.1034])


def _candidates(rng: random.Random):
    while True:
        yield f"127.{rng.randrange(1, 255)}.{rng.randrange(0, 256)}.{rng.randrange(1, 255)}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.franka.simulator", description=__doc__.split("\n")[0])
    parser.add_argument("--host", default=None, help="loopback address to bind (default: a free random 127.x.y.z)")
    parser.add_argument("--initial-q", type=float, nargs=7, default=None, help="start configuration [rad]")
    parser.add_argument("--base-z", type=float, default=0.0, help="height of the robot base above the floor [m]")
    parser.add_argument("--frictionless", action="store_true",
                        help="zero the bundled model's joint friction (frictionloss) of the arm")
    args = parser.parse_args(argv)
    if args.host is not None and not args.host.startswith("127."):
        parser.error(f"--host {args.host!r}: only loopback (127.x.y.z) addresses")

    import franky_sim
    from franky_sim.mujoco_simulator import MujocoSimulator

    force = np.zeros(3)
    lock = threading.Lock()
    sim = MujocoSimulator()
    sim.init()
    kw = {} if args.initial_q is None else {"initial_q": tuple(args.initial_q)}
    robot = sim.add_robot(position=(0.0, 0.0, args.base_z), **kw)
    hosts = [args.host] if args.host else _candidates(random.Random())
    server = franky_sim.SimulationServer(sim, hostname_candidates=hosts)
    server.init()
    model, data = sim.model, sim.data
    import mujoco

    if args.frictionless:
        model.dof_frictionloss[robot._dof_addrs] = 0.0
    hand = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "robot0_hand")
    base = np.array([0.0, 0.0, args.base_z])

    def tcp_world() -> np.ndarray:
        return data.xpos[hand] + data.xmat[hand].reshape(3, 3) @ TCP_IN_HAND

    def push(_sim) -> None:
        with lock:
            f = force.copy()
        data.xfrc_applied[hand, :3] = f
        data.xfrc_applied[hand, 3:] = np.cross(tcp_world() - data.xipos[hand], f)

    sim.register_pre_step_callback(push)
    print(f"ready {robot.hostname}", flush=True)
    server.run_async()
    try:
        for line in sys.stdin:
            words = line.split()
            if not words:
                continue
            if words[0] == "quit":
                break
            if words[0] == "force" and len(words) == 4:
                try:
                    f = np.array([float(w) for w in words[1:]])
                except ValueError:
                    print(f"error bad force {line.strip()!r}", flush=True)
                    continue
                if np.all(np.isfinite(f)):
                    with lock:
                        force[:] = f
                    print("ok", flush=True)
                else:
                    print("error non-finite force", flush=True)
            elif words[0] == "tcp":
                p = tcp_world() - base
                print(f"tcp {float(p[0])!r} {float(p[1])!r} {float(p[2])!r} {float(data.time)!r}", flush=True)
            else:
                print(f"error unknown command {line.strip()!r}; valid: force FX FY FZ, tcp, quit", flush=True)
    finally:
        server.cleanup()
        sim.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
