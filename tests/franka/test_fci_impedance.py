"""Impedance physics through libfranka: a constant force on franky-sim's hand deflects the TCP by F / K.

The force is applied by the simulator's pre-step hook (``services.franka.simulator``: ``xfrc_applied`` on the
hand body, moment taken at the TCP). With ``tau = J^T (K e - D v) + N^T tau_0 + c`` at rest and the robot's
own gravity compensation, the static balance multiplied by ``J M^-1`` (which annihilates ``N^T tau_0``) is

    K e + F = -Lambda J M^-1 tau_r,

so the deflection is exactly ``F / K`` up to the residual joint torques ``tau_r``. Measured on 2026-12-16
(K = 1000 N/m, F = 25 N, F / K = 25 mm): **25.67 mm** with the simulator's joint friction switched off
(``--frictionless``), **19.0 mm** (-24 %) with the bundled model. The causes: the bundled model's joint
friction (MuJoCo ``frictionloss``, |tau_f,i| <= f_i, fr3.xml) and the gravity mismatch between franky-sim's
compensation (Pinocchio on its URDF) and its MuJoCo bodies. Friction is a band, not a value: the arm
stops anywhere inside it, before and after the force, so the error of the *difference* is bounded per axis
by ``2 sum_i |(Lambda J M^-1)[a, i]| f_i / K`` (the oracle below computes that bound from franky-sim's own
MuJoCo model). The gravity mismatch is nearly constant over a 2.5 cm move and cancels in the difference;
the test allows 1 mm for its change and for the settling that remains after 2 s of robot time.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from .conftest import Fr3Sim, Mesh, Watcher, backend_proc, impedance, wait_for

K = 1000.0  # [N/m]
FORCE = np.array([25.0, 0.0, 0.0])  # [N] -> 25 mm
#: without friction: the change of the gravity mismatch over the move and what remains of settling after 2 s
#: of robot time (measured 0.67 mm along the force, 0.1 mm across it, on 2026-12-16) [m]
SETTLE = 1.5e-3


def friction_bound(q: np.ndarray) -> np.ndarray:
    """Per-axis bound [N] of ``|Lambda J M^-1 tau_f|`` over the friction box at ``q``, franky-sim's own model."""
    from franky_sim.mujoco_simulator import MujocoSimulator

    from services.franka.simulator import TCP_IN_HAND

    sim = MujocoSimulator()
    sim.init()
    robot = sim.add_robot(initial_q=tuple(q))
    sim.start()
    try:
        m, d = sim.model, sim.data
        mujoco.mj_forward(m, d)
        hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "robot0_hand")
        tcp = d.xpos[hand] + d.xmat[hand].reshape(3, 3) @ TCP_IN_HAND
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, jp, jr, tcp, hand)
        dofs = robot._dof_addrs
        jac_full = np.vstack([jp, jr])
        x_full = np.zeros((6, m.nv))
        mujoco.mj_solveM(m, d, x_full, jac_full)  # J M^-1 (rows), with the fingers' DOFs in M too
        jac, x = jac_full[:, dofs], x_full[:, dofs]
        lam = np.linalg.inv(x @ jac.T)
        f = m.dof_frictionloss[dofs]
        return (np.abs(lam @ x) @ f)[:3]
    finally:
        sim.cleanup()


def mean_pos(watch: Watcher, t_from: float, t_to: float) -> np.ndarray:
    states = [s for s in watch.since(t_from) if s["t"] <= t_to]
    assert len(states) >= 3, f"too few states in [{t_from:.3f}, {t_to:.3f}] s"
    return np.mean([s["tcp_pos"] for s in states], axis=0)


@pytest.mark.parametrize("friction", [
    False, pytest.param(True, marks=pytest.mark.slow, id="bundled-friction")], ids=lambda f: "frictionless")
def test_a_constant_force_deflects_the_tcp_by_f_over_k(tmp_path, friction):
    fr3 = Fr3Sim(*([] if friction else ["--frictionless"]))
    mesh = Mesh(2)
    # the impedance alone (F / K): the friction compensation, on by default, is not part of this oracle
    backend = backend_proc(mesh, 0, fr3.host, tmp_path / "backend.log", "--friction", "0")
    watch = Watcher(mesh.options(1))
    try:
        first = wait_for(watch.latest, 240.0, "a state from the franka backend")
        p0, quat0 = np.asarray(first["tcp_pos"]), np.asarray(first["tcp_quat"])

        def cmd(st):
            c = impedance(st, p0, (K, K, K))
            c["attractor_quat"] = quat0
            return c

        watch.make = cmd
        watch.resume()
        on = wait_for(lambda: next((s for s in watch.since(first["t"]) if not s["safe_hold"]), None), 60.0,
                      "the backend forwarding impedance commands")
        assert on["mode"] == "impedance"
        t1 = watch.wait_robot_time(on["t"] + 1.5, 120.0)["t"]
        before = mean_pos(watch, t1 - 0.2, t1)
        fr3.force(FORCE)
        t2 = watch.wait_robot_time(t1 + 2.0, 120.0)["t"]
        after = mean_pos(watch, t2 - 0.2, t2)
        fr3.force((0.0, 0.0, 0.0))
        deflection = after - before
        expected = FORCE / K
        if friction:
            bound = 2.0 * friction_bound(np.asarray(watch.latest()["q"])) / K + SETTLE
        else:
            bound = np.full(3, SETTLE)
        err = deflection - expected
        print(f"deflection {1e3 * deflection} mm, F/K {1e3 * expected} mm, error {1e3 * err} mm, "
              f"bound {1e3 * bound} mm")
        assert np.all(np.abs(err) <= bound), (deflection, expected, bound)
        # and not merely "anything within a wide band": the deflection points along the force, at least half of F/K
        assert deflection[0] > 0.5 * expected[0]
        status = wait_for(lambda: watch.latest("status"), 10.0, "a plant_status")["counters"]
        assert status["commands_forwarded"] > 0 and status["nonfinite_torques"] == 0
    finally:
        watch.make = None
        watch.close()
        rc = backend.stop()
        fr3.close()
    assert rc == 0, backend.text()[-3000:]
