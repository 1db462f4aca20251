"""Box pushing: the person's behaviour on its own, and in-process sessions checked against the task's physics.

One ILoSA and one attractor-only session (same seed, so the same person) run once per module and are
shared. They check what must hold whatever the numbers: the demonstration pushes the box to the goal,
the corrections bring it there in the clean run, ILoSA never commands an attractor farther than Δ_lim
while the ablation does at constant stiffness, the box is taken away about mid-way and the arm comes to
rest at the learned goal; the analysis agrees with the policy's own counters and the session metrics;
the report compares the two variants seed by seed.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from ilosa import PolicyConfig
from ilosa.errors import ConfigError
from services.experiments.box import analysis as box
from services.experiments.box.teacher import BoxRound, BoxTeacher, BoxTeacherConfig, minimum_jerk
from services.experiments.inprocess import run_session
from services.experiments.recording import from_trace
from services.experiments.registry import experiment, make_teacher
from sim_bridge import SimConfig

SEED = 1
OTHER_SEED = 4
SCENE = {"goal": [0.5, 0.15, 0.04], "box_start": [0.5, -0.10, 0.04], "push_axis": [0.0, 1.0, 0.0],
         "tcp_goal": [0.5, 0.105, 0.04]}
AXIS = np.array([0.0, 1.0, 0.0])


def obs(t, tcp, box_pos=SCENE["box_start"], box_vel=(0, 0, 0), tcp_vel=(0, 0, 0), present=True):
    return {"t": t, "tcp_pos": np.asarray(tcp, float), "twist": np.r_[tcp_vel, 0, 0, 0],
            "task": {"box_pos": list(box_pos), "box_vel": list(box_vel), "box_present": present}}


def demonstrate(teacher, start=(0.5, -0.155, 0.04), dt=0.01, lag=0.0):
    """Step through the demonstration with the TCP on the hand target and the box on the paddle, ``lag``
    [m] behind the hand (a heavy box); returns (targets, train time)."""
    t, x, targets = 0.0, np.asarray(start, float), []
    for _ in range(5000):
        box_y = max(SCENE["box_start"][1], x[1] - lag + 0.045)
        a = teacher.step(obs(t, x, box_pos=(0.5, box_y, 0.04)))
        if a.hand.active:
            x = np.asarray(a.hand.target)
            targets.append(x)
        if a.event == "train":
            return np.asarray(targets), t
        t += dt
    raise AssertionError("the demonstration never ended")


def to_execution(teacher, t, dt=0.01):
    """Step from the end of the demonstration until the robot is told to execute; returns the time."""
    for _ in range(200):
        t += dt
        if teacher.step(obs(t, (0.5, -0.155, 0.04))).event == "execute":
            return t
    raise AssertionError("no execution started")


# -- the person on their own -----------------------------------------------------------------------------------
def test_demonstration_pushes_straight_along_the_axis_to_the_paddle_goal():
    cfg = BoxTeacherConfig()
    targets, t_train = demonstrate(BoxTeacher(SCENE, cfg))
    np.testing.assert_allclose(targets[:, [0, 2]], np.tile([0.5, 0.04], (len(targets), 1)), atol=1e-12)
    assert np.all(np.diff(targets[:, 1]) >= -1e-12)  # never backwards
    np.testing.assert_allclose(targets[-1], SCENE["tcp_goal"], atol=1e-12)
    stroke = (SCENE["tcp_goal"][1] + 0.155) / cfg.demo_speed
    assert t_train == pytest.approx(cfg.look_s + 0.1 + stroke + cfg.dwell_s, abs=0.03)
    assert minimum_jerk(0.0) == 0.0 and minimum_jerk(1.0) == 1.0 and minimum_jerk(0.5) == pytest.approx(0.5)


def test_a_box_that_lags_behind_the_stroke_is_pushed_on_until_it_is_seen_at_the_goal():
    cfg = BoxTeacherConfig()
    lag = 0.02  # the box stays 2 cm behind the hand's target (a heavy box, a soft grip)
    targets, t_train = demonstrate(BoxTeacher(SCENE, cfg), lag=lag)
    assert np.all(np.diff(targets[:, 1]) >= -1e-12)
    # the hand went on past the stroke's end until the box was (as seen) within mark_radius of the goal
    assert targets[-1][1] > SCENE["tcp_goal"][1] + lag - cfg.mark_radius - 1e-9
    assert targets[-1][1] < SCENE["tcp_goal"][1] + lag + cfg.lean_speed * cfg.reaction_s + 0.002
    stroke = (SCENE["tcp_goal"][1] + 0.155) / cfg.demo_speed
    assert t_train > cfg.look_s + 0.1 + stroke + cfg.dwell_s + (lag - cfg.mark_radius) / cfg.lean_speed - 0.05


def test_a_stalled_box_gets_the_cap_pushed_toward_the_goal_until_it_is_seen_sliding():
    cfg = BoxTeacherConfig()
    teacher = BoxTeacher(SCENE, cfg)
    _, t = demonstrate(teacher)
    t = t_exec = to_execution(teacher, t)
    stuck = (0.5, 0.0, 0.04)
    pushes, t_go = [], None
    for k in range(300):
        t += 0.01
        moving = k >= 150
        t_go = t if moving and t_go is None else t_go
        a = teacher.step(obs(t, (0.5, -0.045, 0.04), box_pos=stuck, box_vel=(0, 0.1 if moving else 0, 0)))
        if np.any(a.feedback):
            pushes.append((t, np.asarray(a.feedback)))
    assert pushes, "a stalled box must draw a push"
    for _, p in pushes:
        np.testing.assert_allclose(p, AXIS * cfg.push_deflection * cfg.device_scale)
    times = np.array([tp for tp, _ in pushes])
    assert times[0] - t_exec >= cfg.patience_s  # saw it stuck, waited, pushed
    assert np.all(np.diff(times) >= 1.0 / cfg.feedback_hz - 1e-9)  # never faster than the device
    assert times[-1] <= t_go + cfg.reaction_s + 1e-9  # lets go once they see it slide
    assert times[-1] > t_go  # ... but only then: what they see is reaction_s old


def test_a_box_running_past_the_goal_is_braked_and_the_goal_marked_ahead_of_arrival():
    cfg = BoxTeacherConfig()
    teacher = BoxTeacher(SCENE, cfg)
    _, t = demonstrate(teacher)
    t = to_execution(teacher, t)
    v, events, pulls = 0.1, [], []
    y = SCENE["goal"][1] - 0.06
    for _ in range(150):
        t += 0.01
        y += v * 0.01
        a = teacher.step(obs(t, (0.5, y - 0.045, 0.04), box_pos=(0.5, y, 0.04), box_vel=(0, v, 0)))
        if a.event == "goal":
            events.append(y)
        if np.any(a.feedback):
            pulls.append(np.asarray(a.feedback))
    assert len(events) == 1  # once a session
    # pressed when the box seen reaction_s ago, carried on for reaction_s, is within mark_radius
    assert events[0] < SCENE["goal"][1]
    assert events[0] - SCENE["goal"][1] == pytest.approx(-cfg.mark_radius, abs=0.002)
    assert pulls  # pulled back, the harder the farther past the goal, never beyond full deflection
    for p in pulls:
        assert p[1] < 0 and np.allclose(p[[0, 2]], 0)
        assert cfg.push_deflection * cfg.device_scale - 1e-12 <= -p[1] <= cfg.device_scale + 1e-12
    far = BoxTeacher(SCENE, cfg)  # a box seen 3 cm past the goal, still sliding: pulled back at full deflection
    _, t = demonstrate(far)
    t = to_execution(far, t)
    y = SCENE["goal"][1] + 0.03
    hard = []
    for _ in range(40):
        t += 0.01
        a = far.step(obs(t, (0.5, y - 0.045, 0.04), box_pos=(0.5, y, 0.04), box_vel=(0, 0.05, 0)))
        if np.any(a.feedback):
            hard.append(np.asarray(a.feedback))
    assert hard and np.allclose(hard[0], -AXIS * cfg.device_scale)


def test_the_box_is_taken_away_about_mid_way_and_the_session_ends_once_the_arm_rests():
    cfg = BoxTeacherConfig()
    teacher = BoxTeacher(SCENE, cfg)
    teacher.rounds = [BoxRound(round=1, feedback=False, success=True, ended="settled", feedback_messages=0,
                               feedback_t=[], goal_marked=False, goal_error_seen=0.01,
                               box_pos_seen=[0.5, 0.14, 0.04])]  # a clean round was had
    teacher.phase, teacher.phase_t = "round_end", 0.0
    t, notes, actions = 0.0, [], []
    y, v = SCENE["box_start"][1], 0.2
    for _ in range(800):
        t += 0.01
        removed = "box_removed" in notes
        y = y if removed else y + v * 0.01 * (teacher.phase == "removal")
        speed = 0.0 if t > 3.0 else v
        a = teacher.step(obs(t, (0.5, y - 0.045, 0.04), box_pos=(0.5, y, 0.04), box_vel=(0, v, 0),
                             tcp_vel=(0, speed, 0), present=not removed))
        notes.append(a.note)
        actions.append(a.hand.action)
        if teacher.finished:
            break
    assert teacher.finished and teacher.success
    i = notes.index("box_removed")
    assert actions[i] == "remove_box"
    progress = (y - SCENE["box_start"][1]) / (SCENE["goal"][1] - SCENE["box_start"][1])
    assert progress == pytest.approx(cfg.removal_fraction, abs=0.02)  # they allowed for their own delay
    assert notes[-2:] == ["removal_finished", "session_finished"]
    assert teacher.removal["ended"] == "at_rest"


def test_config_is_validated_and_found_by_task_name():
    for bad in ({"push_deflection": 0.0}, {"push_deflection": 1.5}, {"removal_fraction": 1.0},
                {"accept_radius": 0.05}, {"stall_speed": -1.0}, {"variation": 1.0}, {"max_rounds": 0},
                {"lean_speed": 0.0}):
        with pytest.raises(ConfigError):
            BoxTeacherConfig(**bad)
    with pytest.raises(ConfigError):
        BoxTeacher({"goal": [0, 0, 0]})
    with pytest.raises(ConfigError):
        BoxTeacher({**SCENE, "goal": [0.5, -0.2, 0.04]})  # behind the box
    t = make_teacher("box", SCENE, {"variation": 0.2, "seed": 4})
    assert isinstance(t, BoxTeacher) and t.cfg.demo_speed != BoxTeacherConfig().demo_speed
    again = make_teacher("box", SCENE, {"variation": 0.2, "seed": 4})
    assert again.cfg == t.cfg  # a seed is one person


# -- sessions --------------------------------------------------------------------------------------------------
def _session(name: str, seed: int = SEED):
    exp = experiment(name)
    spec = exp.spec
    overrides = {**spec.teacher_config, "seed": seed}
    cfg = PolicyConfig.from_dict({**spec.policy_config, "n_restarts": 5})
    res = run_session(spec.scene, lambda info: make_teacher(spec.task, info, overrides), policy_config=cfg,
                      sim_config=SimConfig.from_dict(dict(spec.sim_config)), seed=seed, max_time_s=spec.max_time_s,
                      envelope=spec.envelope)  # the plant's envelope with the experiment's overrides, as the runner
    rec = from_trace(res.trace)
    return res, rec, {**exp.analyse(rec, res.teacher.rounds), "seed": seed}


@pytest.fixture(scope="module")
def ilosa():
    return _session("box")


@pytest.fixture(scope="module")
def ablation():
    return _session("box-ablation")


def _executing(res):
    tr = res.trace
    m = np.array([mode == "executing" for mode in tr.mode])
    return np.array(tr.attractor)[m] - np.array(tr.tcp_pos)[m], np.array(tr.stiffness)[m]


@pytest.mark.parametrize("which", ["ilosa", "ablation"])
def test_the_session_teaches_the_push_and_ends_with_the_removal(which, request):
    res, rec, m = request.getfixturevalue(which)
    assert res.teacher.finished and res.teacher.success
    assert m["clean"] and m["goal_marks"] == 1 and m["feedback_messages"] > 0
    assert abs(m["goal_error_along_m"]) < 0.015  # the box stops at the goal along the push
    assert m["goal_error_lateral_m"] < 0.01  # ... and the flat paddle pushed it straight
    assert m["success"] and m["goal_error_m"] < 0.02
    assert 3.5 < m["demo_time_s"] < 8.0  # a 26 cm stroke at about 6 cm/s, pushing on to the goal, a dwell
    assert m["removed"] and m["removal_ended"] == "at_rest"
    assert 0.35 < m["box_progress_at_removal"] < 0.85  # about mid-way
    assert m["peak_velocity_mps"] >= m["velocity_at_removal_mps"] > 0
    tcp_goal = np.asarray(res.session.policy.query(np.asarray(rec.tcp_pos[-1])).attractor)
    assert np.linalg.norm(tcp_goal - rec.tcp_pos[-1]) < 0.005  # at rest: the learned goal holds the arm
    json.dumps(m)


@pytest.mark.parametrize("which", ["ilosa", "ablation"])
def test_the_analysis_agrees_with_the_policy_and_the_session_metrics(which, request):
    res, _, m = request.getfixturevalue(which)
    p = res.session.policy
    assert m["feedback_inputs"] == p.n_corrections and m["appended"] == p.n_appended
    assert m["data_efficiency"] == pytest.approx(p.data_efficiency)
    assert m["n_points"] == p.size
    assert m["feedback_time_s"] == pytest.approx(res.metrics["feedback_time_s"], abs=1e-9)
    assert m["demo_time_s"] == pytest.approx(res.metrics["demo_time_s"], abs=1e-9)
    assert m["feedback_messages"] == res.metrics["feedback_messages"]


def test_ilosa_bounds_the_attractor_distance_and_the_ablation_the_same_force(ilosa, ablation):
    """Equal caps: ILoSA's Δx ≤ Δ_lim at K ≤ K_max, the ablation's Δx at K_mean up to the same force K_max·Δ_lim."""
    cfg = PolicyConfig()
    dx, k = _executing(ilosa[0])
    assert np.abs(dx).max() <= cfg.delta_lim + 1e-9
    assert k.max() <= cfg.k_max + 1e-9
    capped = np.abs(dx[:, 1]) >= cfg.delta_lim - 1e-9
    assert np.any(capped & (k[:, 1] > cfg.k_mean + 1.0))  # beyond the cap, the extra force is stiffness
    dx, k = _executing(ablation[0])
    assert dx[:, 1].max() > cfg.delta_lim  # the force came from a far attractor
    np.testing.assert_allclose(k, cfg.k_mean, atol=1e-6)
    assert np.abs(dx).max() <= cfg.k_max * cfg.delta_lim / cfg.k_mean + 1e-9  # ... no farther than ILoSA's force


@pytest.fixture(scope="module")
def other_seed():
    return _session("box", OTHER_SEED), _session("box-ablation", OTHER_SEED)


def _force_at_removal(res):
    """The commanded push force K_s·Δx [N] along the push axis when the box was taken away."""
    tr = res.trace
    t_rm = [e[0] for e in tr.events if e[2] == "box_removed"][-1]
    k = int(np.searchsorted(tr.t, t_rm))
    return float(tr.stiffness[k][1] * (tr.attractor[k][1] - tr.tcp_pos[k][1]))


@pytest.mark.parametrize("seed", [SEED, OTHER_SEED])
def test_without_the_box_the_ablation_runs_faster_than_ilosa(seed, request):
    """The paper's Fig. 6: the same person taught both; when the box is taken away mid-push the arm driven
    by a far attractor at K_mean runs faster than ILoSA's, whose Δx ≤ Δ_lim, at the same force ceiling."""
    pair = (request.getfixturevalue("ilosa"), request.getfixturevalue("ablation")) if seed == SEED \
        else request.getfixturevalue("other_seed")
    (ri, _, i), (ra, _, a) = pair
    assert i["seed"] == a["seed"] == seed
    cfg = PolicyConfig()
    for res in (ri, ra):  # equal caps: both forces are bounded by K_max·Δ_lim
        assert _force_at_removal(res) <= cfg.k_max * cfg.delta_lim + 1e-6
    assert a["peak_velocity_mps"] > i["peak_velocity_mps"]
    assert a["peak_velocity_mps"] > 1.5 * i["velocity_at_removal_mps"]  # ... well above the pushing speed
    for m in (i, a):  # the speed came from losing the box, not from the push before it
        assert m["peak_velocity_mps"] > m["peak_velocity_before_removal_mps"]


