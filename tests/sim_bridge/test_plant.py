"""SimPlant: robot time per tick from SimConfig.timestep, actions by name, disturbance on robot time."""

from __future__ import annotations

import numpy as np
import pytest

from ilosa.errors import ConfigError
from sim_bridge import PandaSim, SimConfig, SimPlant


@pytest.mark.parametrize("timestep, rate_hz, substeps", [(0.001, 100.0, 10), (0.002, 100.0, 5), (0.005, 40.0, 5)])
def test_robot_time_advances_one_period_per_tick_whatever_the_timestep(timestep, rate_hz, substeps):
    plant = SimPlant("free", SimConfig(timestep=timestep))
    period = 1.0 / rate_hz
    assert plant.substeps(period) == substeps
    t0 = plant.time
    for k in range(1, 8):
        plant.advance(period)
        assert plant.time - t0 == pytest.approx(k * period, abs=1e-12)
        assert plant.reading()["t"] == pytest.approx(t0 + k * period, abs=1e-12)
    # the same number of MuJoCo steps as the oracle: data.time counts timestep per step
    assert plant.sim.data.time == pytest.approx(7 * substeps * timestep, abs=1e-12)


def test_a_period_that_is_not_whole_steps_is_refused():
    plant = SimPlant("free", SimConfig(timestep=0.002))
    with pytest.raises(ConfigError, match=r"period 0\.001 s is not a whole number of physics steps of 0\.002 s"):
        plant.substeps(0.001)
    with pytest.raises(ConfigError, match="not a whole number"):
        plant.advance(0.003)


def test_robot_time_keeps_running_across_a_reset():
    plant = SimPlant("free")
    for _ in range(5):
        plant.advance(0.01)
    assert plant.act("reset") == "scene_reset"
    assert plant.sim.data.time == 0.0
    assert plant.time == pytest.approx(0.05, abs=1e-12)
    plant.advance(0.01)
    assert plant.time == pytest.approx(0.06, abs=1e-12)


def test_actions_come_from_the_scene_and_unknown_ones_name_the_valid_ones():
    box, free = SimPlant("box"), SimPlant("free")
    assert box.actions() == ("reset", "disturbance_on", "disturbance_off", "remove_box")
    assert free.actions() == ("reset", "disturbance_on", "disturbance_off")
    assert box.act("remove_box") == "box_removed"
    assert box.reading()["task"]["box_present"] is False
    with pytest.raises(ConfigError, match="action 'remove_box' unknown in scene 'free'; valid: reset, "
                                          "disturbance_on, disturbance_off"):
        free.act("remove_box")
    assert not hasattr(PandaSim, "remove_box")


def test_the_disturbance_is_the_seeded_random_force_on_robot_time():
    """Oracle: the same RandomForce draws, replayed by hand on a bare PandaSim."""
    from sim_bridge.disturbance import RandomForce

    plant = SimPlant("free", seed=4, disturbance=(10.0, 5.0, 0.05))
    sim = PandaSim("free", seed=4)
    sim.command(sim.state().tcp_pos, np.zeros(3), mode="hold")
    force = RandomForce(10.0, 5.0, 0.05, seed=4)
    assert plant.act("disturbance_on") == "disturbance_on"
    force.start(0.0)
    for _ in range(12):
        plant.advance(0.01)
        for i in range(10):
            f = force.update(sim.data.time)
            if f is not None:
                sim.apply_force(f)
            sim.step(1)
    np.testing.assert_allclose(plant.reading()["tcp_pos"], sim.state().tcp_pos, atol=1e-12)
    assert np.linalg.norm(plant.reading()["tcp_pos"] - SimPlant("free").reading()["tcp_pos"]) > 1e-4
