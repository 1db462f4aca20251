"""The benchmark's baseline is the previous correction method, and ours gives its very numbers."""

import numpy as np

from ilosa import bench


def test_in_place_correction_equals_the_copy_on_append_method_bit_for_bit(rng):
    """Spreads and appends (past the factor buffer's first doubling): targets, dual weights and factor equal
    the previous method's, re-implemented in ilosa.bench as the benchmark's baseline."""
    p = bench.bench_policy(40)
    old = bench.CopyOnAppend(p)
    X = p.gp.X.copy()
    for i in range(120):
        x = X[i % 40] + (rng.choice([-1.0, 1.0], size=3) * 0.4 if i % 2 else rng.normal(scale=0.01, size=3))
        eps = rng.normal(scale=0.003, size=3)
        assert p.correct(x, eps).appended == old.correct(x, eps)
    assert p.size > 80 and p.gp.capacity > 80  # the buffer was reallocated at least once
    np.testing.assert_array_equal(p.gp.X, old.X)
    np.testing.assert_array_equal(p.gp.Y, old.Y)
    np.testing.assert_array_equal(p.gp.alpha, old.alpha)
    np.testing.assert_array_equal(p.gp.L, np.tril(old.L))


def test_tables_print_ours_beside_the_baselines():
    rows, mem = bench.run(sizes=(40, 80), n_query=20, n_sklearn=5, memory=False)
    text = bench.format_tables(rows, mem)
    assert [r["n"] for r in rows] == [40, 80]
    assert all(r["file_bytes"] < r["v1_bytes"] for r in rows) and all(r["appended"] > 0 for r in rows)
    for title in ("Query", "Correction", "Model file"):
        assert title in text
    assert text.count("\n|    40 |") == 3 and text.count("\n|    80 |") == 3
