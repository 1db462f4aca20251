"""``ilosa teleop --device keyboard`` as a real process fed by a pseudo-terminal, against the hidraw device.

The same motions are made twice: key presses on a pty (the service reads its other end as its
terminal) and the equivalent SpaceNavigator reports through the hidraw stand-in FIFO (a full
deflection, then the cap let go; a button pressed and released). Both services must put the same
feedback translations (in order, each run of equal messages counted once) and the same button
messages on the wire, with the same fields and ``source: device``.
"""

from __future__ import annotations

import os

import numpy as np

from .test_device_teleop import FifoDevice, connected_status, mesh, start_service, stop_service, wait_for  # noqa: F401

#: (terminal bytes, the equivalent HID-frame deflection of a SpaceNavigator cap, robot-frame increment)
MOTIONS = [
    (b"\x1b[A", (0, -350, 0, 0, 0, 0), [0.04, 0.0, 0.0]),    # Up: push away, +x
    (b"\x1b[D", (-350, 0, 0, 0, 0, 0), [0.0, 0.04, 0.0]),    # Left: +y
    (b"\x1b[6~", (0, 0, 350, 0, 0, 0), [0.0, 0.0, -0.04]),   # PageDown: press down, -z
    (b"\x1b[B", (0, 350, 0, 0, 0, 0), [-0.04, 0.0, 0.0]),    # Down: pull toward you, -x
]
BUTTONS = [(b" ", 1), (b"\r", 2)]  # space: button 0 (goal), Enter: button 1 (toggle)
ZERO = [0.0, 0.0, 0.0]


def runs(values: list) -> list:
    out: list = []
    for v in values:
        if not out or out[-1] != v:
            out.append(v)
    return out


def session(rec, t0: float, press, release, button) -> tuple[list, list]:
    """Make every motion and button once; return the feedback translations and button messages seen."""
    for _keys, _axes, expected in MOTIONS:
        press(_keys, _axes)
        wait_for(lambda: any(m["translation"].tolist() == expected for _t, m in rec.since("feedback", t0)))
        t_on = max(t for t, m in rec.since("feedback", t0) if m["translation"].tolist() == expected)
        release()
        wait_for(lambda: any(m["translation"].tolist() == ZERO for _t, m in rec.since("feedback", t_on)))
    for keys, mask in BUTTONS:
        n = len(rec.since("buttons", t0))
        button(keys, mask)
        wait_for(lambda: len(rec.since("buttons", t0)) >= n + 2)
    feedback = [m for _t, m in rec.since("feedback", t0)]
    return feedback, [m for _t, m in rec.since("buttons", t0)]


def test_keyboard_publishes_what_a_spacenavigator_does(tmp_path, mesh):  # noqa: F811
    rec, endpoints = mesh
    results = {}

    # the keyboard on a pseudo-terminal
    master, slave = os.openpty()
    proc = start_service(f"keyboard:{os.ttyname(slave)}", endpoints, "--key-hold", "0.25", "--scale", "0.04")
    try:
        t0 = wait_for(lambda: connected_status(rec, 0, True), timeout=30)
        results["keyboard"] = session(rec, t0, lambda keys, _a: os.write(master, keys), lambda: None,
                                      lambda keys, _m: os.write(master, keys))
        assert b"PageUp/PageDown" in os.read(master, 4096)  # the key map was printed on the terminal
    finally:
        assert stop_service(proc) == 0
        os.close(master)
        os.close(slave)

    # the SpaceNavigator through the hidraw stand-in
    dev = FifoDevice(tmp_path)
    dev.create()
    t_start = max([t for t, _m in rec.since("teleop_status")] + [0.0])
    proc = start_service(dev.spec, endpoints)
    try:
        dev.fifo.plug(timeout=60)  # the service starts slowly on a busy machine
        t0 = wait_for(lambda: connected_status(rec, t_start + 1e-9, True), timeout=30)

        def button(_keys, mask):
            dev.buttons(mask)
            dev.buttons(0)

        results["hidraw"] = session(rec, t0, lambda _k, axes: dev.motion(axes), lambda: dev.motion((0,) * 6),
                                    button)
    finally:
        stop_service(proc)

    (kb_fb, kb_buttons), (hid_fb, hid_buttons) = results["keyboard"], results["hidraw"]
    expected = [ZERO]
    for _k, _a, inc in MOTIONS:
        expected += [inc, ZERO]
    for fb in (kb_fb, hid_fb):
        assert runs([m["translation"].tolist() for m in fb]) in (expected, expected[1:])
        assert all(m["source"] == "device" and m["state_seq"] == -1 for m in fb)
        assert all(np.array_equal(m["rotation"], np.zeros(3)) for m in fb)
    assert set(kb_fb[0]) == set(hid_fb[0])

    def strip(msgs):
        return [(m["buttons"], m["event"], m["source"], m["state_seq"]) for m in msgs]

    assert strip(kb_buttons) == strip(hid_buttons) == [(1, "goal", "device", -1), (0, "none", "device", -1),
                                                       (2, "toggle", "device", -1), (0, "none", "device", -1)]
    assert set(kb_buttons[0]) == set(hid_buttons[0])
