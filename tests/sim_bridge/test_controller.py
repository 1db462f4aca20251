"""The fast impedance law against explicit textbook formulas."""

import numpy as np
import pytest

from sim_bridge.controller import CartesianImpedance, critical_damping


def random_arm(rng, n=7):
    a = rng.normal(size=(n, n))
    m = a @ a.T + n * np.eye(n)  # SPD joint inertia
    jac = rng.normal(size=(6, n))
    return m, jac


def test_damping_is_critical_with_respect_to_lambda():
    """D Lambda^-1 D = 4 zeta^2 K holds for the modal critical damping, and matches the explicit formula."""
    rng = np.random.default_rng(0)
    ctrl = CartesianImpedance(1.0)
    for _ in range(10):
        m, jac = random_arm(rng)
        x = np.linalg.solve(m, jac.T).T
        lam = np.linalg.inv(jac @ np.linalg.solve(m, jac.T))
        k6 = np.r_[rng.uniform(0, 4000, 3), 30, 30, 30]
        d_ref = critical_damping(lam, k6)
        np.testing.assert_allclose(d_ref @ np.linalg.solve(lam, d_ref), 4 * np.diag(k6), atol=1e-6 * k6.max())
        # D from the fast path: torque difference for a unit twist, with zero error and posture torque
        n = m.shape[0]
        d_fast = np.zeros((6, 6))
        pinv_jt = np.linalg.pinv(jac.T)
        for i in range(6):
            v = np.eye(6)[i]
            tau = ctrl.torque(jac, x, np.zeros(n), np.zeros(6), v, k6, None, np.zeros(n))
            d_fast[:, i] = -pinv_jt @ tau
        np.testing.assert_allclose(d_fast, d_ref, rtol=1e-8, atol=1e-8)


def test_zero_stiffness_direction_gets_zero_damping_and_extra_damping_adds():
    rng = np.random.default_rng(1)
    m, jac = random_arm(rng)
    x = np.linalg.solve(m, jac.T).T
    ctrl = CartesianImpedance(1.0)
    k6 = np.zeros(6)
    n = m.shape[0]
    v = rng.normal(size=6)
    tau = ctrl.torque(jac, x, np.zeros(n), np.zeros(6), v, k6, None, np.zeros(n))
    np.testing.assert_allclose(tau, 0, atol=1e-9)
    extra = np.array([20.0, 20, 20, 0, 0, 0])
    tau = ctrl.torque(jac, x, np.zeros(n), np.zeros(6), v, k6, extra, np.zeros(n))
    np.testing.assert_allclose(tau, jac.T @ (-extra * v), atol=1e-9)


def test_stiffness_term_and_bias():
    rng = np.random.default_rng(2)
    m, jac = random_arm(rng)
    x = np.linalg.solve(m, jac.T).T
    n = m.shape[0]
    k6 = np.array([600.0, 2000, 4000, 30, 30, 30])
    e = rng.normal(size=6) * 0.01
    b = rng.normal(size=n)
    tau = CartesianImpedance(1.0).torque(jac, x, b, e, np.zeros(6), k6, None, np.zeros(n))
    np.testing.assert_allclose(tau, jac.T @ (k6 * e) + b, atol=1e-9)


def test_nullspace_torque_produces_no_task_acceleration():
    """J M^-1 N^T tau0 = 0: the posture torque is dynamically consistent."""
    rng = np.random.default_rng(3)
    m, jac = random_arm(rng)
    x = np.linalg.solve(m, jac.T).T
    n = m.shape[0]
    tau0 = rng.normal(size=n) * 5
    tau = CartesianImpedance(1.0).torque(jac, x, np.zeros(n), np.zeros(6), np.zeros(6),
                                         np.r_[600.0, 600, 600, 30, 30, 30], None, tau0)
    np.testing.assert_allclose(jac @ np.linalg.solve(m, tau), 0, atol=1e-9)
    # and it is the textbook projector (I - J^T Lambda J M^-1) tau0
    lam = np.linalg.inv(jac @ np.linalg.solve(m, jac.T))
    np.testing.assert_allclose(tau, tau0 - jac.T @ lam @ jac @ np.linalg.solve(m, tau0), atol=1e-9)


def _textbook_torque(m, jac, b, e, v, k6, tau0, zeta=1.0):
    """tau = J^T (K e - D v) + (I - J^T Lambda J M^-1) tau0 + b with D from the explicit formula."""
    lam = np.linalg.inv(jac @ np.linalg.solve(m, jac.T))
    d = critical_damping(lam, k6, zeta)
    return jac.T @ (k6 * e - d @ v) + tau0 - jac.T @ lam @ jac @ np.linalg.solve(m, tau0) + b


