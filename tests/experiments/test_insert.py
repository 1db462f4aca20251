"""Plug insertion by simulated non-expert teachers: personas, the person's behaviour, the analysis, a reduced run."""

import collections

import numpy as np
import pytest

from ilosa import PolicyConfig
from ilosa.errors import ConfigError
from services.experiments.insert.persona import HABITS, InsertTeacherConfig, persona
from services.experiments.insert.teacher import InsertRound, InsertTeacher
from services.experiments.metrics import push_time
from services.experiments.recording import Recording, from_trace
from services.experiments.registry import experiment, make_teacher
from tests.experiments.same import assert_same

SCENE = {"goal": [0.50, 0.15, 0.04], "socket_pos": [0.50, 0.15, 0.03], "hole_width": 0.021, "peg_reach": 0.04,
         "success_depth": 0.025, "hole_depth": 0.03, "chamfer": 0.006, "clearance": 0.001}
MOUTH_HALF = 0.0065  # the lead-in catches a peg whose centre is this close to the hole's (per axis)
START = np.array([0.45, 0.05, 0.18])


# -- personas ---------------------------------------------------------------------------------------
def test_fifteen_seeds_give_fifteen_distinct_repeatable_personas():
    people = [persona(InsertTeacherConfig(seed=s)) for s in range(15)]
    assert len({tuple(sorted(p.to_dict().items())) for p in people}) == 15
    assert persona(InsertTeacherConfig(seed=7)) == people[7]
    assert {p.habit for p in people} == set(HABITS)  # every habit is represented among 15
    assert [p.habit for p in people].count("align") == 5  # balanced, five of each
    assert 0 < sum(p.presses_home for p in people) < 15  # some press the peg home before the goal, some do not
    cfg = InsertTeacherConfig()
    for p in people:
        assert cfg.gain[0] <= p.gain <= cfg.gain[1] and cfg.reaction_s[0] <= p.reaction_s <= cfg.reaction_s[1]


def test_a_nominal_person_sits_in_the_middle_of_every_range():
    cfg = InsertTeacherConfig(seed=3, vary=False)
    p = persona(cfg)
    assert p.habit == "mixed"
    assert p.gain == pytest.approx(sum(cfg.gain) / 2) and p.patience_s == pytest.approx(sum(cfg.patience_s) / 2)
    assert persona(InsertTeacherConfig(seed=11, vary=False)) == p


@pytest.mark.parametrize("bad", [{"gain": (1.0, 0.5)}, {"reaction_s": 0.3}, {"habit": "kick"}, {"max_rounds": 0},
                                 {"deflection": (0.1, 1.5)}, {"dead_band": 1.0}, {"stuck_speed": 0.0},
                                 {"presses_home": 1.5}, {"lead_in_trust": (0.5, 0.2)}])
def test_bad_config_is_refused(bad):
    with pytest.raises(ConfigError):
        InsertTeacherConfig(**bad)


def test_make_teacher_finds_the_insert_teacher_with_its_seed():
    t = make_teacher("insert", SCENE, {"seed": 4})
    assert isinstance(t, InsertTeacher) and t.person == persona(InsertTeacherConfig(seed=4))
    with pytest.raises(ConfigError):
        InsertTeacher({"goal": [0, 0, 0]})  # no socket: nothing to aim at


def test_push_time_groups_messages_into_pushes():
    assert push_time([]) == 0.0
    assert push_time([1.0]) == pytest.approx(0.05)
    assert push_time([1.0, 1.05, 1.1]) == pytest.approx(0.15)
    assert push_time([1.0, 1.05, 2.0]) == pytest.approx(0.1 + 0.05)


# -- the person, on synthetic observations ------------------------------------------------------------------
def obs(t, tcp, vel=(0, 0, 0), depth=0.0):
    tcp = np.asarray(tcp, float)
    return {"t": t, "tcp_pos": tcp, "twist": np.r_[vel, 0, 0, 0],
            "task": {"insertion_depth": depth, "inserted": depth >= 0.025, "peg_tip": list(tcp - [0, 0, 0.04])}}


