"""The teacher's side of the lockstep clock (services.lockstep.Answerer), pure: which states it answers, with what.

The oracle is the protocol as services/roster.py states it ("Who answers whom") and services/lockstep.py's
docstring: under lockstep the teacher answers every state k once with its buttons (when a button is pressed),
a hand and a feedback, both with state_seq k, the feedback's buttons_seq the seq of its last buttons message;
a state published again gets the same answer, and the person does not act again. Under realtime it answers the
newest state only, with state_seq -1. And the other two sides of the same protocol: fed what this teacher
sends, the policy's Scheduler and the plant's Barrier must take the provisional command exactly when the
person did nothing at k, and the standing one (with the person's buttons and feedback) otherwise.
"""

import random

from services.lockstep import Act, Answerer, Barrier, Scheduler, Step, quiet

_HAND = {"active": False, "target": [0.45, 0.0, 0.3], "stiffness": 0.0, "damping": 0.0, "action": "none"}
_ZERO = (0.0, 0.0, 0.0)


def _state(k, t=None):
    return {"seq": k, "t": k / 100 if t is None else t}


def _reply(a, state, event="none", translation=_ZERO, rotation=_ZERO, next_buttons_seq=0):
    return a.reply(state, event=event, translation=translation, rotation=rotation, hand=_HAND,
                   next_buttons_seq=next_buttons_seq)


def test_under_lockstep_every_state_is_answered_once_and_a_state_published_again_gets_the_same_answer():
    a = Answerer(lockstep=True)
    assert a.pick([_state(0), _state(1)]) == (_state(0), _state(1))  # every state, in order
    cue = a.state(_state(0))
    assert cue.act is Act.ANSWER and cue.state == _state(0)
    r = _reply(a, _state(0), translation=(0.004, 0.0, 0.0))
    assert r.buttons is None and r.hand == {"t": 0.0, "state_seq": 0, **_HAND}
    assert r.feedback == {"t": 0.0, "state_seq": 0, "translation": [0.004, 0.0, 0.0], "rotation": [0.0] * 3,
                          "source": "scripted", "buttons_seq": -1}
    again = a.state(_state(0))  # the plant published 0 again: the same hand and feedback, no new step
    assert again.act is Act.REPEAT and again.hand == r.hand and again.feedback == r.feedback
    assert a.state(_state(1)).act is Act.ANSWER


def test_under_realtime_the_newest_state_is_answered_for_no_state_in_particular():
    a = Answerer(lockstep=False)
    assert a.pick([_state(3), _state(4), _state(5)]) == (_state(5),) and a.pick([]) == ()
    r = _reply(a, _state(5), event="goal", next_buttons_seq=2)
    assert r.buttons == {"t": 0.05, "state_seq": -1, "buttons": 0, "event": "goal", "source": "scripted"}
    assert r.hand["state_seq"] == -1 and r.feedback["state_seq"] == -1 and r.feedback["buttons_seq"] == 2
    assert a.state(_state(5)).act is Act.ANSWER  # nothing kept: a state seen again is answered again


def test_the_feedback_counts_the_buttons_sent_before_it_and_a_person_doing_nothing_is_quiet():
    a = Answerer(lockstep=True)
    r = _reply(a, _state(0))
    assert quiet(r.feedback, -1)  # nothing pressed yet
    r = _reply(a, _state(1), event="record", next_buttons_seq=0)
    assert r.buttons == {"t": 0.01, "state_seq": 1, "buttons": 0, "event": "record", "source": "scripted"}
    assert r.feedback["buttons_seq"] == 0 and not quiet(r.feedback, -1)  # it counts the press the policy lacks
    r = _reply(a, _state(2), next_buttons_seq=1)  # no press: the sender's next seq is not counted
    assert r.feedback["buttons_seq"] == 0 and quiet(r.feedback, 0) and r.buttons is None
    assert a.state(_state(2)).feedback["buttons_seq"] == 0
    for tr, rot in (((0.0, 0.0, 0.001), _ZERO), (_ZERO, (0.0, 0.02, 0.0))):
        assert not quiet(_reply(a, _state(3), translation=tr, rotation=rot, next_buttons_seq=1).feedback, 0)
    r = _reply(a, _state(4), event="goal", next_buttons_seq=1)
    assert r.feedback["buttons_seq"] == 1 and a.last_buttons_seq == 1


