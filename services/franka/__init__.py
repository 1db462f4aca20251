"""A real Franka (Panda or FR3) through its own network protocol, FCI, with the official libfranka bindings.

``law`` (the simulator's impedance law on libfranka's arrays), ``loop`` (the 1 kHz torque thread),
``backend`` (the Zenoh side: state, hold policy, status), ``config`` (one frozen config), ``bench``
(loop-rate figures against franky-sim). See the README section "A real Franka (FCI)".
"""
