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
import json
import logging
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from .experiments.metrics import data_efficiency
from .launcher import Launcher, ServiceSpec
from .session import setup_logging

log = logging.getLogger("ilosa.demo")


def demo_specs(out: Path, seed: int, clock: str, rate: float, scene: str = "unplug", task: str = "unplug",
               max_rounds: int | None = None, plant_args: list[str] | None = None,
               policy_args: list[str] | None = None, teacher_args: list[str] | None = None) -> list[ServiceSpec]:
    """The four processes of a teaching session: logger, plant, policy server, scripted teacher."""
    r, lockstep = str(rate), clock == "lockstep"
    return [
        ServiceSpec("logger", "services.logger",
                    ["--out", str(out / "session.mcap")] + (["--lockstep"] if lockstep else [])),
        ServiceSpec("plant", "services.plant_service",
                    ["--scene", scene, "--clock", clock, "--rate", r, "--participants",
                     "policy,teacher,logger" if lockstep else "policy,teacher",
                     "--seed", str(seed), "--data-dir", str(out)]
                    # lockstep freezes simulated time while the plant waits, so a slow answer (training with
                    # 20 restarts on a loaded 2-core machine took over 60 s) must not count as a hung policy
                    + (["--lockstep-timeout", "600"] if lockstep else []) + (plant_args or [])),
        ServiceSpec("policy", "services.policy_server",
                    ["--clock", clock, "--rate", r, "--model", str(out / "model.npz"), "--seed", str(seed),
                     "--data-dir", str(out)]
                    + (["--expect-teacher"] if clock == "lockstep" else []) + (policy_args or [])),
        ServiceSpec("teacher", "services.teacher_service",
                    ["--task", task, "--clock", clock] + ([] if max_rounds is None else ["--max-rounds", str(max_rounds)])
                    + (teacher_args or []), oneshot=True),
    ]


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
             timeout: float = 900.0, keys: Path | None = None, live_port: int | None = None) -> dict[str, Any]:
    """Run the session and write its files; returns the metrics. ``keys``: run it under mTLS (see Launcher).
    ``live_port``: also serve it to Foxglove (``ilosa viz``)."""
    out.mkdir(parents=True, exist_ok=True)
    specs = demo_specs(out, seed, clock, rate)
    if live_port is not None:  # ``ilosa viz``: it only listens, so the session is the same with or without it
        specs.append(ServiceSpec("viz", "services.viz", ["--port", str(live_port)]))
        log.info("live view: open ws://127.0.0.1:%d in Foxglove", live_port)
    stop = threading.Event()
    started = time.monotonic()
    launcher = Launcher(specs, log_dir=out / "logs", keys=keys)
    progress = Progress()
    try:
        launcher.start()
        launcher.node.subscribe(launcher.node.keys.events_all, "event", progress)
        launcher.wait_alive([s.name for s in specs], timeout=60.0)
        log.info("all services up: %s", ", ".join(f"{p['name']}={p['pid']}" for p in launcher.pids()))
        code = launcher.wait_exit("teacher", timeout, stop)
        if code is None:
            raise RuntimeError("the session did not finish: " + launcher.tail("teacher"))
        node = launcher.node
        metrics = node.request(node.keys.logger_ctl("metrics"), timeout=10.0)
        status = node.request(node.keys.policy_ctl("status"), timeout=10.0)
        node.request(node.keys.policy_ctl("save"), {"path": "model.npz"}, timeout=10.0)
        info = node.request(node.keys.sim_ctl("info"), timeout=10.0)["info"]
        snap = node.request(node.keys.sim_ctl("render"), {"path": "scene.png"}, timeout=60.0)
        if not snap.get("ok"):
            log.warning("no scene snapshot: %s", snap.get("error"))
    finally:
        codes = launcher.stop()
    n_in, n_app = status["n_corrections"], status["n_appended"]
    metrics.update(n_points=status["n_points"], feedback_inputs=n_in, appended=n_app,
                   data_efficiency=data_efficiency(n_in, n_app))
    metrics["services"] = launcher.pids() + [{"name": "demo", "pid": os.getpid()}]
    metrics["exit_codes"] = codes
    metrics["teacher_exit_code"] = code
    metrics["wall_time_s"] = round(time.monotonic() - started, 2)
    metrics["seed"], metrics["clock"] = seed, clock
    figure = None
    try:
        from ilosa import Policy

        from .experiments.unplug.report import demos_from_mcap, plot_attractor_field
        demos = demos_from_mcap(out / "session.mcap")
        figure = Path(plot_attractor_field(Policy.load(out / "model.npz"), demos, out / "attractor_field.png",
                                           goal=np.asarray(info["goal"]) if info.get("goal") is not None else None,
                                           scene_info=info)).name
    except Exception as exc:  # a missing figure must not lose the metrics
        log.warning("attractor field figure not written: %s", exc)
    scene3d = None
    try:  # what Foxglove's 3D panel shows of the recording, drawn headless
        from .scene_png import render_recording
        scene3d = Path(render_recording(out / "session.mcap", out / "scene3d.png", out / "model.npz",
                                        goal=np.asarray(info["goal"]) if info.get("goal") is not None else None)).name
    except Exception as exc:
        log.warning("3D scene figure not written: %s", exc)
    from .experiments.unplug.report import demo_report
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=float))
    (out / "report.md").write_text(demo_report(metrics, figure, seed, clock, scene3d=scene3d))
    return metrics


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="out/demo", help="output folder (default %(default)s)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--clock", default="lockstep", choices=("lockstep", "realtime"))
    parser.add_argument("--rate", type=float, default=100.0, help="policy rate in Hz (default %(default)s)")
    parser.add_argument("--timeout", type=float, default=900.0, help="wall-time limit of the session [s]")
    parser.add_argument("--live", nargs="?", type=int, const=8765, default=None, metavar="PORT",
                        help="serve the session to Foxglove (ilosa viz) on ws://127.0.0.1:PORT (default 8765)")
    parser.add_argument("--log-level", default="INFO")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ilosa demo", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    os.environ.setdefault("MUJOCO_GL", "egl")
    out = Path(args.out)
    try:
        m = run_demo(out, args.seed, args.clock, args.rate, args.timeout, live_port=args.live)
    except (RuntimeError, ConnectionError) as exc:
        log.error("demo failed: %s", exc)
        return 1
    log.info("%s: goal error %.4f m, data efficiency %.1f %%, feedback %.2f s, %d points; report in %s",
             "SUCCESS" if m["success"] else "FAILURE", m["goal_error_m"], 100 * m["data_efficiency"],
             m["feedback_time_s"], m["n_points"], out / "report.md")
    return 0 if m["success"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
