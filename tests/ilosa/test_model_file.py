"""Model file: bit-identical round trip; corrupt, truncated, wrong-version files refused."""

import json

import numpy as np
import pytest

from ilosa import ModelFileError, Policy, PolicyConfig


@pytest.fixture
def policy(demo):
    joints = [np.tile(np.linspace(0, 1, 7), (len(demo), 1))]
    p = Policy.from_demonstrations([demo], joints, config=PolicyConfig(k_max=3000.0), train=False)
    p.correct(demo[10], np.array([0.003, 0.0, 0.001]))
    p.correct(demo[10] + np.array([0.0, 0.6, 0.0]), np.array([0.01, 0.0, 0.0]))
    p.mark_goal(demo[-1])
    return p


def test_round_trip_bit_identical(policy, tmp_path, rng):
    path = tmp_path / "p.npz"
    policy.save(path)
    q = Policy.load(path)
    assert q.config == policy.config and q.size == policy.size
    assert (q.n_corrections, q.n_appended) == (policy.n_corrections, policy.n_appended)
    assert q.hyperparameters == policy.hyperparameters
    Q = policy.gp.X[:5] + rng.normal(scale=0.02, size=(5, 3))
    for x in Q:
        a, b = policy.query(x), q.query(x)
        for name in ("attractor", "stiffness", "f_stable", "nullspace_q"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert a.variance == b.variance
    np.testing.assert_array_equal(policy.query_batch(Q).stiffness, q.query_batch(Q).stiffness)
    # both continue identically after a further correction
    for p in (policy, q):
        p.correct(Q[0], np.array([0.0, 0.002, 0.0]))
        p.correct(Q[0] + 1.0, np.array([0.0, 0.002, 0.0]))
    np.testing.assert_array_equal(policy.query(Q[1]).attractor, q.query(Q[1]).attractor)


def test_truncated_and_corrupt_files(policy, tmp_path):
    path = tmp_path / "p.npz"
    policy.save(path)
    raw = path.read_bytes()
    (tmp_path / "t.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ModelFileError):
        Policy.load(tmp_path / "t.npz")
    flipped = bytearray(raw)
    flipped[len(raw) // 3] ^= 0xFF
    (tmp_path / "c.npz").write_bytes(bytes(flipped))
    with pytest.raises(ModelFileError):
        Policy.load(tmp_path / "c.npz")
    (tmp_path / "g.npz").write_bytes(b"not a model")
    with pytest.raises(ModelFileError):
        Policy.load(tmp_path / "g.npz")
    with pytest.raises(ModelFileError):
        Policy.load(tmp_path / "missing.npz")


def _rewrite(path, out, header_change=None, array_change=None):
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    header = json.loads(data["header"].tobytes().decode())
    if header_change:
        header_change(header)
    if array_change:
        array_change(data)
    data["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    with open(out, "wb") as fh:
        np.savez(fh, **data)


def test_wrong_version_format_and_checksum(policy, tmp_path):
    path = tmp_path / "p.npz"
    policy.save(path)
    _rewrite(path, tmp_path / "v.npz", header_change=lambda h: h.update(version=3))
    with pytest.raises(ModelFileError, match="version 3"):
        Policy.load(tmp_path / "v.npz")
    _rewrite(path, tmp_path / "f.npz", header_change=lambda h: h.update(format="other"))
    with pytest.raises(ModelFileError, match="format"):
        Policy.load(tmp_path / "f.npz")

    def bump(d):
        d["Y"] = d["Y"] + 1.0

    _rewrite(path, tmp_path / "s.npz", array_change=bump)
    with pytest.raises(ModelFileError, match="SHA-256"):
        Policy.load(tmp_path / "s.npz")
    _rewrite(path, tmp_path / "k.npz", header_change=lambda h: h["config"].update(bogus=1))
    with pytest.raises(ModelFileError, match="unknown config keys"):
        Policy.load(tmp_path / "k.npz")


def test_a_freshly_trained_policy_and_its_file_stay_bit_identical_through_corrections(demo, tmp_path, rng):
    """Right after fitting and through appends that add pivots, the copy read back from its file does, bit for
    bit, what the policy in memory does: a correction journal replayed onto the file relies on it."""
    joints = [np.tile(np.linspace(0, 1, 7), (len(demo), 1))]
    p = Policy.from_demonstrations([demo], joints, config=PolicyConfig(n_restarts=1), seed=0)
    path = tmp_path / "fresh.npz"
    p.save(path)
    q = Policy.load(path)
    inputs = [(demo[12] + rng.normal(scale=0.005, size=3), rng.normal(scale=0.003, size=3)) for _ in range(6)]
    inputs += [(demo[5] + np.array([0.3, 0.0, 0.0]), np.array([0.004, 0.0, 0.0])),  # far off: appends a pivot
               (demo[5] + np.array([0.0, 0.0, 0.4]), np.array([0.0, 0.0, -0.004]))]
    grid = demo[::7] + rng.normal(scale=0.01, size=demo[::7].shape)
    for x, eps in inputs:
        ra, rb = p.correct(x, eps), q.correct(x, eps)
        assert ra.appended == rb.appended
        a, b = p.query_batch(grid), q.query_batch(grid)
        for name in ("attractor", "stiffness", "variance", "f_stable", "nullspace_q"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert p.n_appended >= 2 and p.size == q.size
