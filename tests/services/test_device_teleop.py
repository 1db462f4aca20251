"""The device teleop service as a real process on loopback, fed by a FIFO or a fake spacenavd.

Both backends get the same physical input and must put the same feedback and button
messages on the wire; unplugging must give zero feedback and a device-lost status within
100 ms, and the service must reconnect when the device comes back.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from services.session import Node, SessionOptions
from tests.teleop.fake_devices import FakeSpacenavd, HidrawFifo, buttons_report, split_reports
from teleop.mapping import MappingConfig, map_axes

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
CFG = MappingConfig()
#: deflections in the HID frame: push away, push left and lift, then a small one inside the dead band
READINGS = [(0, -350, 0, 0, 0, 0), (-175, 0, -350, 0, 0, 120), (10, -10, 10, 0, 0, 0)]
EXPECTED = [map_axes(r, CFG).translation.tolist() for r in READINGS]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout: float = 30.0, step: float = 0.002):
    """Poll ``predicate`` until it returns a truthy value (bounded by ``timeout`` seconds)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(step)
    raise AssertionError(f"condition not met within {timeout} s")


class Recorder:
    """Every teleop message the probe session receives, with its arrival time (monotonic [s])."""

    def __init__(self, node: Node) -> None:
        self.lock = threading.Lock()
        self.messages: dict[str, list[tuple[float, dict]]] = {"feedback": [], "buttons": [], "teleop_status": []}
        k = node.keys
        for key, kind in ((k.teleop_feedback, "feedback"), (k.teleop_buttons, "buttons"),
                          (k.teleop_status, "teleop_status")):
            node.subscribe(key, kind, lambda _k, m, kind=kind: self._add(kind, m))

    def _add(self, kind: str, msg: dict) -> None:
        with self.lock:
            self.messages[kind].append((time.monotonic(), msg))

    def since(self, kind: str, t0: float = -1.0) -> list[tuple[float, dict]]:
        with self.lock:
            return [(t, m) for t, m in self.messages[kind] if t >= t0]


@pytest.fixture
def mesh():
    probe_port, service_port = free_port(), free_port()
    opts = SessionOptions(listen=(f"tcp/127.0.0.1:{probe_port}",), connect=(f"tcp/127.0.0.1:{service_port}",))
    with Node("probe", opts) as node:
        yield Recorder(node), ["--listen", f"tcp/127.0.0.1:{service_port}", "--connect", f"tcp/127.0.0.1:{probe_port}"]


def start_service(device: str, endpoints: list[str], *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "services.device_teleop", "--device", device, *endpoints, "--retry", "0.02",
         "--status-period", "0.5", "--log-level", "WARNING", *extra],
        cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def stop_service(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)
        raise


class FifoDevice:
    """The hidraw stand-in with the same verbs as :class:`SpnavDevice`."""

    def __init__(self, tmp_path: Path) -> None:
        self.path = tmp_path / "hidraw0"
        self.spec = f"hidraw:{self.path}"
        self.fifo = HidrawFifo(self.path)

    def create(self) -> None:
        os.mkfifo(self.path)

    def attach(self) -> None:
        self.fifo.plug()

    def motion(self, axes) -> None:
        self.fifo.write(*split_reports(axes))

    def buttons(self, mask: int) -> None:
        self.fifo.write(buttons_report(mask))

    def unplug(self) -> None:
        self.fifo.unplug()


class SpnavDevice:
    def __init__(self, tmp_path: Path) -> None:
        self.daemon = FakeSpacenavd(tmp_path / "spnav.sock")
        self.spec = f"spacenavd:{self.daemon.path}"
        self.mask = 0

    def create(self) -> None:
        self.daemon.start()

    def attach(self) -> None:
        self.daemon.wait_for_client()

    def motion(self, axes) -> None:
        # HID frame (x right, y toward the user, z down) -> spacenavd's (x right, y up, z away)
        right, toward, down, r_right, r_toward, r_down = axes
        self.daemon.motion((right, -down, -toward, r_right, -r_down, -r_toward))

    def buttons(self, mask: int) -> None:
        for i in range(8):  # press/release events for the bits that changed
            if (mask ^ self.mask) >> i & 1:
                self.daemon.button(i, bool(mask >> i & 1))
        self.mask = mask

    def unplug(self) -> None:
        self.daemon.stop()
        self.mask = 0


