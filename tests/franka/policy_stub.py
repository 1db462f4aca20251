"""A stand-in policy process: answers every state with one fixed impedance command.

``python tests/franka/policy_stub.py DX DY DZ STIFFNESS --listen ... --connect ...``: the attractor is the
first TCP position it sees plus (DX, DY, DZ) [m], at the first orientation, STIFFNESS [N/m] on each axis.
It runs as the Node ``policy`` (so the plant sees its liveliness token) until killed.
"""

from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from services.session import Node, add_session_arguments, session_options_from_args  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("offset", type=float, nargs=3)
    parser.add_argument("stiffness", type=float)
    add_session_arguments(parser)
    args = parser.parse_args()
    node = Node("policy", session_options_from_args(args))
    cmd = node.sender(node.keys.cmd_impedance, "impedance")
    first: dict = {}

    def on_state(_key, st) -> None:
        if not first:
            first.update(pos=np.asarray(st["tcp_pos"]) + np.asarray(args.offset), quat=np.asarray(st["tcp_quat"]))
        cmd.send({"t": st["t"], "state_seq": st["seq"], "mode": "impedance", "attractor": first["pos"],
                  "attractor_quat": first["quat"], "stiffness": np.full(3, args.stiffness), "nullspace_q": None,
                  "nullspace_stiffness": 0.0})

    node.subscribe(node.keys.state, "state", on_state)
    threading.Event().wait()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
