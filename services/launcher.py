"""Start a set of services as separate processes on loopback peers, supervise them, stop them cleanly.

Every process is a Zenoh peer that listens on its own ``tcp/127.0.0.1:<port>``
and connects to every other one, with multicast scouting off, so nothing leaves
the machine. :class:`Launcher` waits for each service's liveliness token before
it reports the system up. On Ctrl-C, or when a process that should keep running
dies, it sends SIGTERM to all, waits, and kills what is left.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from ilosa.errors import ConfigError

from .keys import DEFAULT_ROBOT, Keys
from .session import Node, SessionOptions, session_argv

log = logging.getLogger("ilosa.launcher")


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> argparse._ArgumentGroup:
    """The ``zenoh`` options of a command that launches services (``ilosa up``, ``ilosa demo``): ``--robot``,
    ``--zenoh-config``, ``--keys``; the group, for a command's own additions."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--robot", default=DEFAULT_ROBOT, help="robot id in every key (default: %(default)s)")
    g.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="zenoh JSON5 config file every service reads first (default: none)")
    g.add_argument("--keys", default=None, metavar="DIR",
                   help="a folder made by 'ilosa keys init': every service joins as its own mTLS identity under "
                        "the ACL (default: none, plain TCP on loopback)")
    return g


def free_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """``n`` distinct TCP ports that were free a moment ago on ``host``."""
    socks, ports = [], []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind((host, 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


def check_port_free(host: str, port: int, what: str, hint: str = "choose another --port-base") -> None:
    """ConfigError unless ``port`` can be bound on ``host`` now (checked before anything starts)."""
    if not 1 <= port <= 65535:
        raise ConfigError(f"{what} port {port} outside [1, 65535]; {hint}")
    with socket.socket() as probe:
        try:
            probe.bind((host, port))
        except OSError as exc:
            raise ConfigError(f"{what} port {port} on {host} is not free ({exc.strerror}); {hint}") from None


@dataclass
class ServiceSpec:
    """One process: its liveliness name, the Python module it runs, its own arguments.

    oneshot: the process is expected to exit by itself (a teacher); its exit does not stop the others.
    """

    name: str
    module: str
    args: list[str] = field(default_factory=list)
    oneshot: bool = False


@dataclass
class Running:
    spec: ServiceSpec
    proc: subprocess.Popen
    log_path: Path | None


class Launcher:
    """``port_base``: fixed ports ``port_base + i`` for the i-th service and the launcher's own session
    last (None: free ports). ``config_file``: a Zenoh JSON5 file every process reads first.
    ``keys``: a folder made by ``ilosa keys init``; every process then joins as its own mTLS identity
    (``<identity>.mtls.json5``, see :mod:`services.identity`) on ``tls/`` endpoints."""

    def __init__(self, specs: list[ServiceSpec], robot: str = "panda", log_dir: Path | None = None,
                 host: str = "127.0.0.1", keys: Path | None = None, port_base: int | None = None,
                 config_file: str | None = None) -> None:
        self.specs, self.robot, self.log_dir, self.host, self.keys = specs, robot, log_dir, host, keys
        self.config_file = config_file
        if keys and config_file:
            raise ConfigError("--keys and --zenoh-config exclude each other: the keys folder has each service's config")
        if port_base is None:
            ports = free_ports(len(specs) + 1, host)
        else:
            if not 1 <= port_base <= 65535 - len(specs):
                raise ConfigError(f"port base {port_base} outside [1, {65535 - len(specs)}]")
            ports = [port_base + i for i in range(len(specs) + 1)]
            for port in ports:
                with socket.socket() as probe:
                    try:
                        probe.bind((host, port))
                    except OSError as exc:
                        raise ConfigError(f"port {port} on {host} is not free ({exc.strerror}); choose another "
                                          f"--port-base (it needs {len(ports)} ports in a row)") from None
        self.endpoints = [f"{'tls' if keys else 'tcp'}/{host}:{p}" for p in ports]
        self.running: dict[str, Running] = {}
        self.node: Node | None = None
        self._alive: set[str] = set()
        self._lock = threading.Lock()

    def options_for(self, index: int) -> SessionOptions:
        me = self.endpoints[index]
        config = self.config_file
        if self.keys:
            from .identity import identity_of
            name = self.specs[index].name if index < len(self.specs) else "launcher"
            config = str(Path(self.keys) / f"{identity_of(name)}.mtls.json5")
        return SessionOptions(robot=self.robot, listen=(me,), connect=tuple(e for e in self.endpoints if e != me),
                              config_file=config)

    def endpoint_of(self, name: str) -> str:
        """The endpoint the service ``name`` listens on (``launcher`` for the launcher's own session)."""
        names = [s.name for s in self.specs] + ["launcher"]
        return self.endpoints[names.index(name)]

    def start(self) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        for i, spec in enumerate(self.specs):
            argv = [sys.executable, "-m", spec.module, *spec.args, *session_argv(self.options_for(i))]
            out = None
            if self.log_dir:
                self.log_dir.mkdir(parents=True, exist_ok=True)
                out = self.log_dir / f"{spec.name}.log"
            stream = open(out, "w") if out else subprocess.DEVNULL
            proc = subprocess.Popen(argv, stdout=stream, stderr=subprocess.STDOUT, env=env,
                                    start_new_session=True)
            if out:
                stream.close()
            self.running[spec.name] = Running(spec, proc, out)
            log.info("started %s (pid %d)", spec.name, proc.pid)
        self.node = Node("launcher", self.options_for(len(self.specs)), log)
        self.node.watch_liveliness(self.node.keys.alive_all, self._on_alive)

    def _on_alive(self, key: str, alive: bool) -> None:
        name = Keys.last_chunk(key)
        with self._lock:
            (self._alive.add if alive else self._alive.discard)(name)

    def alive(self) -> set[str]:
        with self._lock:
            return set(self._alive)

    def wait_alive(self, names: list[str], timeout: float = 60.0, stop: threading.Event | None = None) -> None:
        """Block until every named service holds its token (or ``stop`` is set); RuntimeError naming the missing ones."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not (stop is not None and stop.is_set()):
            missing = set(names) - self.alive()
            if not missing:
                return
            dead = [n for n, r in self.running.items() if r.proc.poll() is not None]
            if dead:
                raise RuntimeError(f"service(s) exited during start-up: {', '.join(dead)}; {self.tail(dead[0])}")
            time.sleep(0.05)
        if stop is not None and stop.is_set():
            return
        raise RuntimeError(f"service(s) not up within {timeout:.0f} s: {', '.join(sorted(set(names) - self.alive()))}")

    def tail(self, name: str, lines: int = 15) -> str:
        r = self.running.get(name)
        if r is None or r.log_path is None or not r.log_path.exists():
            return ""
        return "last lines of its log:\n" + "\n".join(r.log_path.read_text().splitlines()[-lines:])

    def pids(self) -> list[dict]:
        return [{"name": n, "pid": r.proc.pid} for n, r in self.running.items()]

    def poll_failures(self) -> list[str]:
        """Names of long-running services that have exited."""
        return [n for n, r in self.running.items() if not r.spec.oneshot and r.proc.poll() is not None]

    def wait_exit(self, name: str, timeout: float, stop: threading.Event | None = None) -> int | None:
        """Wait for ``name`` to exit; None on timeout, on ``stop``, or when another service died."""
        deadline = time.monotonic() + timeout
        proc = self.running[name].proc
        while time.monotonic() < deadline and not (stop and stop.is_set()):
            code = proc.poll()
            if code is not None:
                return code
            failed = self.poll_failures()
            if failed:
                log.error("service %s died; stopping", failed[0])
                return None
            time.sleep(0.05)
        return None

    def stop(self, grace_s: float = 10.0) -> dict[str, int | None]:
        """SIGTERM every process, wait up to ``grace_s``, then SIGKILL; returns the exit codes.

        A service handles SIGTERM as it does SIGINT (:func:`services.runtime.stop_on_signals`); one that is still
        importing has no handler yet, and SIGTERM ends it quietly where SIGINT would leave a KeyboardInterrupt
        traceback in its log."""
        for r in self.running.values():
            if r.proc.poll() is None:
                try:
                    r.proc.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace_s
        codes: dict[str, int | None] = {}
        for name, r in self.running.items():
            try:
                codes[name] = r.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop in time: killing it", name)
                r.proc.kill()
                codes[name] = r.proc.wait(timeout=5.0)
        if self.node:
            self.node.close()
            self.node = None
        return codes

    def __enter__(self) -> "Launcher":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def session_specs(out: Path, seed: int, clock: str, rate: float, scene: str = "unplug", task: str = "unplug",
                  max_rounds: int | None = None, plant_args: list[str] | None = None,
                  policy_args: list[str] | None = None, teacher_args: list[str] | None = None) -> list[ServiceSpec]:
    """The four processes of a teaching session: logger, plant, policy server, scripted teacher.

    ``out``: the folder of the recording, the model and the data; ``clock`` "lockstep" or "realtime";
    ``rate`` the policy's rate [Hz]; ``*_args``: more options of that process (``ilosa demo``, the
    experiments' runner and the benchmarks start their sessions from here).
    """
    r, lockstep = str(rate), clock == "lockstep"
    return [
        ServiceSpec("logger", "services.foxglove.logger",
                    ["--out", str(out / "session.mcap")] + (["--lockstep"] if lockstep else [])),
        ServiceSpec("plant", "services.plant",
                    ["--scene", scene, "--clock", clock, "--rate", r, "--participants",
                     "policy,teacher,logger" if lockstep else "policy,teacher",
                     "--seed", str(seed), "--data-dir", str(out)]
                    # lockstep freezes simulated time while the plant waits, so a slow answer (training with
                    # 20 restarts on a loaded 2-core machine took over 60 s) must not count as a hung policy
                    + (["--lockstep-timeout", "600"] if lockstep else []) + (plant_args or [])),
        ServiceSpec("policy", "services.policy.server",
                    ["--clock", clock, "--rate", r, "--model", str(out / "model.npz"), "--seed", str(seed),
                     "--data-dir", str(out)]
                    + (["--expect-teacher"] if clock == "lockstep" else []) + (policy_args or [])),
        ServiceSpec("teacher", "services.experiments.teacher_service",
                    ["--task", task, "--clock", clock] + ([] if max_rounds is None else ["--max-rounds", str(max_rounds)])
                    + (teacher_args or []), oneshot=True),
    ]
