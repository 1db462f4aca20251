"""The lockstep scheduler (services.lockstep.Scheduler), pure: what the policy does with each message sequence.

The oracle is the protocol as services/roster.py states it ("Who answers whom"): the policy answers each state k
once; with a teacher, after the teacher's feedback to k and the buttons it counts (buttons_seq); meanwhile, in
parallel mode, at once a provisional command assuming zero feedback and the buttons_seq last applied, only if
nothing else waits to be applied; a quiet answer makes the tick the provisional command assumed, anything else
the standing tick. And the plant's side of the same protocol, services.lockstep.Barrier: fed what the policy
sends and what the teacher sends, it must take for every state the command the scheduler meant.
"""

import random

from services.lockstep import Barrier, Scheduler, Step


def _state(k, t=None):
    return {"seq": k, "t": k / 100 if t is None else t}


def _fb(k, buttons_seq=-1, dx=0.0, rz=0.0, source="scripted"):
    return {"state_seq": k, "translation": [dx, 0.0, 0.0], "rotation": [0.0, 0.0, rz], "buttons_seq": buttons_seq,
            "source": source}


def _buttons(seq, source="scripted", event="goal"):
    return {"seq": seq, "state_seq": -1, "event": event, "source": source}


def _steps(s, now=0.0, **kw):
    """Every decision until the scheduler waits (as the policy server calls it), at most 10."""
    out = []
    for _ in range(10):
        d = s.next(now, **kw)
        if d.step is Step.WAIT:
            return out
        out.append(d)
    raise AssertionError(f"no wait after {out}")


def test_without_a_teacher_a_state_is_answered_at_once_and_again_by_the_same_command():
    s = Scheduler()
    assert _steps(s) == [] and s.state(_state(0), 0.0) == ()
    [d] = _steps(s)
    assert d.step is Step.TICK and d.state == _state(0) and d.feedback == () and d.buttons == ()
    [again] = s.state(_state(0), 0.1)  # the plant published the answered state again
    assert again.step is Step.REPEAT and _steps(s) == [] and s.pending is None


def test_a_quiet_teacher_makes_the_tick_the_provisional_command_assumed():
    s = Scheduler(parallel=True)
    s.state(_state(3), 0.0)
    [d] = _steps(s, teacher=True)  # sent at once, before the teacher's answer; then the policy waits
    assert d.step is Step.PROVISIONAL and d.state == _state(3) and d.assumed == -1
    assert s.state(_state(3), 0.1) == () and _steps(s, teacher=True) == []  # published again: still answering
    s.feedback(_fb(3))
    [d] = _steps(s, teacher=True)
    assert d.step is Step.QUIET and d.state == _state(3)


def test_a_correction_or_a_rotation_is_applied_by_the_standing_tick_and_a_quiet_answer_counts_the_buttons():
    for fb, step in ((_fb(5, 7, dx=0.004), Step.TICK), (_fb(5, 7, rz=0.1), Step.TICK), (_fb(5, 7), Step.QUIET),
                     (_fb(5, -1), Step.TICK)):
        s = Scheduler()
        s.buttons(_buttons(7))
        s.state(_state(4), 0.0)
        assert _steps(s, teacher=True) == []  # a button waits to be applied: no provisional command
        s.feedback(_fb(4, buttons_seq=7))
        [tick] = _steps(s, teacher=True)
        assert tick.step is Step.TICK and tick.buttons == (_buttons(7),)
        s.state(_state(5), 0.0)
        [prov] = _steps(s, teacher=True)
        assert prov.step is Step.PROVISIONAL and prov.assumed == 7  # the buttons_seq last applied
        s.feedback(fb)
        [d] = _steps(s, teacher=True)
        assert d.step is step, fb
        assert d.feedback == ((fb,) if step is Step.TICK else ()) and d.buttons == (), fb


def test_the_answer_waits_for_the_buttons_its_feedback_counts():
    s = Scheduler()
    s.state(_state(8), 0.0)
    assert _steps(s, teacher=True)[0].step is Step.PROVISIONAL
    s.feedback(_fb(8, buttons_seq=2))  # zero, but it counts a button press not in yet
    assert _steps(s, teacher=True) == []
    s.buttons(_buttons(2))
    [d] = _steps(s, teacher=True)
    assert d.step is Step.TICK and d.feedback == (_fb(8, buttons_seq=2),) and d.buttons == (_buttons(2),)


def test_no_provisional_command_while_something_else_waits_to_be_applied():
    device_fb = _fb(-1, dx=0.001, source="device")
    cases = {"buttons": lambda s: s.buttons(_buttons(0, source="device")),
             "device feedback": lambda s: s.feedback(device_fb), "busy": None, "serial": None}
    for name, arrive in cases.items():
        s = Scheduler(parallel=name != "serial")
        if arrive is not None:
            arrive(s)
        s.state(_state(1), 0.0)
        assert _steps(s, teacher=True, busy=name == "busy") == [], name
        s.feedback(_fb(1))  # quiet, but no provisional command is out: the standing tick, with what waited
        [d] = _steps(s, teacher=True)
        assert d.step is Step.TICK, name
        assert d.feedback == ((_fb(1), device_fb) if name == "device feedback" else (_fb(1),)), name
        assert d.buttons == ((_buttons(0, source="device"),) if name == "buttons" else ()), name


