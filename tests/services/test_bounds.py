"""Physical bounds of the wire schemas: the hostile-valid messages the prober sent are refused, and the
largest values the baseline experiments sent still pass (so no valid session changes)."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from ilosa.errors import SchemaError
from services import schemas


def state(**kw):
    m = {"seq": 0, "t": 0.0, "tcp_pos": [0.4, 0.0, 0.3], "tcp_quat": [0.0, 1.0, 0.0, 0.0], "twist": [0.0] * 6,
         "q": [0.0] * 7, "dq": [0.0] * 7, "f_ext": [0.0] * 3, "mode": "hold", "safe_hold": False, "hold_reason": "",
         "scene": "unplug", "clock": "lockstep", "task": {}}
    return {**m, **kw}


def impedance(**kw):
    m = {"seq": 0, "t": 0.0, "state_seq": 0, "mode": "impedance", "attractor": [0.4, 0.0, 0.3],
         "attractor_quat": [0.0, 1.0, 0.0, 0.0], "stiffness": [500.0] * 3, "nullspace_q": [0.0] * 7,
         "nullspace_stiffness": 5.0}
    return {**m, **kw}


def hand(**kw):
    m = {"seq": 0, "t": 0.0, "state_seq": 0, "active": True, "target": [0.5, 0.0, 0.3], "stiffness": 4000.0,
         "damping": 200.0, "action": "none"}
    return {**m, **kw}


def wire(kind, msg):
    """Pack without validation, as a hostile sender would."""
    return msgpack.packb({"v": 1, **msg}, use_bin_type=True)


# the largest magnitudes /work/baseline's demo and experiments put on the wire (read from their MCAP files)
BASELINE_EXTREMES = [
    ("state", state(t=207.85, seq=20785, tcp_pos=[0.7106, 0.5272, 0.0121], q=[-3.085, 3.202, 0, 0, 0, 3.7, 0],
                    dq=[-4.98, 5.09, 0, 0, 0, 0, 0], twist=[-2.17, 3.73, 0, 0, 0, 0], f_ext=[-197.9, 590.9, 0],
                    tcp_quat=[0.0, 0.9999999999999991, 0.0, 0.0])),
    ("impedance", impedance(attractor=[-0.397, -0.305, 0.0084], stiffness=[2000.0000000000018] * 3,
                            nullspace_q=[-2.53, 2.80, 0, -3.07, 0, 3.75, 0], nullspace_stiffness=4.97)),
    ("hand", hand(target=[0.568, -0.155, 0.49], stiffness=4000.0, damping=200.0)),
    ("hand", hand(active=False, target=[0.0, 0.0, 0.0], stiffness=0.0, damping=0.0)),
]


@pytest.mark.parametrize("kind,msg", BASELINE_EXTREMES)
def test_what_the_experiments_send_stays_valid_and_unchanged(kind, msg):
    out = schemas.decode(kind, wire(kind, msg))
    for k, v in msg.items():
        assert np.array_equal(np.asarray(out[k]), np.asarray(v)), k  # passed on bit for bit, not renormalised


HOSTILE = [
    ("state", state(tcp_pos=[1e200, 0.0, 0.3])),
    ("state", state(tcp_pos=[0.4, 0.0, -5.0])),
    ("state", state(t=-1.0)),
    ("state", state(t=1.8e10)),
    ("state", state(seq=2**32)),
    ("state", state(tcp_quat=[1e300, 1e300, 0.0, 0.0])),
    ("state", state(tcp_quat=[0.0, 0.0, 0.0, 0.0])),
    ("state", state(tcp_quat=[0.5, 0.5, 0.0, 0.0])),  # norm 0.71: not a unit quaternion
    ("state", state(q=[100.0] + [0.0] * 6)),
    ("state", state(f_ext=[1e6, 0.0, 0.0])),
    ("impedance", impedance(attractor=[3.0, 0.0, 0.3])),
    ("impedance", impedance(attractor_quat=[1e308, 0.0, 0.0, 0.0])),
    ("impedance", impedance(attractor_quat=[0.0, 0.0, 0.0, 0.0])),
    ("impedance", impedance(stiffness=[1e9, 0.0, 0.0])),
    ("impedance", impedance(nullspace_stiffness=1e9)),
    ("impedance", impedance(state_seq=2**32)),
    ("hand", hand(target=[1e305, 0.0, 0.0])),
    ("hand", hand(stiffness=1e6)),
    ("feedback", {"seq": 0, "t": 0.0, "state_seq": 0, "translation": [2.0, 0, 0], "rotation": [0.0] * 3,
                  "source": "device", "buttons_seq": -1}),
]


@pytest.mark.parametrize("kind,msg", HOSTILE)
def test_hostile_but_well_typed_values_are_refused(kind, msg):
    with pytest.raises(SchemaError):
        schemas.decode(kind, wire(kind, msg))
    with pytest.raises(SchemaError):
        schemas.encode(kind, msg)


def test_a_quaternion_norm_is_computed_without_overflow():
    # entries are bounded before the norm is taken: the largest allowed ones give a finite norm
    big = [1.0 + schemas.QUAT_TOL] * 4
    with pytest.raises(SchemaError, match="unit quaternion"):
        schemas.decode("state", wire("state", state(tcp_quat=big)))
    assert math.isclose(math.sqrt(sum(v * v for v in big)), 2.02)