def test_same_seed_same_analysis(ilosa):
    _, _, again = _session("box")
    drop = ("profile",)
    a = {k: v for k, v in ilosa[2].items() if k not in drop}
    b = {k: v for k, v in again.items() if k not in drop}
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    assert again["profile"] == ilosa[2]["profile"]


def test_reports_compare_the_variants_seed_by_seed(ilosa, ablation, tmp_path):
    for name, (res, rec, m) in (("box", ilosa), ("box-ablation", ablation)):
        folder = tmp_path / name
        folder.mkdir()
        res.session.policy.save(folder / "model.npz")
        m = {**m, "model": str(folder / "model.npz")}
        s = experiment(name).summarise([m])
        assert s["runs"] == 1 and s["peak_velocity_mps"]["mean"] == pytest.approx(m["peak_velocity_mps"])
        md = experiment(name).report(s, [m], folder, [rec])
        (folder / "metrics.json").write_text(json.dumps({"runs": [m], "summary": s}, default=float))
        assert "4.16" in md and "95.82" in md  # the paper's Table III beside ours
        for f in ("box_velocity.png", f"{name}_field.png", "box_command.png"):
            assert (folder / f).stat().st_size > 1000
    ratio = ilosa[2]["peak_velocity_mps"] / ablation[2]["peak_velocity_mps"]
    assert f"| {SEED} | {ilosa[2]['peak_velocity_mps']:.3f} | {ablation[2]['peak_velocity_mps']:.3f} | " \
           f"{ratio:.2f} |" in md  # the ablation's report found the ILoSA runs beside it


