"""spacenavd backend against a fake daemon on a temporary UNIX socket."""

from __future__ import annotations

import pytest

from teleop.backend import Buttons, DeviceError, DeviceLost, Motion
from .fake_devices import FakeSpacenavd, buttons_report, split_reports
from teleop.hidraw import ReportParser
from teleop.mapping import MappingConfig, map_axes
from teleop.spacenavd import EVENT, EventDecoder, SpacenavdBackend, spnav_to_hid


def spacenavd_frame(hid: tuple[int, ...]) -> tuple[int, ...]:
    """A HID-frame deflection as spacenavd reports it, written from the two frames' definitions
    (HID: x right, y toward the user, z down; spacenavd: x right, y up, z away from the user)."""
    right, toward, down, r_right, r_toward, r_down = hid
    return (right, -down, -toward, r_right, -r_down, -r_toward)


def read_events(backend, n: int, timeout: float = 2.0) -> list:
    events: list = []
    for _ in range(100):
        if len(events) >= n:
            break
        events += backend.read(timeout / 100)
    return events


@pytest.fixture
def daemon(tmp_path):
    server = FakeSpacenavd(tmp_path / "spnav.sock").start()
    yield server
    server.stop()


def test_motion_and_buttons_arrive_in_the_hid_frame(daemon):
    backend = SpacenavdBackend(daemon.path)
    assert "connected" in backend.open()
    daemon.wait_for_client()
    daemon.motion((350, -42, 175, -1, 350, 0), period_ms=16)  # right, down a little, away; twists
    daemon.button(0, True)
    daemon.button(1, True)
    daemon.button(0, False)
    events = read_events(backend, 4)
    assert events == [Motion((350, -175, 42, -1, 0, -350), period_ms=16), Buttons(1), Buttons(3), Buttons(2)]
    backend.close()


def test_the_wire_frame_is_spacenavd_s_own():
    # spacenavd: x right, y up, z away from the user; HID: x right, y toward the user, z down
    lift_and_push_away = (0, 100, 200, 0, 0, 0)  # spacenavd frame
    assert spnav_to_hid(lift_and_push_away) == (0, -200, -100, 0, 0, 0)
    assert spnav_to_hid(spnav_to_hid((1, 2, 3, 4, 5, 6))) == (1, 2, 3, 4, 5, 6)  # its own inverse


def test_events_split_across_reads_and_unknown_types():
    dec = EventDecoder()
    data = EVENT.pack(0, 1, 2, 3, 4, 5, 6, 7) + EVENT.pack(9, 0, 0, 0, 0, 0, 0, 0) + EVENT.pack(1, 40, 0, 0, 0, 0, 0, 0)
    out = dec.feed(data[:13]) + dec.feed(data[13:50]) + dec.feed(data[50:])
    assert out == [Motion(spnav_to_hid((1, 2, 3, 4, 5, 6)), period_ms=7)]
    assert dec.unknown_event_types == 1 and dec.buttons_out_of_range == 1 and dec.events == 3


def test_daemon_gone_is_a_loss_and_it_reconnects(daemon, tmp_path):
    backend = SpacenavdBackend(daemon.path)
    backend.open()
    daemon.wait_for_client()
    daemon.button(2, True)
    assert read_events(backend, 1) == [Buttons(4)]
    daemon.stop()
    with pytest.raises(DeviceLost):
        for _ in range(50):
            backend.read(0.02)
    with pytest.raises(DeviceError, match="cannot connect"):
        backend.open()
    daemon.start()
    backend.open()
    daemon.wait_for_client()
    daemon.button(0, True)
    assert read_events(backend, 1) == [Buttons(1)]  # the mask was reset with the loss
    backend.close()


def test_equivalent_input_maps_the_same_as_hidraw(daemon):
    """The same deflection through either backend gives the same feedback and the same button masks."""
    cfg = MappingConfig()
    readings = [(350, -175, 42, -1, 0, -350), (0, -300, 0, 0, 200, 0), (-20, 10, -350, 100, 0, 0)]
    hid = ReportParser()
    hid_events = []
    for axes in readings:
        for report in split_reports(axes):
            hid_events += hid.feed(report)
    hid_events += hid.feed(buttons_report(1)) + hid.feed(buttons_report(0))
    hid_motion = [e for e in hid_events if isinstance(e, Motion)][1::2]  # the complete readings

    backend = SpacenavdBackend(daemon.path)
    backend.open()
    daemon.wait_for_client()
    for axes in readings:
        daemon.motion(spacenavd_frame(axes))
    daemon.button(0, True)
    daemon.button(0, False)
    spnav_events = read_events(backend, 5)
    backend.close()
    spnav_motion = [e for e in spnav_events if isinstance(e, Motion)]
    assert len(spnav_motion) == len(hid_motion) == 3
    for a, b in zip(hid_motion, spnav_motion):
        ma, mb = map_axes(a.axes, cfg), map_axes(b.axes, cfg)
        assert ma.translation.tolist() == mb.translation.tolist()
        assert ma.rotation.tolist() == mb.rotation.tolist()
    assert [e.mask for e in hid_events if isinstance(e, Buttons)] == \
        [e.mask for e in spnav_events if isinstance(e, Buttons)] == [1, 0]
