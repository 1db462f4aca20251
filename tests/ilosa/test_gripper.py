"""The learned gripper (ilosa.gripper) against brute force: the nearest point in the kernel's metric, the
hysteresis rule written out as loops, corrections, and the policy file that keeps it."""

import json
import zipfile

import numpy as np
import pytest

from ilosa import Policy, PolicyConfig
from ilosa.errors import ConfigError, InputError, ModelFileError
from ilosa.gripper import GripperConfig, GripperModel
from ilosa.model_file import read_snapshot

from .conftest import curve

OPEN, HELD = 0.08, 0.05  # [m]: an open hand, and a hand holding a 5 cm block


def _brute_nearest(X, ell, x):
    """Index of the largest RBF k(x, X_i) = s² exp(−½ Σ ((x−X_i)/ℓ)²) by a loop (the release's index_max_k_star)."""
    best, best_k = -1, -np.inf
    for i, p in enumerate(X):
        k = 0.01 * np.exp(-0.5 * sum(((x[j] - p[j]) / ell[j]) ** 2 for j in range(3)))
        if k > best_k:
            best, best_k = i, k
    return best


def _brute_command(X, W, ell, x, closed, h, open_below):
    """The hysteresis rule of the module docstring as loops: switch only when the other state is nearer by h."""
    d = [np.sqrt(sum(((x[j] - p[j]) / ell[j]) ** 2 for j in range(3))) for p in X]
    state = [w < open_below for w in W]
    same = [i for i in range(len(X)) if state[i] == closed]
    other = [i for i in range(len(X)) if state[i] != closed]
    d_same = min((d[i] for i in same), default=np.inf)
    d_other = min((d[i] for i in other), default=np.inf)
    pool = other if d_other + h < d_same else same
    i = min(pool, key=lambda i: (d[i], i))
    return W[i]


def _pick_demo(T=80):
    """A pick-and-place-like path: open on the way to A, holding from A to B, open after B."""
    t = np.linspace(0.0, 1.0, T)
    X = np.c_[0.4 + 0.2 * t, 0.1 * np.sin(3 * t), 0.3 - 0.1 * np.sin(np.pi * t)]
    W = np.where((t > 0.3) & (t < 0.7), HELD, OPEN)
    return X, W


def test_target_is_the_point_of_largest_k_star():
    rng = np.random.default_rng(0)
    X, W = _pick_demo()
    ell = np.array([0.05, 0.12, 0.2])
    model = GripperModel(X, W, ell)
    for x in X[rng.integers(0, len(X), 20)] + rng.normal(scale=0.05, size=(20, 3)):
        assert model.target(x).width == W[_brute_nearest(X, ell, x)]


def test_command_follows_the_brute_force_hysteresis_rule():
    rng = np.random.default_rng(1)
    X, W = _pick_demo()
    ell = np.array([0.08, 0.08, 0.08])
    cfg = GripperConfig(hysteresis=0.3)
    model = GripperModel(X, W, ell, cfg)
    for x in X[rng.integers(0, len(X), 40)] + rng.normal(scale=0.03, size=(40, 3)):
        for closed in (False, True):
            got = model.command(x, closed)
            assert got.width == _brute_command(X, W, ell, x, closed, 0.3, OPEN - cfg.open_margin)
            assert got.closed == (got.width < OPEN - cfg.open_margin)


def test_hysteresis_stops_the_chatter_at_the_boundary():
    """A TCP jittering across the open/held boundary: the stateless rule flips often, the hysteresis once."""
    X = np.c_[np.linspace(0.0, 0.2, 21), np.zeros(21), np.zeros(21)]
    W = np.where(X[:, 0] < 0.1, OPEN, HELD)
    model = GripperModel(X, W, [0.05, 0.05, 0.05], GripperConfig(hysteresis=0.2))
    boundary = 0.095  # halfway between the last open point (0.09) and the first held one (0.10)
    path = boundary + 0.002 * np.sin(np.arange(200) * 0.7) + np.linspace(-0.01, 0.01, 200)
    stateless = [model.target([p, 0, 0]).closed for p in path]
    closed, states = False, []
    for p in path:
        closed = model.command([p, 0, 0], closed).closed
        states.append(closed)
    assert sum(a != b for a, b in zip(stateless, stateless[1:])) > 5
    assert sum(a != b for a, b in zip(states, states[1:])) == 1
    assert states[-1] is True


def test_zero_hysteresis_is_the_stateless_rule():
    X, W = _pick_demo()
    model = GripperModel(X, W, [0.1, 0.1, 0.1], GripperConfig(hysteresis=0.0))
    rng = np.random.default_rng(2)
    for x in X + rng.normal(scale=0.01, size=X.shape):
        assert model.command(x, True) == model.target(x) == model.command(x, False)


