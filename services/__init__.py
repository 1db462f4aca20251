"""The ILoSA processes: policy server, plant, teleop, logger, launcher, and the wire contract.

Services are thin: they decode a message, call the library (``ilosa``,
``sim_bridge``, ``teleop``), encode the answer and publish it.
"""