def _zero_mode_atol(m, jac, k6, v, zeta, k_trans):
    """Torque tolerance [N m] between two codes of the law when some stiffness is zero.

    A zero stiffness gives the eigenvalue ``w^2 = 0`` of ``S = C^T K C`` only up to dsyev's backward error,
    ``|delta w^2| <= p(n) eps ||S||`` (``p(n) = 36`` taken for n = 6, ``||S|| <= ||K|| ||Lambda^-1||``), and the
    square root turns it into a spurious damping ``2 zeta sqrt(|delta w^2|)`` of that mode, through
    ``P P^T = Lambda``. How big the round-off is depends on the BLAS kernel; this bound does not. Each code has
    its own, so the torques may differ by twice ``||J|| 2 zeta sqrt(p eps ||S||) ||Lambda|| ||v||``.
    With every stiffness positive the codes agree to 1e-9.
    """
    if min(k_trans) > 0:
        return 1e-9
    lam_inv = jac @ np.linalg.solve(m, jac.T)
    spread = 2 * zeta * np.sqrt(36 * np.finfo(float).eps * k6.max() * np.linalg.norm(lam_inv, 2))
    return 2 * np.linalg.norm(jac, 2) * spread * np.linalg.norm(np.linalg.inv(lam_inv), 2) * np.linalg.norm(v)


def test_whole_law_matches_the_textbook_with_regular_and_singular_stiffness():
    """Stiffness, damping, null-space projection and bias together, K > 0 and K with zeros."""
    rng = np.random.default_rng(4)
    for zeta in (1.0, 0.7):
        ctrl = CartesianImpedance(zeta)
        for k_trans in ([600.0, 2000.0, 4000.0], [0.0, 1500.0, 300.0], [0.0, 0.0, 0.0]):
            k6 = np.r_[k_trans, 30.0, 30.0, 30.0]
            for _ in range(5):
                m, jac = random_arm(rng)
                x = np.linalg.solve(m, jac.T).T
                n = m.shape[0]
                e, v = rng.normal(size=6) * 0.02, rng.normal(size=6) * 0.3
                b, tau0 = rng.normal(size=n), rng.normal(size=n) * 5
                tau = ctrl.torque(jac, x, b, e, v, k6, None, tau0)
                ref = _textbook_torque(m, jac, b, e, v, k6, tau0, zeta)
                np.testing.assert_allclose(tau, ref, rtol=1e-9, atol=_zero_mode_atol(m, jac, k6, v, zeta, k_trans))


def test_singular_task_inertia_is_refused_naming_it():
    """Refused by the controller's own pivot-ratio bound, whatever the BLAS kernel's rounding does to dpotrf."""
    from ilosa.errors import NumericalError
    from sim_bridge.controller import MIN_PIVOT_RATIO

    rng = np.random.default_rng(5)
    m, jac = random_arm(rng)
    jac[5] = jac[4]  # two equal rows: J M^-1 J^T is singular
    x = np.linalg.solve(m, jac.T).T
    n = m.shape[0]
    for k6 in (np.r_[600.0, 600, 600, 30, 30, 30], np.r_[0.0, 0, 0, 30, 30, 30]):
        with pytest.raises(NumericalError, match="singularity") as exc:
            CartesianImpedance().torque(jac, x, np.zeros(n), np.zeros(6), np.zeros(6), k6, None, np.zeros(n))
        assert "positive definite" in str(exc.value) or f"under {MIN_PIVOT_RATIO:g}" in str(exc.value)


def test_the_pivot_bound_refuses_near_singular_and_keeps_well_conditioned_task_inertia():
    """Rows 4 and 5 of J made equal up to a relative difference delta: cond(J M^-1 J^T) grows as 1/delta^2.
    delta = 1e-9 (cond ~1e18) is refused; delta = 1e-3 (cond ~1e6-1e7) is a valid, if poorly conditioned,
    arm and gets the textbook torque."""
    from ilosa.errors import NumericalError

    rng = np.random.default_rng(6)
    k6 = np.r_[600.0, 600, 600, 30, 30, 30]
    for delta, refused in ((1e-9, True), (1e-3, False)):
        m, jac = random_arm(rng)
        jac[5] = jac[4] + delta * np.abs(jac[4]).max() * rng.normal(size=jac.shape[1])
        x = np.linalg.solve(m, jac.T).T
        n = m.shape[0]
        args = (jac, x, np.zeros(n), rng.normal(size=6) * 0.01, np.zeros(6), k6, None, np.zeros(n))
        if refused:
            with pytest.raises(NumericalError, match="singularity"):
                CartesianImpedance().torque(*args)
        else:
            tau = CartesianImpedance().torque(*args)
            ref = _textbook_torque(m, jac, np.zeros(n), args[3], np.zeros(6), k6, np.zeros(n), 1.0)
            np.testing.assert_allclose(tau, ref, rtol=1e-5, atol=1e-6 * np.abs(ref).max())
