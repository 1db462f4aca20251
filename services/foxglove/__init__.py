"""The Foxglove wing: everything that shows a session in Foxglove, live or recorded.

``logger`` (``ilosa logger``: the MCAP recording and the live metrics), ``channels`` (one JSON channel a key,
with its JSON Schema), ``live`` (``ilosa viz``: the WebSocket server, its services and teleop panel),
``gate`` (the door in front of it: Host and Origin checks), ``scene`` (the 3D scene's channels, shared by
the logger and the live server), ``scene_png`` (the same scene drawn headless), ``layout`` (the shipped
Foxglove layout) and ``mcap_sink`` (the crash-safe file the recording is written into).
"""
