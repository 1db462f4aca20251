"""``python -m services.fleet --robots N[,N...] --routers 1|2 --seconds S``: a fleet of simulated robots
through Zenoh routers, and how many of them one machine carries.

For each N, fresh processes: one ``ilosa router`` (``--routers 1``, ``deploy/fleet/router-a.json5``) or
two linked router to router (``--routers 2``: ``router-b.json5`` connects to ``router-a.json5``; every
plant joins A and every policy B, so each state and each command crosses the link), N simulated plants
(``--scene``, realtime clock at ``--rate`` Hz) and N policy servers, each executing a policy of its own from
a synthetic demonstration that starts at the plant's start pose (robot i's heads off at 360°·i/N, so no two
answer alike). Every process is a Zenoh client of its router, under its own robot id: robot i's keys are
``ilosa/r<ii>/...``, the key prefix ``--robot`` gives (``services/keys.py``). The script's own session, a
client of the plants' router, stamps every state and every command on arrival (``time.monotonic``, one
clock) and prints one row per N:

- commands/s per robot (mean over robots, and the slowest robot);
- **in deadline**: the share of the states published in the window that were answered by a command
  (``state_seq`` = the state's ``seq``) within one period 1/rate of the state's arrival, i.e. before the
  next state is due; a state never answered is a miss; **within hold timeout**: the same share with the
  plants' ``--cmd-timeout`` (50 ms) as the deadline;
- state→command latency p50 and p99 [ms] (first answer to each state; with two routers it includes the
  two crossings of the link);
- the plants' safe holds (a command later than ``--cmd-timeout``, 50 ms of wall time, holds the arm) and
  the policies' overrun ticks in the window;
- CPU per plant, per policy, of the routers and of this monitor [% of one core] over the window, and the
  1-minute load average at its end. The monitor runs on the same machine: its share is in the table.

The machine carries N when every state is answered in deadline and no plant holds. Start-up (2N + 1 or
2 Python processes importing MuJoCo and Zenoh) is not measured: the window opens once every robot's policy
commands its plant (``impedance``, the plant out of hold), after ``--settle`` seconds more.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import statistics
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from ilosa import Policy, PolicyConfig
from ilosa.errors import ConfigError, SchemaError

from . import schemas
from .keys import Keys, check_name
from .launcher import Launcher, ServiceSpec, free_ports
from .runtime import EXIT_FAILED, EXIT_OK, add_log_argument, guarded, make_parser, output_folder, setup_logging
from .session import SessionOptions, undeclare_all

log = logging.getLogger("ilosa.fleet")

DEPLOY = Path(__file__).resolve().parents[1] / "deploy" / "fleet"
#: the router configs: one router, or the second linked to the first
ROUTER_CONFIGS = (DEPLOY / "router-a.json5", DEPLOY / "router-b.json5")
#: the monitor's own robot id (its liveliness token lives there, away from every robot's keys)
MONITOR_ROBOT = "fleet"
#: physics step of the simulated plant [Hz]: the rate must divide it
PHYSICS_HZ = 1000


def robot_ids(n: int) -> list[str]:
    """``r00``, ``r01``, ...: one key chunk each (``ilosa/r00/state``)."""
    return [f"r{i:02d}" for i in range(n)]


@dataclass(frozen=True)
class FleetConfig:
    """One fleet: ``robots`` plant/policy pairs through ``routers`` (1, or 2 linked) at ``rate_hz`` [Hz].

    scene: the plants' scene (``sim_bridge.scenes.SCENES``); cmd_timeout_s: the plants' hold timeout [s].
    """

    robots: int
    routers: int = 1
    rate_hz: float = 100.0
    scene: str = "free"
    cmd_timeout_s: float = 0.05

    def __post_init__(self) -> None:
        from sim_bridge.scenes import SCENES

        if not isinstance(self.robots, int) or not 1 <= self.robots <= 100:
            raise ConfigError(f"robots={self.robots!r} outside [1, 100]")
        if self.routers not in (1, 2):
            raise ConfigError(f"routers={self.routers!r} unknown; valid: 1 (one router), 2 (two linked)")
        ratio = PHYSICS_HZ / self.rate_hz if self.rate_hz > 0 else math.inf
        if not (math.isfinite(ratio) and ratio >= 1 and abs(ratio - round(ratio)) < 1e-9):
            raise ConfigError(f"rate {self.rate_hz!r} Hz must divide the {PHYSICS_HZ} Hz physics, e.g. 100, 250, 500")
        if self.scene not in SCENES:
            raise ConfigError(f"scene {self.scene!r} unknown; valid: {', '.join(SCENES)}")
        if not 0.001 <= self.cmd_timeout_s <= 10.0:
            raise ConfigError(f"cmd_timeout_s={self.cmd_timeout_s!r} outside [0.001, 10] s")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


def demonstration(start: np.ndarray, index: int, count: int, points: int = 40) -> np.ndarray:
    """A synthetic demonstration (points, 3) [m]: 12 cm from ``start`` in the horizontal direction
    360°·index/count, with a 3 cm arc up and back, at even steps."""
    s = np.linspace(0.0, 1.0, points)[:, None]
    angle = 2.0 * math.pi * index / max(count, 1)
    direction = np.array([math.cos(angle), math.sin(angle), 0.0])
    return np.asarray(start, dtype=float) + 0.12 * s * direction + 0.03 * np.sin(math.pi * s) * [0.0, 0.0, 1.0]


def make_models(folder: Path, count: int, scene: str = "free") -> list[Path]:
    """One model file per robot in ``folder`` (``r00.npz`` ...), each from its own synthetic demonstration
    at the plant's start pose. The GPs keep the configuration's kernel values (``train=False``): the policy is
    exact for them and answers every query as a trained one would for its own kernel; training would only
    add start-up time."""
    from sim_bridge import PandaSim

    start = PandaSim(scene, seed=0).state().tcp_pos
    folder = output_folder(folder, "model folder")
    paths = []
    for i, robot in enumerate(robot_ids(count)):
        policy = Policy.from_demonstrations([demonstration(start, i, count)], config=PolicyConfig(), train=False)
        path = folder / f"{robot}.npz"
        policy.save(path)
        paths.append(path)
    return paths


class Fleet(Launcher):
    """The fleet's processes, each joining through its router as a client (not the launcher's peer mesh).

    ``sessions[i]`` is the i-th spec's session; ``monitor`` the supervisor's own (the last index).
    Starting, the start-up check, stopping and the logs are the :class:`Launcher`'s.
    """

    def __init__(self, specs: list[ServiceSpec], sessions: list[SessionOptions], monitor: SessionOptions,
                 log_dir: Path | None) -> None:
        if len(sessions) != len(specs):
            raise ConfigError(f"{len(specs)} services but {len(sessions)} sessions")
        super().__init__(specs, robot=monitor.robot, log_dir=log_dir)
        self.sessions = [*sessions, monitor]

    def options_for(self, index: int) -> SessionOptions:
        return self.sessions[index]

    def stop(self, grace_s: float = 10.0) -> dict[str, int | None]:
        """Stop the services (and the monitor) first, then the routers they leave through; the exit codes."""
        everyone = self.running
        is_router = {name: r.spec.module == "services.router" for name, r in everyone.items()}
        codes: dict[str, int | None] = {}
        try:
            self.running = {n: r for n, r in everyone.items() if not is_router[n]}
            codes.update(super().stop(grace_s))
        finally:
            self.running = {n: r for n, r in everyone.items() if is_router[n]}
            try:
                codes.update(super().stop(grace_s))
            finally:
                self.running = everyone
        return codes


def fleet_layout(cfg: FleetConfig, models: list[Path], folder: Path,
                 ports: list[int] | None = None) -> tuple[list[ServiceSpec], list[SessionOptions], SessionOptions]:
    """The specs and sessions of ``cfg``'s fleet: routers first, then each robot's plant and policy.

    ``ports``: the routers' listening ports on 127.0.0.1 (default: free ones). Plants and the monitor join
    the first router, policies the last.
    """
    if len(models) != cfg.robots:
        raise ConfigError(f"{cfg.robots} robots but {len(models)} model files")
    ports = ports or free_ports(cfg.routers)
    routers = [f"tcp/127.0.0.1:{p}" for p in ports[:cfg.routers]]
    specs: list[ServiceSpec] = []
    sessions: list[SessionOptions] = []
    for i, endpoint in enumerate(routers):
        specs.append(ServiceSpec(f"router-{'ab'[i]}", "services.router", ["--log-level", "WARNING"]))
        sessions.append(SessionOptions(robot=MONITOR_ROBOT, mode="router", listen=(endpoint,),
                                       connect=tuple(routers[:i]), config_file=str(ROUTER_CONFIGS[i])))
    data = folder / "data"
    data.mkdir(parents=True, exist_ok=True)
    rate = f"{cfg.rate_hz:g}"
    for robot, model in zip(robot_ids(cfg.robots), models):
        specs.append(ServiceSpec(f"{robot}-plant", "services.plant", [
            "--scene", cfg.scene, "--clock", "realtime", "--rate", rate, "--cmd-timeout", f"{cfg.cmd_timeout_s:g}",
            "--data-dir", str(data), "--log-level", "WARNING"]))
        sessions.append(SessionOptions(robot=robot, mode="client", connect=(routers[0],)))
        specs.append(ServiceSpec(f"{robot}-policy", "services.policy.server", [
            "--clock", "realtime", "--rate", rate, "--load", str(model), "--execute", "--no-journal",
            "--data-dir", str(data), "--log-level", "WARNING"]))
        sessions.append(SessionOptions(robot=robot, mode="client", connect=(routers[-1],)))
    return specs, sessions, SessionOptions(robot=MONITOR_ROBOT, mode="client", connect=(routers[0],))


@dataclass
class RobotTally:
    """One robot's arrivals at the monitor: state seq → arrival [s], state seq → first answer [s]."""

    states: dict[int, float]
    answers: dict[int, float]
    commands: int = 0
    ready: bool = False
    status_first: dict | None = None
    status_last: dict | None = None
    policy_first: dict | None = None
    policy_last: dict | None = None


