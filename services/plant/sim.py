"""The simulator backend's command line: ``ilosa plant`` (``--backend sim``, the default), ``python -m services.plant``.

It builds a :class:`sim_bridge.SimPlant` from the options and serves it with
:class:`services.plant.service.PlantService` on the service template (:func:`services.runtime.run_service`);
``--viewer`` adds :class:`services.plant.viewer.ViewerHook`. The options are listed by ``ilosa plant --help``.
"""

from __future__ import annotations

import argparse
import logging
import threading

from ..config_files import load_json_config
from ..datadir import DEFAULT as DEFAULT_DATA_DIR
from ..runtime import Plan, run_service
from ..session import Node
from . import registry, service
from .envelope import envelope_for
from .service import PlantConfig, PlantService

log = logging.getLogger("ilosa.plant")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The simulator backend's own options (the registry adds the session options, --backend, --log-level)."""
    from sim_bridge.scenes import SCENES

    g = parser.add_argument_group("sim backend")
    g.add_argument("--scene", default="unplug", choices=tuple(SCENES), metavar="SCENE",
                   help=f"scene of the simulated plant: {', '.join(SCENES)} (default: %(default)s)")
    g.add_argument("--clock", default="realtime", choices=("realtime", "lockstep"),
                   help="realtime: physics paced to the wall clock; lockstep: the plant is the clock and "
                        "waits for every participant's answer (default: %(default)s)")
    g.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                   help="state / policy rate [Hz], a divisor of the 1000 Hz physics (default: %(default)s)")
    g.add_argument("--cmd-timeout", type=float, default=0.05, metavar="S",
                   help="realtime: safe hold after this long without commands [s of robot time: the simulator's "
                        "clock first stands still up to 1 s for a late command] (default: %(default)s)")
    g.add_argument("--lockstep-timeout", type=float, default=60.0, metavar="S",
                   help="lockstep: safe hold after this much wall time without an answer [s] (default: %(default)s)")
    g.add_argument("--participants", default="policy", metavar="ROLES",
                   help="comma-separated lockstep roles to wait for before time starts (default: %(default)s)")
    g.add_argument("--seed", type=int, default=0, help="seed of the simulator and its disturbance forces (default: %(default)s)")
    g.add_argument("--sim-config", default=None, metavar="FILE",
                   help="JSON file of SimConfig fields (default: none, SimConfig's defaults)")
    g.add_argument("--max-time", type=float, default=0.0, metavar="S",
                   help="stop after this much robot time [s] (default: 0, never)")
    g.add_argument("--data-dir", default=DEFAULT_DATA_DIR, metavar="DIR",
                   help="the only folder remote render requests may write in (default: %(default)s)")
    g.add_argument("--envelope", default="panda", metavar="SPEC",
                   help="the real arms' envelope and equilibrium rules on the simulated arm: 'panda' (the Panda's "
                        "envelope, its workspace floor the scene's), a JSON file of overrides of it "
                        "(services/plant/envelope.py fields), or 'off' (the simulator's own rules only, to compare "
                        "with the numbers before they were on by default); default: %(default)s (see README 'Safety')")
    g.add_argument("--hold-only", action="store_true",
                   help="never forward policy commands; hold at the measured pose, every resume refused (as a real "
                        "arm's --hold-only)")
    g.add_argument("--viewer", action="store_true",
                   help="open MuJoCo's viewer on the plant (needs a display; see services/plant/viewer.py)")
    g.add_argument("--viewer-demos", default=None, metavar="FILE",
                   help="with --viewer: draw the demonstrations of this file (a model's <model>.demos.npz; "
                        "ilosa up --load passes it) (default: none)")


#: said when the viewer opens on a lockstep plant (issue #26 item 1: 1.5-2 Hz at load 12-16, a drag a 30 cm jump)
VIEWER_LOCKSTEP = ("--viewer with --clock lockstep: every step waits for the window to draw, so on a busy machine "
                   "the arm moves a few steps a second and a mouse drag jumps; to teach by hand use --clock realtime "
                   "(the default), which slows its own clock for a late policy instead of holding")


def prepare(args: argparse.Namespace, _stop: threading.Event) -> Plan:
    from sim_bridge import SimConfig, SimPlant  # imported here so that --help stays fast

    envelope, scene_floor = None, True
    if args.envelope == "panda":
        envelope = envelope_for("panda")
    elif args.envelope != "off":  # a file of overrides; its own workspace_lower wins over the scene's floor
        overrides = load_json_config(args.envelope)
        envelope, scene_floor = envelope_for("panda").replace(overrides), "workspace_lower" not in overrides
    cfg = PlantConfig(scene=args.scene, clock=args.clock, rate_hz=args.rate, cmd_timeout_s=args.cmd_timeout,
                      lockstep_timeout_s=args.lockstep_timeout,
                      participants=tuple(p for p in args.participants.split(",") if p), seed=args.seed,
                      max_time_s=args.max_time, data_dir=args.data_dir,
                      envelope=envelope, scene_floor=scene_floor, hold_only=args.hold_only)
    scfg = SimConfig.from_dict(load_json_config(args.sim_config)) if args.sim_config else SimConfig()
    plant = SimPlant(scene=args.scene, config=scfg, seed=args.seed,
                     disturbance=(cfg.disturbance_mean, cfg.disturbance_std, cfg.disturbance_period_s))
    plant.substeps(cfg.period_s)  # a rate that is not a whole number of physics steps: one line, exit 2
    if args.viewer and cfg.clock == "lockstep":
        log.warning(VIEWER_LOCKSTEP)
    demos = []
    if args.viewer and getattr(args, "viewer_demos", None):
        from ..policy.demos import load_demos

        demos = [d.x for d in load_demos(args.viewer_demos).demos]  # DemoFileError: one line, exit 2

    def build(node: Node) -> PlantService:
        service = PlantService(node, plant, cfg)
        if args.viewer:
            from .viewer import ViewerHook

            service.viewer = ViewerHook(node, plant.sim, k_max=scfg.max_stiffness, demos=demos,
                                        on_reset=service.request_reset)  # IlosaError: one line, exit 2
        return service

    def finish(service: PlantService) -> None:
        service.close()
        if service.viewer is not None:
            service.viewer.close()
        plant.close()

    return Plan(build, banner=f"plant up: scene {cfg.scene}, {cfg.clock} clock, {cfg.rate_hz:.0f} Hz, "
                              "in hold until resumed", finish=finish)


def run(args: argparse.Namespace) -> int:
    """Run the simulator backend from parsed options (the service template); the exit code."""
    return run_service(args, name="plant", prog="ilosa plant", prepare=prepare)


def main(argv: list[str] | None = None) -> int:
    backend, args = registry.parse_args(argv, description=service.__doc__.split("\n\n")[0])
    return backend.load().run(args)


if __name__ == "__main__":
    raise SystemExit(main())
