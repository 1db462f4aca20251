"""A free-space demonstration taught in our simulator, kinesthetically, as a person would.

:func:`teach_free_reach` puts :class:`sim_bridge.PandaSim` (``free`` scene) in ``kinesthetic`` mode and
drags its TCP with the simulator's virtual hand (a spring-damper, ``PandaSim.set_hand``) along a minimum-
jerk path from the start pose to a goal; the TCP and joints are recorded at 10 Hz of robot time, the
policy server's recording rate (``TeachingSession.record_hz``), and the policy is fitted from that
demonstration by :meth:`ilosa.Policy.from_demonstrations` (what the policy server does on ``train``).
"""

from __future__ import annotations

import numpy as np

from ilosa import Policy
from sim_bridge import PandaSim

REACH = np.array([0.05, 0.15, 0.05])  # [m]: from the free scene's start (0.45, 0, 0.30)


def teach_free_reach(path, duration: float = 3.0, settle: float = 1.0, seed: int = 0):
    """Teach, fit and save the policy to ``path``; returns (start_q (7,), demonstration (T, 3))."""
    sim = PandaSim("free", seed=seed)
    start = sim.state().tcp_pos.copy()
    goal = start + REACH
    sim.command(None, None, mode="kinesthetic")
    pos, joints = [], []
    steps = int(round((duration + settle) / 0.001))
    for k in range(steps):
        s = min(k * 0.001 / duration, 1.0)
        sim.set_hand(start + (goal - start) * (10 * s**3 - 15 * s**4 + 6 * s**5))
        sim.step(1)
        if k % 100 == 0:  # 10 Hz of robot time
            st = sim.state()
            pos.append(st.tcp_pos.copy())
            joints.append(st.q.copy())
    demo = np.array(pos)
    Policy.from_demonstrations([demo], [np.array(joints)], seed=seed).save(path)
    return sim.start_q.copy(), demo
