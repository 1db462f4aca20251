"""Task scenes behave like the paper's tasks: a plug that breaks free, a box with friction,
a board pressed with F = K dx, and a peg that fits only when aligned."""

import json

import numpy as np
import pytest

from sim_bridge import SCENES, PandaSim, SceneError, SimConfig


def test_scene_names_and_info_are_json_able():
    assert SCENES == ("free", "unplug", "box", "whiteboard", "insert", "pick")
    for name in SCENES:
        sim = PandaSim(name)
        info = sim.scene_info()
        json.dumps(info)
        json.dumps(sim.state().task)
        np.testing.assert_allclose(sim.state().tcp_pos, info["start_tcp_pos"], atol=1e-9)
        assert abs(abs(np.dot(sim.state().tcp_quat, info["start_tcp_quat"])) - 1) < 1e-9
        if name in ("unplug", "box", "insert"):
            assert len(info["goal"]) == 3


def test_unplug_starts_seated_with_goal_20_to_30_cm_away():
    sim = PandaSim("unplug")
    info = sim.scene_info()
    assert sim.state().task["plug_seated"] is True
    assert 0.2 <= np.linalg.norm(np.subtract(info["goal"], info["socket_pos"])) <= 0.3
    np.testing.assert_allclose(info["socket_axis"], [0, 0, 1])
    assert info["release_force"] == 25.0


def test_unplug_holds_at_80_percent_for_2s_then_releases_above():
    sim = PandaSim("unplug")
    info = sim.scene_info()
    axis = np.asarray(info["socket_axis"])
    p0 = sim.state().tcp_pos
    sim.command(p0, [600, 600, 600])
    sim.apply_force(0.8 * info["release_force"] * axis)
    sim.step(2000)
    task = sim.state().task
    assert task["plug_seated"] is True
    assert task["pull_force"] == pytest.approx(20.0, rel=0.02)
    assert np.linalg.norm(np.asarray(task["plug_pos"]) - p0) < 5e-4
    sim.apply_force(1.2 * info["release_force"] * axis)
    sim.step(100)
    assert sim.state().task["plug_seated"] is False
    sim.step(900)
    assert (sim.state().tcp_pos - p0) @ axis > 0.02  # sudden loss of resistance: the hand moves out


def test_unplug_needs_stiffness_times_distance_above_release_then_reaches_goal():
    sim = PandaSim("unplug")
    info = sim.scene_info()
    p0 = sim.state().tcp_pos
    up = np.asarray(info["socket_axis"])
    sim.command(p0 + 0.03 * up, [600, 600, 600])  # 18 N: stays in
    sim.step(1000)
    assert sim.state().task["plug_seated"] is True
    sim.command(p0 + 0.03 * up, [1200, 1200, 1200])  # 36 N: comes free
    sim.step(300)
    assert sim.state().task["plug_seated"] is False
    goal = np.asarray(info["goal"])
    for _ in range(400):  # follow the goal with the attractor at most 4 cm ahead, as ILoSA's limit
        st = sim.state()
        delta = goal - st.tcp_pos
        delta *= min(1.0, 0.04 / max(np.linalg.norm(delta), 1e-9))
        sim.command(st.tcp_pos + delta, [600, 600, 600])
        sim.step(10)
    assert np.linalg.norm(sim.state().tcp_pos - goal) < 0.03


def test_plug_resists_push_and_shear_while_seated():
    sim = PandaSim("unplug")
    p0 = sim.state().tcp_pos
    sim.apply_force([30.0, -30.0, -60.0])
    sim.step(500)
    st = sim.state()
    assert st.task["plug_seated"] is True
    assert np.linalg.norm(st.tcp_pos - p0) < 5e-4


def push_box(sim, steps, ahead=0.02, k=600.0):
    """Push along +y with the attractor ``ahead`` of the TCP; returns the push force [N] each 1 ms."""
    z0 = sim.scene_info()["start_tcp_pos"][2]
    push = []
    for _ in range(steps):
        st = sim.state()
        target = st.tcp_pos + [0.0, ahead, 0.0]
        target[2] = z0
        sim.command(target, [k, k, k])
        for _ in range(10):
            sim.step()
            push.append(-sim.state().f_ext[1])
    return np.array(push)


def test_box_moves_when_pushed_and_stops_when_push_stops():
    sim = PandaSim("box")
    info = sim.scene_info()
    assert info["box_mass"] == 1.0 and info["box_friction"] == 0.5
    b0 = np.asarray(sim.state().task["box_pos"])
    sim.step(500)  # untouched: the box stays
    assert np.linalg.norm(np.asarray(sim.state().task["box_pos"]) - b0) < 1e-4
    push = push_box(sim, 150)
    b1 = np.asarray(sim.state().task["box_pos"])
    assert b1[1] - b0[1] > 0.03
    # sliding at steady speed, the paddle pushes against kinetic friction mu m g = 4.9 N
    # (on average: the sliding box chatters on its soft contacts, about +-2 N at ~30 Hz)
    assert push[500:].mean() == pytest.approx(0.5 * 1.0 * 9.81, rel=0.1)
    st = sim.state()
    sim.command(st.tcp_pos - [0.0, 0.01, 0.0], [600, 600, 600])  # stop pushing, back off 1 cm
    sim.step(500)
    b2 = np.asarray(sim.state().task["box_pos"])
    sim.step(1000)
    b3 = np.asarray(sim.state().task["box_pos"])
    assert np.linalg.norm(b3 - b2) < 1e-4
    assert np.linalg.norm(sim.state().task["box_vel"]) < 1e-3


