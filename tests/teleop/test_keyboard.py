"""The keyboard device without Zenoh: terminal decoding, key presses to HID counts, a real pseudo-terminal.

The oracle for the counts is :func:`teleop.mapping.map_axes`, the SpaceNavigator's own mapping: a key
must map back to exactly the configured increment on its robot axis, under the default axis map and
under others.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from teleop.backend import Buttons, DeviceError, DeviceLost, Motion
from teleop.device import make_backend, parse_device_spec
from teleop.keyboard import AXIS_KEYS, KeyboardBackend, KeyState, TerminalDecoder
from teleop.mapping import MappingConfig, map_axes, parse_axis_map

ROBOT = {"up": [1, 0, 0], "down": [-1, 0, 0], "left": [0, 1, 0], "right": [0, -1, 0],
         "pageup": [0, 0, 1], "pagedown": [0, 0, -1]}


def test_decoder_splits_sequences_across_reads_and_skips_other_keys():
    d = TerminalDecoder()
    assert d.feed(b"\x1b[A\x1bOB\x1b[") == ["up", "down"]
    assert d.feed(b"5~x \rg") == ["pageup", "space", "enter", "g"]
    assert d.skipped == 1
    assert d.feed(b"\x1b[6") == [] and d.feed(b"~\x1b[C\x1b[D\n") == ["pagedown", "right", "left", "enter"]


@pytest.mark.parametrize("axis_map", ["-y,-x,-z,-ry,-rx,-rz", "y,x,-z,ry,rx,-rz", "z,-x,y,rz,rx,ry"])
def test_each_key_maps_back_to_the_increment_on_its_axis(axis_map):
    amap, signs = parse_axis_map(axis_map)
    cfg = MappingConfig(axis_map=amap, axis_signs=signs, translation_scale=0.025)
    for key, robot in ROBOT.items():
        events = KeyState(cfg).press(key, 0.0)
        assert len(events) == 1 and isinstance(events[0], Motion)
        m = map_axes(events[0].axes, cfg)
        np.testing.assert_array_equal(m.translation, 0.025 * np.array(robot, dtype=float))
        np.testing.assert_array_equal(m.rotation, np.zeros(3))


def test_hold_time_release_and_two_axes():
    ks = KeyState(MappingConfig(), hold_s=0.2)
    ks.press("up", 0.0)
    assert ks.press("up", 0.1) == []  # an autorepeat: no change
    (e,) = ks.press("left", 0.15)
    np.testing.assert_array_equal(map_axes(e.axes, ks.cfg).translation, [0.04, 0.04, 0.0])
    (e,) = ks.press("down", 0.16)  # the opposite key on the same axis takes over
    np.testing.assert_array_equal(map_axes(e.axes, ks.cfg).translation, [-0.04, 0.04, 0.0])
    assert ks.expire(0.3) == [] and ks.next_expiry() == pytest.approx(0.35)
    (e,) = ks.expire(0.355)  # y released; x, pressed last at 0.16, still held
    np.testing.assert_array_equal(map_axes(e.axes, ks.cfg).translation, [-0.04, 0.0, 0.0])
    (e,) = ks.expire(0.365)
    np.testing.assert_array_equal(map_axes(e.axes, ks.cfg).translation, [0.0, 0.0, 0.0])
    assert ks.press("space", 1.0) == [Buttons(1), Buttons(0)]
    assert ks.press("enter", 1.0) == [Buttons(2), Buttons(0)]
    assert ks.press("g", 1.0) == [Buttons(4), Buttons(0)]  # button 2: the gripper
    with pytest.raises(DeviceError):
        KeyState(hold_s=0.0)


def test_backend_on_a_pseudo_terminal_restores_the_terminal_and_reports_a_hangup():
    import termios

    master, slave = os.openpty()
    name = os.ttyname(slave)
    try:
        before = termios.tcgetattr(slave)
        spec = parse_device_spec(f"keyboard:{name}")
        backend = make_backend(spec, mapping=MappingConfig(), key_hold_s=5.0)
        assert isinstance(backend, KeyboardBackend)
        backend.open()
        assert b"PageUp" in os.read(master, 4096)  # the key map, printed on the terminal
        assert not termios.tcgetattr(slave)[3] & termios.ICANON
        os.write(master, b"\x1b[5~ ")
        events = []
        for _ in range(50):  # bounded: the bytes are there already
            events += backend.read(0.05)
            if len(events) >= 3:
                break
        assert isinstance(events[0], Motion) and events[1:] == [Buttons(1), Buttons(0)]
        np.testing.assert_array_equal(map_axes(events[0].axes, MappingConfig()).translation, [0, 0, 0.04])
        backend.close()
        assert termios.tcgetattr(slave) == before
        backend.open()
        os.read(master, 4096)
        os.close(master)
        master = -1
        with pytest.raises(DeviceLost):
            for _ in range(50):
                backend.read(0.05)
        assert not backend.is_open
    finally:
        if master >= 0:
            os.close(master)
        os.close(slave)


def test_a_file_that_is_not_a_terminal_is_refused(tmp_path):
    path = tmp_path / "not-a-tty"
    path.write_text("")
    with pytest.raises(DeviceError, match="not a terminal"):
        KeyboardBackend(str(path)).open()
    assert set(AXIS_KEYS) == set(ROBOT)
