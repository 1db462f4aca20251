"""Mapping: normalisation, dead band, axis map to the robot base frame, scaling, button events."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ilosa.errors import ConfigError
from services import schemas
from teleop.mapping import (BUTTON_EVENTS, MappingConfig, button_events, dead_band, format_axis_map, map_axes,
                            normalise, parse_axis_map, parse_button_role)

FULL = 350


def test_defaults_follow_the_reference():
    cfg = MappingConfig()
    assert cfg.translation_scale == 0.04 and cfg.dead_band == 0.05 and cfg.full_scale == 350.0
    assert cfg.rate_hz == 20.0 and cfg.period == pytest.approx(0.05)
    assert dict(cfg.button_roles) == {0: "goal", 1: "toggle", 2: "gripper"}


def test_full_deflection_is_four_centimetres_and_clipped_beyond():
    cfg = MappingConfig()
    # HID frame: -y is away from the user -> robot +x
    assert map_axes((0, -FULL, 0, 0, 0, 0), cfg).translation.tolist() == [0.04, 0.0, 0.0]
    assert map_axes((0, -3 * FULL, 0, 0, 0, 0), cfg).translation.tolist() == [0.04, 0.0, 0.0]
    assert map_axes((0, FULL / 2, 0, 0, 0, 0), cfg).translation.tolist() == [-0.02, 0.0, 0.0]


def test_default_axis_map_forward_left_up():
    cfg = MappingConfig()
    t = lambda axes: map_axes(axes, cfg).translation.tolist()  # noqa: E731
    assert t((0, -FULL, 0, 0, 0, 0)) == [0.04, 0.0, 0.0]   # push away      -> +x (forward)
    assert t((-FULL, 0, 0, 0, 0, 0)) == [0.0, 0.04, 0.0]   # push left      -> +y (left)
    assert t((0, 0, -FULL, 0, 0, 0)) == [0.0, 0.0, 0.04]   # lift the cap   -> +z (up)
    r = map_axes((0, 0, -FULL, 0, 0, 0), cfg).rotation
    assert r.tolist() == [0.0, 0.0, 0.0]
    # the change of frame is a proper rotation (det +1), so rotation vectors follow the same matrix
    m = np.zeros((3, 3))
    for i, (a, s) in enumerate(zip(cfg.axis_map[:3], cfg.axis_signs[:3])):
        m[i, a] = s
    assert np.linalg.det(m) == pytest.approx(1.0)
    for i, (a, s) in enumerate(zip(cfg.axis_map[3:], cfg.axis_signs[3:])):
        assert a - 3 == cfg.axis_map[i] and s == cfg.axis_signs[i]


def test_dead_band_is_a_threshold_on_the_normalised_value():
    u = normalise((0.049 * FULL, 0.05 * FULL, -0.049 * FULL, -0.06 * FULL, 0, FULL), FULL)
    assert dead_band(u, 0.05).tolist() == pytest.approx([0.0, 0.05, 0.0, -0.06, 0.0, 1.0])
    m = map_axes((17, 17, 17, 0, 0, 0), MappingConfig())  # 17/350 < 0.05
    assert m.translation.tolist() == [0.0, 0.0, 0.0]
    assert not any(math.copysign(1.0, v) < 0 for v in m.translation)  # no negative zeros


def test_rotation_scale_and_custom_axis_map():
    cfg = MappingConfig(axis_map=(0, 1, 2, 3, 4, 5), axis_signs=(1, 1, 1, 1, 1, -1), rotation_scale=0.5)
    m = map_axes((175, 0, 0, 0, 0, 350), cfg)
    assert m.translation.tolist() == [0.02, 0.0, 0.0] and m.rotation.tolist() == [0.0, 0.0, -0.5]


@pytest.mark.parametrize("kwargs, field", [
    ({"axis_map": (0, 0, 1, 2, 3, 4)}, "axis_map"),
    ({"axis_signs": (1, 1, 1, 1, 1, 0)}, "axis_signs"),
    ({"full_scale": 0.0}, "full_scale"),
    ({"dead_band": 1.0}, "dead_band"),
    ({"translation_scale": 2.0}, "translation_scale"),
    ({"rotation_scale": 4.0}, "rotation_scale"),
    ({"rate_hz": float("nan")}, "rate_hz"),
    ({"button_roles": ((0, "launch"),)}, "button_roles"),
    ({"button_roles": ((40, "goal"),)}, "button_roles"),
    ({"button_roles": ((0, "goal"), (0, "toggle"))}, "button_roles"),
])
def test_bad_values_name_the_field(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        MappingConfig(**kwargs)


def test_axis_map_text_round_trip_and_errors():
    cfg = MappingConfig()
    assert format_axis_map(cfg.axis_map, cfg.axis_signs) == "-y,-x,-z,-ry,-rx,-rz"
    assert parse_axis_map("y, x, -z, ry, rx, -rz") == ((1, 0, 2, 4, 3, 5), (1, 1, -1, 1, 1, -1))
    with pytest.raises(ConfigError, match="axis_map"):
        parse_axis_map("x,y,z")
    with pytest.raises(ConfigError, match="unknown"):
        parse_axis_map("x,y,w,rx,ry,rz")
    assert parse_button_role("2=record") == (2, "record")
    with pytest.raises(ConfigError):
        parse_button_role("goal")


def test_button_events_on_press_transitions_only():
    cfg = MappingConfig()
    assert button_events(0b00, 0b01, cfg) == ("goal",)
    assert button_events(0b01, 0b11, cfg) == ("toggle",)
    assert button_events(0b11, 0b10, cfg) == ()        # release
    assert button_events(0b00, 0b11, cfg) == ("goal", "toggle")
    assert button_events(0b00, 0b100, cfg) == ("gripper",)
    assert button_events(0b00, 0b1000, cfg) == ()      # a button without a role


def test_button_events_are_the_wire_s():
    assert set(BUTTON_EVENTS) == set(schemas.BUTTON_EVENTS) - {"none"}
