"""Real-robot plant backend: the ILoSA wire contract on one side, ROS 2 messages on Zenoh keys on the other.

The bridge subscribes the robot's state topics (CDR payloads on the keys of
``zenoh-bridge-ros2dds`` or ``rmw_zenoh``), publishes our ``state`` messages,
and turns the policy's ``impedance`` commands into the controller's topics
after :mod:`.safety` has checked them. No ROS installation is needed on our
side: :mod:`.cdr` (de)serialises messages with ``rosbags``.

Modules: :mod:`.cdr` (messages), :mod:`.rosnames` (keys), :mod:`.profiles`
(topic and type tables), :mod:`.safety` (pure command checks), :mod:`.ros_io`
(the ROS-side Zenoh entities), :mod:`.bridge` (the service and its CLI).
"""
