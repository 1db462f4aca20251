"""Runs an experiment's sessions as real processes in lockstep and collects what its analysis needs.

A *phase* is one session: logger, plant, policy server and scripted teacher as four processes on
loopback peers (see :func:`services.launcher.session_specs`), until the teacher is done. A run is one or
more phases (the disturbance experiment teaches first, then executes the saved model with and
without the prior). Each phase leaves its folder with ``session.mcap``, ``model.npz``, the config
files it was given and one log per process.

Phases may run side by side in threads (``ilosa experiment --jobs``): each session has its own free
loopback ports and connects only to its own processes, and a lockstep session is a function of its seed
alone, whatever runs beside it. Picking ports and starting the processes is serialised (:data:`_STARTING`)
so that two sessions never pick the same free port before either has bound it; :data:`CANCEL` stops every
running phase (Ctrl-C), each raising :class:`Cancelled` after its processes are stopped.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Protocol

from ..launcher import Launcher, session_specs
from .contract import Note
from .metrics import data_efficiency
from .recording import Recording, from_mcap
from .unplug.outcome import outcome

log = logging.getLogger("ilosa.experiment")

#: set to stop every running phase (their processes are stopped; each raises :class:`Cancelled`)
CANCEL = threading.Event()
#: held from picking a session's free ports until its processes listen on them
_STARTING = threading.Lock()
#: SIGINT grace of a finished session's processes: the logger closes its recording within it
STOP_GRACE_S = 30.0


class Cancelled(RuntimeError):
    """A phase stopped because :data:`CANCEL` was set."""

#: session metrics every run reports: the logger's (task-neutral), the policy's counters, and the unplug task's
#: success test applied to the recording (goal error, plug out, success: every experiment has reported them;
#: an experiment with a test of its own overrides them in its analysis)
SESSION_KEYS = ("demo_time_s", "feedback_time_s", "data_efficiency", "goal_error_m", "success", "plug_out",
                "n_points", "feedback_inputs", "appended", "rounds", "rounds_of_correction", "safe_holds")


@dataclass
class PhaseResult:
    folder: Path
    session: dict[str, Any]  # the logger's session metrics, with the policy's final counters
    recording: Recording
    teacher_exit: int | None
    wall_s: float

    @property
    def rounds(self) -> list[dict]:
        """The teacher's round records as the notes carried them."""
        return [e[3] for e in self.recording.events if e[2] == Note.ROUND_FINISHED]


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _write(path: Path, obj: dict) -> str:
    path.write_text(json.dumps(_plain(obj), indent=1))
    return str(path)


def _wait_teacher(launcher: Launcher, stall_s: float) -> int | None:
    """The teacher's exit code once it exits; None when cancelled, when a service died, or after ``stall_s``
    seconds of wall time in which the plant published no new state (the lockstep session stopped advancing).

    A lockstep session is bounded in robot time, so a busy machine makes it slower but it still ends; a limit on
    its whole wall time would fail a healthy session by the machine's luck."""
    seen = [0]
    launcher.node.subscribe(launcher.node.keys.state, "state", lambda _k, _m: seen.__setitem__(0, seen[0] + 1))
    count, since = -1, time.monotonic()
    while True:
        code = launcher.wait_exit("teacher", 1.0, stop=CANCEL)
        if code is not None or CANCEL.is_set() or launcher.poll_failures():
            return code
        if seen[0] != count:
            count, since = seen[0], time.monotonic()
        elif time.monotonic() - since > stall_s:
            log.error("no new state for %.0f s of wall time: the session stopped advancing", stall_s)
            return None


