"""``ilosa up``: start a chosen set of services as separate processes and supervise them.

Example: ``ilosa up --services plant,policy,logger --scene unplug`` starts the
simulated plant, the policy server and the logger on loopback peers and keeps
them running until Ctrl-C, or until one of them dies (then all are stopped).
It prints which service listens where: connect a SpaceNavigator with
``ilosa teleop --device hidraw --connect <an endpoint>`` on the same machine.
``--port-base 7447`` puts the services on fixed ports 7447, 7448, ... in the
order of ``--services`` (the supervisor's own session last), and viz's Foxglove
WebSocket on the port after that (without it: 8765).

``ilosa up --robots N [--routers 2]`` runs a fleet instead: N simulated plants, each with its own policy
server executing (``--load`` for every robot, else a synthetic demonstration each), under ``ilosa/r00/``,
``ilosa/r01/``, ... through one ``ilosa router`` or two linked router to router (plants on the first,
policies on the second; ``deploy/fleet/``). ``python -m services.fleet`` measures such a fleet.
"""

from __future__ import annotations

import argparse
import logging
import os
from pathlib import Path

from ilosa.errors import ConfigError

from .keys import DEFAULT_ROBOT
from .launcher import Launcher, ServiceSpec, add_zenoh_arguments, check_port_free
from .runtime import (EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, add_log_argument, guarded, make_parser, output_folder,
                      resolve_argv, setup_logging, stop_on_signals)
from .session import SessionOptions, check_session_options

log = logging.getLogger("ilosa.up")

KNOWN = ("plant", "policy", "logger", "teacher", "viz")


def _plant_args(args: argparse.Namespace) -> list[str]:
    if getattr(args, "backend", "sim") == "franka":  # a real Franka over FCI (README "A real Franka (FCI)")
        if not args.robot_ip:
            raise ConfigError("--backend franka needs --robot-ip (the robot's FCI address)")
        return ["--backend", "franka", "--robot-ip", args.robot_ip, "--rate", str(args.rate)] + \
            (["--no-realtime"] if args.no_realtime else []) + _cmd_timeout(args) + \
            (["--insecure-loopback"] if getattr(args, "insecure_loopback", False) else [])
    return ["--scene", args.scene, "--clock", args.clock, "--rate", str(args.rate)] + \
        (["--viewer"] if getattr(args, "viewer", False) else []) + _cmd_timeout(args) + _viewer_demos(args)


def _viewer_demos(args: argparse.Namespace) -> list[str]:
    """With --viewer and --load: the demonstrations beside the model, for the viewer to draw (if there are any)."""
    from .policy.demos import demos_path_for

    if not (getattr(args, "viewer", False) and getattr(args, "load", None)):
        return []
    path = demos_path_for(args.load)
    return ["--viewer-demos", str(path)] if path.is_file() else []


def _cmd_timeout(args: argparse.Namespace) -> list[str]:
    value = getattr(args, "cmd_timeout", None)
    return [] if value is None else ["--cmd-timeout", str(value)]


#: the Foxglove WebSocket port of ``viz`` without --port-base (with it: the port after the supervisor's)
VIZ_PORT = 8765


def viz_port(names: list[str], args: argparse.Namespace) -> int:
    """The WebSocket port of ``viz``: :data:`VIZ_PORT`, or with ``--port-base`` the next after the supervisor's."""
    return VIZ_PORT if args.port_base is None else args.port_base + len(names) + 1


