"""A real Franka (Panda or FR3) through its own network protocol, FCI, with the official libfranka bindings.

``law`` (the simulator's impedance law on libfranka's arrays), ``loop`` (the 1 kHz torque thread),
``backend`` (the Zenoh side: state, the shared hold policy, status; ``ilosa plant --backend franka``),
``config`` (one frozen config), ``ctl`` (the operator's ``resume`` / ``recover`` / ``info``),
``simulator`` (franky-sim's FR3 on loopback, for tests and the bench), ``bench`` (loop-rate figures).
See the README section "A real Franka (FCI)".
"""
