"""PolicyConfig defaults and validation."""

import json

import pytest

from ilosa import ConfigError, PolicyConfig


def test_defaults_follow_the_paper():
    c = PolicyConfig()
    assert (c.k_mean, c.k_max, c.k_min, c.delta_lim) == (600.0, 2000.0, 0.0, 0.04)
    assert (c.append_threshold, c.theta, c.max_stabilising_force, c.lookahead) == (0.4, 0.99, 10.0, 2)
    assert c.signal_variance_bounds == (5e-4, 0.04) and c.lengthscale_bounds == (0.025, 0.2)
    assert c.noise_variance_bounds == (1e-4, 5e-4) and c.n_restarts == 20
    assert c.correction_rule == "pseudoinverse" and c.goal_stiffness == c.k_max


@pytest.mark.parametrize("field,value", [
    ("k_mean", -1.0), ("k_max", -5.0), ("delta_lim", 0.0), ("append_threshold", 0.0),
    ("append_threshold", 1.0), ("theta", 1.5), ("max_stabilising_force", -1.0), ("lookahead", 0),
    ("n_restarts", -1), ("goal_stiffness", 1e5), ("signal_variance", 1.0), ("noise_variance", 1e-9),
    ("lengthscale", (0.1, 0.1)), ("lengthscale_bounds", (0.2, 0.1)), ("correction_rule", "magic"),
    ("feedback_mode", "none"), ("use_stabilisation", 1), ("k_mean", float("nan")), ("lookahead", 2.5),
])
def test_bad_values_name_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        PolicyConfig(**{field: value})


def test_error_is_a_value_error():
    with pytest.raises(ValueError):
        PolicyConfig(theta=-1)


def test_dict_round_trip_and_unknown_keys():
    c = PolicyConfig(k_max=4000.0, delta_lim=0.02, lengthscale=(0.05, 0.1, 0.2))
    d = json.loads(json.dumps(c.to_dict()))
    assert PolicyConfig.from_dict(d) == c
    with pytest.raises(ConfigError, match="unknown config keys.*kmean"):
        PolicyConfig.from_dict({"kmean": 600})


def test_frozen():
    with pytest.raises(AttributeError):
        PolicyConfig().k_mean = 1.0
