"""Stale flaps of a real bridge against the fake arm, per joint-topic rate: ``python -m tests.ros2_bridge.freshness_runs``.

Issue #25 item 5 asks for 0 ``state_stale`` flaps in 8 runs at load <= 8 with a 30 Hz and a 1 kHz joint topic.
This is the measurement (a script, not a test: it runs for minutes, and what it measures depends on the
machine's load, which a test must not). Each run starts a :class:`tests.ros2_bridge.fake_arm.FakeArm` whose
``/joint_states`` goes out at ``--rates`` (30 Hz as franka_ros's joint_state_publisher, 1 kHz as a ros2_control
joint_state_broadcaster), the bridge as a real process with the ``human_friendly`` profile, the joint topic's
``rate_hz`` set to that rate (as the shipped profiles give it) and the default ``--max-state-age`` (50 ms), and a
policy that resumes the bridge and then answers every state with a hold-still command, so that the bridge
forwards and a stale topic would show as a ``state_stale`` hold. A flap is one ``safe_hold_entered`` whose reason
is ``state_stale`` in the bridge's log, counted over ``--seconds`` of forwarding. It prints one JSON line per run
(rate, run, flaps, the first few stale reasons, the 1-minute load average before and after) and a summary. The arm
runs in a process of its own (``python -m tests.ros2_bridge.fake_arm``).

Everything is on 127.0.0.1 with multicast scouting off; every process is ended by its handle; every wait is bounded.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from services.ros2_bridge import profiles
from services.session import Node, SessionOptions

from .conftest import Proc, endpoint, free_port
from tests.polling import wait_for



def profile_file(folder: Path, joint_rate_hz: float) -> Path:
    """The shipped human_friendly profile with ``joint_states`` at ``joint_rate_hz``."""
    raw = json.loads(profiles.resources.files("services.ros2_bridge").joinpath("profiles", "human_friendly.json")
                     .read_text())
    raw["state"]["joint_states"]["rate_hz"] = float(joint_rate_hz)
    path = folder / f"hf_{int(joint_rate_hz)}.json"
    path.write_text(json.dumps(raw))
    return path


def _wall(line: str) -> float:
    """The wall clock [s] of a log line that starts with logging's ``2026-12-25 02:46:25,316``; nan if not."""
    import datetime

    try:
        return datetime.datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()
    except ValueError:
        return float("nan")


