"""The before/after metrics comparison finds a moved number, a missing key and a missing file, and skips wall time."""

import json

from services.experiments.compare_metrics import compare_trees, main


def write(folder, rel, doc):
    p = folder / rel / "metrics.json"
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(doc))


def test_equal_trees_pass_and_wall_time_is_skipped(tmp_path):
    write(tmp_path / "a", "unplug", {"runs": [{"goal_error_m": 0.0062, "wall_s": 12.0}], "ok": True})
    write(tmp_path / "b", "unplug", {"runs": [{"goal_error_m": 0.0062 + 1e-12, "wall_s": 40.5}], "ok": True})
    assert compare_trees(tmp_path / "a", tmp_path / "b", 1e-9) == (1, [])
    assert main([str(tmp_path / "a"), str(tmp_path / "b")]) == 0


def test_a_moved_number_a_missing_key_and_a_missing_file_are_reported(tmp_path):
    write(tmp_path / "a", "unplug", {"runs": [{"goal_error_m": 0.0062, "n": 3}], "extra": 1})
    write(tmp_path / "b", "unplug", {"runs": [{"goal_error_m": 0.0062 + 1e-8, "n": 3}]})
    write(tmp_path / "a", "box", {"x": 1})
    n, lines = compare_trees(tmp_path / "a", tmp_path / "b", 1e-9)
    assert n == 2
    assert any("box" in line and "missing" in line for line in lines)
    assert any("/runs[0]/goal_error_m" in line for line in lines)
    assert any("/extra: only in before" in line for line in lines)
    assert main([str(tmp_path / "a"), str(tmp_path / "b")]) == 1


def test_rounded_keeps_six_significant_digits_and_the_structure():
    import math

    from services.experiments.metrics import rounded

    doc = {"t": 4.029999999999681, "e": [0.006470165067889876, float("nan")], "n": 3, "ok": True, "s": "x"}
    r = rounded(doc)
    assert r["t"] == 4.03 and r["e"][0] == 0.00647017 and math.isnan(r["e"][1])
    assert r["n"] == 3 and r["ok"] is True and r["s"] == "x"