def run_phase(folder: Path, scene: str, task: str, seed: int, teacher_config: dict | None = None,
              policy_config: dict | None = None, sim_config: dict | None = None, load: Path | None = None,
              rate: float = 100.0, timeout: float = 600.0, max_time_s: float = 0.0,
              envelope: Mapping | None = None) -> PhaseResult:
    """One session as four processes; returns its metrics and recording."""
    folder.mkdir(parents=True, exist_ok=True)
    teacher_config = {**(teacher_config or {}), "seed": seed}
    plant_args = ["--sim-config", _write(folder / "sim.json", sim_config or {})]
    if max_time_s:
        plant_args += ["--max-time", str(max_time_s)]  # the horizon: the plant stops, the session ends
    if envelope:  # the experiment's overrides of the plant's envelope (ExperimentSpec.envelope)
        plant_args += ["--envelope", _write(folder / "envelope.json", dict(envelope))]
    policy_args = ["--policy-config", _write(folder / "policy.json", policy_config or {})]
    if load is not None:
        policy_args += ["--load", str(load)]
    teacher_args = ["--teacher-config", _write(folder / "teacher.json", teacher_config)]
    specs = session_specs(folder, seed, "lockstep", rate, scene=scene, task=task, plant_args=plant_args,
                          policy_args=policy_args, teacher_args=teacher_args)
    started = time.monotonic()
    launcher = None
    try:
        with _STARTING:
            if CANCEL.is_set():
                raise Cancelled(f"session in {folder} not started: cancelled")
            launcher = Launcher(specs, log_dir=folder / "logs")
            launcher.start()
            launcher.wait_alive([s.name for s in specs], timeout=60.0, stop=CANCEL)
        code = _wait_teacher(launcher, timeout)
        if CANCEL.is_set():
            raise Cancelled(f"session in {folder} cancelled")
        plant = launcher.running["plant"].proc
        if code is None and not (max_time_s and plant.poll() == 0):
            raise RuntimeError(f"session in {folder} did not finish: {launcher.tail('teacher')}")
        node = launcher.node
        # the logger drains its queue before it answers (up to 60 s on a loaded machine)
        session = node.request(node.keys.logger_ctl("metrics"), timeout=75.0)
        status = node.request(node.keys.policy_ctl("status"), timeout=10.0)
        if status.get("n_points", 0) > 0:
            node.request(node.keys.policy_ctl("save"), {"path": "model.npz"}, timeout=10.0)
    finally:
        if launcher is not None:
            launcher.stop(grace_s=STOP_GRACE_S)
    n_in, n_app = status["n_corrections"], status["n_appended"]
    session.update(n_points=status["n_points"], feedback_inputs=n_in, appended=n_app,
                   data_efficiency=data_efficiency(n_in, n_app))
    recording = from_mcap(folder / "session.mcap")
    if session.get("ok"):  # beside the logger's answer (a refused reply, {"ok": False, ...}, stays as it was)
        session.update(outcome(recording))
    return PhaseResult(folder, session, recording, code, time.monotonic() - started)


def session_part(ph: PhaseResult) -> dict[str, Any]:
    """The session metrics every run reports (:data:`SESSION_KEYS`)."""
    return {k: ph.session.get(k) for k in SESSION_KEYS}


class Analysed(Protocol):
    """What a run needs of an experiment (:class:`.registry.Experiment` is one): its spec and analysis."""

    spec: Any

    def analyse(self, rec: Any, teacher_rounds: list[dict]) -> dict[str, Any]: ...


def run_single(exp: Analysed, seed: int, folder: Path, rate: float) -> tuple[dict[str, Any], Recording]:
    """One run of ``exp`` (an :class:`.registry.Experiment`) as one session: (metrics, recording)."""
    spec = exp.spec
    ph = run_phase(folder, scene=spec.scene, task=spec.task, seed=seed, teacher_config=spec.teacher_config,
                   policy_config=spec.policy_config, sim_config=spec.sim_config, rate=rate,
                   max_time_s=spec.max_time_s, envelope=spec.envelope)
    metrics = {"seed": seed, **session_part(ph), **exp.analyse(ph.recording, ph.rounds), "wall_s": round(ph.wall_s, 2)}
    if (folder / "model.npz").exists():
        metrics["model"] = str(folder / "model.npz")
    return metrics, ph.recording