def specs_for(names: list[str], args: argparse.Namespace) -> list[ServiceSpec]:
    if not names:
        raise ConfigError(f"--services {args.services!r} names no service; give some of {', '.join(KNOWN)}")
    out = Path(args.out)
    table = {
        "plant": ServiceSpec("plant", "services.plant", _plant_args(args)),
        "policy": ServiceSpec("policy", "services.policy.server",
                              ["--clock", args.clock, "--rate", str(args.rate), "--model", str(out / "model.npz")]
                              + (["--load", args.load] if args.load else [])),
        "logger": ServiceSpec("logger", "services.foxglove.logger", ["--out", str(out / "session.mcap")]),
        "teacher": ServiceSpec("teacher", "services.experiments.teacher_service",
                               ["--task", args.task, "--clock", args.clock], oneshot=True),
        "viz": ServiceSpec("viz", "services.foxglove.live", ["--port", str(viz_port(names, args))]  # Foxglove
                           + [w for o in getattr(args, "allow_origin", None) or [] for w in ("--allow-origin", o)]),
    }
    bad = [n for n in names if n not in table]
    if bad:
        raise ConfigError(f"unknown service(s) {', '.join(bad)}; valid: {', '.join(KNOWN)}")
    if len(set(names)) != len(names):
        raise ConfigError(f"--services {','.join(names)} names a service twice")
    return [table[n] for n in names]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from sim_bridge.scenes import SCENES

    parser.add_argument("--services", default="plant,policy,logger",
                        help=f"comma-separated, from {', '.join(KNOWN)} (default: %(default)s)")
    parser.add_argument("--scene", default="unplug", choices=tuple(SCENES), metavar="SCENE",
                        help=f"scene of the simulated plant: {', '.join(SCENES)} (default: %(default)s)")
    parser.add_argument("--task", default="unplug", help="the teacher's task, with --services ...,teacher "
                                                         "(default: %(default)s)")
    parser.add_argument("--clock", default="realtime", choices=("realtime", "lockstep"),
                        help="clock of every service (default: %(default)s)")
    parser.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                        help="state / policy rate [Hz] (default: %(default)s)")
    parser.add_argument("--load", default=None, metavar="FILE", help="model file for the policy server (default: none)")
    parser.add_argument("--backend", default="sim", choices=("sim", "franka"), help="plant backend (default: %(default)s)")
    parser.add_argument("--robot-ip", default=None,
                        help="with --backend franka: the robot's FCI address (default: none, required)")
    parser.add_argument("--no-realtime", action="store_true", help="with --backend franka: a simulator, no RT kernel")
    parser.add_argument("--out", default="out/up", metavar="DIR",
                        help="folder for the logs, the model and the recording (default: %(default)s)")
    parser.add_argument("--viewer", action="store_true", help="open MuJoCo's viewer on the plant (needs a display)")
    parser.add_argument("--allow-origin", action="append", default=[], metavar="ORIGIN",
                        help="with viz: also accept web pages of ORIGIN, e.g. https://app.foxglove.dev for Foxglove "
                             "in a browser (repeatable; default: none, see ilosa viz --help)")
    parser.add_argument("--cmd-timeout", type=float, default=None, metavar="S",
                        help="the plant's safe hold after this long without a command [s]; robot time (the "
                             "simulator slows its clock for a late policy first, README Clocks) (default: the "
                             "plant's, 0.05)")
    parser.add_argument("--port-base", type=int, default=None, metavar="PORT",
                        help="fixed ports PORT, PORT+1, ... for the services in --services order, the supervisor "
                             "last (default: free ports)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address every service listens on (default: %(default)s, this machine only)")
    f = parser.add_argument_group("fleet")
    f.add_argument("--robots", type=int, default=None, metavar="N",
                   help="a fleet of N plant/policy pairs under ilosa/r00/ ... through routers, instead of "
                        "--services; --port-base puts the router(s) on PORT, PORT+1 (default: none)")
    f.add_argument("--routers", type=int, default=1, choices=(1, 2),
                   help="with --robots: 1 router, or 2 linked (plants on one, policies on the other) "
                        "(default: %(default)s)")
    g = add_zenoh_arguments(parser)
    g.add_argument("--insecure-loopback", action="store_true",
                   help="with --backend franka: run the real arm WITHOUT authentication, on loopback only "
                        "(any local user can command it); otherwise --keys or --zenoh-config is required")
    add_log_argument(parser)


def check_exposure(args: argparse.Namespace) -> None:
    """A real arm is never unauthenticated by default (:mod:`services.exposure`): ConfigError if it would be."""
    if args.keys and args.zenoh_config:
        raise ConfigError("--keys and --zenoh-config exclude each other: the keys folder has each service's config")
    if args.keys and not (Path(args.keys) / "ca.pem").is_file():
        raise ConfigError(f"--keys {args.keys}: no ca.pem there; make the folder with 'ilosa keys init --out DIR'")
    if getattr(args, "backend", "sim") == "sim":
        return
    if args.keys or args.zenoh_config:  # the plant checks that its config really authenticates
        return
    if not args.insecure_loopback:
        raise ConfigError(f"--backend {args.backend} refuses to start unauthenticated: give --keys DIR (ilosa keys "
                          "init) or --zenoh-config, or --insecure-loopback to run on loopback only")
    from .exposure import LOOPBACK_HOSTS
    if args.host not in LOOPBACK_HOSTS:
        raise ConfigError(f"--insecure-loopback listens on loopback only; --host {args.host} is not")


