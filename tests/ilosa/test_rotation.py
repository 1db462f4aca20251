"""The learned orientation (ilosa.rotation): checked against closed forms (GP algebra written out densely here,
quaternion exponentials by Rodrigues' formula) and finite differences, as the translational GP is checked."""

import math

import numpy as np
import pytest

from ilosa import Policy, PolicyConfig
from ilosa.errors import ConfigError, InputError
from ilosa.feedback import interpret_feedback, interpret_increment
from ilosa.orientation import quat_error, quat_mul, quat_to_mat, rotvec_to_quat

from .conftest import curve

LEARNED = PolicyConfig(orientation="learned")


def _rodrigues(r):
    """Rotation matrix of the rotation vector r [rad], written out (an oracle independent of the quaternions)."""
    a = np.linalg.norm(r)
    k = r / a
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(a) * Kx + (1 - math.cos(a)) * Kx @ Kx


def _tilted(T=60, seed=0):
    """A demonstration whose orientation tilts smoothly about x by 0..0.2 rad from the TCP pointing down."""
    x = curve(T, seed)
    down = rotvec_to_quat([math.pi, 0.0, 0.0])
    tilt = np.linspace(0.0, 0.2, T)
    return x, np.array([quat_mul(rotvec_to_quat([a, 0.0, 0.0]), down) for a in tilt])


def _dense(model, x):
    """Closed form of the rotation GP at x: k*ᵀ(K+σ²I)⁻¹Y with the kernel matrix built and solved densely."""
    g = model.gp
    X, Y = np.asarray(g.X), np.asarray(g.Y)
    def k(a, b):
        return g.signal_variance * np.exp(-0.5 * np.sum(((a[:, None] - b[None]) / g.lengthscales) ** 2, -1))
    K = k(X, X) + (g.noise_variance + g.jitter) * np.eye(len(X))
    ks = k(np.atleast_2d(x), X)[0]
    return ks @ np.linalg.solve(K, Y), ks, K


def test_exponential_and_logarithm_against_rodrigues_and_finite_differences():
    rng = np.random.default_rng(3)
    for _ in range(20):
        r = rng.normal(size=3)
        r *= rng.uniform(0.01, 3.0) / np.linalg.norm(r)
        np.testing.assert_allclose(quat_to_mat(rotvec_to_quat(r)), _rodrigues(r), atol=1e-12)
        np.testing.assert_allclose(quat_error(rotvec_to_quat(r), [1.0, 0, 0, 0]), r, atol=1e-12)
        # d/dh log(exp(h ω) ⊗ q ⊗ q⁻¹) at h = 0 is ω (the base-frame angular increment), by central differences
        q, w, h = rotvec_to_quat(r), rng.normal(size=3), 1e-6
        fd = (quat_error(quat_mul(rotvec_to_quat(h * w), q), q) - quat_error(quat_mul(rotvec_to_quat(-h * w), q), q))
        np.testing.assert_allclose(fd / (2 * h), w, atol=1e-8)


def test_initial_targets_are_the_demonstrated_orientations_and_the_mean_is_the_closed_form():
    x, Q = _tilted()
    p = Policy.from_demonstrations([x], config=LEARNED, train=False, orientations=[Q])
    rot = p.rotation
    assert rot is not None and rot.size == 60
    ref = rot.reference
    # targets: r_i = log(q_i ⊗ q_ref⁻¹), so exp(r_i) ⊗ q_ref is q_i (the rotation matrices agree)
    for i in (0, 30, 59):
        np.testing.assert_allclose(quat_to_mat(quat_mul(rotvec_to_quat(rot.gp.Y[i, :3]), ref)), quat_to_mat(Q[i]),
                                   atol=1e-12)
    xq = x[30] + 0.003
    mean, _, _ = _dense(rot, xq)
    np.testing.assert_allclose(quat_to_mat(rot.learned(xq)), quat_to_mat(rotvec_to_quat(mean[:3])) @ quat_to_mat(ref),
                               atol=1e-10)
    # at the data the learned orientation is the demonstrated one to within the GP's smoothing (0.2 rad sweep)
    assert abs(np.linalg.norm(quat_error(rot.learned(x[30]), Q[30]))) < 0.01