def run_demo(teacher, dt=0.01, catch=MOUTH_HALF):
    """The TCP follows the hand exactly; the peg goes in once the hand is over the mouth and low enough."""
    t, x, events, hand = 0.0, START.copy(), [], []
    for _ in range(5000):
        depth = max(0.0, 0.03 - (x[2] - 0.04)) if np.max(np.abs(x[:2] - [0.5, 0.15])) < catch else 0.0
        a = teacher.step(obs(t, x, depth=depth))
        events.append(a.event)
        if a.hand.active:
            x = np.asarray(a.hand.target)
            hand.append(x)
        if a.event == "train":
            return events, np.asarray(hand), t
        t += dt
    raise AssertionError("the demonstration never ended")


def test_demonstration_carries_high_lines_up_over_the_hole_and_pushes_straight_down():
    teacher = InsertTeacher(SCENE, InsertTeacherConfig(seed=2))
    events, hand, _ = run_demo(teacher)
    assert events[0] == "record"
    assert hand[:, 2].min() == pytest.approx(0.04, abs=1e-9)  # down to the fully inserted TCP
    low = hand[hand[:, 2] < 0.04 + 0.03 + 0.01]  # peg tip within 1 cm of the mouth or below
    assert np.all(np.abs(low[:, :2] - [0.5, 0.15]) < MOUTH_HALF)  # lined up over the mouth (aim error) going down
    assert np.all(hand[:, 2] >= 0.04 - 1e-12)


def trained(seed=1, **cfg):
    teacher = InsertTeacher(SCENE, InsertTeacherConfig(seed=seed, **cfg))
    _, _, t = run_demo(teacher)
    return teacher, t


def test_a_peg_on_the_rim_is_nudged_toward_the_hole_no_faster_than_the_device():
    teacher, t = trained(seed=1, habit="align")
    rim = np.array([0.485, 0.15, 0.07])  # tip on the wall's top, 15 mm short in x
    acts = []
    for _ in range(600):
        t += 0.01
        acts.append((t, teacher.step(obs(t, rim))))
    assert "execute" in [a.event for _, a in acts]
    pushes = [(tt, np.asarray(a.feedback)) for tt, a in acts if np.any(a.feedback)]
    assert pushes, "a peg stuck on the rim must draw a correction"
    for _, p in pushes:
        assert p[0] > 0 and abs(p[2]) < 1e-12  # toward the hole, this person lines up without pressing
        assert np.all(np.abs(p) <= 0.04 + 1e-12)
        assert np.all((p == 0) | (np.abs(p) >= 0.05 * 0.04 - 1e-12))  # the device's dead band
    times = np.array([tt for tt, _ in pushes])
    assert np.all(np.diff(times) >= 0.05 - 1e-9)
    assert times[0] - acts[0][0] >= teacher.person.reaction_s + teacher.person.patience_s - 0.02


def test_an_inserted_peg_gets_the_goal_label_once_then_ends_the_round():
    teacher, t = trained(seed=5)
    inside = np.array([0.5, 0.15, 0.041])
    events, notes = [], []
    for _ in range(400):
        t += 0.01
        a = teacher.step(obs(t, inside, depth=0.029))
        events.append(a.event)
        notes.append(a.note)
    assert events.count("goal") == 1
    assert "round_finished" in notes
    r = teacher.rounds[0]
    assert r.inserted and r.feedback and r.goal_marked  # the label is input: a round of correction


def first_round(seed, tcp, depth, steps=400, **cfg):
    teacher, t = trained(seed=seed, **cfg)
    acts = []
    for _ in range(steps):
        t += 0.01
        acts.append(teacher.step(obs(t, tcp, depth=depth)))
    return teacher, acts