def one_run(rate_hz: float, seconds: float, folder: Path, arm_realtime: int = 0, recheck_s: float = 0.002) -> dict:
    ports = [free_port() for _ in range(3)]
    load0 = os.getloadavg()[0]
    arm = Proc(["-m", "tests.ros2_bridge.fake_arm", "--port", str(ports[0]), "--joint-rate", str(rate_hz),
                "--seconds", str(seconds + 240.0), "--realtime", str(arm_realtime)])  # a process of its own: no GIL shared with the policy
    wait_for(lambda: "ready" in arm.lines, 120.0, "the fake arm")
    bridge = Proc(["-m", "services.ros2_bridge", "--insecure-loopback", "--profile", str(profile_file(folder, rate_hz)),
                   "--listen", endpoint(ports[1]), "--connect", endpoint(ports[0]),
                   "--stale-recheck", str(recheck_s)])
    policy = Node("policy", SessionOptions(listen=(endpoint(ports[2]),), connect=(endpoint(ports[1]),)))
    keys = policy.keys
    cmd = policy.sender(keys.cmd_impedance, "impedance")
    latest: list[dict] = []
    closing = []

    def answer(_k, st: dict) -> None:
        latest[:] = [st]
        if closing:
            return
        cmd.send({"t": st["t"], "state_seq": st["seq"], "mode": "impedance", "attractor": np.asarray(st["tcp_pos"]),
                  "attractor_quat": None, "stiffness": np.full(3, 300.0), "nullspace_q": None,
                  "nullspace_stiffness": 0.0})

    policy.subscribe(keys.state, "state", answer)
    counters: dict = {}
    policy.subscribe(keys.plant_status, "plant_status", lambda _k, m: counters.update(m.get("counters") or {}))
    try:
        def resumed():
            try:
                return policy.request(keys.plant_ctl("resume"), timeout=10.0).get("ok")
            except ConnectionError:
                return False
        wait_for(resumed, 120.0, "the bridge answering plant/ctl/resume", step=0.5)
        wait_for(lambda: latest and not latest[0]["safe_hold"], 120.0, "the bridge forwarding")
        start = len(bridge.err)
        w0 = time.time()
        time.sleep(seconds)  # the measurement window: the bridge and the arm run on their own clocks
        w1 = time.time()
        window = bridge.err[start:]
        arm.stop()  # it prints its own stalls (loop iterations more than fake_arm.STALL_S apart)
        stalls, realtime = [], "?"
        for line in arm.lines:
            if line.startswith("{"):
                summary = json.loads(line)
                stalls = [(w, g) for w, g in summary.get("stalls", []) if w0 <= w <= w1]
                realtime = summary.get("realtime", "?")
        flap_times = [_wall(line) for line in window if "safe_hold_entered" in line and "state_stale" in line]
        # a flap the arm caused: within 0.1 s after the end of one of its stalls of 40 ms or more
        by_arm = sum(1 for t in flap_times if any(g >= 0.04 and w - 0.01 <= t <= w + 0.1 for w, g in stalls))
        flaps = sum(1 for line in window if "safe_hold_entered" in line and "state_stale" in line)
        other = sorted({line.split("safe_hold_entered: ", 1)[1].split(":", 1)[0] for line in window
                        if "safe_hold_entered: " in line} - {"state_stale"})
        stale = [line.split("safe_hold_entered: ", 1)[1][:120] for line in window
                 if "safe_hold_entered" in line and "state_stale" in line]
        by_topic: dict[str, int] = {}
        for s in stale:  # "state_stale: <topic> <age> ms old > <limit> ms"
            topic = s.split(": ", 1)[1].split(" ", 1)[0]
            by_topic[topic] = by_topic.get(topic, 0) + 1
        return {"rate_hz": rate_hz, "flaps": flaps, "by_topic": by_topic, "other_holds": other, "first_flaps": stale[:3],
                "seconds": seconds, "arm_stalls_over_50ms": sum(1 for _, g in stalls if g > 0.05),
                "arm_max_stall_ms": round(1e3 * max((g for _, g in stalls), default=0.0), 1),
                "flaps_after_an_arm_stall": by_arm,
                "bridge_overruns": counters.get("overruns"), "bridge_ticks": counters.get("ticks"),
                "stale_rechecks": counters.get("stale_rechecks"), "stale_cleared": counters.get("stale_cleared"),
                "arm_realtime": realtime, "recheck_s": recheck_s,
                "superseded": {k: v for k, v in counters.items() if k.startswith("superseded_")},
                "load_before": round(load0, 2), "load_after": round(os.getloadavg()[0], 2)}
    finally:
        closing.append(True)
        policy.close()
        bridge.stop()
        arm.stop()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.ros2_bridge.freshness_runs", description=__doc__.split("\n")[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[30.0, 1000.0], help="joint topic rates [Hz]")
    ap.add_argument("--runs", type=int, default=8, help="runs per rate (default %(default)s)")
    ap.add_argument("--seconds", type=float, default=10.0, help="forwarding time measured per run [s]")
    ap.add_argument("--arm-realtime", type=int, default=10, metavar="PRIO",
                    help="the fake arm under SCHED_FIFO at this priority, as a robot's controller runs; 0: the "
                         "default scheduler, where on a loaded machine the arm itself falls silent (default %(default)s)")
    ap.add_argument("--recheck", type=float, default=0.002, help="the bridge's --stale-recheck [s] (default %(default)s)")
    args = ap.parse_args(argv)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for rate in args.rates:
            for run in range(args.runs):
                r = {"run": run, **one_run(rate, args.seconds, Path(tmp), args.arm_realtime, args.recheck)}
                results.append(r)
                print(json.dumps(r), flush=True)
    for rate in args.rates:
        rs = [r for r in results if r["rate_hz"] == rate]
        print(json.dumps({"rate_hz": rate, "runs": len(rs), "flaps": [r["flaps"] for r in rs],
                          "joint_states_flaps": [r["by_topic"].get("joint_states", 0) for r in rs],
                          "load": [min(r["load_before"] for r in rs), max(r["load_after"] for r in rs)]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
