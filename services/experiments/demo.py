"""``ilosa demo``: the whole teaching session, headless, as separate processes on loopback.

1. starts the logger, then the plant (unplug scene), the policy server and the scripted teacher,
   each its own process and Zenoh peer with explicit endpoints, multicast off;
2. waits for every liveliness token;
3. the teacher demonstrates kinesthetically, the policy trains, the teacher corrects rounds of
   execution and marks the goal, until a round succeeds without feedback (the clean execution);
4. writes ``report.md``, ``metrics.json``, ``session.mcap``, ``model.npz``, ``attractor_field.png``,
   ``scene3d.png`` and one log per process to the output folder, and stops every process.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from ilosa.errors import ConfigError

from ..keys import DEFAULT_ROBOT
from ..launcher import Launcher, ServiceSpec, add_zenoh_arguments, session_specs
from ..runtime import (EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, add_log_argument, guarded, make_parser, output_folder,
                       resolve_argv, setup_logging, stop_on_signals)
from ..session import SessionOptions, check_session_options
from .metrics import data_efficiency, rounded
from .recording import from_mcap
from .unplug.outcome import outcome

log = logging.getLogger("ilosa.demo")


class Progress:
    """Logs the session's events as they happen (the demo's progress display)."""

    SHOWN = {"recording_started", "recording_stopped", "trained", "executing_started", "goal_marked",
             "round_started", "round_finished", "session_finished", "safe_hold_entered", "plug_released"}

    def __init__(self) -> None:
        self.finished = threading.Event()

    def __call__(self, key: str, msg: Any) -> None:
        if not isinstance(msg, dict) or msg.get("name") not in self.SHOWN:
            return
        detail = {k: v for k, v in msg["detail"].items() if k != "hyperparameters"}
        log.info("[t=%6.2f s] %-18s %s", msg["t"], msg["name"], json.dumps(detail, default=float))
        if msg["name"] == "session_finished":
            self.finished.set()


def run_demo(out: Path, seed: int = 0, clock: str = "lockstep", rate: float = 100.0,
             timeout: float = 900.0, keys: Path | None = None, robot: str = DEFAULT_ROBOT,
             zenoh_config: str | None = None, stop: threading.Event | None = None,
             live_port: int | None = None) -> dict[str, Any]:
    """Run the session and write its files; returns the metrics. ``keys``: run it under mTLS (see Launcher).
    ``stop`` (Ctrl-C) ends it early (:class:`Interrupted`). ``live_port``: also serve it to Foxglove (``ilosa viz``)."""
    out = output_folder(out)
    specs = session_specs(out, seed, clock, rate)
    if live_port is not None:  # ``ilosa viz``: it only listens, so the session is the same with or without it
        specs.append(ServiceSpec("viz", "services.foxglove.live", ["--port", str(live_port)]))
        log.info("live view: open ws://127.0.0.1:%d in Foxglove", live_port)
    stop = stop or threading.Event()
    started = time.monotonic()
    launcher = Launcher(specs, robot=robot, log_dir=out / "logs", keys=keys, config_file=zenoh_config)
    progress = Progress()
    try:
        launcher.start()
        launcher.node.subscribe(launcher.node.keys.events_all, "event", progress)
        launcher.wait_alive([s.name for s in specs], timeout=60.0, stop=stop)
        if stop.is_set():
            raise Interrupted("the demo was interrupted")
        log.info("all services up: %s", ", ".join(f"{p['name']}={p['pid']}" for p in launcher.pids()))
        code = launcher.wait_exit("teacher", timeout, stop)
        if code is None:
            if stop.is_set():
                raise Interrupted("the demo was interrupted")
            raise RuntimeError("the session did not finish: " + launcher.tail("teacher"))
        node = launcher.node
        log.info("session over: collecting the metrics from the logger and saving the model to %s",
                 out / "model.npz")
        metrics = node.request(node.keys.logger_ctl("metrics"), timeout=10.0)
        status = node.request(node.keys.policy_ctl("status"), timeout=10.0)
        node.request(node.keys.policy_ctl("save"), {"path": "model.npz"}, timeout=10.0)
        info = node.request(node.keys.sim_ctl("info"), timeout=10.0)["info"]
        log.info("rendering the final scene to %s", out / "scene.png")
        snap = node.request(node.keys.sim_ctl("render"), {"path": "scene.png"}, timeout=60.0)
        if not snap.get("ok"):
            log.warning("no scene snapshot: %s", snap.get("error"))
    finally:
        log.info("stopping the services (logs in %s)", out / "logs")
        codes = launcher.stop()
    n_in, n_app = status["n_corrections"], status["n_appended"]
    metrics.update(n_points=status["n_points"], feedback_inputs=n_in, appended=n_app,
                   data_efficiency=data_efficiency(n_in, n_app))
    metrics["services"] = launcher.pids() + [{"name": "demo", "pid": os.getpid()}]
    metrics["exit_codes"] = codes
    metrics["teacher_exit_code"] = code
    metrics["wall_time_s"] = round(time.monotonic() - started, 2)
    metrics["seed"], metrics["clock"] = seed, clock
    metrics.update(outcome(from_mcap(out / "session.mcap", robot)))  # the unplug task's test, on the recording
    from .unplug.report import demo_report
    # six significant digits (the comparison of two demos before and after a change reads these: --tol 1e-6);
    # written before the figures, which take tens of seconds on a busy machine and which Ctrl-C may cut short
    (out / "metrics.json").write_text(json.dumps(rounded(metrics), indent=2, default=float))
    (out / "report.md").write_text(demo_report(metrics, None, seed, clock, scene3d=None))
    figure = scene3d = None
    goal = np.asarray(info["goal"]) if info.get("goal") is not None else None
    try:
        with interruptible(stop):
            log.info("drawing the learned attractor field from %s", out / "session.mcap")
            try:
                from ilosa import Policy

                from .unplug.report import demos_from_mcap, plot_attractor_field
                demos = demos_from_mcap(out / "session.mcap")
                figure = Path(plot_attractor_field(Policy.load(out / "model.npz"), demos, out / "attractor_field.png",
                                                   goal=goal, scene_info=info)).name
            except Exception as exc:  # a missing figure must not lose the metrics
                log.warning("attractor field figure not written: %s", exc)
            try:  # what Foxglove's 3D panel shows of the recording, drawn headless
                from ..foxglove.scene_png import render_recording
                scene3d = Path(render_recording(out / "session.mcap", out / "scene3d.png", out / "model.npz",
                                                goal=goal)).name
            except Exception as exc:
                log.warning("3D scene figure not written: %s", exc)
    except DrawingInterrupted:
        log.warning("figures not drawn: interrupted (the metrics and the report are written, without them)")
        return metrics
    (out / "report.md").write_text(demo_report(metrics, figure, seed, clock, scene3d=scene3d))
    return metrics


class DrawingInterrupted(BaseException):
    """Ctrl-C or SIGTERM while the report's figures are drawn (a BaseException, so that the figures' own
    ``except Exception`` does not take it for a figure that failed)."""


@contextlib.contextmanager
def interruptible(stop: threading.Event):
    """Within the block (the main thread), SIGINT and SIGTERM set ``stop`` and raise :class:`DrawingInterrupted`
    at once, instead of only setting ``stop``: drawing the figures takes 35 s at load 10, and a person who
    presses Ctrl-C then waits for none of it. Raises at entry when ``stop`` is set already."""
    if stop.is_set():
        raise DrawingInterrupted()

    def handler(signum: int, _frame: object) -> None:
        stop.set()
        raise DrawingInterrupted()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)


class Interrupted(Exception):
    """Ctrl-C during the demo: the services were stopped, nothing was written."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="out/demo", metavar="DIR",
                        help="output folder, made if missing (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the plant and of the training (default: %(default)s)")
    parser.add_argument("--clock", default="lockstep", choices=("lockstep", "realtime"),
                        help="lockstep: reproducible, as fast as the machine allows; realtime: paced to the wall "
                             "clock (default: %(default)s)")
    parser.add_argument("--rate", type=float, default=100.0, metavar="HZ", help="policy rate [Hz] (default: %(default)s)")
    parser.add_argument("--timeout", type=float, default=900.0, metavar="S",
                        help="wall-time limit of the session [s] (default: %(default)s)")
    parser.add_argument("--live", nargs="?", type=int, const=8765, default=None, metavar="PORT",
                        help="serve the session to Foxglove (ilosa viz) on ws://127.0.0.1:PORT "
                             "(default: off; PORT 8765 when given alone)")
    add_zenoh_arguments(parser)
    add_log_argument(parser)