class Monitor:
    """Stamps every robot's states and commands on arrival, on a session of its own choosing.

    Payloads are read with msgpack only (``seq``, ``state_seq``, ``mode``, ``safe_hold``): the monitor must
    cost little beside the fleet; a payload that is not such a map is counted in :attr:`malformed` and
    dropped. ``keep=True`` also keeps every state and command decoded and validated by
    :mod:`services.schemas` (for tests: :attr:`kept`, per robot, ``(kind, message)`` in arrival order).
    """

    def __init__(self, session: Any, robots: list[str], keep: bool = False) -> None:
        self.robots = [check_name(r) for r in robots]
        self.keep = keep
        self.tally = {r: RobotTally({}, {}) for r in self.robots}
        self.kept: dict[str, list[tuple[str, dict]]] = {r: [] for r in self.robots}
        self.malformed = 0
        self.recording = False
        self._lock = threading.Lock()
        every = Keys.any_robot()
        self._subs = [session.declare_subscriber(key, self._callback(kind))
                      for key, kind in ((every.state, "state"), (every.cmd_impedance, "impedance"),
                                        (every.plant_status, "plant_status"), (every.policy_status, "policy_status"))]

    def _callback(self, kind: str):
        def on_sample(sample: Any) -> None:
            now = time.monotonic()
            robot = Keys.robot_of(sample.key_expr)
            payload = sample.payload.to_bytes()
            try:
                if len(payload) > schemas.MAX_PAYLOAD:
                    raise SchemaError(f"{kind} payload of {len(payload)} bytes")
                msg = msgpack.unpackb(payload, raw=False) if not self.keep else schemas.decode(kind, payload)
                if not isinstance(msg, dict):
                    raise SchemaError(f"{kind} payload is not a map")
                self._note(robot, kind, msg, now)
            except (ValueError, KeyError, TypeError, SchemaError, msgpack.UnpackException):
                with self._lock:
                    self.malformed += 1
        return on_sample

    def _note(self, robot: str, kind: str, msg: dict, now: float) -> None:
        with self._lock:
            t = self.tally.get(robot)
            if t is None:  # a robot outside this fleet
                return
            if self.keep and kind in ("state", "impedance"):
                self.kept[robot].append((kind, msg))
            if kind == "state":
                if self.recording:
                    t.states[int(msg["seq"])] = now
            elif kind == "impedance":
                seq = int(msg["state_seq"])
                t.commands += self.recording
                if seq in t.states and seq not in t.answers:
                    t.answers[seq] = now
                if msg["mode"] == "impedance":
                    t.ready = True
            elif kind == "plant_status":
                t.status_last = msg
                if self.recording and t.status_first is None:
                    t.status_first = msg
            else:
                t.policy_last = msg
                if self.recording and t.policy_first is None:
                    t.policy_first = msg

    def ready(self) -> list[str]:
        """The robots whose policy commands ``impedance`` and whose plant reports no hold."""
        with self._lock:
            return [r for r, t in self.tally.items()
                    if t.ready and t.status_last is not None and not t.status_last["safe_hold"]]

    def start_window(self) -> None:
        with self._lock:
            for t in self.tally.values():
                t.states.clear(), t.answers.clear()
                t.commands, t.status_first, t.policy_first = 0, None, None
            self.recording = True

    def stop_window(self) -> None:
        """No state counts from now on; answers to the states already counted still do."""
        with self._lock:
            self.recording = False

    def close(self) -> None:
        """Undeclare the subscribers (again: nothing)."""
        subs, self._subs = self._subs, []
        undeclare_all(subs)


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far [s] (Linux ``/proc/<pid>/stat``, fields 14 and 15)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return math.nan
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def percentile(sorted_values: list[float], q: float) -> float:
    """The ``q`` quantile (0..1) of ascending values, nearest rank; NaN when empty."""
    if not sorted_values:
        return math.nan
    return sorted_values[min(len(sorted_values) - 1, max(0, math.ceil(q * len(sorted_values)) - 1))]