@pytest.mark.parametrize("careful", [True, False])
def test_a_careful_person_presses_a_peg_that_stops_short_home_before_labelling_the_goal(careful):
    seed = next(s for s in range(30) if persona(InsertTeacherConfig(seed=s)).presses_home == careful)
    short = np.array([0.5, 0.15, 0.044])  # in (26 mm, past the success depth) but 4 mm above the floor
    teacher, acts = first_round(seed, short, depth=0.026)
    events = [a.event for a in acts]
    pushes = [np.asarray(a.feedback) for a in acts if np.any(a.feedback)]
    if careful:  # pressed down (never sideways), not labelled while short of the floor
        assert pushes and all(p[2] < 0 and np.allclose(p[:2], 0, atol=0.03 * 0.04) for p in pushes)
        assert "goal" not in events[:len(events) // 2]
    else:
        assert not pushes and events.count("goal") == 1


def test_a_peg_seen_over_the_lead_in_is_pressed_not_lined_up_by_a_trusting_person():
    trusting = next(s for s in range(30) if persona(InsertTeacherConfig(seed=s)).lead_in_trust > 0.6)
    cautious = next(s for s in range(30) if persona(InsertTeacherConfig(seed=s)).lead_in_trust < 0.3)
    on_bevel = np.array([0.5035, 0.15, 0.07])  # 3.5 mm off: on the bevel (4.3 mm of lead-in beyond the hole)
    kinds = {}
    for seed in (trusting, cautious):
        teacher, _ = first_round(seed, on_bevel, depth=0.0, steps=300, habit="align")
        kinds[seed] = teacher.round_kinds
    assert kinds[trusting]["press"] > 0 and kinds[trusting]["align"] == 0
    assert kinds[cautious]["align"] > 0


# -- the analysis, on a hand-made recording -----------------------------------------------------------------
def _round(k, feedback, feedback_s, messages):
    return InsertRound(round=k, feedback=feedback, success=not feedback, ended="inserted", inserted=True,
                       depth_seen=0.03, max_depth=0.03, feedback_messages=messages, feedback_time_s=feedback_s,
                       pushes={}, goal_marked=True).to_dict()


def fake_recording():
    t = np.arange(0, 30.0, 0.1)
    tasks = [{"insertion_depth": 0.0, "peg_tip": [0.5, 0.15, 0.05]} for _ in t]
    for i, ti in enumerate(t):
        if 4.5 <= ti < 6.0 or 14.0 <= ti < 20.0 or ti >= 25.0:
            tasks[i] = {"insertion_depth": 0.03, "peg_tip": [0.5, 0.15, 0.0]}
    ev = [(0.0, "policy", "recording_started", {}), (6.0, "policy", "recording_stopped", {}),
          (6.0, "policy", "trained", {"n_points": 40}),
          (6.1, "teacher", "round_started", {"round": 1}),
          (15.0, "policy", "goal_marked", {"n_points": 41}),
          (20.0, "teacher", "round_finished", _round(1, True, 1.5, 10)),
          (20.0, "policy", "executing_stopped", {"n_points": 42}),
          (20.1, "teacher", "round_started", {"round": 2}),
          (26.0, "teacher", "round_finished", _round(2, False, 0.0, 0)),
          (26.0, "policy", "executing_stopped", {"n_points": 42}),
          (26.1, "teacher", "session_finished", {"success": True, "persona": {"habit": "align", "gain": 0.7}})]
    return Recording(t, np.zeros((len(t), 3)), np.zeros((len(t), 6)), np.zeros((len(t), 7)), tasks, ev)


def test_analysis_counts_rounds_times_and_efficiency_from_the_recording():
    m = experiment("insert").analyse(fake_recording(), [])
    assert m["success"] and m["rounds"] == 2 and m["rounds_of_correction"] == 1
    assert m["demo_time_s"] == pytest.approx(6.0)
    assert m["total_time_s"] == pytest.approx(6.0 + 13.9 + 5.9)
    assert m["feedback_time_s"] == pytest.approx(1.5)
    assert m["goal_marked"] and m["goal_depth_m"] == pytest.approx(0.03)
    assert m["appended_by_corrections"] == 1 and m["data_efficiency"] == pytest.approx(0.9)
    assert m["persona"]["habit"] == "align"


def test_summary_and_report_put_table_v_beside_ours(tmp_path):
    rec = fake_recording()
    m = experiment("insert").analyse(rec, [])
    runs = [dict(m, seed=0), dict(m, seed=1, success=False, rounds_of_correction=3)]
    s = experiment("insert").summarise(runs)
    assert s["successes"] == 1 and s["runs"] == 2
    assert s["rounds_of_correction"]["mean"] == pytest.approx(2.0)
    assert not s["target"]["all_succeed"]
    text = experiment("insert").report(s, runs, tmp_path, [rec, rec])
    assert "17.49" in text and "193.85" in text and "2.07" in text and "1 of 2" in text
    assert (tmp_path / "insert_trajectories.png").stat().st_size > 1000


def test_specs_use_the_papers_plugging_parameters():
    spec = experiment("insert").spec
    assert spec.runs == 15 and spec.scene == "insert" and spec.task == "insert"
    pc = PolicyConfig(**spec.policy_config)
    assert pc.k_max == 4000.0 and pc.delta_lim == 0.02
    assert pc.lengthscale_bounds == (0.025, 0.1) and pc.goal_rule == "exact"  # a cm-scale field; label as default


# -- a reduced run in simulation ------------------------------------------------------------------------------
#: two participants: a careful one who pushes down first, and a hasty one who needs rounds of correction
REDUCED_SEEDS = (0, 9)


def reduced_run(seed):
    from services.experiments.inprocess import run_session

    spec = experiment("insert").spec
    cfg = {**spec.teacher_config, "seed": seed, "max_rounds": 4}
    res = run_session("insert", lambda info: make_teacher("insert", info, cfg),
                      policy_config=PolicyConfig(**spec.policy_config), seed=seed, max_time_s=50.0)
    rec = from_trace(res.trace)
    return res, rec, experiment("insert").analyse(rec, res.teacher.rounds)


@pytest.fixture(scope="module")
def runs():
    return {s: reduced_run(s) for s in REDUCED_SEEDS}


@pytest.mark.parametrize("seed", REDUCED_SEEDS)
def test_reduced_run_seats_the_peg_and_respects_the_physics_of_the_task(runs, seed):
    res, rec, m = runs[seed]
    assert m["demo_depth_m"] >= 0.025  # the person's demonstration put the peg in
    # the physical fact: the last round, without any input, seated the peg in the straight part of the hole
    assert m["success"] and m["final_depth_m"] >= 0.025
    end = rec.at(rec.events_named("round_finished", "teacher")[-1][0])
    tip = np.asarray(rec.task[end]["peg_tip"])
    assert np.all(np.abs(tip[:2] - [0.5, 0.15]) <= 0.0005 + 3e-4)  # held by the walls within the clearance
    depth = np.array([tk["insertion_depth"] for tk in rec.task])
    assert depth.max() <= 0.03 + 2e-3  # never deeper than the hole (soft contact): the floor holds
    tips = np.array([tk["peg_tip"] for tk in rec.task])
    assert np.all(tips[:, 2] >= -1e-3)  # nor through the table
    inside = depth > 0.006 + 0.002  # below the lead-in bevel: in the straight part
    assert np.all(np.abs(tips[inside, :2] - [0.5, 0.15]).max(axis=1) <= 0.0005 + 0.001)  # the walls hold it laterally
    assert m["goal_marked"] and m["goal_depth_m"] >= 0.025  # the goal is labelled only with the peg in
    fb = np.array(res.trace.feedback)
    sent = np.flatnonzero(np.any(fb != 0, axis=1))
    assert len(sent) == m["correction_messages"] == res.session.counters["feedback_applied"]
    assert np.all(np.diff(np.asarray(res.trace.t)[sent]) >= 0.05 - 1e-9)  # 20 Hz device
    assert np.all(np.abs(fb) <= 0.04 + 1e-12)
    assert 1 <= m["rounds_of_correction"] < m["rounds"] <= 4
    assert m["total_time_s"] > m["demo_time_s"] > 0
    assert m["success"] == (not res.teacher.rounds[-1].feedback and res.teacher.rounds[-1].inserted)


def test_the_two_participants_differ(runs):
    a, b = (runs[s][2] for s in REDUCED_SEEDS)
    assert a["persona"] != b["persona"]
    assert (a["rounds_of_correction"], a["feedback_time_s"]) != (b["rounds_of_correction"], b["feedback_time_s"])


def test_same_seed_same_metrics(runs):
    seed = REDUCED_SEEDS[0]
    _, _, m0 = runs[seed]
    _, _, m1 = reduced_run(seed)
    assert_same(m1, m0)  # every key and leaf; NaN equals NaN


# -- what a person learns from the last round (seeds 8300, 8301, 8313 of the finding 2026-12-24) --------------
def _after(last: InsertRound, **cfg):
    """A trained person whose last round was ``last``, now executing the next round; returns (teacher, t)."""
    teacher, t = trained(**cfg)
    teacher.round = 1
    teacher.rounds.append(last)
    teacher.goal_marked = True
    teacher._start_round(t)
    for _ in range(100):
        t += 0.01
        if teacher.step(obs(t, START)).event == "execute":
            return teacher, t
    raise AssertionError("no execution started")


def _last(pushes, inserted):
    return InsertRound(round=1, feedback=True, success=inserted, ended="inserted" if inserted else "timeout",
                       inserted=inserted, depth_seen=0.03 if inserted else 0.0, max_depth=0.03 if inserted else 0.0,
                       feedback_messages=sum(pushes.values()), feedback_time_s=0.05, pushes=pushes, goal_marked=True)


def _drift_counters(teacher, t, steps=150):
    """Show a peg near the mouth, 8 mm off (outside the lead-in), sliding away at 2 cm/s: the counter-pushes."""
    kinds = collections.Counter()
    x = np.array([0.508, 0.15, 0.08])
    for _ in range(steps):
        t += 0.01
        x = x + np.array([0.02 * 0.01, 0.0, 0.0])
        teacher.step(obs(t, x, vel=(0.02, 0, 0)))
    kinds.update(teacher.round_kinds)
    return kinds


def test_a_person_who_saw_the_peg_go_in_despite_their_counters_stops_countering():
    """Seed 8300: one needless counter-push every round, the peg in each time, so no round was ever clean."""
    fresh, t = _after(_last({"align": 1}, True), seed=2)
    assert _drift_counters(fresh, t)["counter"] > 0  # a slide away from the hole draws a counter ...
    learned, t = _after(_last({"counter": 1}, True), seed=2)
    assert _drift_counters(learned, t)["counter"] == 0  # ... not once the robot showed it manages it
    failed, t = _after(_last({"counter": 1}, False), seed=2)
    assert _drift_counters(failed, t)["counter"] > 0  # a round that failed teaches nothing of the kind


def test_a_down_person_whose_presses_failed_lines_the_peg_up_first():
    """Seeds 8301, 8313: presses on a peg stuck on the rim taught the policy to press there, round after round."""
    seed = next(s for s in range(30) if persona(InsertTeacherConfig(seed=s)).habit == "down")
    rim = np.array([0.485, 0.15, 0.07])
    kinds = {}
    for name, last in (("pressed and got in", _last({"down": 3}, True)), ("pressed and failed", _last({"down": 3}, False))):
        teacher, t = _after(last, seed=seed)
        for _ in range(500):
            t += 0.01
            teacher.step(obs(t, rim))
        kinds[name] = teacher.round_kinds
    assert kinds["pressed and got in"]["down"] > 0
    assert kinds["pressed and failed"]["down"] == 0 and kinds["pressed and failed"]["align"] > 0


@pytest.mark.parametrize("habit", HABITS)
def test_a_peg_landed_beside_the_hole_is_lifted_and_moved_over_whatever_the_habit(habit):
    """Seeds 8313, 9702: after presses on the rim the policy pressed early, and the peg came down 3 cm short on
    the socket's top; presses there only held it by friction. A person lifts it a little and moves it over."""
    teacher, t = trained(seed=1, habit=habit)
    beside = np.array([0.47, 0.15, 0.07])  # tip on the socket's top, 30 mm short in x: outside the 16.5 mm mouth
    pushes = []
    for _ in range(500):
        t += 0.01
        a = teacher.step(obs(t, beside))
        if np.any(a.feedback):
            pushes.append(np.asarray(a.feedback))
    assert pushes and set(teacher.round_kinds) == {"lift"}
    pushes = np.asarray(pushes)
    assert np.all(pushes[:, 2] > 0)  # up, never pressed down
    # toward the hole, not away (the sideways part is capped at the person's nudge, often under the dead band)
    assert np.all(pushes[:, 0] >= 0)


def test_a_press_that_did_not_take_the_peg_deeper_is_not_repeated():
    """Seeds 8313, 9702: three presses a round on a peg stuck on the rim stiffened the whole descent (ℓ = 0.1 m), and
    later landings came down 3 cm short. A person presses again only while a press is seen to help."""
    seed = next(s for s in range(30) if persona(InsertTeacherConfig(seed=s)).habit == "down")
    rim = np.array([0.485, 0.15, 0.07])  # tip 15 mm short of the hole's centre: on the rim, inside the mouth
    kinds = {}
    for name, gain in (("no progress", 0.0), ("each press 2 mm deeper", 0.002)):
        teacher, t = trained(seed=seed)
        for _ in range(800):
            t += 0.01
            depth = gain * teacher.round_kinds["down"]
            teacher.step(obs(t, rim - [0, 0, depth], depth=depth))
        kinds[name] = teacher.round_kinds
    assert kinds["no progress"]["down"] == 1 and kinds["no progress"]["align"] > 0
    assert kinds["each press 2 mm deeper"]["down"] == InsertTeacherConfig().stubborn