def main(argv: list[str] | None = None) -> int:
    parser = make_parser("ilosa demo", __doc__)
    add_arguments(parser)
    args = parser.parse_args(resolve_argv(argv))
    setup_logging(args.log_level)
    os.environ.setdefault("MUJOCO_GL", "egl")
    stop = stop_on_signals()

    def body() -> int:
        check_session_options(SessionOptions(robot=args.robot, config_file=args.zenoh_config))
        from ..policy.config import ServerConfig
        record_hz = ServerConfig.record_hz
        if not record_hz <= args.rate <= 1000.0:  # checked here, before any process starts
            raise ConfigError(f"--rate {args.rate:g} Hz outside [{record_hz:g}, 1000]: the policy records "
                              f"demonstrations at {record_hz:g} Hz and answers each state")
        if args.live is not None:
            from ..launcher import check_port_free
            check_port_free("127.0.0.1", args.live, "--live", "give another PORT")
        if args.keys and args.zenoh_config:
            raise ConfigError("--keys and --zenoh-config exclude each other: the keys folder has each service's config")
        if args.keys and not (Path(args.keys) / "ca.pem").is_file():
            raise ConfigError(f"--keys {args.keys}: no ca.pem there; make the folder with 'ilosa keys init --out DIR'")
        out = output_folder(args.out)
        try:
            m = run_demo(out, args.seed, args.clock, args.rate, args.timeout, robot=args.robot,
                         zenoh_config=args.zenoh_config, stop=stop, live_port=args.live,
                         keys=Path(args.keys) if args.keys else None)
        except Interrupted as exc:
            log.error("%s: services stopped; no report written (what the services saved, the recording and "
                      "the model, is in %s)", exc, out)
            return EXIT_INTERRUPTED
        except (RuntimeError, ConnectionError) as exc:
            log.error("demo failed: %s", exc)
            return EXIT_FAILED
        if stop.is_set():  # Ctrl-C while the report was written: its figures are missing
            log.error("interrupted while drawing the report's figures: %s has the metrics, not the figures",
                      out / "report.md")
            return EXIT_INTERRUPTED
        log.info("%s: goal error %.4f m, data efficiency %.1f %%, feedback %.2f s, %d points, %.0f s",
                 "SUCCESS" if m["success"] else "FAILURE", m["goal_error_m"], 100 * m["data_efficiency"],
                 m["feedback_time_s"], m["n_points"], m["wall_time_s"])
        print(f"report: {out / 'report.md'}")  # the command's product: where to look
        return EXIT_OK if m["success"] else EXIT_FAILED

    return guarded(log, body)


if __name__ == "__main__":
    raise SystemExit(main())
