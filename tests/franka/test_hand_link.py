"""The Franka Hand link (services.franka.gripper) against franky-sim 1.0.4's gripper server, reached through
pylibfranka's own Gripper (libfranka's protocol on port 1338 of the simulator's loopback address): homing,
move, grasp and the state read, all on the link's thread; a fault is kept, not raised; and the franka backend
with ``--gripper`` as a process: the state carries the hand's width and an ``impedance`` command's
``gripper_width`` moves it once the command is forwarded. Waits are bounded, never wall-clock thresholds on
the motion."""

import pytest

from ilosa.errors import ConfigError
from services.franka.gripper import MAX_FORCE, HandConfig, HandLink

import numpy as np

from .conftest import Fr3Sim, Mesh, Watcher, backend_proc, impedance, wait_for


@pytest.fixture(scope="module")
def sim():
    s = Fr3Sim()
    yield s
    s.close()


@pytest.mark.slow  # ~14 s, mostly franky-sim's start: the one oracle of the gripper protocol here
def test_homing_move_and_grasp_through_pylibfranka(sim):
    link = HandLink(sim.host, HandConfig(read_hz=50.0)).start()
    try:
        assert link.ready.wait(120.0) and link.fault is None
        assert 0.0 <= link.width <= 0.08  # homed (franky-sim opens fully, then goes back to where it was)
        assert link.command(0.02, grasp=False)
        wait_for(lambda: link.commands_done >= 1 and abs(link.width - 0.02) < 2e-3, 120.0, "the move")
        assert link.grasped is False
        assert link.command(0.0, grasp=True)  # nothing between the fingers: they close, the grasp holds nothing
        wait_for(lambda: link.commands_done >= 2 and link.width < 3e-3, 120.0, "the grasp")
        assert link.command(0.08, grasp=False) and not link.command(float("nan"), grasp=False)
        wait_for(lambda: link.commands_done >= 3 and link.width > 0.077, 120.0, "the opening")
        assert link.fault is None
    finally:
        link.close()


def test_a_failing_hand_is_a_fault_not_an_exception():
    class Broken:
        def __init__(self, host):
            pass

        def homing(self):
            raise RuntimeError("homing aborted by the hand")

    link = HandLink("127.0.0.1", connect=Broken).start()
    assert link.ready.wait(10.0)
    link.close()
    assert link.fault.startswith("gripper homing failed: RuntimeError: homing aborted")
    assert not link.command(0.04, grasp=True)  # no command after a fault


@pytest.mark.parametrize("bad", [dict(speed=0.2), dict(force=MAX_FORCE + 1), dict(read_hz=0.0), dict(homing=1)])
def test_config_is_validated(bad):
    with pytest.raises(ConfigError):
        HandConfig(**bad)


@pytest.mark.slow  # a backend process beside franky-sim (~30 s on a loaded 2-core machine)
def test_the_backend_carries_the_width_and_forwards_the_target(sim, tmp_path):
    mesh = Mesh(2)
    backend = backend_proc(mesh, 0, sim.host, tmp_path / "backend.log", "--gripper")
    watch = Watcher(mesh.options(1))
    try:
        first = wait_for(lambda: (lambda s: s if s is not None and s.get("gripper_width") is not None else None)(
            watch.latest()), 240.0, "a state with the hand's width")
        p0 = np.asarray(first["tcp_pos"])
        held = [s["gripper_width"] for s in watch.since(first["t"])]
        assert all(0.0 <= w <= 0.08 for w in held)

        def cmd(st):
            return {**impedance(st, p0, (800.0, 800.0, 800.0)), "gripper_width": 0.03, "gripper_grasp": False}

        watch.make = cmd
        watch.resume()
        wait_for(lambda: (lambda s: s if s is not None and not s["safe_hold"] and abs(s["gripper_width"] - 0.03) < 2e-3
                          else None)(watch.latest()), 120.0, "the hand at 3 cm")
    finally:
        watch.make = None
        watch.close()
        rc = backend.stop()
    assert rc == 0, backend.text()[-3000:]