def test_the_policy_and_the_plant_take_the_provisional_command_exactly_when_the_person_did_nothing():
    """300 states of a seeded person (nothing, a correction, a rotation, a button, a button whose message reaches
    the policy after the feedback; the plant now and then publishing a state again) through the Answerer; what
    it sends goes to the policy's Scheduler and the plant's Barrier, as a buttons sender would number it. The
    plant must take the provisional command on exactly the states where the person did nothing, the policy's
    standing tick must carry the person's feedback and the buttons pressed, and every state is answered once."""
    rng = random.Random(0)
    a, s, b = Answerer(lockstep=True), Scheduler(), Barrier()
    present = {"policy", "teacher"}
    next_buttons_seq = 0  # services.session.Sender numbers its messages from 0
    sent, last = 0, None  # the policy's commands so far, and the last one it sent
    steps = 0
    quiet_ticks = standing = repeats = 0
    for k in range(300):
        kind = rng.choice(["nothing"] * 5 + ["correction", "rotation", "button", "late button"])
        publications = 2 if rng.random() < 0.1 else 1
        meant, pressed = [], None

        def policy_acts(decisions=()):
            nonlocal sent, last
            for d in (*decisions, *(s.next(0.0, teacher=True) for _ in range(10))):
                if d.step is Step.WAIT:
                    return
                if d.step is Step.REPEAT:  # the same command again
                    b.command(*last)
                    continue
                sent += 1
                if d.step is Step.PROVISIONAL:
                    last = {"state_seq": k, "if_quiet": d.assumed, "n": sent}, sent
                    b.command(*last)
                elif d.step is Step.TICK:
                    last = {"state_seq": k, "n": sent}, sent
                    b.command(*last)
                    meant.append(("standing", sent, d))
                else:
                    meant.append(("provisional", None, d))
            raise AssertionError("no wait")

        for p in range(publications):
            [state] = a.pick([_state(k)])
            policy_acts(s.state(state, 0.0))
            cue = a.state(state)
            if cue.act is Act.REPEAT:
                assert p == 1
                repeats += 1
                hand, feedback, buttons = cue.hand, cue.feedback, None
            else:
                assert p == 0
                steps += 1
                event = "goal" if kind in ("button", "late button") else "none"
                r = _reply(a, state, event=event, translation=(0.003, 0.0, 0.0) if kind == "correction" else _ZERO,
                           rotation=(0.0, 0.0, 0.05) if kind == "rotation" else _ZERO,
                           next_buttons_seq=next_buttons_seq)
                hand, feedback, buttons = r.hand, r.feedback, None
                if r.buttons is not None:
                    buttons = pressed = {**r.buttons, "seq": next_buttons_seq}
                    next_buttons_seq += 1
            if buttons is not None and kind == "button":
                s.buttons(buttons)  # buttons first, as the teacher sends them
            s.feedback(feedback)
            b.feedback(feedback)
            b.hand(hand)
            policy_acts()
            if buttons is not None and kind == "late button":
                assert meant == [] and not b.answers(k, present).done  # the policy waits for the press it counts
                s.buttons(buttons)
                policy_acts()
        got = b.answers(k, present)
        assert got.done and len(meant) == 1, (k, kind, meant)
        how, n, d = meant[0]
        assert got.hand["state_seq"] == k
        if kind == "nothing":
            quiet_ticks += 1
            assert how == "provisional" and got.command[0].get("if_quiet") is not None, (k, kind)
        else:
            standing += 1
            assert how == "standing" and got.command[1] == n and got.command[0].get("if_quiet") is None, (k, kind)
            assert d.feedback == (feedback,), (k, kind)
            assert d.buttons == ((pressed,) if kind in ("button", "late button") else ()), (k, kind)
    assert steps == 300 and repeats > 10 and quiet_ticks > 100 and standing > 80, (repeats, quiet_ticks, standing)
