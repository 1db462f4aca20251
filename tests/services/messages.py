"""One valid example message of every kind (used by the schema and malformed-input tests)."""

VALID = {
    "state": dict(seq=3, t=1.5, tcp_pos=[0.4, 0.0, 0.3], tcp_quat=[0.0, 1.0, 0.0, 0.0], twist=[0.0] * 6,
                  q=[0.0] * 7, dq=[0.0] * 7, f_ext=[0.0, 0.0, 1.0], mode="impedance", safe_hold=False,
                  hold_reason="", scene="unplug", clock="lockstep", task={"plug_seated": True, "goal": [0.5, 0.1, 0.3]}),
    "impedance": dict(seq=4, t=1.5, state_seq=3, mode="impedance", attractor=[0.41, 0.0, 0.3],
                      attractor_quat=None, stiffness=[600.0, 600.0, 600.0], nullspace_q=None,
                      nullspace_stiffness=0.0),
    "feedback": dict(seq=0, t=1.5, state_seq=3, translation=[0.0, 0.0, 0.02], rotation=[0.0, 0.0, 0.0],
                     source="scripted", buttons_seq=-1),
    "buttons": dict(seq=0, t=1.5, state_seq=3, buttons=1, event="goal", source="device"),
    "teleop_status": dict(seq=0, t=0.0, device="hidraw:/dev/hidraw0", connected=True, detail="", counters={}),
    "hand": dict(seq=0, t=0.0, state_seq=-1, active=True, target=[0.4, 0.0, 0.3], stiffness=1000.0,
                 damping=60.0, action="none"),
    "policy_status": dict(seq=0, t=0.0, mode="executing", n_points=10, n_corrections=3, n_appended=1,
                          rate_hz=100.0, overruns=0, variance=0.1, hyperparameters={"noise": 1e-4},
                          counters={"ticks": 5}),
    "plant_status": dict(seq=0, t=0.0, safe_hold=False, hold_reason="", scene="unplug", clock="realtime",
                         rtf=20.0, counters={}),
    "event": dict(seq=0, t=0.0, source="policy", name="trained", detail={"n_points": 10}),
    "metrics": dict(seq=0, t=0.0, values={"goal_error_m": 0.01}),
}

#: the command handler's rules as every backend shows them (services.plant.arm.ArmService, run by the simulator's
#: plant service, the ROS 2 bridge and the Franka backend alike): provocation -> (the hold reason's code, the
#: plant_status counter that counts it). tests/services/test_plant_arm.py provokes each on the simulator,
#: tests/ros2_bridge/test_bridge_process.py on the ROS 2 bridge, tests/franka/test_fci_faults.py on FCI.
HANDLER_RULES = {
    "malformed command": ("command_invalid", "commands_invalid"),
    "NaN attractor": ("command_invalid", "commands_invalid"),
    "policy stopped": ("policy_lost", "policy_lost"),
}
#: a malformed ``impedance`` payload (not msgpack of the schema)
MALFORMED = b"\x93not an impedance message"


def nan_attractor(state_seq: int = 0) -> dict:
    """An ``impedance`` message whose attractor is NaN (msgpack it: the schema refuses it)."""
    good = {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in VALID["impedance"].items()}
    return {**good, "v": 1, "state_seq": state_seq, "attractor": [float("nan"), 0.0, 0.5]}
