"""Device specs and the reconnecting device life cycle."""

from __future__ import annotations

import os

import pytest

from teleop.backend import Connected, DeviceError, Lost, Motion
from teleop.device import Device, DeviceSpec, make_backend, parse_device_spec
from .fake_devices import HidrawFifo, translation_report
from teleop.hidraw import HidrawBackend
from teleop.spacenavd import DEFAULT_SOCKET, SpacenavdBackend


@pytest.mark.parametrize("text, spec", [
    ("hidraw:/dev/hidraw3", DeviceSpec("hidraw", "/dev/hidraw3")),
    ("hidraw", DeviceSpec("hidraw", None)),
    ("spacenavd", DeviceSpec("spacenavd", None)),
    ("spacenavd:/tmp/s.sock", DeviceSpec("spacenavd", "/tmp/s.sock")),
])
def test_device_specs(text, spec):
    assert parse_device_spec(text) == spec
    assert str(spec) == text


@pytest.mark.parametrize("text", ["evdev:/dev/input/event3", "hidraw:", "", "spacenav"])
def test_bad_device_specs(text):
    with pytest.raises(DeviceError):
        parse_device_spec(text)


def test_backends_for_specs():
    assert isinstance(make_backend(parse_device_spec("hidraw:/x")), HidrawBackend)
    b = make_backend(parse_device_spec("spacenavd"))
    assert isinstance(b, SpacenavdBackend) and b.path == DEFAULT_SOCKET


def poll_until(device: Device, kind: type, limit: int = 200) -> list:
    events: list = []
    for _ in range(limit):  # bounded: 200 polls of at most 10 ms
        events += device.poll(0.01)
        if any(isinstance(e, kind) for e in events):
            return events
    raise AssertionError(f"no {kind.__name__} within {limit} polls; got {events}")


def test_absent_connected_lost_reconnected(tmp_path):
    path = tmp_path / "hidraw0"
    device = Device(HidrawBackend(str(path)), retry_s=0.02)
    assert device.poll(0.01) == [] and not device.connected
    assert device.detail.startswith("absent") and device.open_failures >= 1
    fifo = HidrawFifo(path)
    os.mkfifo(path)
    events = poll_until(device, Connected)
    fifo.plug()
    fifo.write(translation_report(5, 6, 7))
    assert Motion((5, 6, 7, 0, 0, 0)) in poll_until(device, Motion)
    fifo.unplug()
    lost = poll_until(device, Lost)
    assert not device.connected and "end of file" in lost[-1].detail
    assert device.counters()["losses"] == 1 and device.counters()["reconnects"] == 0
    os.mkfifo(path)
    events = poll_until(device, Connected)
    assert device.connected and device.counters()["reconnects"] == 1
    assert events
    device.close()
    fifo.unplug()


def test_retry_must_be_positive():
    with pytest.raises(DeviceError):
        Device(HidrawBackend("/x"), retry_s=0)
