"""hidraw backend: recorded report bytes through a packet-mode FIFO standing in for /dev/hidrawN."""

from __future__ import annotations

import os

import pytest

from teleop.backend import Buttons, DeviceError, DeviceLost, Motion
from .fake_devices import (HidrawFifo, buttons_report, combined_report, rotation_report, split_reports,
                                 translation_report)
from teleop.hidraw import HidrawBackend, ReportParser, discover, is_3dconnexion, parse_hid_id, parse_uevent


def read_events(backend: HidrawBackend, n: int, timeout: float = 2.0) -> list:
    """Read until ``n`` events arrived (bounded: at most 100 reads and about ``timeout`` seconds)."""
    events: list = []
    for _ in range(100):
        if len(events) >= n:
            break
        events += backend.read(timeout / 100)
    return events


@pytest.fixture
def fifo_pair(tmp_path):
    path = tmp_path / "hidraw0"
    fifo = HidrawFifo(path)
    os.mkfifo(path)
    backend = HidrawBackend(str(path))
    backend.open()
    fifo.plug()
    yield fifo, backend
    backend.close()
    fifo.unplug()


def test_split_layout_gives_axes_with_their_signs_and_buttons(fifo_pair):
    fifo, backend = fifo_pair
    # a SpaceNavigator pushed right and away (y < 0), pressed down (z > 0), twisted about z
    fifo.write(translation_report(350, -175, 42), rotation_report(-1, 0, -350), buttons_report(0b01),
               buttons_report(0b11), buttons_report(0b10))
    events = read_events(backend, 5)
    assert events == [Motion((350, -175, 42, 0, 0, 0)), Motion((350, -175, 42, -1, 0, -350)),
                      Buttons(1), Buttons(3), Buttons(2)]
    assert backend.counters()["unknown_report_ids"] == 0 and backend.counters()["short_reads"] == 0


def test_combined_layout_gives_all_six_axes_in_one_report(fifo_pair):
    fifo, backend = fifo_pair
    fifo.write(combined_report((-350, 12, -7, 300, -300, 1)), buttons_report(0b100, nbytes=4))
    assert read_events(backend, 2) == [Motion((-350, 12, -7, 300, -300, 1)), Buttons(4)]


def test_extreme_int16_values_keep_their_sign():
    parser = ReportParser()
    assert parser.feed(translation_report(-32768, 32767, -1)) == [Motion((-32768, 32767, -1, 0, 0, 0))]


def test_unknown_ids_and_short_reports_are_counted_and_skipped(fifo_pair):
    fifo, backend = fifo_pair
    fifo.write(bytes([7, 1, 2, 3]),                 # unknown id
               translation_report(1, 2, 3)[:5],     # short id 1
               rotation_report(4, 5, 6)[:6],        # short id 2
               bytes([3]),                          # id 3 without a mask
               bytes([0x17]) + bytes(12),           # unknown id
               *split_reports((10, -20, 30, -40, 50, -60)))
    events = read_events(backend, 2)
    assert events == [Motion((10, -20, 30, 0, 0, 0)), Motion((10, -20, 30, -40, 50, -60))]
    counters = backend.counters()
    assert counters["unknown_report_ids"] == 2
    assert counters["short_reads"] == 3
    assert counters["reports"] == 2


def test_end_of_file_is_a_loss_and_the_node_can_be_opened_again(tmp_path):
    path = tmp_path / "hidraw0"
    fifo = HidrawFifo(path)
    os.mkfifo(path)
    backend = HidrawBackend(str(path))
    backend.open()
    fifo.plug()
    fifo.write(translation_report(100, 0, 0))
    assert read_events(backend, 1) == [Motion((100, 0, 0, 0, 0, 0))]
    fifo.unplug()
    with pytest.raises(DeviceLost):
        for _ in range(50):
            backend.read(0.02)
    assert not backend.is_open
    with pytest.raises(DeviceError):  # node removed: absent
        backend.open()
    os.mkfifo(path)
    backend.open()
    fifo.plug()
    fifo.write(rotation_report(0, 0, 5))
    assert read_events(backend, 1) == [Motion((0, 0, 0, 0, 0, 5))]  # the old deflection was forgotten
    backend.close()
    fifo.unplug()


def test_a_file_object_can_be_read(tmp_path):
    path = tmp_path / "hidraw9"
    os.mkfifo(path)
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    with os.fdopen(fd, "rb", buffering=0) as f:
        backend = HidrawBackend(f)
        backend.open()
        fifo = HidrawFifo(path)
        fifo.plug()
        fifo.write(buttons_report(1))
        assert read_events(backend, 1) == [Buttons(1)]
        fifo.unplug()


def write_uevent(root, node: str, hid_id: str, name: str) -> None:
    d = root / "class" / "hidraw" / node / "device"
    d.mkdir(parents=True)
    (d / "uevent").write_text(f"DRIVER=hid-generic\nHID_ID={hid_id}\nHID_NAME={name}\nHID_PHYS=usb-1/input0\n")


def test_discovery_finds_3dconnexion_nodes_only_in_node_order(tmp_path):
    sysfs, dev = tmp_path / "sys", tmp_path / "dev"
    dev.mkdir()
    write_uevent(sysfs, "hidraw0", "0003:0000046D:0000C52B", "Logitech USB Receiver")
    write_uevent(sysfs, "hidraw10", "0003:0000046D:0000C626", "3Dconnexion SpaceNavigator")
    write_uevent(sysfs, "hidraw2", "0003:0000256F:0000C635", "3Dconnexion SpaceMouse Compact")
    write_uevent(sysfs, "hidraw3", "garbage", "broken")
    found = discover(sysfs, dev)
    assert [(os.path.basename(f.path), f.vendor, f.product) for f in found] == [
        ("hidraw2", 0x256F, 0xC635), ("hidraw10", 0x046D, 0xC626)]
    assert found[1].name == "3Dconnexion SpaceNavigator"


def test_auto_discovery_opens_the_discovered_node(tmp_path):
    sysfs, dev = tmp_path / "sys", tmp_path / "dev"
    dev.mkdir()
    backend = HidrawBackend(None, sysfs_root=sysfs, dev_root=dev)
    with pytest.raises(DeviceError, match="no 3Dconnexion"):
        backend.open()
    write_uevent(sysfs, "hidraw4", "0005:0000046D:0000C626", "SpaceNavigator")
    fifo = HidrawFifo(dev / "hidraw4")
    os.mkfifo(dev / "hidraw4")
    assert "hidraw4" in backend.open()
    fifo.plug()
    fifo.write(translation_report(0, 0, -350))
    assert read_events(backend, 1) == [Motion((0, 0, -350, 0, 0, 0))]
    backend.close()
    fifo.unplug()


def test_uevent_and_hid_id_parsing():
    assert parse_uevent("A=1\nnoise\nHID_ID=0003:0000046D:0000C626\n")["HID_ID"] == "0003:0000046D:0000C626"
    assert parse_hid_id("0003:0000046D:0000C626") == (3, 0x046D, 0xC626)
    with pytest.raises(DeviceError, match="HID_ID"):
        parse_hid_id("0003:046D")
    assert is_3dconnexion(0x046D, 0xC626) and is_3dconnexion(0x256F, 0x1234)
    assert not is_3dconnexion(0x046D, 0xC52B)