def counter_delta(first: dict | None, last: dict | None, *path: str) -> int:
    """``last[path] - first[path]`` of two status messages (0 when either is missing)."""
    def get(msg: dict | None) -> int:
        for key in path:
            msg = (msg or {}).get(key)
        return int(msg or 0)
    return get(last) - get(first) if first is not None and last is not None else 0


def summarise(cfg: FleetConfig, monitor: Monitor, window_s: float, cpu: dict[str, float]) -> dict[str, Any]:
    """One table row from the monitor's tallies and the CPU seconds used per process in the window."""
    period = cfg.period_s
    latencies: list[float] = []
    states = in_time = in_timeout = 0
    rates = []
    holds = overruns = 0
    with monitor._lock:
        for t in monitor.tally.values():
            states += len(t.states)
            for seq, at in t.states.items():
                answer = t.answers.get(seq)
                if answer is not None:
                    latencies.append(answer - at)
                    in_time += answer - at <= period
                    in_timeout += answer - at <= cfg.cmd_timeout_s
            rates.append(t.commands / window_s)
            holds += counter_delta(t.status_first, t.status_last, "counters", "safe_holds")
            overruns += counter_delta(t.policy_first, t.policy_last, "overruns")
    latencies.sort()

    def share(kind: str) -> float:
        values = [v for name, v in cpu.items() if name.endswith(kind)]
        return 100.0 * statistics.fmean(values) / window_s if values else math.nan

    return {"robots": cfg.robots, "routers": cfg.routers, "rate_hz": cfg.rate_hz,
            "cmd_rate_mean": statistics.fmean(rates), "cmd_rate_min": min(rates), "states": states,
            "in_deadline_pct": 100.0 * in_time / states if states else math.nan,
            "in_timeout_pct": 100.0 * in_timeout / states if states else math.nan,
            "p50_ms": 1e3 * percentile(latencies, 0.5), "p99_ms": 1e3 * percentile(latencies, 0.99),
            "safe_holds": holds, "overruns": overruns, "malformed": monitor.malformed,
            "cpu_plant_pct": share("plant"), "cpu_policy_pct": share("policy"),
            "cpu_routers_pct": 100.0 * sum(v for n, v in cpu.items() if n.startswith("router")) / window_s,
            "cpu_monitor_pct": 100.0 * cpu.get("monitor", math.nan) / window_s, "load_1min": os.getloadavg()[0]}


