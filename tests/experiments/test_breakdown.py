"""The unplug breakdown: seed ranges, and a summary whose parts add up (one short in-process session)."""

import pytest

from services.experiments.unplug.breakdown import breakdown, seeds_arg, summary


def test_seed_ranges_and_lists():
    assert seeds_arg("0-3") == [0, 1, 2, 3]
    assert seeds_arg("2,5-6") == [2, 5, 6]


@pytest.mark.slow
def test_the_parts_of_one_session_add_up():
    row = breakdown("unplug-multi", 0)
    assert row["success"]
    # every device message is either a pull (plug seated) or a push toward the goal
    assert row["pull_s"] + row["to_goal_s"] == pytest.approx(row["feedback_time_s"], abs=0.051)
    assert sum(row["per_round_s"]) == pytest.approx(row["feedback_time_s"], abs=0.051)
    # inputs are device messages plus goal labels; the goal label appends
    assert row["inputs"] == row["device_messages"] + row["goal_labels"]
    assert row["appended"] >= row["goal_labels"]
    assert row["data_efficiency"] == pytest.approx((row["inputs"] - row["appended"]) / row["inputs"], abs=1e-4)
    s = summary([row, row])
    assert s["runs"] == 2 and s["feedback_time_s"] == row["feedback_time_s"]
