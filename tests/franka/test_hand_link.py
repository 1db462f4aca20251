"""The Franka Hand link (services.franka.gripper) against franky-sim 1.0.4's gripper server, reached through
pylibfranka's own Gripper (libfranka's protocol on port 1338 of the simulator's loopback address): homing,
move, grasp and the state read, all on the link's thread; a fault is kept, not raised. Waits are bounded
counts of the link's own commands and reads, never wall-clock thresholds on the motion."""

import pytest

from ilosa.errors import ConfigError
from services.franka.gripper import MAX_FORCE, HandConfig, HandLink

from .conftest import Fr3Sim, wait_for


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
