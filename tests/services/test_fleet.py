"""A fleet through Zenoh routers as real processes on 127.0.0.1 (multicast off, the shipped router configs):
two robots through one router, each commanded only by its own policy, and one plant/policy pair across two
routers linked router to router. The oracle is the library: every command must be what the robot's own model
file answers at the state the command names (``state_seq``), and not what the other robot's would."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import types
from pathlib import Path

import msgpack
import numpy as np

from ilosa import Policy
from services.fleet import (ROUTER_CONFIGS, Fleet, FleetConfig, Monitor, fleet_layout, make_models, robot_ids,
                            summarise)
from services.launcher import free_ports
from services.schemas import MAX_PAYLOAD
from services.session import Node, SessionOptions

from .procs import Inbox

ANSWERS = 20  # impedance commands per robot, each checked against the oracle
WAIT_S = 300.0  # bound on start-up plus ANSWERS commands per robot on a loaded 2-core machine


def answered(monitor: Monitor, robot: str) -> list[tuple[dict, dict]]:
    """(state, command) pairs of ``robot``: each impedance command with the state it names."""
    with monitor._lock:
        kept = list(monitor.kept[robot])
    states = {m["seq"]: m for kind, m in kept if kind == "state"}
    return [(states[m["state_seq"]], m) for kind, m in kept
            if kind == "impedance" and m["mode"] == "impedance" and m["state_seq"] in states]


def run_until_answered(cfg: FleetConfig, tmp_path) -> tuple[dict[str, list], list, dict, list]:
    """Start the fleet, wait (bounded) for ANSWERS commands per robot, stop every process by its handle.
    Returns the pairs per robot, the model files, the last plant status per robot and the sessions."""
    models = make_models(tmp_path / "models", cfg.robots, cfg.scene)
    specs, sessions, monitor_opts = fleet_layout(cfg, models, tmp_path)
    with Fleet(specs, sessions, monitor_opts, log_dir=tmp_path / "logs") as fleet:
        fleet.start()
        monitor = Monitor(fleet.node.session, robot_ids(cfg.robots), keep=True)
        try:
            deadline = time.monotonic() + WAIT_S
            while time.monotonic() < deadline:
                assert not fleet.poll_failures(), fleet.tail(fleet.poll_failures()[0])
                if all(len(answered(monitor, r)) >= ANSWERS for r in monitor.robots):
                    break
                time.sleep(0.1)
            pairs = {r: answered(monitor, r) for r in monitor.robots}
            statuses = {r: monitor.tally[r].status_last for r in monitor.robots}
        finally:
            monitor.close()
    for robot, got in pairs.items():
        assert len(got) >= ANSWERS, f"{robot}: {len(got)} commands answered within {WAIT_S:.0f} s"
    assert monitor.malformed == 0
    return pairs, models, statuses, sessions


def check_own_policy(pairs: list[tuple[dict, dict]], own: Policy, others: list[Policy]) -> None:
    for state, cmd in pairs:
        x = np.asarray(state["tcp_pos"], dtype=float)
        want = own.query(x)
        np.testing.assert_allclose(cmd["attractor"], want.attractor, rtol=0, atol=1e-9)
        np.testing.assert_allclose(cmd["stiffness"], want.stiffness, rtol=0, atol=1e-9)
        for other in others:  # the oracle tells the robots apart at this very state
            assert np.max(np.abs(other.query(x).attractor - want.attractor)) > 1e-4


def test_two_robots_through_one_router_each_commanded_only_by_its_own_policy(tmp_path):
    cfg = FleetConfig(robots=2, routers=1)
    pairs, models, statuses, _ = run_until_answered(cfg, tmp_path)
    policies = [Policy.load(m) for m in models]
    for i, robot in enumerate(robot_ids(2)):
        check_own_policy(pairs[robot], policies[i], policies[:i] + policies[i + 1:])
        assert statuses[robot]["counters"]["commands"] > 0  # the plant took commands (from its own prefix only)


def test_a_plant_and_its_policy_across_two_linked_routers(tmp_path):
    cfg = FleetConfig(robots=1, routers=2)
    pairs, models, statuses, sessions = run_until_answered(cfg, tmp_path)
    router_a, router_b, plant, policy = sessions
    assert router_b.connect == router_a.listen and not router_a.connect  # linked router to router
    assert plant.connect == router_a.listen and policy.connect == router_b.listen  # each on its own router
    assert plant.mode == policy.mode == "client"
    check_own_policy(pairs["r00"], Policy.load(models[0]), [])
    # the plant, a client of router A only, applied commands from the policy, a client of router B only (its
    # last status may predate most of the ANSWERS commands on a loaded machine: its count is not compared with them)
    assert statuses["r00"]["counters"]["commands"] > 0


def _router_config(tmp_path, port: int | None) -> str:
    """deploy/fleet/router-a.json5 with its listening port changed (or no listening endpoint at all)."""
    text = ROUTER_CONFIGS[0].read_text()
    assert '"tcp/127.0.0.1:7447"' in text
    text = text.replace('"tcp/127.0.0.1:7447"', f'"tcp/127.0.0.1:{port}"' if port else "")
    path = tmp_path / "router.json5"
    path.write_text(text)
    return str(path)


def test_a_router_listens_where_its_config_file_says(tmp_path):
    (port,) = free_ports(1)
    proc = subprocess.Popen([sys.executable, "-m", "services.router", "--zenoh-config", _router_config(tmp_path, port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    try:
        opts = SessionOptions(robot="r07", mode="client", connect=(f"tcp/127.0.0.1:{port}",))
        with Node("a", opts) as sender, Node("b", opts) as receiver:
            inbox = Inbox()
            receiver.subscribe(receiver.keys.events_all, None, inbox)
            port_ = sender.sender(sender.keys.events("a"), "event")
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not inbox.snapshot():
                port_.send({"t": 0.0, "source": "a", "name": "hello", "detail": {}})
                time.sleep(0.1)
            assert inbox.snapshot() and inbox.snapshot()[0][1]["name"] == "hello"
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0


def test_a_router_that_would_listen_nowhere_is_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "services.router", "--zenoh-config", _router_config(tmp_path, None)],
                          capture_output=True, text=True, timeout=60)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "listens nowhere" in lines[0], proc.stderr


def test_up_robots_runs_a_fleet_and_stops_every_process(tmp_path):
    err = tmp_path / "up.err"
    (port,) = free_ports(1)
    with open(err, "w") as stream:
        proc = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--robots", "2", "--port-base", str(port),
                                 "--out", str(tmp_path / "up")],
                                stdout=subprocess.DEVNULL, stderr=stream, start_new_session=True)
    try:
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline and "fleet up" not in err.read_text():
            assert proc.poll() is None, err.read_text()
            time.sleep(0.1)
        text = err.read_text()
        assert "fleet up: 2 robots (r00, r01)" in text, text
        router = text.split("--connect ")[1].split()[0]
        assert router == f"tcp/127.0.0.1:{port}"  # where --port-base put the router
        pids = [int(line.split("(pid ")[1].rstrip(")")) for line in text.splitlines() if "started " in line]
        assert len(pids) == 5  # the router, two plants, two policies
        with Node("probe", SessionOptions(robot="r01", mode="client", connect=(router,))) as node:
            inbox = Inbox()
            node.subscribe(node.keys.cmd_impedance, "impedance", inbox)
            inbox.wait_for(lambda _k, m: m["mode"] == "impedance", timeout=60)
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=60) == 0
        for pid in pids:  # every service the fleet started has exited (and was reaped by it)
            assert not Path(f"/proc/{pid}").exists() or "Z" in Path(f"/proc/{pid}/stat").read_text().split(")")[1][:3]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)


class _NoSession:
    """Stands in for a Zenoh session: the monitor's arithmetic is fed by hand."""

    def declare_subscriber(self, _key, _callback):
        return types.SimpleNamespace(undeclare=lambda: None)