def main(argv: list[str] | None = None) -> int:
    stop = stop_on_signals()  # first: add_arguments imports MuJoCo, which a KeyboardInterrupt would break
    parser = make_parser("ilosa up", __doc__)
    add_arguments(parser)
    args = parser.parse_args(resolve_argv(argv))
    setup_logging(args.log_level)
    if stop.is_set():
        log.info("interrupted before anything started")
        return EXIT_INTERRUPTED

    def body() -> int:
        if args.robots is not None:
            return run_fleet(args, stop)
        specs = specs_for([n for n in args.services.split(",") if n], args)
        check_exposure(args)
        check_session_options(SessionOptions(robot=args.robot, config_file=args.zenoh_config))
        check_before_start(args)
        if args.allow_origin:
            from .foxglove.gate import GateConfig
            GateConfig(allow_origins=tuple(args.allow_origin))  # a malformed origin is one line now
        if any(s.name == "viz" for s in specs):
            check_port_free(args.host if args.host not in ("0.0.0.0", "::") else "127.0.0.1",
                            viz_port([s.name for s in specs], args), "viz's Foxglove WebSocket")
        out = output_folder(args.out)
        launcher = Launcher(specs, robot=args.robot, log_dir=out / "logs", host=args.host,
                            port_base=args.port_base, config_file=args.zenoh_config,
                            keys=Path(args.keys) if args.keys else None)
        try:
            launcher.start()
            launcher.wait_alive([s.name for s in specs], timeout=60.0, stop=stop)
            if stop.is_set():  # Ctrl-C while the services start: interrupted (once up, Ctrl-C is the stop: 0)
                log.info("interrupted while the services started; stopped them")
                return EXIT_INTERRUPTED
            width = max(len(s.name) for s in specs)
            lines = [f"  {s.name:<{width}}  pid {launcher.running[s.name].proc.pid:<7d} listens on "
                     f"{launcher.endpoint_of(s.name)}   log {out / 'logs' / (s.name + '.log')}" for s in specs]
            if "logger" in args.services.split(","):
                lines.append(f"  recording  {out / 'session.mcap'}")
            if "policy" in args.services.split(","):
                lines.append(f"  model      {out / 'model.npz'} (saved on request and at shutdown)")
            if "viz" in args.services.split(","):
                lines.append(f"  foxglove   ws://127.0.0.1:{viz_port([s.name for s in specs], args)} "
                             "(in Foxglove: Open connection > Foxglove WebSocket)")
            log.info("up (robot %s); Ctrl-C stops everything:\n%s\n  connect another program with --connect %s",
                     args.robot, "\n".join(lines), launcher.endpoint_of(specs[0].name))
            return supervise(launcher, stop)
        except RuntimeError as exc:
            log.error("%s", exc)
            return EXIT_FAILED
        finally:
            launcher.stop()

    return guarded(log, body)


def check_before_start(args: argparse.Namespace) -> None:
    """ConfigError for what a service would fail on once started: an unreadable --load, --viewer with no display."""
    if args.load:
        from .policy.teaching import policy_or_error
        policy_or_error(args.load)
    if getattr(args, "viewer", False) and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ConfigError("--viewer needs a display and DISPLAY is not set: run it on a desktop, or under "
                          "xvfb-run (MUJOCO_GL=glfw)")


def supervise(launcher: Launcher, stop) -> int:
    """Until ``stop`` (exit 0) or until a long-running service exits (1, the tail of its log logged)."""
    while not stop.is_set():
        failed = launcher.poll_failures()
        if failed:
            log.error("%s exited; stopping everything. %s", failed[0], launcher.tail(failed[0]))
            return EXIT_FAILED
        stop.wait(0.2)
    return EXIT_OK


def run_fleet(args: argparse.Namespace, stop) -> int:
    """``--robots N``: start the fleet (:mod:`services.fleet`), say where everything is, supervise until Ctrl-C."""
    import shutil

    from .fleet import Fleet, FleetConfig, Monitor, fleet_layout, make_models, robot_ids, wait_ready

    if args.services != "plant,policy,logger" or args.backend != "sim" or args.clock != "realtime" \
            or args.robot != DEFAULT_ROBOT or args.zenoh_config or args.keys:
        raise ConfigError("--robots runs each robot's sim plant and policy in realtime under ilosa/r00/ ...: "
                          "leave out --services, --backend, --clock, --robot, --zenoh-config and --keys")
    cfg = FleetConfig(robots=args.robots, routers=args.routers, rate_hz=args.rate, scene=args.scene)
    ports = None
    if args.port_base is not None:  # the routers on PORT (and PORT+1), so that others find them
        if not 1 <= args.port_base <= 65535 - cfg.routers:
            raise ConfigError(f"--port-base {args.port_base} outside [1, {65535 - cfg.routers}]")
        ports = [args.port_base + i for i in range(cfg.routers)]
    out = output_folder(args.out)
    if args.load:
        if not Path(args.load).is_file():
            raise ConfigError(f"--load {args.load}: no such model file")
        models = [out / "models" / f"{r}.npz" for r in robot_ids(cfg.robots)]
        output_folder(out / "models")
        for m in models:
            shutil.copyfile(args.load, m)
    else:
        models = make_models(out / "models", cfg.robots, cfg.scene)
    specs, sessions, monitor_opts = fleet_layout(cfg, models, out, ports)
    with Fleet(specs, sessions, monitor_opts, log_dir=out / "logs") as fleet:
        fleet.start()
        monitor = Monitor(fleet.node.session, robot_ids(cfg.robots))
        try:
            wait_ready(fleet, monitor, 600.0, stop)
            monitor.close()  # it was for the start-up only: reading every message would cost a share of a core
            if stop.is_set():
                return EXIT_OK
            routers = [" ".join(o.listen) for o in sessions if o.mode == "router"]
            log.info("fleet up: %d robots (%s) through %s; logs in %s; Ctrl-C stops everything\n"
                     "  connect another program with --mode client --connect %s --robot r00",
                     cfg.robots, ", ".join(robot_ids(cfg.robots)), " linked to ".join(reversed(routers)),
                     out / "logs", routers[0])
            return supervise(fleet, stop)
        except RuntimeError as exc:
            log.error("%s", exc)
            return EXIT_FAILED
        finally:
            monitor.close()


if __name__ == "__main__":
    raise SystemExit(main())
