"""Suite-wide test settings: how pytest-xdist's workers share the tests.

The suite runs in worker processes (``addopts`` in pyproject.toml, ``-n auto --dist loadgroup``), two per core
(:func:`pytest_xdist_auto_num_workers`): most of the suite's time is spent waiting on real processes (sessions
on loopback, a simulator's clock), so a worker per core would leave the cores idle. A test file
is one group, so it stays on one worker and its module-scoped fixtures (a session, a plant, a recording)
run once; files that share a session-scoped fixture carry one ``xdist_group`` mark of their own (for
example ``whiteboard``: the in-process run of a seed and the same seed through the real processes).
"""

import pytest


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::", 1)[0]))


#: xdist workers per core for ``-n auto``; at most MAX_WORKERS (the suite's sessions are 3-5 processes each)
WORKERS_PER_CORE, MAX_WORKERS = 2, 4


def pytest_xdist_auto_num_workers(config):
    import os

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(MAX_WORKERS, WORKERS_PER_CORE * cores))
