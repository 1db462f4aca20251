"""The lockstep barrier (services.lockstep.Barrier), pure: when state k counts as answered, by whom and with what.

The oracle is the protocol as services/roster.py states it ("Who answers whom"): the policy answers k with a
command; the teacher with a hand and a feedback; a provisional command (if_quiet = the buttons_seq it assumed)
stands for the policy's answer only when the teacher's feedback to k is zero with that buttons_seq."""

from services.lockstep import Barrier


def _cmd(k, if_quiet=None, x=0.4):
    msg = {"state_seq": k, "mode": "impedance", "attractor": [x, 0.0, 0.3]}
    return msg if if_quiet is None else {**msg, "if_quiet": if_quiet}


def _fb(k, buttons_seq=-1, z=0.0, rz=0.0):
    return {"state_seq": k, "translation": [0.0, 0.0, z], "rotation": [0.0, 0.0, rz], "buttons_seq": buttons_seq}


def _hand(k):
    return {"state_seq": k, "active": False, "action": "none"}


def test_the_policy_alone_answers_with_the_command_for_that_state_and_older_answers_are_forgotten():
    b = Barrier()
    b.command(_cmd(3), 1)
    waiting = b.answers(4, {"policy"})
    assert not waiting.done and waiting.needs_command  # a command for another state is no answer to 4
    b.command(_cmd(4, x=0.5), 2)
    b.command(_cmd(5), 3)
    got = b.answers(4, {"policy", "logger"})
    assert got.done and got.command == (_cmd(4, x=0.5), 2) and got.hand is None
    assert not b.answers(3, {"policy"}).done  # 3's answer was dropped once 4 was answered
    assert b.answers(5, {"policy"}).command == (_cmd(5), 3)


def test_with_a_teacher_both_answers_are_needed():
    b = Barrier()
    b.command(_cmd(7), 1)
    waiting = b.answers(7, {"policy", "teacher"})
    assert not waiting.done and not waiting.needs_command  # only the hand is missing
    b.hand(_hand(7))
    got = b.answers(7, {"policy", "teacher"})
    assert got.done and got.command == (_cmd(7), 1) and got.hand == _hand(7)


def test_a_provisional_command_stands_only_for_a_quiet_teacher_with_the_buttons_it_assumed():
    b = Barrier()
    b.command(_cmd(9, if_quiet=2), 1)
    b.hand(_hand(9))
    assert b.answers(9, {"policy", "teacher"}).needs_command  # no feedback yet: not quiet
    b.feedback(_fb(9, buttons_seq=1))
    assert b.answers(9, {"policy", "teacher"}).needs_command  # other buttons than assumed
    b.feedback(_fb(9, buttons_seq=2, z=0.01))
    assert b.answers(9, {"policy", "teacher"}).needs_command  # a correction: the standing command is needed
    b.feedback(_fb(9, buttons_seq=2, rz=0.1))
    assert b.answers(9, {"policy", "teacher"}).needs_command  # a rotation is a correction too
    b.feedback(_fb(9, buttons_seq=2))
    got = b.answers(9, {"policy", "teacher"})
    assert got.done and got.command == (_cmd(9, if_quiet=2), 1)


def test_the_command_that_stands_wins_over_a_provisional_one_and_a_device_feedback_answers_nothing():
    b = Barrier()
    b.command(_cmd(2, if_quiet=0), 1)
    b.feedback(_fb(-1, buttons_seq=0))  # a device's: no state
    b.hand(_hand(2))
    assert b.answers(2, {"policy", "teacher"}).needs_command
    b.command(_cmd(2, x=0.6), 2)
    assert b.answers(2, {"policy", "teacher"}).command == (_cmd(2, x=0.6), 2)
    # without a teacher present a provisional command is not an answer
    b.command(_cmd(3, if_quiet=0), 3)
    b.feedback(_fb(3, buttons_seq=0))
    assert b.answers(3, {"policy"}).needs_command


def test_nobody_to_wait_for_is_answered_at_once_and_realtime_hands_are_taken_in_one_batch():
    b = Barrier()
    assert b.answers(0, set()).done and b.answers(1, {"logger"}).done
    b.hand(_hand(-1))
    b.hand({**_hand(-1), "active": True})  # the newest per state
    b.hand(_hand(4))
    hands = b.take_hands()
    assert sorted(hands) == [-1, 4] and hands[-1]["active"] and b.take_hands() == {}


def test_quiet_is_zero_feedback_with_the_buttons_assumed():
    from services.lockstep import quiet

    assert quiet(_fb(1, buttons_seq=3), 3)
    assert not quiet(_fb(1, buttons_seq=3), 2) and not quiet(_fb(1, buttons_seq=3, z=-1e-9), 3)
    assert not quiet(_fb(1, buttons_seq=3, rz=1e-9), 3)
