"""ilosa.orientation's rotation helpers against scipy's Rotation (the oracle: third-party code)."""

import numpy as np
from scipy.spatial.transform import Rotation

from ilosa.orientation import quat_angle, quat_from_to, quat_mul


def _wxyz(r: Rotation) -> np.ndarray:
    x, y, z, w = r.as_quat()
    return np.array([w, x, y, z])


def test_the_hamilton_product_is_scipys_composition():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a, b = Rotation.random(random_state=rng), Rotation.random(random_state=rng)
        prod = quat_mul(_wxyz(a), _wxyz(b))
        np.testing.assert_allclose(Rotation.from_quat([*prod[1:], prod[0]]).as_matrix(), (a * b).as_matrix(),
                                   atol=1e-12)


def test_the_angle_between_two_orientations_is_scipys_magnitude_either_sign():
    rng = np.random.default_rng(1)
    for _ in range(20):
        a, b = Rotation.random(random_state=rng), Rotation.random(random_state=rng)
        expected = (a * b.inv()).magnitude()
        assert abs(quat_angle(_wxyz(a), _wxyz(b)) - expected) < 1e-9
        assert abs(quat_angle(-_wxyz(a), _wxyz(b)) - expected) < 1e-9


def test_from_to_turns_the_first_direction_onto_the_second_by_the_angle_between_them():
    rng = np.random.default_rng(2)
    axes = [np.eye(3)[i] for i in range(3)]
    cases = [(a, v) for a in axes for v in rng.normal(size=(10, 3))]
    cases += [(a, -2.0 * a) for a in axes] + [(np.array([1.0, 2.0, -0.5]), np.array([-2.0, -4.0, 1.0]))]
    for a, v in cases:
        q = quat_from_to(a, v)
        r = Rotation.from_quat([*q[1:], q[0]])
        u, w = a / np.linalg.norm(a), v / np.linalg.norm(v)
        np.testing.assert_allclose(r.apply(u), w, atol=1e-12)
        # the shortest such rotation: its angle is the angle between the two directions
        assert abs(r.magnitude() - np.arccos(np.clip(u @ w, -1.0, 1.0))) < 1e-6
    np.testing.assert_array_equal(quat_from_to(np.zeros(3), np.ones(3)), [1.0, 0.0, 0.0, 0.0])
