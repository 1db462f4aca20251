"""Lockstep: what the policy sends in answer to a state reaches a participant that joined last (services.roster).

The plant starts time once it sees every participant's token; the policy may not have heard of the last one
yet. Here the logger joins last and is linked to the plant at once but to the policy only on the policy's next
connection retry (gossip off), so the plant starts time while no route from the policy to the logger exists.
A policy that acted on state 0 at once would send ``recording_started`` to nobody (the demo once recorded a
session without its demonstration this way, on a loaded machine).
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

from mcap.reader import make_reader

from services.launcher import free_ports
from services.session import Node, SessionOptions, session_argv

from ..polling import wait_for
from .procs import stop_all


def start(module: str, opts: SessionOptions, *args: str, log) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", module, *args, *session_argv(opts)],
                            stdout=open(log, "w"), stderr=subprocess.STDOUT)


def test_an_event_sent_at_time_zero_reaches_the_logger_that_joined_last(tmp_path):
    conf = tmp_path / "no_gossip.json5"
    conf.write_text(json.dumps({"scouting": {"gossip": {"enabled": False}}}))
    plant_ep, policy_ep, logger_ep, me_ep = (f"tcp/127.0.0.1:{p}" for p in free_ports(4))
    opts = lambda listen, *connect: SessionOptions(listen=(listen,), connect=connect, config_file=str(conf))
    procs = []
    node = None
    try:
        procs.append(start("services.plant", opts(plant_ep), "--scene", "free", "--clock", "lockstep",
                           "--participants", "policy,logger", "--rate", "100", "--data-dir", str(tmp_path),
                           log=tmp_path / "plant.log"))
        # the policy knows the logger's endpoint, but nothing listens there yet: it retries later (1 s and more)
        procs.append(start("services.policy.server", opts(policy_ep, plant_ep, logger_ep), "--clock", "lockstep",
                           "--rate", "100", "--data-dir", str(tmp_path), "--no-journal",
                           log=tmp_path / "policy.log"))
        node = Node("tester", opts(me_ep, plant_ep, policy_ep))
        alive: set[str] = set()
        lock = threading.Lock()

        def on_alive(key, up):
            with lock:
                (alive.add if up else alive.discard)(key.rsplit("/", 1)[-1])

        node.watch_liveliness(node.keys.alive_all, on_alive)
        wait_for(lambda: {"plant", "policy"} <= alive, 120.0, "plant and policy alive")
        states: list[dict] = []
        node.subscribe(node.keys.state, "state", lambda _k, m: states.append(m))
        buttons = node.sender(node.keys.teleop_buttons, "buttons", block=True)
        # the logger links to the plant only; the policy reaches it at its next retry
        procs.append(start("services.foxglove.logger", opts(logger_ep, plant_ep), "--lockstep", "--out",
                           str(tmp_path / "rec.mcap"), log=tmp_path / "logger.log"))
        first = wait_for(lambda: states[0] if states else None, 120.0, "state 0 (time started)")
        assert first["participants"] == "logger,policy"
        buttons.send({"t": first["t"], "state_seq": first["seq"], "buttons": 0, "event": "record",
                      "source": "scripted"})
        wait_for(lambda: any(s["mode"] == "kinesthetic" for s in states), 120.0, "the policy recording")
        time.sleep(0.5)  # the logger records what reached it (bounded: it is stopped below)
    finally:
        if node is not None:
            node.close()
        stop_all(procs[::-1], timeout=30)
    with open(tmp_path / "rec.mcap", "rb") as f:
        names = [json.loads(m.data)["name"] for _s, c, m in make_reader(f).iter_messages()
                 if c.topic.endswith("events/policy")]
    assert "recording_started" in names, (names, (tmp_path / "policy.log").read_text()[-2000:])
