"""``python -m services.tools.fuzz --per-key N``: flood every subscribed key of a running system and check it survives.

Starts a plant (sim, ``free`` scene, realtime), a policy server (realtime, a small model loaded, mode
``trained``) and a logger as processes on loopback, then publishes on each of the ten keys they
subscribe to ``N`` messages of a seeded mix (:func:`messages`):

- *invalid*: random bytes, other msgpack types, wrong versions, missing, extra or mistyped fields,
  NaN and infinities, 1e200 positions, ``t < 0`` and ``t > 1.8e10``, ``seq >= 2**32``, zero and huge
  quaternions, over-long vectors and strings, deep maps and payloads over 64 KiB;
- *hostile but valid*: every field at its schema bound, in messages whose effect is benign for the arm
  (``hold`` commands, inactive hands, buttons that change no motion). Deciding who may send a valid
  command that moves the arm is the access-control list's job (``services/identity.py``), not the
  schema's.

The flood is paced: after every :data:`PACE_ROUNDS` rounds (a message on each key) the flooding session asks
each service a read-only control question and waits for its answer, which comes after the service has taken
everything sent before it. That bounds what waits on each link (~2 MB), so a put never waits long for a slow
receiver: Zenoh closes a link once a blocking put has waited ``wait_before_close`` (5 s), and what was queued on
it is lost. The transport can still close a link: a service starved past its lease (3 s,
``SessionOptions.lease_ms``) on a busy machine is taken for gone. That says nothing of the services' checks, so
the run watches the services' liveliness tokens from the flooding session and reports each loss
(``links_lost``); such a run is not OK. A logger stopped (SIGSTOP) for 7 s in a flood of 30 000 a key, unpaced,
counted 11 071 of the 23 912 invalid states; paced, 23 910. Stopped for 4 s, paced, it lost its link (reported)
and no message.

It then checks that every service is alive, that every invalid message was counted by each service
that subscribes to its key (``malformed_<kind>``), that the arm is within 1 cm of where it was, and
that the services' own messages after the flood are finite, and prints a table of the CPU each
service spent per message (from ``/proc/<pid>/stat``). Exit status 0 when every check holds.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import random
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from .. import schemas
from ..keys import Keys
from ..launcher import Launcher, ServiceSpec

log = logging.getLogger("ilosa.fuzz")

K = Keys()
#: key -> (schema kind, the services that subscribe to it and count what they drop)
TARGETS: dict[str, tuple[str, tuple[str, ...]]] = {
    K.state: ("state", ("policy", "logger")),
    K.cmd_impedance: ("impedance", ("plant", "logger")),
    K.teleop_feedback: ("feedback", ("policy", "logger")),
    K.teleop_buttons: ("buttons", ("policy", "logger")),
    K.teleop_status: ("teleop_status", ("logger",)),
    K.sim_hand: ("hand", ("plant", "logger")),
    K.policy_status: ("policy_status", ("logger",)),
    K.plant_status: ("plant_status", ("logger",)),
    K.events("fuzz"): ("event", ("logger",)),
    K.metrics: ("metrics", ("logger",)),
}
HUGE = (math.nan, math.inf, -math.inf, 1e200, -1e308, 1e305)


def _base(kind: str) -> dict[str, Any]:
    """A valid message of ``kind`` whose effect on the arm is nil."""
    z3, z7 = [0.0] * 3, [0.0] * 7
    common = {"v": 1, "seq": 0, "t": 0.0}
    body = {
        "state": {"tcp_pos": [0.4, 0.0, 0.3], "tcp_quat": [0.0, 1.0, 0.0, 0.0], "twist": [0.0] * 6, "q": z7,
                  "dq": z7, "f_ext": z3, "mode": "hold", "safe_hold": False, "hold_reason": "", "scene": "free",
                  "clock": "realtime", "task": {}},
        "impedance": {"state_seq": -1, "mode": "hold", "attractor": [0.4, 0.0, 0.3], "attractor_quat": None,
                      "stiffness": z3, "nullspace_q": None, "nullspace_stiffness": 0.0},
        "feedback": {"state_seq": -1, "translation": z3, "rotation": z3, "source": "device", "buttons_seq": -1},
        "buttons": {"state_seq": -1, "buttons": 0, "event": "none", "source": "device"},
        "teleop_status": {"device": "fuzz", "connected": False, "detail": "", "counters": {}},
        "hand": {"state_seq": -1, "active": False, "target": [0.5, 0.0, 0.3], "stiffness": 0.0, "damping": 0.0,
                 "action": "none"},
        "policy_status": {"mode": "idle", "n_points": 0, "n_corrections": 0, "n_appended": 0, "rate_hz": 0.0,
                          "overruns": 0, "variance": 1.0, "hyperparameters": {}, "counters": {}},
        "plant_status": {"safe_hold": False, "hold_reason": "", "scene": "free", "clock": "realtime", "rtf": 0.0,
                         "counters": {}},
        "event": {"source": "fuzz", "name": "fuzz", "detail": {}},
        "metrics": {"values": {}},
    }[kind]
    return {**common, **body}


def _valid_extreme(kind: str, rng: random.Random) -> dict[str, Any]:
    """A valid, benign message with fields at their bounds."""
    m = _base(kind)
    m["seq"] = rng.choice([0, schemas.SEQ_MAX, rng.randrange(schemas.SEQ_MAX)])
    m["t"] = rng.choice([0.0, schemas.T_MAX, rng.uniform(0.0, schemas.T_MAX)])
    lo, hi = schemas.WORKSPACE_LO, schemas.WORKSPACE_HI
    edge = [rng.choice([lo[i], hi[i]]) for i in range(3)]
    if kind == "state":
        m.update(tcp_pos=edge, q=[rng.choice([-schemas.Q_MAX, schemas.Q_MAX]) for _ in range(7)],
                 dq=[schemas.V_MAX] * 7, twist=[-schemas.V_MAX] * 6, f_ext=[schemas.F_MAX] * 3,
                 tcp_quat=[1.0 + schemas.QUAT_TOL * 0.99, 0.0, 0.0, 0.0], hold_reason="x" * schemas.MAX_STR)
    elif kind == "impedance":
        m.update(attractor=edge, state_seq=rng.choice([-1, schemas.SEQ_MAX]), nullspace_stiffness=0.0)
    elif kind == "feedback":
        m.update(translation=[rng.choice([-1.0, 1.0]) * schemas.FULL_DEFLECTION_M for _ in range(3)],
                 rotation=[math.pi] * 3)
    elif kind == "buttons":
        m.update(buttons=2**32 - 1, event=rng.choice(["none", "stop", "goal"]))
    elif kind == "hand":
        m.update(target=edge, stiffness=10000.0, damping=1000.0)
    elif kind == "policy_status":
        m.update(n_points=schemas.COUNT_MAX, variance=1.0, rate_hz=1.0e6)
    return m


def _invalid(kind: str, rng: random.Random) -> bytes:
    """One payload that no receiver may accept."""
    m = _base(kind)
    floats = [f.name for f in schemas.SCHEMAS[kind].fields if f.kind in ("float", "vec") and not f.optional]
    choice = rng.randrange(14)
    if choice == 0:
        return rng.randbytes(rng.randrange(0, 64))
    if choice == 1:
        return msgpack.packb(rng.choice([[1, 2, 3], 42, "state", None, True, 1.5]))
    if choice == 2:
        m["v"] = rng.choice([0, 2, "1", None, True])
    elif choice == 3:
        m.pop(rng.choice([f.name for f in schemas.SCHEMAS[kind].fields if not f.optional]))
    elif choice == 4:
        m["unknown_field"] = 1
    elif choice == 5:
        m["t"] = rng.choice([-1.0, -1e-9, 1.8e10, 1e300, math.nan])
    elif choice == 6:
        m["seq"] = rng.choice([2**32, 2**40, -1, 1.5, "0"])
    elif choice in (7, 8) and floats:
        name = rng.choice(floats)
        bad = rng.choice(HUGE)
        m[name] = [bad] * len(m[name]) if isinstance(m[name], list) else bad
    elif choice == 9 and kind in ("state", "impedance"):
        key = "tcp_quat" if kind == "state" else "attractor_quat"
        m[key] = rng.choice([[0.0] * 4, [1e300, 1e300, 0.0, 0.0], [0.5, 0.5, 0.0, 0.0], [1.0] * 5])
    elif choice == 10:
        name = rng.choice([f.name for f in schemas.SCHEMAS[kind].fields if f.kind != "bool"])
        m[name] = True  # a bool where a number, string or enum belongs
    elif choice == 11:
        return msgpack.packb({**m, "pad": "x" * (schemas.MAX_PAYLOAD + rng.randrange(1, 1024))})
    elif choice == 12:
        m["t"] = -1.0 if kind != "state" else m["t"]
        if kind == "state":
            m["tcp_pos"] = [1e200, 0.0, 0.3]
    else:
        deep: Any = 1
        for _ in range(8):
            deep = {"d": deep}
        key = next((f.name for f in schemas.SCHEMAS[kind].fields if f.kind == "map"), "t")
        m[key] = deep
    return msgpack.packb(m, use_bin_type=True)


def messages(kind: str, n: int, seed: int, invalid_share: float = 0.8) -> tuple[list[bytes], int]:
    """``n`` payloads for ``kind`` (a seeded mix) and how many of them are invalid."""
    rng = random.Random(f"{seed}:{kind}")
    out, bad = [], 0
    for _ in range(n):
        if rng.random() < invalid_share:
            out.append(_invalid(kind, rng))
            bad += 1
        else:
            out.append(schemas.encode(kind, _valid_extreme(kind, rng)))
    return out, bad


def _cpu_s(pid: int) -> float:
    """User + system CPU time of process ``pid`` [s] (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@dataclass
class FuzzResult:
    sent: dict[str, int]
    invalid: dict[str, int]
    counted: dict[str, dict[str, int]]  # key -> service -> malformed count of its kind
    alive: dict[str, bool]
    moved_m: float
    finite_after: bool
    cpu_us_per_msg: dict[str, float]
    wall_s: float
    links_lost: dict[str, int]  # service -> times the flooding session lost it (its token gone) until counted

    @property
    def ok(self) -> bool:
        counted = all(self.counted[k][s] >= self.invalid[k] for k in self.invalid for s in self.counted[k])
        return (all(self.alive.values()) and counted and self.moved_m <= 0.01 and self.finite_after
                and not self.links_lost)


def _model(folder: Path) -> Path:
    from ilosa import Policy

    t = np.linspace(0.0, 1.0, 40)[:, None]
    start, goal = np.array([0.45, -0.1, 0.25]), np.array([0.5, 0.1, 0.35])
    demo = np.vstack([start + (goal - start) * (3 * t**2 - 2 * t**3), np.repeat(goal[None], 8, axis=0)])
    path = folder / "fuzz-model.npz"
    Policy.from_demonstrations([demo], seed=0).save(path)
    return path


class Collect:
    """Messages of one subscription, in arrival order."""

    def __init__(self) -> None:
        self.items: list[dict] = []
        self._lock = threading.Lock()

    def __call__(self, _key: str, msg: dict) -> None:
        with self._lock:
            self.items.append(msg)

    def next_after(self, index: int, timeout: float) -> dict:
        """The message at ``index`` once it has arrived (polls every 10 ms; TimeoutError after ``timeout``)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if len(self.items) > index:
                    return self.items[index]
            time.sleep(0.01)
        raise TimeoutError(f"no message #{index} within {timeout} s")


def _ask(node, key: str, tries: int = 50) -> dict:
    """A control request, retried: a service's token is up a moment before its queryables."""
    for _ in range(tries - 1):
        try:
            return node.request(key, timeout=30)
        except ConnectionError:
            time.sleep(0.1)
    return node.request(key, timeout=30)


def _counts(node) -> dict[str, dict[str, int]]:
    """malformed_<kind> per service: from the policy's status and the logger's metrics."""
    status = _ask(node, node.keys.policy_ctl("status"))["counters"]
    logger = _ask(node, node.keys.logger_ctl("metrics")).get("malformed", {})
    return {"policy": status, "logger": logger}


def _counted(counts: dict[str, dict[str, int]], invalid: dict[str, int]) -> bool:
    """Has every subscriber of every key counted at least that key's invalid messages?"""
    return all(int(counts[svc].get(f"malformed_{kind}", 0)) >= invalid[key]
               for key, (kind, svcs) in TARGETS.items() for svc in svcs)


def _settled_counts(node, plant_status: Collect, invalid: dict[str, int], stall_polls: int = 5,
                    stall_s: float = 30.0, every: float = 0.5, limit_s: float = 1800.0) -> dict[str, dict[str, int]]:
    """The services' counters once the flood is through them: polled until every invalid message is counted,
    or until ``stall_polls`` polls in a row and at least ``stall_s`` seconds have added nothing (then the counts
    as they stand, which the caller's check finds short), at most ``limit_s``.

    A busy machine may take minutes to drain its queues; a fixed pause, or a fixed limit on the whole wait,
    would make the verdict wall-clock luck. A poll is slow when a service is (the logger's metrics request first
    waits for its writer to drain), so the stall is counted in polls as well as in seconds. A subscriber that
    loses messages stops counting and is caught by the stall. The plant's counters are those of the first status
    it publishes after each poll's request."""
    started = last_change = time.monotonic()
    total, still = -1, 0
    for _ in range(int(limit_s / every) + 1):
        mark = len(plant_status.items)
        counts = _counts(node)
        counts["plant"] = plant_status.next_after(mark, timeout=30)["counters"]
        if _counted(counts, invalid):
            return counts
        now = time.monotonic()
        grown = sum(int(v) for per in counts.values() for k, v in per.items() if k.startswith("malformed_"))
        if grown != total:
            total, last_change, still = grown, now, 0
        else:
            still += 1
            if (still >= stall_polls and now - last_change >= stall_s) or now - started >= limit_s:
                return counts
        time.sleep(every)
    return counts


#: rounds of the flood (one message on each key) between two waits for every service (module docstring)
PACE_ROUNDS = 50


def run(per_key: int, seed: int = 0, folder: Path | None = None) -> FuzzResult:
    """Start the system, flood it, check it; see the module docstring."""
    folder = Path(folder or tempfile.mkdtemp(prefix="ilosa-fuzz-"))
    folder.mkdir(parents=True, exist_ok=True)
    model = _model(folder)
    specs = [ServiceSpec("plant", "services.plant", ["--scene", "free", "--clock", "realtime",
                                                              "--data-dir", str(folder)]),
             ServiceSpec("policy", "services.policy.server", ["--clock", "realtime", "--load", str(model),
                                                               "--no-journal", "--data-dir", str(folder)]),
             ServiceSpec("logger", "services.foxglove.logger", ["--out", str(folder / "fuzz.mcap")])]
    payloads = {key: messages(kind, per_key, seed) for key, (kind, _) in TARGETS.items()}
    with Launcher(specs, log_dir=folder / "logs") as launcher:
        launcher.start()
        launcher.wait_alive([s.name for s in specs], timeout=120)
        node = launcher.node
        plant_status, states = Collect(), Collect()
        node.subscribe(node.keys.plant_status, "plant_status", plant_status)
        node.subscribe(node.keys.state, "state", states)
        x0 = states.next_after(0, timeout=60)["tcp_pos"]
        lost: dict[str, int] = {}  # a link closed (a lease expired) loses what was queued on it: counted apart
        counting = threading.Event()
        counting.set()

        def on_alive(key: str, up: bool) -> None:
            if not up and counting.is_set():
                name = Keys.last_chunk(key)
                lost[name] = lost.get(name, 0) + 1

        node.watch_liveliness(node.keys.alive_all, on_alive)
        pids = {n: r.proc.pid for n, r in launcher.running.items()}
        cpu0 = {n: _cpu_s(p) for n, p in pids.items()}
        started = time.monotonic()
        import zenoh

        pubs = {key: node.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
                for key in TARGETS}
        # read-only questions, one a service, each answered after what was sent to that service before it; a
        # service that does not answer one (gone, or hung: what the checks after the flood report) is not asked again
        pace = [node.keys.sim_ctl("info"), node.keys.policy_ctl("status"), node.keys.logger_ctl("flush")]
        for i in range(per_key):  # interleaved, so every service sees every key at once
            for key, (batch, _) in payloads.items():
                pubs[key].put(batch[i])
            if (i + 1) % PACE_ROUNDS == 0:
                for ctl in list(pace):
                    try:
                        node.request(ctl, timeout=30)
                    except (ConnectionError, schemas.SchemaError) as exc:
                        log.warning("no answer to %s in the flood's round %d (%s): not paced by it any more",
                                    ctl, i + 1, exc)
                        pace.remove(ctl)
        for p in pubs.values():
            p.undeclare()
        wall = time.monotonic() - started
        cpu = {n: (_cpu_s(p) - cpu0[n]) for n, p in pids.items()}
        counts = _settled_counts(node, plant_status, {k: v[1] for k, v in payloads.items()})
        counting.clear()
        mark_s = len(states.items)
        after = [states.next_after(mark_s + i, timeout=30) for i in range(20)]
        x1 = after[-1]["tcp_pos"]
        finite = all(np.all(np.isfinite(m["tcp_pos"])) and np.all(np.isfinite(m["q"])) for m in after)
        alive = {n: r.proc.poll() is None for n, r in launcher.running.items()}
        status = _ask(node, node.keys.policy_ctl("status"))
        finite = finite and math.isfinite(status["variance"])
    counted = {key: {svc: int(counts[svc].get(f"malformed_{kind}", 0)) for svc in svcs}
               for key, (kind, svcs) in TARGETS.items()}
    total = per_key * len(TARGETS)
    return FuzzResult(sent={k: per_key for k in TARGETS}, invalid={k: v[1] for k, v in payloads.items()},
                      counted=counted, alive=alive, moved_m=float(np.linalg.norm(np.asarray(x1) - np.asarray(x0))),
                      finite_after=finite, cpu_us_per_msg={n: 1e6 * c / total for n, c in cpu.items()}, wall_s=wall,
                      links_lost=dict(lost))


def report(r: FuzzResult) -> str:
    lines = ["| key | sent | invalid | counted by each subscriber |", "|---|---|---|---|"]
    for key in r.sent:
        lines.append(f"| {key} | {r.sent[key]} | {r.invalid[key]} | "
                     + ", ".join(f"{s} {c}" for s, c in r.counted[key].items()) + " |")
    if r.links_lost:
        lines += ["", "links lost during the flood (what was queued on them never arrived): "
                  + ", ".join(f"{n} {c}×" for n, c in r.links_lost.items())]
    lines += ["", f"alive: {r.alive}; arm moved {1000 * r.moved_m:.3f} mm; finite after: {r.finite_after}; "
                  f"flood took {r.wall_s:.1f} s ({sum(r.sent.values()) / max(r.wall_s, 1e-9):.0f} msg/s)", "",
              "| service | CPU per message of the flood [µs] |", "|---|---|"]
    lines += [f"| {n} | {us:.1f} |" for n, us in r.cpu_us_per_msg.items()]
    lines.append("")
    lines.append("OK" if r.ok else "FAILED")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.tools.fuzz", description=__doc__.split("\n\n")[0])
    parser.add_argument("--per-key", type=int, default=100_000, help="messages per key (default %(default)s)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="folder for logs and the recording (default: a temp folder)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON instead of tables")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not 1 <= args.per_key <= 10_000_000:
        log.error("--per-key %d outside [1, 1e7]", args.per_key)
        return 2
    r = run(args.per_key, args.seed, Path(args.out) if args.out else None)
    print(json.dumps(r.__dict__, default=str) if args.json else report(r))
    return 0 if r.ok else 1


if __name__ == "__main__":
    sys.exit(main())