def test_the_deadline_share_counts_late_and_unanswered_states_as_misses():
    monitor = Monitor(_NoSession(), ["r00"])
    monitor._note("r00", "state", {"seq": 0}, -1.0)  # before the window: not counted
    monitor.start_window()
    for kind, msg, at in [("state", {"seq": 1}, 0.000), ("impedance", {"state_seq": 1, "mode": "impedance"}, 0.004),
                          ("state", {"seq": 2}, 0.010), ("impedance", {"state_seq": 2, "mode": "impedance"}, 0.025),
                          ("state", {"seq": 3}, 0.020),  # never answered
                          ("impedance", {"state_seq": 1, "mode": "impedance"}, 0.030),  # a second answer to 1
                          ("state", {"seq": 4}, 0.030), ("impedance", {"state_seq": 4, "mode": "impedance"}, 0.090)]:
        monitor._note("r00", kind, msg, at)
    row = summarise(FleetConfig(robots=1, rate_hz=100.0, cmd_timeout_s=0.05), monitor, window_s=2.0, cpu={})
    assert row["states"] == 4
    assert row["in_deadline_pct"] == 25.0  # state 1 (4 ms); 2 is 15 ms late, 3 unanswered, 4 takes 60 ms
    assert row["in_timeout_pct"] == 50.0  # states 1 and 2 within 50 ms
    assert row["cmd_rate_mean"] == 2.0  # 4 commands in 2 s
    assert abs(row["p50_ms"] - 15.0) < 1e-9 and abs(row["p99_ms"] - 60.0) < 1e-9  # of 4, 15, 60 ms


def test_up_robots_with_options_it_cannot_honour_is_one_line(tmp_path):
    for extra in (["--services", "plant"], ["--robot", "x"], ["--clock", "lockstep"], ["--robots", "0"]):
        proc = subprocess.run([sys.executable, "-m", "services.cli", "up", "--robots", "2", *extra,
                               "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1, (extra, proc.stderr)
    assert not (tmp_path / "logs").exists()  # nothing was started


def test_the_monitor_counts_and_drops_what_it_cannot_read():
    monitor = Monitor(_NoSession(), ["r00"])
    monitor.start_window()
    on_state = monitor._callback("state")
    bad = [b"\xc1", msgpack.packb([1, 2]), msgpack.packb({"no_seq": 1}), b"\x80" * (MAX_PAYLOAD + 1)]
    for payload in [*bad, msgpack.packb({"seq": 7})]:
        on_state(types.SimpleNamespace(key_expr="ilosa/r00/state",
                                       payload=types.SimpleNamespace(to_bytes=lambda p=payload: p)))
    on_state(types.SimpleNamespace(key_expr="ilosa/other/state",  # a robot outside the fleet: ignored
                                   payload=types.SimpleNamespace(to_bytes=lambda: msgpack.packb({"seq": 8}))))
    assert monitor.malformed == len(bad)
    assert list(monitor.tally["r00"].states) == [7] and set(monitor.tally) == {"r00"}


def test_the_fleet_script_refuses_bad_input_in_one_line(tmp_path):
    for args in (["--robots", "2,x"], ["--rate", "300"], ["--seconds", "0"]):
        proc = subprocess.run([sys.executable, "-m", "services.fleet", *args, "--out", str(tmp_path / "out")],
                              capture_output=True, text=True, timeout=60)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and not proc.stdout, (args, proc.stderr)
    assert not (tmp_path / "out").exists()