def test_spread_moves_the_attractor_at_x_by_exactly_the_rotation_and_elsewhere_by_the_pseudoinverse():
    x, Q = _tilted()
    p = Policy.from_demonstrations([x], config=LEARNED, train=False, orientations=[Q])
    rot = p.rotation
    xc, qc, other = x[20], Q[20], x[45]
    before_c = rot.query(xc, qc)
    y0 = np.array(rot.gp.Y)
    mean0, ks, K = _dense(rot, xc)
    omega = np.array([0.03, -0.02, 0.01])
    res = rot.correct(xc, omega, qc)
    assert not res.appended and rot.size == 60 and rot.n_corrections == 1 and rot.n_appended == 0
    np.testing.assert_allclose(res.offset_increment, omega)  # within rotation_lim: all of it to the attractor
    # closed form of the new attractor: exp(d + ω) ⊗ q, d its offset before
    want = quat_mul(rotvec_to_quat(before_c.offset + omega), qc)
    after_c = rot.query(xc, qc)
    np.testing.assert_allclose(quat_to_mat(after_c.quat), quat_to_mat(want), atol=1e-9)
    np.testing.assert_allclose(after_c.offset, before_c.offset + omega, atol=1e-9)
    # eq. 3 written densely: Y ← Y + A⁺e with A = k*ᵀ(K+σ²I)⁻¹
    A = np.linalg.solve(K, ks)
    e = np.r_[res.rotation_increment, res.stiffness_increment]
    np.testing.assert_allclose(rot.gp.Y, y0 + np.outer(A / (A @ A), e), atol=1e-10)
    mean_o, _, _ = _dense(rot, other)
    np.testing.assert_allclose(quat_to_mat(rot.learned(other)), quat_to_mat(rotvec_to_quat(mean_o[:3])) @
                               quat_to_mat(rot.reference), atol=1e-9)
    # the rotation vector's increment is the rotation's to first order (BCH: O(|r||ω|), here |r| ≤ 0.2 rad)
    assert np.linalg.norm(res.rotation_increment - omega) < 0.25 * np.linalg.norm(omega)


def test_the_directional_rule_is_the_translational_one_on_rotational_bounds():
    c = LEARNED
    rng = np.random.default_rng(5)
    for _ in range(50):
        eps, d = rng.normal(scale=0.1, size=3), rng.uniform(-0.15, 0.15, 3)
        K = rng.uniform(0, 60, 3)
        got = interpret_increment(eps, d, K, c.rotation_lim, c.kr_mean, c.kr_min, c.kr_max)
        # the translational rule, with its config carrying the rotational numbers (goal stiffness to fit k_max)
        same = PolicyConfig(delta_lim=c.rotation_lim, k_mean=c.kr_mean, k_min=c.kr_min, k_max=c.kr_max,
                            goal_stiffness=c.kr_max)
        want = interpret_feedback(eps, d, K, same)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])


def test_a_rotation_beyond_the_bound_stiffens_by_the_paper_equation():
    x, Q = _tilted()
    p = Policy.from_demonstrations([x], config=LEARNED, train=False, orientations=[Q])
    rot, c = p.rotation, LEARNED
    xc, qc = x[30], Q[30]
    d0 = rot.query(xc, qc).offset
    omega = np.array([0.4, 0.0, -0.4])  # past rotation_lim on x and z
    res = rot.correct(xc, omega, qc)
    K = np.full(3, c.kr_mean)
    # (K + K_inc) Δ_lim = K |d + ω| on the saturated axes; the attractor goes to sign·Δ_lim there
    np.testing.assert_allclose(res.stiffness_increment[[0, 2]],
                               np.minimum(K[[0, 2]] * np.abs(d0 + omega)[[0, 2]] / c.rotation_lim, c.kr_max) - K[[0, 2]],
                               atol=1e-9)
    assert res.stiffness_increment[1] == 0.0
    cmd = rot.query(xc, qc)
    np.testing.assert_allclose(cmd.offset[[0, 2]], [c.rotation_lim, -c.rotation_lim], atol=1e-9)
    np.testing.assert_allclose(cmd.stiffness[[0, 2]], K[[0, 2]] + res.stiffness_increment[[0, 2]], atol=1e-7)
    assert np.all(cmd.stiffness <= c.kr_max)


def test_query_bounds_the_offset_and_keeps_the_torque():
    x, Q = _tilted()
    p = Policy.from_demonstrations([x], config=LEARNED, train=False, orientations=[Q])
    rot, c = p.rotation, LEARNED
    far = quat_mul(rotvec_to_quat([0.1, 0.0, 0.0]), Q[30])  # 0.1 rad about x from the learned orientation
    cmd = rot.query(x[30], far)
    d = quat_error(rot.learned(x[30]), far)
    assert np.all(np.abs(cmd.offset) <= c.rotation_lim + 1e-15)
    np.testing.assert_allclose(cmd.offset, d, atol=1e-12)  # within the bound: unchanged
    very = quat_mul(rotvec_to_quat([0.25, 0.0, 0.0]), Q[30])
    cmd = rot.query(x[30], very)
    d = quat_error(rot.learned(x[30]), very)
    assert cmd.offset[0] == pytest.approx(-c.rotation_lim)
    assert cmd.stiffness[0] * abs(cmd.offset[0]) == pytest.approx(min(c.kr_mean * abs(d[0]), c.kr_max * c.rotation_lim))
    np.testing.assert_allclose(quat_error(cmd.quat, very), cmd.offset, atol=1e-12)
    # far from any data the rotational stiffness fades to zero with the variance (θ rule of the paper)
    assert np.all(rot.query(x[30] + 1.0, Q[30]).stiffness < 1e-6)