def test_paired_ratios_match_seeds():
    a = [{"seed": 0, "removed": True, "peak_velocity_mps": 0.2}, {"seed": 1, "removed": True, "peak_velocity_mps": 0.3}]
    b = [{"seed": 1, "removed": True, "peak_velocity_mps": 0.6}, {"seed": 2, "removed": True, "peak_velocity_mps": 1.0}]
    assert box.paired_ratios(a, b) == [{"seed": 1, "ilosa_mps": 0.3, "ablation_mps": 0.6, "ratio": 0.5}]


@pytest.mark.slow
def test_both_variants_as_real_processes(tmp_path):
    for name in ("box", "box-ablation"):
        proc = subprocess.run([sys.executable, "-m", "services.cli", "experiment", name, "--runs", "1", "--seed",
                               str(SEED), "--out", str(tmp_path)], capture_output=True, text=True, timeout=900)
        assert proc.returncode == 0, proc.stderr[-3000:]
    runs = {n: json.loads((tmp_path / n / "metrics.json").read_text())["runs"][0] for n in ("box", "box-ablation")}
    for r in runs.values():
        assert r["clean"] and r["removed"] and abs(r["goal_error_along_m"]) < 0.02
        assert r["feedback_time_s"] > 0 and 0 < r["data_efficiency"] < 1
    assert runs["box-ablation"]["peak_velocity_mps"] > runs["box"]["peak_velocity_mps"]
    md = (tmp_path / "box-ablation" / "report.md").read_text()
    assert "ILoSA / attractor only" in md and (tmp_path / "box-ablation" / "box_command.png").exists()
