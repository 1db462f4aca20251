"""Model file: bit-identical round trip; corrupt, truncated, wrong-version and oversized files refused."""

import io
import json
import tracemalloc
import zipfile

import numpy as np
import pytest

from ilosa import ModelFileError, Policy, PolicyConfig
from ilosa.model_file import _digest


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


def _rewrite(path, out, header_change=None, array_change=None, rehash=None):
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    header = json.loads(data["header"].tobytes().decode())
    if header_change:
        header_change(header)
    if array_change:
        array_change(data)
    if rehash:
        _rehash(header, data, rehash)
    data["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    with open(out, "wb") as fh:
        np.savez(fh, **data)


def test_wrong_version_format_and_checksum(policy, tmp_path):
    path = tmp_path / "p.npz"
    policy.save(path)
    _rewrite(path, tmp_path / "v.npz", header_change=lambda h: h.update(version=5))
    with pytest.raises(ModelFileError, match="version 5"):
        Policy.load(tmp_path / "v.npz")
    _rewrite(path, tmp_path / "f.npz", header_change=lambda h: h.update(format="other"))
    with pytest.raises(ModelFileError, match="format"):
        Policy.load(tmp_path / "f.npz")

    def bump(d):
        d["Y"] = d["Y"] + 1.0

    _rewrite(path, tmp_path / "s.npz", array_change=bump)
    with pytest.raises(ModelFileError, match="SHA-256"):
        Policy.load(tmp_path / "s.npz")
    _rewrite(path, tmp_path / "k.npz", header_change=lambda h: h["config"].update(bogus=1), rehash=3)
    with pytest.raises(ModelFileError, match="unknown config keys"):
        Policy.load(tmp_path / "k.npz")


def _rehash(header, data, version):
    """The digest a writer of ``version`` computes: 3 covers the header, 2 the arrays only (the old format)."""
    arrays = {k: v for k, v in data.items() if k != "header"}
    header["sha256"] = _digest(arrays, header if version >= 3 else None)


def test_the_digest_covers_the_header_and_config(policy, tmp_path):
    """An edited config, counter or array table is refused like an edited array (the findings' k_max 1e12); a
    version-2 file (digest over the arrays only) still loads, and saving it writes version 3."""
    path = tmp_path / "p.npz"
    policy.save(path)
    for i, change in enumerate([lambda h: h["config"].update(k_max=1e12),
                                lambda h: h["counters"].update(n_corrections=7),
                                lambda h: h.update(alpha_stable=1e9)]):
        _rewrite(path, tmp_path / f"h{i}.npz", header_change=change)
        with pytest.raises(ModelFileError, match="SHA-256"):
            Policy.load(tmp_path / f"h{i}.npz")
    # the findings' forgery: k_max edited and the old (arrays-only) digest recomputed
    _rewrite(path, tmp_path / "forged.npz", header_change=lambda h: h["config"].update(k_max=1e12),
             array_change=lambda d: None, rehash=2)
    with pytest.raises(ModelFileError, match="SHA-256"):
        Policy.load(tmp_path / "forged.npz")
    _rewrite(path, tmp_path / "v2.npz", header_change=lambda h: h.update(version=2), rehash=2)
    old = Policy.load(tmp_path / "v2.npz")
    x = np.array([0.45, 0.02, 0.3])
    assert np.array_equal(old.query(x).attractor, policy.query(x).attractor)
    old.save(tmp_path / "v3.npz")
    with np.load(tmp_path / "v3.npz", allow_pickle=False) as z:
        assert json.loads(z["header"].tobytes().decode())["version"] == 3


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


def _far_corrections(p, demo, rng, count):
    """Corrections well away from the data: each appends a point (and often a pivot)."""
    for i in range(count):
        x = demo[i % len(demo)] + rng.choice([-1.0, 1.0], size=3) * rng.uniform(0.25, 0.5, size=3)
        p.correct(x, rng.normal(scale=0.003, size=3))


def test_restart_is_bit_identical_after_the_factor_grew(demo, tmp_path, rng):
    """60 fitted points (buffer for 120), then enough appends to double the buffer: the file holds no factor,
    and the reader's refit of X[:n_fit] plus the same appends in order gives the writer's state bit for bit."""
    joints = [np.tile(np.linspace(0, 1, 7), (len(demo), 1))]
    p = Policy.from_demonstrations([demo], joints, train=False)
    _far_corrections(p, demo, rng, 90)
    for x in demo[::9]:
        p.correct(x, rng.normal(scale=0.002, size=3))  # spreads, between the appends
    assert p.gp.n_fit == 60 and p.size > 120 and p.gp.capacity > 120
    path = tmp_path / "p.npz"
    p.save(path)
    q = Policy.load(path)
    np.testing.assert_array_equal(q.gp.L, p.gp.L)
    np.testing.assert_array_equal(q.gp.alpha, p.gp.alpha)
    grid = np.vstack([demo[::5], demo[::5] + 0.3]) + rng.normal(scale=0.01, size=(2 * len(demo[::5]), 3))
    for step in range(3):
        a, b = p.query_batch(grid), q.query_batch(grid)
        for name in ("attractor", "stiffness", "variance", "f_stable", "nullspace_q"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        for x in grid[:4]:
            np.testing.assert_array_equal(p.query(x).attractor, q.query(x).attractor)
        eps = rng.normal(scale=0.003, size=3)
        for x in (grid[step * 7] + 0.2, grid[step]):  # one far (appends), one near (spreads)
            ra, rb = p.correct(x, eps), q.correct(x, eps)
            assert ra.appended == rb.appended
            np.testing.assert_array_equal(ra.attractor_increment, rb.attractor_increment)


def test_file_size_is_linear_in_n(tmp_path, make_curve):
    demos = [make_curve(T=500, seed=s) for s in range(4)]
    joints = [np.tile(np.linspace(0, 1, 7), (500, 1)) for _ in demos]
    p = Policy.from_demonstrations(demos, joints, train=False)
    path = tmp_path / "p.npz"
    p.save(path)
    n, d = p.size, p.gp.Y.shape[1]
    assert path.stat().st_size <= (3 + 2 * d) * 8 * n + 16384  # the data and the header, no n² term


def _write_version1(p, path):
    """The version-1 layout (factor and cache stored), as the previous ilosa.model_file wrote it."""
    from ilosa.model_file import _digest

    g, lr = p.gp, p._lr
    n = g.n
    arrays = {"X": g.X, "Y": g.Y, "alpha": g.alpha, "L_packed": g.L[np.tril_indices(n)],
              "kernel": np.r_[g.signal_variance, g.lengthscales, g.noise_variance],
              "pivots": lr.pivots.astype(np.int64), "phi": lr.phi, "M": lr.M, "T": lr.T,
              "nullspace_mean": p.nullspace_mean}
    header = {"format": "ilosa-policy", "version": 1, "config": p.config.to_dict(),
              "hyperparameters": p.hyperparameters, "alpha_stable": p.stabilising_gain,
              "counters": {"n_corrections": p.n_corrections, "n_appended": p.n_appended},
              "arrays": {k: [str(v.dtype), list(v.shape)] for k, v in arrays.items()}, "sha256": _digest(arrays)}
    with open(path, "wb") as fh:
        np.savez(fh, header=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8), **arrays)


def test_version_1_files_are_still_read(policy, tmp_path, rng):
    path = tmp_path / "v1.npz"
    _write_version1(policy, path)
    q = Policy.load(path)
    assert (q.size, q.n_corrections, q.n_appended, q.gp.n_fit) == (policy.size, 3, 2, policy.size)
    Q = policy.gp.X[::4] + rng.normal(scale=0.02, size=policy.gp.X[::4].shape)
    a, b = policy.query_batch(Q), q.query_batch(Q)
    for name in ("attractor", "stiffness", "variance", "f_stable", "nullspace_q"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-10, atol=1e-12, err_msg=name)
    q.save(tmp_path / "v2.npz")  # written as version 2, and that reads back bit for bit
    r = Policy.load(tmp_path / "v2.npz")
    np.testing.assert_array_equal(r.query_batch(Q).attractor, q.query_batch(Q).attractor)


def _replace_member(src, dst, name, payload, compress=zipfile.ZIP_STORED):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for info in zin.infolist():
            if info.filename == name:
                zout.writestr(zipfile.ZipInfo(name), payload, compress_type=compress)
            else:
                zout.writestr(info, zin.read(info.filename))


def _npy_header(shape):
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": shape})
    return buf.getvalue()


def test_size_claims_are_checked_before_allocation(policy, tmp_path):
    """A 2 KiB member whose .npy header claims 10¹⁰ rows, and a header claiming 10¹⁰ points, are refused
    with ModelFileError; nothing near their claimed size is allocated."""
    path = tmp_path / "p.npz"
    policy.save(path)
    _replace_member(path, tmp_path / "rows.npz", "X.npy", _npy_header((10**10, 3)) + bytes(2048))
    assert (tmp_path / "rows.npz").stat().st_size < 64 * 1024
    _rewrite(path, tmp_path / "n.npz", header_change=lambda h: h["arrays"]["X"].__setitem__(1, [10**10, 3]))
    tracemalloc.start()
    try:
        with pytest.raises(ModelFileError, match=r"shape \(10000000000, 3\)"):
            Policy.load(tmp_path / "rows.npz")
        with pytest.raises(ModelFileError, match="claims 10000000000 points"):
            Policy.load(tmp_path / "n.npz")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 16 * 2**20


def test_compressed_members_are_refused_without_expanding_them(policy, tmp_path):
    """A member compressed to ~256 KiB that would expand to 256 MiB (a zip bomb) is refused unread."""
    path = tmp_path / "p.npz"
    policy.save(path)
    n = policy.size
    zeros = np.zeros((n, 3)).tobytes()
    _replace_member(path, tmp_path / "deflated.npz", "X.npy", _npy_header((n, 3)) + zeros, zipfile.ZIP_DEFLATED)
    with pytest.raises(ModelFileError, match="compressed members"):
        Policy.load(tmp_path / "deflated.npz")
    bomb = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path) as zin, zipfile.ZipFile(bomb, "w") as zout:
        for info in zin.infolist():
            if info.filename != "X.npy":
                zout.writestr(info, zin.read(info.filename))
        member = zipfile.ZipInfo("X.npy")
        member.compress_type = zipfile.ZIP_DEFLATED
        with zout.open(member, "w", force_zip64=True) as fh:  # streamed: the 256 MiB is never in memory
            fh.write(_npy_header((n, 3)))
            chunk = bytes(2**24)
            for _ in range(2**28 // 2**24):
                fh.write(chunk)
    assert bomb.stat().st_size < 2 * 2**20
    tracemalloc.start()
    try:
        with pytest.raises(ModelFileError):
            Policy.load(bomb)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 16 * 2**20


_WRITER = """
import sys, numpy as np
sys.path.insert(0, {root!r})
from ilosa import Policy
from tests.ilosa.conftest import curve
demos = [curve(T=150, seed=s) for s in range(3)]
p = Policy.from_demonstrations(demos, train=False)
rng = np.random.default_rng(0)
for i in range(20):
    p.correct(demos[0][i] + (0.4 if i % 2 else 0.01), rng.normal(scale=0.003, size=3))
p.save({path!r})
Q = np.vstack(demos)[::7] + 0.02
b = p.query_batch(Q)
np.savez({out!r}, Q=Q, attractor=b.attractor, stiffness=b.stiffness, variance=b.variance)
"""


def test_a_file_written_with_other_blas_threads_reads_back_bit_identical(tmp_path):
    """The writer runs OpenBLAS on one thread, this process on its default: the rebuild repeats the writer's
    thread count, so the loaded policy answers bit for bit what the writer's did, when it answers on the
    writer's thread count too.

    Bit-identity is asserted only where it is guaranteed: the same kernel running the same calls on the same
    thread count. A batch query on this process's default thread count may split its products differently
    (measured: 4 of 195 attractor elements differ by 1 ulp under OpenBLAS's Haswell kernel on 2 threads), so
    that one is held to round-off, not to the bit.
    """
    import os
    import subprocess
    import sys
    from pathlib import Path

    from ilosa.lapack import blas_threads, using_blas_threads

    root = str(Path(__file__).resolve().parents[2])
    path, out = tmp_path / "w.npz", tmp_path / "answers.npz"
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONPATH=root)
    subprocess.run([sys.executable, "-c", _WRITER.format(root=root, path=str(path), out=str(out))], env=env,
                   check=True, timeout=300)
    q = Policy.load(path)
    with np.load(out) as ref:
        with using_blas_threads({name: 1 for name in blas_threads()}):
            same = q.query_batch(ref["Q"])
        default = q.query_batch(ref["Q"])
        for name in ("attractor", "stiffness", "variance"):
            np.testing.assert_array_equal(getattr(same, name), ref[name], err_msg=name)
            scale = np.abs(ref[name]).max()
            np.testing.assert_allclose(getattr(default, name), ref[name], rtol=0, atol=1e-12 * scale, err_msg=name)
