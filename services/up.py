"""``ilosa up``: start a chosen set of services as separate processes and supervise them.

Example: ``ilosa up --services plant,policy,logger --scene unplug`` starts the
simulated plant, the policy server and the logger on loopback peers and keeps
them running until Ctrl-C, or until one of them dies (then all are stopped).
Connect a SpaceNavigator with ``ilosa teleop --device hidraw`` on the same
machine (``--connect`` to any endpoint printed at start-up).
"""

from __future__ import annotations

import argparse
import logging
import threading
from pathlib import Path

from ilosa.errors import ConfigError

from .launcher import Launcher, ServiceSpec
from .session import setup_logging, stop_on_signals

log = logging.getLogger("ilosa.up")

KNOWN = ("plant", "policy", "logger", "teacher", "viz")


def _plant_args(args: argparse.Namespace) -> list[str]:
    if getattr(args, "backend", "sim") == "franka":  # a real Franka over FCI (README "A real Franka (FCI)")
        if not args.robot_ip:
            raise ConfigError("--backend franka needs --robot-ip (the robot's FCI address)")
        return ["--backend", "franka", "--robot-ip", args.robot_ip, "--rate", str(args.rate)] + \
            (["--no-realtime"] if args.no_realtime else [])
    return ["--scene", args.scene, "--clock", args.clock, "--rate", str(args.rate)] + \
        (["--viewer"] if getattr(args, "viewer", False) else [])


def specs_for(names: list[str], args: argparse.Namespace) -> list[ServiceSpec]:
    out = Path(args.out)
    table = {
        "plant": ServiceSpec("plant", "services.plant_service", _plant_args(args)),
        "policy": ServiceSpec("policy", "services.policy_server",
                              ["--clock", args.clock, "--rate", str(args.rate), "--model", str(out / "model.npz")]
                              + (["--load", args.load] if args.load else [])),
        "logger": ServiceSpec("logger", "services.logger", ["--out", str(out / "session.mcap")]),
        "teacher": ServiceSpec("teacher", "services.teacher_service", ["--clock", args.clock], oneshot=True),
        "viz": ServiceSpec("viz", "services.viz", ["--port", "8765"]),  # Foxglove: ws://127.0.0.1:8765
    }
    bad = [n for n in names if n not in table]
    if bad:
        raise ConfigError(f"unknown service(s) {', '.join(bad)}; valid: {', '.join(KNOWN)}")
    return [table[n] for n in names]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ilosa up", description=__doc__.split("\n\n")[0])
    parser.add_argument("--services", default="plant,policy,logger", help="comma-separated (default %(default)s)")
    parser.add_argument("--scene", default="unplug")
    parser.add_argument("--clock", default="realtime", choices=("realtime", "lockstep"))
    parser.add_argument("--rate", type=float, default=100.0)
    parser.add_argument("--load", default=None, help="model file for the policy server")
    parser.add_argument("--backend", default="sim", choices=("sim", "franka"), help="plant backend (default %(default)s)")
    parser.add_argument("--robot-ip", default=None, help="with --backend franka: the robot's FCI address")
    parser.add_argument("--no-realtime", action="store_true", help="with --backend franka: a simulator, no RT kernel")
    parser.add_argument("--out", default="out/up", help="folder for logs, model and recording")
    parser.add_argument("--viewer", action="store_true", help="open MuJoCo's viewer on the plant (needs a display)")
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    try:
        specs = specs_for([n for n in args.services.split(",") if n], args)
    except ConfigError as exc:
        log.error("%s", exc)
        return 2
    stop = threading.Event()
    stop_on_signals(stop)
    launcher = Launcher(specs, log_dir=Path(args.out) / "logs")
    try:
        launcher.start()
        launcher.wait_alive([s.name for s in specs], timeout=60.0)
        log.info("up: %s; endpoints %s", ", ".join(f"{p['name']}={p['pid']}" for p in launcher.pids()),
                 ", ".join(launcher.endpoints))
        while not stop.is_set():
            failed = launcher.poll_failures()
            if failed:
                log.error("%s exited; stopping everything. %s", failed[0], launcher.tail(failed[0]))
                return 1
            stop.wait(0.2)
        return 0
    except RuntimeError as exc:
        log.error("%s", exc)
        return 1
    finally:
        launcher.stop()


if __name__ == "__main__":
    raise SystemExit(main())