def test_what_others_send_after_the_provisional_command_waits_for_the_next_tick():
    s = Scheduler()
    s.state(_state(2), 0.0)
    assert _steps(s, teacher=True)[0].step is Step.PROVISIONAL
    device_fb, device_btn = _fb(-1, dx=0.002, source="device"), _buttons(0, source="device")
    s.feedback(device_fb)
    s.buttons(device_btn)
    s.feedback(_fb(2))
    assert [d.step for d in _steps(s, teacher=True)] == [Step.QUIET]
    s.state(_state(3), 0.0)
    assert _steps(s, teacher=True) == []  # they wait to be applied: no provisional command
    s.feedback(_fb(3))
    [d] = _steps(s, teacher=True)
    assert d.step is Step.TICK and d.feedback == (_fb(3), device_fb) and d.buttons == (device_btn,)


def test_a_later_state_while_the_provisional_command_is_out_means_the_plant_applied_it():
    s = Scheduler()
    s.state(_state(6), 0.0)
    assert _steps(s, teacher=True)[0].step is Step.PROVISIONAL
    [d] = s.state(_state(7), 0.0)  # the teacher's quiet feedback to 6 is still on the way
    assert d.step is Step.QUIET and d.state == _state(6) and s.pending == _state(7)
    s.feedback(_fb(6))  # it arrives: answers nothing now
    assert _steps(s, teacher=True)[0].step is Step.PROVISIONAL  # 7's
    assert [d.step for d in s.state(_state(6), 0.0)] == [Step.REPEAT]  # 6 counts as answered
    s = Scheduler()
    s.state(_state(6, t=1.0), 0.0)
    _steps(s, teacher=True)
    assert s.state(_state(7, t=0.5), 0.0) == () and s.pending["seq"] == 7  # not later in robot time: no proof


def test_a_state_waits_for_the_participants_it_lists_at_most_wait_s():
    s = Scheduler(wait_s=10.0)
    s.state(_state(0), 100.0)
    assert _steps(s, 105.0, unseen=frozenset({"logger"})) == []
    [d] = _steps(s, 110.0, unseen=frozenset({"logger"}))
    assert d.step is Step.TICK and d.unseen == {"logger"}
    s.state(_state(1), 110.0)
    [d] = _steps(s, 110.0)
    assert d.step is Step.TICK and d.unseen == frozenset()


def test_the_plant_takes_the_command_the_scheduler_meant_on_every_state():
    """200 states of a seeded teacher (quiet, corrections, rotations, buttons, late buttons, a device's feedback
    now and then) through the scheduler; what the policy sends and what the teacher sends go to the plant's
    Barrier, which must take the provisional command exactly on the scheduler's quiet ticks, and otherwise the
    standing one, and never step before the policy's answer."""
    rng = random.Random(0)
    s, b = Scheduler(), Barrier()
    sent = 0
    buttons_seq = -1
    present = {"policy", "teacher"}
    quiet_ticks = standing = 0
    for k in range(200):
        state = _state(k)
        assert s.state(state, 0.0) == ()
        if rng.random() < 0.1:  # a device's correction, answering no state
            s.feedback(_fb(-1, dx=0.001, source="device"))
        kind = rng.choice(["quiet"] * 5 + ["correction", "rotation", "button", "late button"])
        meant = None

        def policy_acts():
            nonlocal sent, meant
            for d in _steps(s, teacher=True):
                sent += 1
                if d.step is Step.PROVISIONAL:
                    b.command({"state_seq": k, "if_quiet": d.assumed, "n": sent}, sent)
                elif d.step is Step.TICK:
                    b.command({"state_seq": k, "n": sent}, sent)
                    meant = ("standing", sent)
                else:
                    meant = ("provisional", None)
        policy_acts()
        assert not b.answers(k, present).done  # nothing from the teacher yet
        if kind in ("button", "late button"):
            buttons_seq += 1
            if kind == "button":
                s.buttons(_buttons(buttons_seq))
        fb = _fb(k, buttons_seq, dx=0.003 if kind == "correction" else 0.0, rz=0.05 if kind == "rotation" else 0.0)
        s.feedback(fb)
        b.feedback(fb)
        b.hand({"state_seq": k})
        policy_acts()
        if kind == "late button":
            assert meant is None and not b.answers(k, present).done  # the policy waits for the press
            s.buttons(_buttons(buttons_seq))
            policy_acts()
        got = b.answers(k, present)
        assert got.done and meant is not None, (k, kind)
        if meant[0] == "provisional":
            quiet_ticks += 1
            assert got.command[0].get("if_quiet") is not None, (k, kind)
        else:
            standing += 1
            assert got.command[1] == meant[1] and got.command[0].get("if_quiet") is None, (k, kind)
        assert s.pending is None
    assert quiet_ticks > 50 and standing > 30, (quiet_ticks, standing)