def test_a_correction_relabels_the_neighbourhood_and_switches_at_once():
    X, W = _pick_demo()
    ell = np.array([0.05, 0.05, 0.05])
    cfg = GripperConfig()
    model = GripperModel(X, W, ell, cfg)
    x = X[10] + 0.001  # on the open approach: ask for closed here
    assert model.command(x, False).closed is False
    new, changed = model.relabelled(x, True)
    d = np.linalg.norm((X - x) / ell, axis=1)
    expect = (d <= cfg.relabel_radius) & (W >= OPEN - cfg.open_margin)
    assert changed == int(expect.sum()) > 0
    np.testing.assert_array_equal(new.widths[:-1], np.where(expect, cfg.closed_width, W))
    np.testing.assert_array_equal(new.X[-1], x)
    assert new.widths[-1] == cfg.closed_width and new.m == model.m + 1
    assert new.command(x, False).closed is True  # whatever the hysteresis, the press takes effect where it was made
    assert model.widths[10] == OPEN  # the old model is untouched (immutable)
    back, _ = new.relabelled(x, False)
    assert back.command(x, True) == back.target(x) and back.target(x).width == cfg.open_width


@pytest.mark.parametrize("bad", [dict(open_width=-1.0), dict(hysteresis=float("nan")), dict(closed_width=0.08),
                                 dict(relabel_radius=0.1, hysteresis=0.2), dict(open_margin=True)])
def test_config_is_validated(bad):
    with pytest.raises(ConfigError):
        GripperConfig(**bad)


def test_bad_input_is_refused():
    X, W = _pick_demo()
    with pytest.raises(InputError):
        GripperModel(X, W[:-1], [0.1] * 3)
    with pytest.raises(InputError):
        GripperModel(X, W + 0.05, [0.1] * 3)  # over the stroke
    model = GripperModel(X, W, [0.1] * 3)
    with pytest.raises(InputError):
        model.target([np.nan, 0, 0])
    with pytest.raises(InputError):
        model.relabelled(X[0], "yes")


@pytest.fixture(scope="module")
def gripper_policy():
    X, W = _pick_demo(60)
    return Policy.from_demonstrations([X], config=PolicyConfig(n_restarts=0), train=False, gripper=[W])


def test_policy_learns_the_gripper_in_its_kernel_metric(gripper_policy):
    p = gripper_policy
    X, W = _pick_demo(60)
    np.testing.assert_array_equal(p.gripper.lengthscales, p.gp.lengthscales)
    for i in (0, 25, 59):
        assert p.gripper_command(X[i]).width == W[i]
    with pytest.raises(InputError):
        Policy.from_demonstrations([X], config=PolicyConfig(n_restarts=0), train=False, gripper=[W[:-2]])


def test_model_file_keeps_the_gripper_and_old_files_still_read(gripper_policy, tmp_path):
    p = Policy.from_snapshot(gripper_policy.to_snapshot())
    x = _pick_demo(60)[0][5]
    assert p.correct_gripper(x, True) > 0
    p.save(tmp_path / "g.npz")
    snap = read_snapshot(tmp_path / "g.npz")
    q = Policy.load(tmp_path / "g.npz")
    np.testing.assert_array_equal(q.gripper.X, p.gripper.X)
    np.testing.assert_array_equal(q.gripper.widths, p.gripper.widths)
    assert q.gripper.config == p.gripper.config and snap.gripper is not None
    # a policy without a gripper writes version 3 exactly as before, and reads back without one
    plain = Policy.from_demonstrations([curve(40)], config=PolicyConfig(n_restarts=0), train=False)
    plain.save(tmp_path / "plain.npz")
    header = json.loads(bytes(np.load(tmp_path / "plain.npz")["header"]).decode())
    assert header["version"] == 3 and "gripper" not in header
    assert set(zipfile.ZipFile(tmp_path / "plain.npz").namelist()) == {
        "header.npy", "X.npy", "Y.npy", "alpha.npy", "kernel.npy", "nullspace_mean.npy"}
    assert Policy.load(tmp_path / "plain.npz").gripper is None
    with pytest.raises(InputError):
        Policy.load(tmp_path / "plain.npz").gripper_command([0.4, 0, 0.3])


def test_a_changed_gripper_width_is_refused(gripper_policy, tmp_path):
    gripper_policy.save(tmp_path / "g.npz")
    data = dict(np.load(tmp_path / "g.npz"))
    data["gripper_widths"] = data["gripper_widths"].copy()
    data["gripper_widths"][0] = 0.0
    np.savez(tmp_path / "bad.npz", **data)
    with pytest.raises(ModelFileError, match="SHA-256"):
        Policy.load(tmp_path / "bad.npz")