def test_box_removed_mid_push_is_a_contact_loss():
    sim = PandaSim("box")
    push_box(sim, 100)
    v_push = abs(sim.state().twist[1])
    assert sim.scene_actions() == ("remove_box",)
    assert sim.scene_action("remove_box") == "box_removed"
    task = sim.state().task
    assert task["box_present"] is False
    assert np.linalg.norm(np.asarray(task["box_pos"])[:2]) > 2.0
    push_box(sim, 30)
    assert abs(sim.state().twist[1]) > 1.5 * v_push  # the pusher speeds up once the load is gone
    with pytest.raises(SceneError, match="has no action 'remove_box'; valid: none"):
        PandaSim("free").scene_action("remove_box")


def press_board(sim, depth, k=600.0, steps=2000):
    info = sim.scene_info()
    target = sim.state().tcp_pos.copy()
    target[0] = info["tcp_x_at_contact"] + depth
    sim.command(target, [k, k, k])
    sim.step(steps)
    return target


def test_board_press_of_1cm_at_600_gives_6N():
    sim = PandaSim("whiteboard")
    press_board(sim, 0.01)
    st = sim.state()
    assert st.task["normal_force"] == pytest.approx(6.0, rel=0.03)
    assert st.task["in_contact"] is True
    assert st.f_ext[0] == pytest.approx(-6.0, rel=0.03)


def test_wiping_marks_cells_only_with_enough_force():
    sim = PandaSim("whiteboard")
    info = sim.scene_info()

    def wipe(depth):
        for _ in range(100):
            st = sim.state()
            target = st.tcp_pos + [0.0, 0.02, 0.0]
            target[0] = info["tcp_x_at_contact"] + depth
            sim.command(target, [600, 600, 600])
            sim.step(10)

    wipe(-0.01)  # hovering 1 cm in front: nothing wiped
    assert sim.state().task["wiped_fraction"] == 0.0
    wipe(0.01)
    task = sim.state().task
    assert len(task["wiped_cells"]) >= 5
    rows = {j for _, j in task["wiped_cells"]}
    assert len(rows) <= 2  # a horizontal stroke wipes one row of cells (two at a cell border)


def insert_peg(sim, lateral=(0.0, 0.0)):
    """Go above the socket (attractor at most 2 cm ahead, then on the spot), then straight down."""
    info = sim.scene_info()
    goal = np.asarray(info["goal"])
    above = goal + [lateral[0], lateral[1], 0.03]
    for _ in range(300):
        st = sim.state()
        delta = above - st.tcp_pos
        if np.linalg.norm(delta) < 2e-4:
            break
        delta *= min(1.0, 0.02 / max(np.linalg.norm(delta), 1e-9))
        sim.command(st.tcp_pos + delta, [1500, 1500, 1500])
        sim.step(10)
    sim.command(goal + [lateral[0], lateral[1], -0.005], [1500, 1500, 600])
    sim.step(1500)
    return sim.state().task


def test_aligned_peg_goes_in_with_1mm_clearance():
    sim = PandaSim("insert")
    info = sim.scene_info()
    assert info["clearance"] == pytest.approx(0.001)
    assert info["hole_width"] - info["peg_width"] == pytest.approx(0.001)
    task = insert_peg(sim)
    assert task["inserted"] is True
    assert task["insertion_depth"] > 0.025


def test_the_lead_in_guides_a_peg_landing_on_the_bevel_into_the_hole():
    sim = PandaSim("insert")
    info = sim.scene_info()
    assert info["mouth_width"] == pytest.approx(info["hole_width"] + 2 * info["chamfer"])
    task = insert_peg(sim, lateral=(0.004, -0.003))  # the peg's edges land on two bevels, not in the hole
    assert task["inserted"] is True
    tip = np.asarray(task["peg_tip"])
    # seated: held by the straight walls with the small clearance, not by the bevel
    play = (info["hole_width"] - info["peg_width"]) / 2
    assert np.max(np.abs(tip[:2] - np.asarray(info["socket_pos"][:2]))) <= play + 2e-4


@pytest.mark.parametrize("lateral", [(0.008, 0.0), (0.0, -0.009)])
def test_a_peg_beyond_the_lead_in_is_stopped_by_the_socket(lateral):
    sim = PandaSim("insert")
    task = insert_peg(sim, lateral=lateral)
    assert task["inserted"] is False
    assert task["insertion_depth"] < 0.001  # resting on the wall's top, outside the bevel
    assert task["peg_tip"][2] >= sim.scene_info()["hole_depth"] - 1e-3


def test_scene_jitter_moves_objects_and_start():
    cfg = SimConfig(scene_jitter=0.02)
    a = PandaSim("unplug", cfg, seed=1).scene_info()
    b = PandaSim("unplug", cfg, seed=2).scene_info()
    assert a["socket_pos"] != b["socket_pos"]
    d = np.subtract(a["socket_pos"], b["socket_pos"])
    np.testing.assert_allclose(np.subtract(a["start_tcp_pos"], b["start_tcp_pos"]), d, atol=1e-12)
    sim = PandaSim("unplug", cfg, seed=2)
    assert sim.state().task["plug_seated"] is True
    sim.step(200)
    assert sim.state().task["plug_seated"] is True
