"""A router outage never restarts motion by itself: the plant stays latched in ``policy_lost`` until resumed.

Real processes on 127.0.0.1 through one ``ilosa router`` (clients, multicast off): the simulated plant in
realtime and a policy server executing a saved model. The router is SIGKILLed and restarted on the same port.
The reliability report saw the arm move again 0.22 s after the router was back, with no operator step; now
the states come back, the commands come back, and the arm holds until ``plant/ctl/resume``.
"""

import os
import signal
import subprocess
import sys

import numpy as np

from services.launcher import free_ports
from services.session import Node, SessionOptions, session_argv

from .procs import Inbox, stop_all, wait_alive


def _start(module, *args, opts, log):
    argv = [sys.executable, "-m", module, *args, *session_argv(opts)]
    return subprocess.Popen(argv, stdout=open(log, "w"), stderr=subprocess.STDOUT,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})


def test_a_router_outage_leaves_the_plant_latched_until_resume(model_file, tmp_path):
    (port,) = free_ports(1)
    router_ep = f"tcp/127.0.0.1:{port}"
    client = SessionOptions(mode="client", connect=(router_ep,))
    router_opts = SessionOptions(mode="router", listen=(router_ep,))
    procs = [_start("services.router", opts=router_opts, log=tmp_path / "router.log")]
    try:
        procs.append(_start("services.plant", "--scene", "free", "--clock", "realtime",
                            opts=client, log=tmp_path / "plant.log"))
        procs.append(_start("services.policy.server", "--clock", "realtime", "--load", str(model_file),
                            "--execute", opts=client, log=tmp_path / "policy.log"))
        with Node("tester", client) as node:
            states = Inbox()
            node.subscribe(node.keys.state, "state", states)
            wait_alive(node, ["plant", "policy"])
            states.wait_for(lambda k, m: not m["safe_hold"], timeout=60)  # executing

            procs[0].send_signal(signal.SIGKILL)
            procs[0].wait(timeout=10)
            n_down = len(states.snapshot())
            procs[0] = _start("services.router", opts=router_opts, log=tmp_path / "router2.log")
            # states flow again through the new router, and the plant says it holds for the lost policy
            _, back = states.wait_for(lambda k, m: m["safe_hold"] and m["hold_reason"].startswith("policy_lost"),
                                      timeout=60, start=n_down)
            wait_alive(node, ["plant", "policy"])
            # 2 s of robot time with the policy back and commanding: still latched, and the arm stays put
            n_back = len(states.snapshot())
            _, later = states.wait_for(lambda k, m: m["t"] >= back["t"] + 2.0, timeout=60, start=n_back)
            window = [m for _, m in states.snapshot()[n_back:] if m["t"] <= later["t"]]
            assert window and all(m["safe_hold"] and m["hold_reason"].startswith("policy_lost") for m in window)
            assert max(np.linalg.norm(np.asarray(m["tcp_pos"]) - np.asarray(back["tcp_pos"])) for m in window) < 0.01
            # the operator's resume releases it: the policy's fresh commands move the arm again
            reply = node.request(node.keys.plant_ctl("resume"), timeout=10.0)
            assert reply.get("ok"), reply
            states.wait_for(lambda k, m: not m["safe_hold"], timeout=60, start=len(states.snapshot()))
    finally:
        stop_all(procs[::-1], timeout=15)