HEADER = ("| N | routers | commands/s per robot (slowest) | in deadline % | within hold timeout % | "
          "state→command p50 / p99 [ms] | "
          "safe holds | policy overruns | CPU plant / policy / routers / monitor [% core] | load 1 min |")


def format_row(row: dict[str, Any]) -> str:
    return (f"| {row['robots']} | {row['routers']} | {row['cmd_rate_mean']:.1f} ({row['cmd_rate_min']:.1f}) | "
            f"{row['in_deadline_pct']:.2f} | {row['in_timeout_pct']:.2f} | {row['p50_ms']:.2f} / {row['p99_ms']:.2f} | {row['safe_holds']} | "
            f"{row['overruns']} | {row['cpu_plant_pct']:.1f} / {row['cpu_policy_pct']:.1f} / "
            f"{row['cpu_routers_pct']:.1f} / {row['cpu_monitor_pct']:.1f} | {row['load_1min']:.2f} |")


def wait_ready(fleet: Fleet, monitor: Monitor, timeout_s: float, stop: threading.Event) -> None:
    """Until every robot is commanded (bounded by ``timeout_s`` of wall time); RuntimeError naming the ones
    that are not, or the process that died."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not stop.is_set():
        failed = fleet.poll_failures()
        if failed:
            raise RuntimeError(f"{failed[0]} exited during start-up; {fleet.tail(failed[0])}")
        if len(monitor.ready()) == len(monitor.robots):
            return
        stop.wait(0.1)
    if not stop.is_set():
        missing = sorted(set(monitor.robots) - set(monitor.ready()))
        raise RuntimeError(f"robot(s) not commanded within {timeout_s:.0f} s: {', '.join(missing)}")


def run_fleet(cfg: FleetConfig, seconds: float, folder: Path, settle_s: float = 2.0, start_timeout_s: float = 600.0,
              stop: threading.Event | None = None) -> dict[str, Any] | None:
    """Start ``cfg``'s fleet, measure ``seconds`` of it, stop every process; the row (None when stopped)."""
    stop = stop or threading.Event()
    models = make_models(folder / "models", cfg.robots, cfg.scene)
    specs, sessions, monitor_opts = fleet_layout(cfg, models, folder)
    with Fleet(specs, sessions, monitor_opts, log_dir=folder / "logs") as fleet:
        fleet.start()
        monitor = Monitor(fleet.node.session, robot_ids(cfg.robots))
        try:
            wait_ready(fleet, monitor, start_timeout_s, stop)
            if stop.wait(settle_s):
                return None
            pids = {name: r.proc.pid for name, r in fleet.running.items()} | {"monitor": os.getpid()}
            cpu0 = {name: cpu_seconds(pid) for name, pid in pids.items()}
            monitor.start_window()
            t0 = time.monotonic()
            while time.monotonic() - t0 < seconds and not stop.is_set():
                failed = fleet.poll_failures()
                if failed:
                    raise RuntimeError(f"{failed[0]} exited during the measurement; {fleet.tail(failed[0])}")
                stop.wait(0.2)
            monitor.stop_window()
            window = time.monotonic() - t0
            cpu = {name: cpu_seconds(pid) - cpu0[name] for name, pid in pids.items()}
            time.sleep(max(0.5, 5 * cfg.period_s))  # the answers to the window's last states
            return None if stop.is_set() else summarise(cfg, monitor, window, cpu)
        finally:
            monitor.close()
            fleet.stop(grace_s=30.0)