def connected_status(rec: Recorder, t0: float, connected: bool):
    return next((t for t, m in rec.since("teleop_status", t0) if m["connected"] is connected), None)


def feedback_equal(rec: Recorder, t0: float, translation):
    return next((t for t, m in rec.since("feedback", t0) if m["translation"].tolist() == translation), None)


@pytest.mark.parametrize("kind", ["hidraw", "spacenavd"])
def test_device_on_the_wire_unplug_and_reconnect(kind, tmp_path, mesh):
    rec, endpoints = mesh
    dev = FifoDevice(tmp_path) if kind == "hidraw" else SpnavDevice(tmp_path)
    # at 4 Hz the periodic feedback alone would not meet the 100 ms bound after a loss
    proc = start_service(dev.spec, endpoints, "--rate", "4")
    try:
        # absent at start: zero feedback at the rate, a status saying it is not connected
        wait_for(lambda: connected_status(rec, 0, False), timeout=60)
        wait_for(lambda: len(rec.since("feedback")) >= 3)
        assert all(m["translation"].tolist() == [0.0, 0.0, 0.0] for _, m in rec.since("feedback"))
        dev.create()
        wait_for(lambda: connected_status(rec, 0, True))
        dev.attach()

        # the same physical input as the other backend gives the same feedback
        for axes, expected in zip(READINGS, EXPECTED):
            t0 = time.monotonic()
            dev.motion(axes)
            wait_for(lambda: feedback_equal(rec, t0, expected), timeout=30)
        assert EXPECTED[2] == [0.0, 0.0, 0.0]  # the last reading is inside the dead band
        t0 = time.monotonic()
        dev.motion(READINGS[0])
        wait_for(lambda: feedback_equal(rec, t0, EXPECTED[0]))
        for _, m in rec.since("feedback", t0):
            assert m["source"] == "device" and m["state_seq"] == -1 and m["v"] == 1

        # buttons: goal on button 0, toggle on button 1, none on release (one button at a time:
        # spacenavd reports a simultaneous release of two buttons as two events, hidraw as one)
        t0 = time.monotonic()
        for mask in (0b01, 0b11, 0b10, 0b00):
            dev.buttons(mask)
        wait_for(lambda: len(rec.since("buttons", t0)) >= 4, timeout=30)
        got = [(m["buttons"], m["event"], m["source"]) for _, m in rec.since("buttons", t0)]
        assert got == [(1, "goal", "device"), (3, "toggle", "device"), (2, "none", "device"), (0, "none", "device")]
        last_seq = rec.since("buttons", t0)[-1][1]["seq"]
        wait_for(lambda: any(m["buttons_seq"] == last_seq for _, m in rec.since("feedback", t0)))

        # unplug: zero feedback and a device-lost status within 100 ms
        t0 = time.monotonic()
        dev.unplug()
        t_lost = wait_for(lambda: connected_status(rec, t0, False), timeout=30)
        t_zero = wait_for(lambda: feedback_equal(rec, t0, [0.0, 0.0, 0.0]), timeout=30)
        assert t_lost - t0 < 0.1 and t_zero - t0 < 0.1, (t_lost - t0, t_zero - t0)
        time.sleep(0.2)
        assert all(m["translation"].tolist() == [0.0, 0.0, 0.0] for _, m in rec.since("feedback", t_zero))

        # the device comes back: reconnected, counted, and its input flows again
        t0 = time.monotonic()
        dev.create()
        wait_for(lambda: connected_status(rec, t0, True), timeout=30)
        status = [m for _, m in rec.since("teleop_status", t0) if m["connected"]][0]
        assert status["counters"]["reconnects"] == 1 and status["counters"]["losses"] == 1
        dev.attach()
        t0 = time.monotonic()
        dev.motion(READINGS[1])
        wait_for(lambda: feedback_equal(rec, t0, EXPECTED[1]), timeout=30)
    finally:
        code = stop_service(proc)
        dev.unplug()
    assert code == 0, proc.stderr.read()
    last = rec.since("teleop_status")[-1][1]
    assert last["detail"] == "stopped" and last["connected"] is False


