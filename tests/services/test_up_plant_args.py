"""``ilosa up`` hands the plant its command timeout and, with ``--viewer --load``, the model's demonstrations to draw."""

from __future__ import annotations

import argparse

from services.up import _plant_args, add_arguments


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(list(argv))


def test_cmd_timeout_reaches_the_plant_only_when_given():
    assert "--cmd-timeout" not in _plant_args(_args())
    argv = _plant_args(_args("--cmd-timeout", "0.2"))
    assert argv[argv.index("--cmd-timeout") + 1] == "0.2"


def test_the_viewer_draws_the_loaded_models_demonstrations(tmp_path):
    model = tmp_path / "taught.npz"
    model.write_bytes(b"")
    assert "--viewer-demos" not in _plant_args(_args("--viewer", "--load", str(model)))  # none beside it
    (tmp_path / "taught.npz.demos.npz").write_bytes(b"")
    argv = _plant_args(_args("--viewer", "--load", str(model)))
    assert argv[argv.index("--viewer-demos") + 1] == str(tmp_path / "taught.npz.demos.npz")
    assert "--viewer-demos" not in _plant_args(_args("--load", str(model)))  # no viewer, nothing to draw