def parse_counts(text: str) -> list[int]:
    """``"1,2,4"`` → [1, 2, 4]; ConfigError naming a word that is not a count in [1, 100]."""
    counts = []
    for word in text.split(","):
        if not word.strip().isdigit() or not 1 <= int(word) <= 100:
            raise ConfigError(f"--robots {text!r}: {word!r} is not a number of robots in [1, 100]")
        counts.append(int(word))
    return counts


def main(argv: list[str] | None = None) -> int:
    parser = make_parser("python -m services.fleet", __doc__)
    parser.add_argument("--robots", default="2", metavar="N[,N...]",
                        help="robots in the fleet; a comma-separated list runs one fleet after another "
                             "(default: %(default)s)")
    parser.add_argument("--routers", type=int, default=1, choices=(1, 2),
                        help="1: one router; 2: plants on one router, policies on a second linked to it "
                             "(default: %(default)s)")
    parser.add_argument("--seconds", type=float, default=30.0, help="measured window [s] (default: %(default)s)")
    parser.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                        help="state and policy rate [Hz] (default: %(default)s)")
    parser.add_argument("--scene", default="free", help="the plants' scene (default: %(default)s)")
    parser.add_argument("--settle", type=float, default=2.0, metavar="S",
                        help="wait this long after every robot is commanded before measuring [s] (default: %(default)s)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="folder for models and logs, one subfolder per fleet (default: a temporary folder)")
    add_log_argument(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_level)

    def body() -> int:
        if not 1.0 <= args.seconds <= 3600.0 or not 0.0 <= args.settle <= 600.0:
            raise ConfigError(f"--seconds {args.seconds} outside [1, 3600] or --settle {args.settle} outside [0, 600]")
        configs = [FleetConfig(robots=n, routers=args.routers, rate_hz=args.rate, scene=args.scene)
                   for n in parse_counts(args.robots)]
        out = output_folder(args.out) if args.out else Path(tempfile.mkdtemp(prefix="ilosa-fleet-"))
        print(f"Fleet at {args.rate:g} Hz, {args.seconds:g} s windows, {os.cpu_count()} cores; "
              f"load average at start {os.getloadavg()[0]:.2f}", flush=True)
        print(HEADER + "\n" + "|---" * HEADER.count(" | ") + "|---|", flush=True)
        for cfg in configs:
            folder = out / f"n{cfg.robots}-routers{cfg.routers}"
            try:
                row = run_fleet(cfg, args.seconds, folder, settle_s=args.settle)
            except RuntimeError as exc:
                log.error("N = %d: %s (logs in %s)", cfg.robots, exc, folder / "logs")
                return EXIT_FAILED
            if row is None:
                return EXIT_FAILED
            print(format_row(row), flush=True)
        return EXIT_OK

    return guarded(log, body)


if __name__ == "__main__":
    raise SystemExit(main())
