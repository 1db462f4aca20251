"""The 20-seed distribution check (services/experiments/distributions.py): the rule of ``compare`` on synthetic
run folders whose means, spreads and counts are set by construction, its exit codes on bad input, and the
``run`` verb's seeds, files and resumption with a stand-in experiment (no session is started)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ilosa.errors import ConfigError
from services.experiments import distributions as dist

SEEDS = range(20)
ROOT = Path(__file__).resolve().parents[2]


def write_folder(root, name, values: dict, experiment="insert"):
    """``root/name/<experiment>/seed-<k>.json`` for k in SEEDS, metric m of seed k = values[m][k]."""
    folder = root / name
    (folder / experiment).mkdir(parents=True)
    for k in SEEDS:
        doc = {"experiment": experiment, "seed": k, "commit": "x" * 40, "dirty": False, "wall_s": 1.0,
               "metrics": {m: (v[k] if not isinstance(v[k], np.generic) else v[k].item()) for m, v in values.items()}}
        (folder / experiment / f"seed-{k}.json").write_text(json.dumps(doc))
    return folder


@pytest.fixture
def before_values():
    rng = np.random.default_rng(7)
    err = rng.normal(3e-3, 1.4e-3, 20)
    return {"goal_error_m": err.tolist(), "total_time_s": rng.normal(27.0, 4.8, 20).tolist(),
            "success": [True] * 18 + [False] * 2, "n_points": [50] * 20}


def compare_main(tmp_path, before, after, capsys):
    b = write_folder(tmp_path, "before", before)
    a = write_folder(tmp_path, "after", after)
    code = dist.main(["compare", str(b), str(a)])
    out = capsys.readouterr()
    return code, out.out, out.err


def line_of(out, metric):
    (line,) = [s for s in out.splitlines() if s.strip().startswith(f"{metric}:")]
    return line


def test_the_same_runs_agree_and_are_all_equal(tmp_path, before_values, capsys):
    code, out, err = compare_main(tmp_path, before_values, before_values, capsys)
    assert code == 0 and err == ""
    assert "runs equal in every metric: 20/20 to 1e-09, 20/20 to 1e-06" in out
    assert out.splitlines()[-1] == "every metric agrees"


def test_the_same_distribution_on_other_seeds_agrees_though_no_run_is_equal(tmp_path, before_values, capsys):
    # the runs dealt to other seeds: the same mean and spread exactly, every run different (a chaotic change)
    perm = np.roll(np.arange(20), 7)
    after = {m: [v[i] for i in perm] for m, v in before_values.items()}
    after["goal_error_m"] = [x * (1 + 1e-7) for x in after["goal_error_m"]]
    code, out, _ = compare_main(tmp_path, before_values, after, capsys)
    assert code == 0
    assert "0/20 to 1e-09, 0/20 to 1e-06" in out
    assert line_of(out, "goal_error_m").endswith("agrees")


@pytest.mark.parametrize("shift_in_sd, agrees", [(0.9, True), (1.1, False)])
def test_a_mean_shifted_by_more_than_the_spread_differs(tmp_path, before_values, capsys, shift_in_sd, agrees):
    t = np.asarray(before_values["total_time_s"])
    sd = t.std(ddof=1)
    after = {**before_values, "total_time_s": (t + shift_in_sd * sd).tolist()}  # same spread, mean moved
    code, out, _ = compare_main(tmp_path, before_values, after, capsys)
    line = line_of(out, "total_time_s")
    assert f"|Δmean| = {shift_in_sd:.3g} sd, sd ratio 1" in line
    assert line.endswith("agrees" if agrees else "DIFFERS")
    assert code == (0 if agrees else 1)
    assert line_of(out, "goal_error_m").endswith("agrees")  # the others are untouched


@pytest.mark.parametrize("factor, agrees", [(1.9, True), (2.1, False), (1 / 2.1, False)])
def test_a_spread_changed_by_more_than_a_factor_2_differs(tmp_path, before_values, capsys, factor, agrees):
    e = np.asarray(before_values["goal_error_m"])
    after = {**before_values, "goal_error_m": (e.mean() + factor * (e - e.mean())).tolist()}  # same mean
    code, out, _ = compare_main(tmp_path, before_values, after, capsys)
    assert line_of(out, "goal_error_m").endswith("agrees" if agrees else "DIFFERS")
    assert code == (0 if agrees else 1)


@pytest.mark.parametrize("failures, agrees", [(0, True), (4, True), (5, False)])
def test_a_count_may_move_by_two_of_twenty(tmp_path, before_values, capsys, failures, agrees):
    after = {**before_values, "success": [True] * (20 - failures) + [False] * failures}  # before: 18 of 20
    code, out, _ = compare_main(tmp_path, before_values, after, capsys)
    line = line_of(out, "success")
    assert f"count 18/20 → {20 - failures}/20 (|Δ| {abs(2 - failures)}, at most 2)" in line
    assert line.endswith("agrees" if agrees else "DIFFERS")
    assert code == (0 if agrees else 1)


def test_a_constant_metric_agrees_only_with_the_same_constant(tmp_path, before_values, capsys):
    code, _, _ = compare_main(tmp_path, before_values, {**before_values, "n_points": [51] * 20}, capsys)
    assert code == 1


def test_nulls_are_left_out_of_the_mean_and_counted(tmp_path, before_values, capsys):
    e = list(before_values["goal_error_m"])
    after = {**before_values, "goal_error_m": [None, None, None] + e[3:]}
    code, out, _ = compare_main(tmp_path, before_values, after, capsys)
    line = line_of(out, "goal_error_m")
    assert "null 0 → 3" in line and line.endswith("DIFFERS") and code == 1  # 3 of 20 runs lost their value
    assert "0/20 to 1e-06" not in out and "17/20 to 1e-06" in out


@pytest.mark.parametrize("damage", ["not json", "metrics", "seed", "nan", "missing metric", "empty", "no folder"])
def test_bad_input_is_one_line_and_exit_2(tmp_path, before_values, capsys, damage):
    b = write_folder(tmp_path, "before", before_values)
    a = write_folder(tmp_path, "after", before_values)
    f = a / "insert" / "seed-3.json"
    doc = json.loads(f.read_text())
    if damage == "not json":
        f.write_text('{"seed": 3, ')
    elif damage == "metrics":
        f.write_text(json.dumps({**doc, "metrics": [1, 2]}))
    elif damage == "seed":
        f.write_text(json.dumps({**doc, "seed": 4}))
    elif damage == "nan":
        f.write_text(json.dumps({**doc, "metrics": {**doc["metrics"], "total_time_s": float("nan")}}))
    elif damage == "missing metric":
        f.write_text(json.dumps({**doc, "metrics": {k: v for k, v in doc["metrics"].items() if k != "success"}}))
    elif damage == "empty":
        a = tmp_path / "empty"
        a.mkdir()
    else:
        a = tmp_path / "nowhere"
    code = dist.main(["compare", str(b), str(a)])
    out = capsys.readouterr()
    assert code == 2 and out.out == ""
    assert len(out.err.splitlines()) == 1 and out.err.startswith("distributions: ")
    assert "Traceback" not in out.err


def test_the_command_line_answers_bad_input_with_one_line(tmp_path, before_values):
    b = write_folder(tmp_path, "before", before_values)
    p = subprocess.run([sys.executable, "-m", "services.experiments.distributions", "compare", str(b),
                        str(tmp_path / "nowhere")], capture_output=True, text=True, timeout=120, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.strip().splitlines() == [f"distributions: {tmp_path / 'nowhere'} is not a folder"]


# -- run ----------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("text, seeds", [("0-19", list(range(20))), ("0,3,5", [0, 3, 5]), ("7", [7]),
                                         ("0-2,9, 1", [0, 1, 2, 9])])
def test_seed_ranges(text, seeds):
    assert dist.seeds_arg(text) == seeds


@pytest.mark.parametrize("text", ["a-b", "5-3", "-1", "1,,2", "0-", ""])
def test_bad_seed_ranges_name_the_bad_part(text):
    with pytest.raises(ConfigError, match="is not a seed"):
        dist.seeds_arg(text)


@pytest.mark.parametrize("n, moves", [(1, 1), (10, 1), (11, 2), (20, 2), (21, 3)])
def test_a_count_may_move_by_one_run_in_ten_rounded_up(n, moves):
    assert dist.count_tolerance(n) == moves


def test_run_writes_one_file_per_run_and_resumes(tmp_path, monkeypatch, capsys):
    calls = []

    def fake(seed):
        calls.append(seed)
        return {"x_m": 0.5 * seed, "ok": seed % 2 == 0, "maybe": None}

    monkeypatch.setattr(dist, "DISTRIBUTIONS", {"fake": dist.Distribution("fake", fake)})
    out = tmp_path / "out"
    assert dist.main(["run", "--experiments", "fake", "--seeds", "0-2", "--out", str(out)]) == 0
    assert calls == [0, 1, 2]
    doc = json.loads((out / "fake" / "seed-2.json").read_text())
    assert doc["experiment"] == "fake" and doc["seed"] == 2 and doc["metrics"] == {"x_m": 1.0, "ok": True,
                                                                                   "maybe": None}
    assert len(doc["commit"]) == 40 and isinstance(doc["dirty"], bool) and doc["wall_s"] >= 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 and lines[1].startswith('fake seed 1: {"x_m": 0.5, "ok": false')
    (out / "fake" / "seed-1.json").unlink()  # as if killed during seed 1: only it runs again
    assert dist.main(["run", "--experiments", "fake", "--seeds", "0-3", "--out", str(out)]) == 0
    assert calls == [0, 1, 2, 1, 3]
    assert sorted(p.name for p in (out / "fake").iterdir()) == [f"seed-{k}.json" for k in range(4)]
    # what run writes, compare reads: the folder against itself agrees run by run
    assert dist.main(["compare", str(out), str(out)]) == 0
    assert "4/4 to 1e-09" in capsys.readouterr().out


def test_run_refuses_an_unknown_experiment_with_one_line(tmp_path, capsys):
    assert dist.main(["run", "--experiments", "unplug", "--seeds", "0", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err == "distributions: unknown experiment 'unplug'; known: disturbance, insert\n"
    assert not any(tmp_path.iterdir())


def test_run_refuses_bad_seeds_with_one_line(tmp_path, capsys):
    assert dist.main(["run", "--seeds", "3-1", "--out", str(tmp_path)]) == 2
    assert len(capsys.readouterr().err.splitlines()) == 1
