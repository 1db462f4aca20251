"""Same seed, same run; the seed only moves the scene when jitter is configured."""

import numpy as np

from sim_bridge import PandaSim, SimConfig


def run(sim):
    rng = np.random.default_rng(0)
    out = []
    for _ in range(30):
        st = sim.state()
        sim.command(st.tcp_pos + [0.0, 0.02, 0.0], [600, 600, 600])
        sim.apply_force(rng.normal(10, 5, size=3))  # the paper's N(10, 5) N disturbance, every 0.2 s
        sim.step(200)
        out.append(np.r_[sim.state().tcp_pos, sim.state().q, sim.state().task["box_pos"]])
    return np.array(out)


def test_same_seed_same_trajectory_bit_for_bit():
    cfg = SimConfig(scene_jitter=0.02)
    a = run(PandaSim("box", cfg, seed=5))
    sim = PandaSim("box", cfg, seed=5)
    b = run(sim)
    assert np.array_equal(a, b)
    sim.reset()  # reset reuses the last seed
    assert np.array_equal(run(sim), a)
    sim.reset(seed=6)
    c = run(sim)
    assert not np.array_equal(a[0], c[0])


def test_reset_restores_start_exactly():
    sim = PandaSim("unplug")
    s0 = sim.state()
    sim.command(s0.tcp_pos + [0, 0, 0.05], [2000, 2000, 2000])
    sim.step(500)
    assert sim.state().task["plug_seated"] is False
    s1 = sim.reset()
    assert s1.t == 0.0 and s1.task["plug_seated"] is True
    assert np.array_equal(s1.q, s0.q) and np.array_equal(s1.tcp_pos, s0.tcp_pos)
    assert sim.refused_commands == 0
