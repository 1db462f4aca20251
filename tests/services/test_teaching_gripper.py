"""The gripper through the teaching session (services.policy.teaching) and the wire: the button commands the hand,
recorded widths train the learned gripper, executing sends its target, a press while executing is a journaled
correction, and the demonstrations file keeps widths and gripper edits. Without a hand nothing changes: no
gripper field in any command."""

import numpy as np
import pytest

from ilosa import PolicyConfig
from ilosa.errors import SchemaError
from services import schemas
from services.policy.demos import Demonstration, load_demos, save_demos
from services.policy.journal import Journal, read_journal
from services.policy.teaching import TeachingSession

CONFIG = PolicyConfig(n_restarts=0)


def _state(x, width=None, t=0.0, seq=0):
    s = {"seq": seq, "t": t, "tcp_pos": np.asarray(x, dtype=float), "tcp_quat": np.array([0.0, 1.0, 0.0, 0.0]),
         "twist": np.zeros(6), "q": np.zeros(7), "dq": np.zeros(7), "f_ext": np.zeros(3), "mode": "impedance",
         "task": {}}
    if width is not None:
        s["gripper_width"] = width
    return s


def _path(n=60):
    s = np.linspace(0.0, 1.0, n)
    return np.c_[0.4 + 0.2 * s, 0.1 * np.sin(3 * s), 0.3 - 0.1 * np.sin(np.pi * s)]


def _teach(session, widths):
    """Record the path at 10 Hz with the given widths, pressing the gripper button where the width changes."""
    X = _path(len(widths))
    cmd = session.tick(_state(X[0], widths[0]), ["record"], [])  # the tick that starts recording records too
    for k in range(1, len(X)):
        buttons = ["gripper"] if (widths[k] < 0.075) != (widths[k - 1] < 0.075) else []
        cmd = session.tick(_state(X[k], widths[k], t=0.1 * k, seq=k), buttons, [])
    session.tick(_state(X[-1], widths[-1], t=0.1 * (len(X) + 1)), ["train"], [])
    return X, cmd


def test_without_a_hand_no_command_carries_a_gripper_field():
    session = TeachingSession(CONFIG)
    X = _path(40)
    session.tick(_state(X[0]), ["record"], [])
    for k, x in enumerate(X):
        cmd = session.tick(_state(x, t=0.1 * (k + 1)), [], [])
        assert "gripper_width" not in cmd and "gripper_grasp" not in cmd
    session.tick(_state(X[-1], t=5.0), ["train"], [])
    assert session.policy.gripper is None and session.trained_demos[0].width is None
    session.tick(_state(X[0], t=5.1), ["execute"], [])
    cmd = session.tick(_state(X[0], t=5.2), [], [])
    assert cmd["mode"] == "impedance" and "gripper_width" not in cmd
    schemas.decode("impedance", schemas.encode("impedance", {**cmd, "seq": 1}))


def test_the_button_commands_the_hand_and_the_recorded_widths_train_the_gripper():
    widths = np.where((np.arange(60) >= 20) & (np.arange(60) < 40), 0.04, 0.08)
    session = TeachingSession(CONFIG)
    X, last = _teach(session, widths)
    assert last["gripper_width"] == 0.08 and last["gripper_grasp"] is False  # opened again at the end
    assert [e for e, _ in session.take_events() if e.startswith("gripper")] == ["gripper_toggled"] * 2
    p = session.policy
    assert p.gripper is not None and p.gripper.m == 60
    np.testing.assert_array_equal(session.trained_demos[0].width, widths)
    session.tick(_state(X[0], 0.08, t=10.0), ["execute"], [])
    grasp = []
    for k in range(60):  # along the path: the learned width, grasping where the demonstration held
        cmd = session.tick(_state(X[k], t=10.0 + k), [], [])
        assert cmd["gripper_width"] in (0.04, 0.08) and cmd["gripper_grasp"] == (cmd["gripper_width"] < 0.075)
        schemas.decode("impedance", schemas.encode("impedance", {**cmd, "seq": k}))
        grasp.append(cmd["gripper_grasp"])
    switches = [k for k in range(1, 60) if grasp[k] != grasp[k - 1]]
    # once closed, once open again, each at the demonstration's switch or within the hysteresis after it
    assert len(switches) == 2 and 20 <= switches[0] <= 30 and 40 <= switches[1] <= 50 and grasp[switches[0]]


def test_a_press_while_executing_is_a_journaled_correction_kept_in_the_demos_file(tmp_path):
    widths = np.full(60, 0.08)
    session = TeachingSession(CONFIG)
    X, _ = _teach(session, widths)
    base = tmp_path / "model.npz"
    session.policy.save(base)
    session.attach_journal(Journal.create(tmp_path / "j.bin", base))
    session.tick(_state(X[0], t=10.0), ["execute"], [])
    assert session.tick(_state(X[30], t=10.1), [], [])["gripper_grasp"] is False
    cmd = session.tick(_state(X[30], t=10.2), ["gripper"], [])
    assert cmd["gripper_grasp"] is True and cmd["gripper_width"] == 0.0  # closes there from now on
    assert session.counters["gripper_corrections"] == 1
    recs = read_journal(tmp_path / "j.bin").records
    assert [(r.kind, r.closed) for r in recs] == [("gripper", True)]
    np.testing.assert_array_equal(recs[0].x, X[30])
    path = save_demos(tmp_path / "d.npz", session.trained_demos, CONFIG, 0, session.edits)
    back = load_demos(path)
    np.testing.assert_array_equal(back.demos[0].width, widths)
    assert [(e.kind, e.closed) for e in back.edits] == [("gripper", True)]
    # a demonstration without widths still round-trips as before
    plain = Demonstration(np.arange(5.0), _path(5), np.zeros((5, 7)))
    assert load_demos(save_demos(tmp_path / "p.npz", [plain], CONFIG, 0)).demos[0].width is None


@pytest.mark.parametrize("kind,field,bad", [("state", "gripper_width", 0.2), ("state", "gripper_width", -0.01),
                                            ("impedance", "gripper_width", float("nan")),
                                            ("impedance", "gripper_grasp", 1)])
def test_gripper_fields_are_validated_on_the_wire(kind, field, bad):
    base = {"seq": 0, "t": 0.0}
    if kind == "state":
        msg = {**base, **{k: v for k, v in _state([0.4, 0.0, 0.3]).items() if k != "seq"}, "safe_hold": False,
               "hold_reason": "", "scene": "pick", "clock": "lockstep"}
    else:
        msg = {**base, "state_seq": 0, "mode": "impedance", "attractor": [0.4, 0.0, 0.3], "attractor_quat": None,
               "stiffness": [600.0] * 3, "nullspace_q": None, "nullspace_stiffness": 5.0}
    schemas.decode(kind, schemas.encode(kind, msg))  # absent: valid, as every existing peer sends it
    ok = schemas.decode(kind, schemas.encode(kind, {**msg, field: 0.05 if field == "gripper_width" else True}))
    assert ok[field] in (0.05, True)
    with pytest.raises(SchemaError, match=field):
        schemas.encode(kind, {**msg, field: bad})
