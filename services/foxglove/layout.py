"""The Foxglove layout shipped as ``deploy/foxglove-layout.json``, written with ``foxglove.layouts``.

A 3D panel (the scene of :mod:`services.foxglove.scene`, seen from the front-left, following ``world``), plots of the
normalised variance, the commanded stiffness and the feedback, the event log, the Service Call panels for a
teaching session and two Teleop panels publishing ``geometry_msgs/Twist`` on ``/cmd_vel`` (``ilosa viz`` maps it
to ``teleop/feedback``): up/down is ±x in the first and ±z in the second, left/right ±y in both, each a
deflection of :data:`TELEOP_DEFLECTION`. ``python -m services.foxglove.layout [--robot R] > deploy/foxglove-layout.json`` writes it
(``foxglove-sdk`` 0.30.3, ``python/foxglove-sdk/python/foxglove/layouts/__init__.py`` at
foxglove/foxglove-sdk ca8a1ced); a test keeps the shipped file equal to this.
"""

from __future__ import annotations

import argparse
import json

import foxglove.layouts as fl

from ..keys import Keys
from .live import SERVICES
from .scene import WORLD


#: the Teleop panel's deflection: a button is all or nothing, like a key, so it publishes a tenth of full scale
#: (above the 0.05 dead band): 4 mm a message with viz's SpaceNavigator scaling (0.04 m), 8 cm/s while held at 20 Hz
TELEOP_DEFLECTION = 0.1


def layout(robot: str = "panda") -> fl.Layout:
    k = Keys(robot)

    def q(key: str) -> str:  # a topic without a leading slash is quoted in a message path
        return json.dumps(key)

    def plot(title: str, *paths: tuple[str, str]) -> fl.SplitItem:
        return fl.SplitItem(content=fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=v, label=label, timestamp_method="receiveTime") for v, label in paths])))

    three_d = fl.ThreeDeePanel(title="ILoSA", config=fl.ThreeDeeConfig(
        follow_tf=WORLD,
        camera_state=fl.ThreeDeeCameraState(distance=2.0, perspective=True, phi=60.0, theta_offset=-135.0,
                                            target=(0.4, 0.0, 0.3), target_offset=(0.0, 0.0, 0.0), fovy=45.0),
        layers={"grid": fl.BaseRendererGridLayerSettings(frame_id=WORLD, size=2.0, divisions=20)},
        topics={t: fl.BaseRendererSceneUpdateTopicSettings(visible=True)
                for t in ("/viz/robot", "/viz/command", "/viz/gripper", "/viz/demos",
                          "/viz/field")}))
    plots = fl.SplitContainer(direction="column", items=[
        plot("normalised variance", (f"{q(k.policy_status)}.variance", "variance")),
        plot("stiffness [N/m]", *((f"{q(k.cmd_impedance)}.stiffness[{i}]", f"K{a}") for i, a in enumerate("xyz"))),
        plot("feedback [m]", *((f"{q(k.teleop_feedback)}.translation[{i}]", f"Δ{a}") for i, a in enumerate("xyz"))),
    ])
    services = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=fl.ServiceCallPanel(title=verb, config=fl.ServiceCallConfig(
            service_name=verb, request_payload="{}", button_text=verb))) for verb in SERVICES])
    def teleop_panel(title: str, up_down: str) -> fl.TeleopPanel:
        v = TELEOP_DEFLECTION
        return fl.TeleopPanel(title=title, config=fl.TeleopConfig(
            topic="/cmd_vel", publish_rate=20.0,
            up_button=fl.TeleopButton(field=up_down, value=v),
            down_button=fl.TeleopButton(field=up_down, value=-v),
            left_button=fl.TeleopButton(field="linear-y", value=v),
            right_button=fl.TeleopButton(field="linear-y", value=-v)))

    # the panel has four arrows: one panel for x (up/down) and y, one for z (the unplug task's pull) and y
    teleop = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=teleop_panel("teleop x / y", "linear-x")),
        fl.SplitItem(content=teleop_panel("teleop z / y", "linear-z"))])
    log = fl.LogPanel(title="events", config=fl.LogConfig(topic_to_render="/viz/log"))
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=3, content=three_d), fl.SplitItem(proportion=1, content=log)])),
        fl.SplitItem(proportion=2, content=plots),
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=3, content=services), fl.SplitItem(proportion=2, content=teleop)])),
    ]))


def layout_text(robot: str = "panda") -> str:
    """The layout as indented JSON text (what the shipped file holds), ending in a newline."""
    return json.dumps(json.loads(layout(robot).to_json()), indent=2, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.foxglove.layout", description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", default="panda")
    args = ap.parse_args(argv)
    print(layout_text(args.robot), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