def test_default_rate_and_counters_in_the_status(tmp_path, mesh):
    rec, endpoints = mesh
    dev = FifoDevice(tmp_path)
    dev.create()
    proc = start_service(dev.spec, endpoints)
    try:
        dev.attach()
        dev.fifo.write(bytes([9, 0, 0]), bytes([1, 0]), *split_reports(READINGS[0]))
        wait_for(lambda: feedback_equal(rec, 0, EXPECTED[0]), timeout=60)
        wait_for(lambda: any(m["counters"].get("unknown_report_ids") == 1 and m["counters"].get("short_reads") == 1
                             for _, m in rec.since("teleop_status")), timeout=30)
        # feedback at the default fixed rate (20 Hz), holding the deflection: the next 21 messages (a bounded
        # wait for a count, no sleep), none skipped, one period apart on the sender's clock (the median step,
        # so that one late tick on a loaded machine does not decide it; 10 or 40 Hz would fail)
        t0 = time.monotonic()
        window = wait_for(lambda: [m for _, m in rec.since("feedback", t0)][:21] if len(rec.since("feedback", t0)) >= 21
                          else None, timeout=60)
        seqs = [m["seq"] for m in window]
        assert seqs == list(range(seqs[0], seqs[0] + 21)), seqs
        assert all(m["translation"].tolist() == EXPECTED[0] for m in window)
        step = float(np.median(np.diff([m["t"] for m in window])))
        assert 0.7 * CFG.period < step < 1.3 * CFG.period, step
    finally:
        assert stop_service(proc) == 0
        dev.unplug()


def run_echo(spec: str, count: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "services.device_teleop", "--device", spec, "--echo",
                             "--count", str(count), "--retry", "0.02"],
                            cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.parametrize("kind", ["hidraw", "spacenavd"])
def test_echo_prints_one_json_line_per_event(kind, tmp_path):
    dev = FifoDevice(tmp_path) if kind == "hidraw" else SpnavDevice(tmp_path)
    # hidraw: translation and rotation come in two reports, so two motion lines
    expected = ["connected", "motion", "motion", "buttons", "lost"] if kind == "hidraw" else \
        ["connected", "motion", "buttons", "lost"]
    dev.create()
    proc = run_echo(dev.spec, len(expected))
    try:
        dev.attach()
        dev.motion(READINGS[1])
        dev.buttons(0b01)
        time.sleep(0.2)
        dev.unplug()
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
    assert proc.returncode == 0, err
    lines = [json.loads(line) for line in out.splitlines()]
    assert [line["event"] for line in lines] == expected
    full = map_axes(READINGS[1], CFG)
    motion = [line for line in lines if line["event"] == "motion"][-1]
    assert motion["translation"] == full.translation.tolist() and motion["rotation"] == full.rotation.tolist()
    assert motion["raw"] == list(READINGS[1]) and motion["buttons"] == 0
    buttons = next(line for line in lines if line["event"] == "buttons")
    assert buttons["buttons"] == 1 and buttons["roles"] == ["goal"]
    lost = next(line for line in lines if line["event"] == "lost")
    assert lost["translation"] == [0.0, 0.0, 0.0] and lost["buttons"] == 0


@pytest.mark.parametrize("argv, message", [
    (["--device", "evdev:/dev/input/event0"], "unknown"),
    (["--device", "hidraw", "--axis-map", "x,y,z"], "axis_map"),
    (["--device", "hidraw", "--button", "0=launch"], "button_roles"),
    (["--device", "hidraw", "--scale", "3"], "translation_scale"),
])
def test_bad_options_exit_2_naming_the_value(argv, message):
    proc = subprocess.run([sys.executable, "-m", "services.device_teleop", *argv, "--echo"],
                          cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and message in proc.stderr and proc.stdout == ""
