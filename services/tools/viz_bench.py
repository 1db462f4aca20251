"""Cost of watching: the teaching session with and without ``ilosa viz`` and a connected Foxglove client.

``python -m services.tools.viz_bench [--runs N --clock realtime|lockstep]`` runs ``ilosa demo`` N times each way, in
alternation on the same machine: without the live server, and with ``--live`` plus a Foxglove WebSocket
client (``tests/viz/node/client.js``, ``@foxglove/ws-protocol``; ``npm ci`` there first) subscribed to every
channel. From each run's recording it reads the policy's final ``overruns`` (control ticks that missed their
period), the plant's real-time factor (median of ``plant/status.rtf``), the session outcome, and the messages
the client decoded, and prints one table, the baseline (no viz) beside the watched runs.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from ..keys import Keys
from ..launcher import free_ports

NODE_CLIENT = Path(__file__).resolve().parents[2] / "tests" / "viz" / "node" / "client.js"


def _client(port: int, stop: threading.Event, counts: dict) -> None:
    """Connect (retrying while the server comes up), subscribe to everything, count decoded messages."""
    node = shutil.which("node")
    while not stop.is_set():
        proc = subprocess.Popen([node, str(NODE_CLIENT), f"ws://127.0.0.1:{port}"], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, bufsize=1)
        subscribed = False
        for line in proc.stdout:
            ev = json.loads(line)
            if ev["ev"] == "advertise":
                topics = [c["topic"] for c in ev["channels"]]
                proc.stdin.write(json.dumps({"op": "subscribe", "topics": topics}) + "\n")
                proc.stdin.flush()
                subscribed = True
            elif ev["ev"] == "message":
                counts["messages"] = counts.get("messages", 0) + 1
            if stop.is_set():
                break
        proc.kill()
        proc.wait()
        if subscribed:
            return
        time.sleep(0.3)


def _from_recording(path: Path) -> dict:
    from mcap.reader import make_reader

    overruns, rtf = 0, []
    with open(path, "rb") as f:
        keys = Keys()
        for _s, ch, m in make_reader(f).iter_messages(topics=[keys.policy_status, keys.plant_status]):
            msg = json.loads(m.data)
            if ch.topic == keys.policy_status:
                overruns = max(overruns, int(msg["overruns"]))
            elif msg["rtf"] > 0:
                rtf.append(float(msg["rtf"]))
    return {"overruns": overruns, "rtf": statistics.median(rtf) if rtf else float("nan")}


def one(watched: bool, clock: str, folder: Path) -> dict:
    port = free_ports(1)[0]
    stop, counts = threading.Event(), {}
    thread = None
    if watched:
        thread = threading.Thread(target=_client, args=(port, stop, counts), daemon=True)
        thread.start()
    started = time.monotonic()
    # the demo as a person runs it (``ilosa demo``, with ``--live`` when watched); its metrics.json is the outcome
    argv = [sys.executable, "-m", "services.experiments.demo", "--out", str(folder), "--clock", clock]
    subprocess.run(argv + (["--live", str(port)] if watched else []), stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, check=False)
    wall = time.monotonic() - started
    try:
        m = json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError) as exc:
        raise RuntimeError(f"the demo wrote no metrics ({exc}): see {folder / 'logs'}") from None
    stop.set()
    if thread is not None:
        thread.join(timeout=10)
    return {**_from_recording(folder / "session.mcap"), "success": m["success"], "goal_error_m": m["goal_error_m"],
            "wall_s": wall, "client_messages": counts.get("messages", 0) if watched else 0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.tools.viz_bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--clock", default="realtime", choices=("realtime", "lockstep"))
    args = ap.parse_args(argv)
    if shutil.which("node") is None or not (NODE_CLIENT.parent / "node_modules").is_dir():
        print(f"viz_bench: needs node and 'npm ci' in {NODE_CLIENT.parent}")
        return 2
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.runs):
            for watched in (False, True):
                try:
                    r = one(watched, args.clock, Path(tmp) / f"{'viz' if watched else 'base'}{i}")
                except (RuntimeError, ConnectionError) as exc:  # a session that failed is a row, not a crash
                    r = {"failed": str(exc)[:120]}
                rows.append((watched, r))
    print(f"| run ({args.clock}) | viz + client | policy overruns | plant RTF (median) | success | goal error [m] "
          f"| wall [s] | client messages |")
    print("|---|---|---|---|---|---|---|---|")
    for i, (watched, r) in enumerate(rows):
        if "failed" in r:
            print(f"| {i // 2 + 1} | {'yes' if watched else 'no (baseline)'} | session failed: {r['failed']} "
                  "| | | | | |")
            continue
        print(f"| {i // 2 + 1} | {'yes' if watched else 'no (baseline)'} | {r['overruns']} | {r['rtf']:.3f} "
              f"| {r['success']} | {r['goal_error_m']:.4f} | {r['wall_s']:.1f} | {r['client_messages']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