def test_a_rotation_where_the_variance_is_high_appends():
    x, Q = _tilted()
    p = Policy.from_demonstrations([x], config=LEARNED, train=False, orientations=[Q])
    rot = p.rotation
    xn = x[10] + np.array([0.0, 0.3, 0.0])
    res = rot.correct(xn, [0.05, 0.0, 0.0], Q[10])
    assert res.appended and rot.size == 61 and rot.n_appended == 1
    np.testing.assert_array_equal(rot.gp.X[-1], xn)
    # the appended label holds up to the noise's pull (GP mean at the new point, closed form)
    mean, _, _ = _dense(rot, xn)
    np.testing.assert_allclose(rot.gp.predict(xn[None])[0][0], mean, atol=1e-10)


def test_zero_rotation_is_a_no_op_and_bad_input_is_refused():
    x, Q = _tilted()
    p = Policy.from_demonstrations([x], config=LEARNED, train=False, orientations=[Q])
    y = np.array(p.rotation.gp.Y)
    assert not p.rotation.correct(x[3], np.zeros(3), Q[3]).appended
    np.testing.assert_array_equal(p.rotation.gp.Y, y)
    assert p.rotation.n_corrections == 0
    with pytest.raises(InputError):
        p.rotation.correct(x[3], [np.nan, 0, 0], Q[3])
    with pytest.raises(InputError):
        p.rotation.query(x[3], [0, 0, 0, 0])
    with pytest.raises(ConfigError):
        PolicyConfig(orientation="learned", kr_mean=100.0)
    with pytest.raises(ConfigError):
        PolicyConfig(rotation_lim=0.0)


def test_without_orientations_the_held_one_is_the_reference():
    x, Q = _tilted()
    p = Policy.from_demonstrations([x], config=LEARNED, train=False)
    assert p.rotation.reference is None and not np.any(p.rotation.gp.Y)
    held = Q[0]
    np.testing.assert_allclose(p.rotation.learned(x[5], held), held, atol=1e-15)


def test_default_policy_has_no_rotation_and_its_file_is_unchanged(tmp_path):
    x, Q = _tilted()
    p = Policy.from_demonstrations([x], train=False, orientations=[Q])
    assert p.rotation is None and p.to_snapshot().rotation is None
    p.save(tmp_path / "m.npz")
    import zipfile
    assert not any(n.startswith("rot_") for n in zipfile.ZipFile(tmp_path / "m.npz").namelist())


def test_model_file_keeps_the_learned_orientation_bit_for_bit(tmp_path):
    x, Q = _tilted()
    p = Policy.from_demonstrations([x], config=LEARNED, train=False, orientations=[Q])
    p.rotation.correct(x[20], [0.03, 0.0, 0.0], Q[20])  # a spread
    p.rotation.correct(x[10] + [0, 0.3, 0], [0.0, 0.04, 0.0], Q[10])  # an append
    p.save(tmp_path / "m.npz")
    q = Policy.load(tmp_path / "m.npz")
    a, b = p.rotation, q.rotation
    assert (b.n_corrections, b.n_appended, b.size, b.gp.n_fit) == (2, 1, 61, 60)
    np.testing.assert_array_equal(a.gp.alpha, b.gp.alpha)
    np.testing.assert_array_equal(a.reference, b.reference)
    for xi, qi in ((x[20], Q[20]), (x[33] + 0.01, Q[40])):
        ca, cb = a.query(xi, qi), b.query(xi, qi)
        np.testing.assert_array_equal(ca.quat, cb.quat)
        np.testing.assert_array_equal(ca.stiffness, cb.stiffness)
    # the next correction gives the same bits on both (same factor)
    ra, rb = a.correct(x[25], [0.01, 0, 0], Q[25]), b.correct(x[25], [0.01, 0, 0], Q[25])
    np.testing.assert_array_equal(ra.rotation_increment, rb.rotation_increment)
    np.testing.assert_array_equal(a.gp.alpha, b.gp.alpha)
