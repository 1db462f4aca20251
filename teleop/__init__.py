"""Correction devices: a real 3Dconnexion SpaceNavigator/SpaceMouse (input devices only; the scripted
teachers are the experiments', in ``services/experiments/<task>/teacher.py``).

Pure device and mapping code; nothing here imports Zenoh (``services/device_teleop.py``
is the thin wrapper that publishes what these modules produce).

- :mod:`teleop.backend`: the events and the interface every device backend implements.
- :mod:`teleop.hidraw`: Linux ``/dev/hidrawN`` input reports and sysfs discovery.
- :mod:`teleop.spacenavd`: a client of the spacenavd daemon's UNIX socket.
- :mod:`teleop.device`: device spec strings and the reconnecting :class:`~teleop.device.Device`.
- :mod:`teleop.mapping`: raw axes to an attractor increment in the robot base frame, buttons to events.
"""
