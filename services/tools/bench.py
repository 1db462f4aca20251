"""Control-loop benchmark: can the policy server keep the arm's 1 kHz interface?

``python -m services.tools.bench`` prints three tables (``--only`` one of them; ``--only query`` a fourth).

1. One control tick in-process (decode the state message, apply nothing, query the policy, build and
   encode the command) at database sizes n, for our policy (its query compiled, as the policy server runs
   it: :mod:`services.policy.query_kernel`) and, in the same run, for the style of the authors' released code (an
   explicit (K+σ²I)⁻¹ and O(n²) work per tick for the mean, the variance and its gradient), with the ratio.
2. The real policy-server process (realtime clock, ``--rate`` 1000 Hz) against a 1 kHz state stream on
   loopback for ``--seconds``: the share of states answered, the state→command latency percentiles and the
   overrun ticks, beside the same run's transport floor (a process that answers each state with a fixed
   command on Zenoh's thread) and the two floors beneath it (``services.tools.transport_floor``: the same ping-pong
   through bare zenoh-python, and through a plain TCP socket), with the load average before and after.
(``--only query``) One ``Policy.query`` on :func:`ilosa.bench.bench_policy`'s policies (those of
   ``python -m ilosa.bench``), the compiled kernel beside numpy's (:data:`ilosa.query.NUMPY_QUERY`),
   alternating in the same run: p50 / p99 [µs], and the CPU time of the process's numba start-up.
3. The lockstep tick of a real teaching session (logger, plant, policy server, scripted teacher, as the
   experiments run them) for ``--robot-seconds``: wall time per tick and from a state to the last answer
   the plant waits for, with the policy answering in parallel with the teacher (provisional commands)
   beside the serial path (``--lockstep-answer serial``), alternating in the same run.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from ilosa import Policy, PolicyConfig

from .. import schemas
from ..launcher import free_ports
from ..session import Node, SessionOptions, session_argv
from ..policy.query_kernel import COMPILED_QUERY
from ..policy.teaching import TeachingSession
from .transport_floor import KINDS, ping_pong, quantiles


def make_policy(n: int, seed: int = 0) -> Policy:
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n)[:, None]
    demo = np.array([0.45, -0.15, 0.1]) + np.hstack([0.05 * np.sin(6 * t), 0.25 * t, 0.15 * np.sin(3 * t)])
    demo += 0.002 * rng.standard_normal(demo.shape)
    return Policy.from_demonstrations([demo], config=PolicyConfig(), train=False)


class AuthorsStyle:
    """Per tick O(n²): explicit inverse, mean, variance and its gradient, as in the released code."""

    def __init__(self, p: Policy) -> None:
        g = p.gp
        self.X, self.l2, self.s2 = g.X, g.lengthscales ** 2, g.signal_variance
        d = (self.X[:, None, :] - self.X[None]) ** 2 / self.l2
        K = self.s2 * np.exp(-0.5 * d.sum(-1)) + (g.noise_variance + g.jitter) * np.eye(len(self.X))
        self.Kinv = np.linalg.inv(K)
        self.alpha = self.Kinv @ g.Y

    def tick(self, x: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        diff = x - self.X
        k = self.s2 * np.exp(-0.5 * (diff ** 2 / self.l2).sum(1))
        mean = k @ self.alpha
        w = self.Kinv @ k
        var = self.s2 - k @ w
        grad = 2 * ((w * k)[:, None] * diff / self.l2).sum(0)
        return mean, var, grad


def state_payload(x: np.ndarray, seq: int) -> bytes:
    return schemas.encode("state", {
        "seq": seq, "t": seq * 0.001, "tcp_pos": x, "tcp_quat": [0, 1, 0, 0], "twist": [0.0] * 6, "q": [0.0] * 7,
        "dq": [0.0] * 7, "f_ext": [0.0] * 3, "mode": "impedance", "safe_hold": False, "hold_reason": "",
        "scene": "bench", "clock": "realtime", "task": {}})


def time_ticks(fn, reps: int) -> tuple[float, float]:
    """p50 and p99 [µs] of ``fn(i)`` for i in range(reps)."""
    return time_alternating([fn], reps)[0]


def time_alternating(fns: list, reps: int, warmup: int = 100, block: int = 50) -> list[tuple[float, float]]:
    """p50 and p99 [µs] of each ``fn(i)`` for i in range(reps), the functions taking turns by blocks of
    ``block`` calls (after ``warmup`` calls of each not counted): a machine warming up or slowing down weighs
    on each alike, and within a block each runs with its own data in the caches, as it would alone (one call
    in turn would let the authors' O(n²) tick evict ours at large n)."""
    times: list[list[float]] = [[] for _ in fns]
    for fn in fns:
        for i in range(min(warmup, reps)):
            fn(i)
    for a in range(0, reps, block):
        for fn, out in zip(fns, times):
            for i in range(a, min(a + block, reps)):
                t0 = time.perf_counter()
                fn(i)
                out.append(time.perf_counter() - t0)
    res = []
    for t in times:
        t.sort()
        res.append((t[len(t) // 2] * 1e6, t[int(0.99 * len(t))] * 1e6))
    return res


def table_inprocess(sizes: list[int], reps: int) -> None:
    """Table 1: the whole tick, and its parts timed apart on the same inputs (p50 each) [µs].

    decode: the state's payload to a checked dict (``services.schemas.decode``: msgspec's typed decoder);
    ref decode: the same by msgpack's unpacker and the field checks in Python (``decode_reference``, the path
    before msgspec, same run); policy: the teaching session's tick (ours: mode logic and Policy.query) or the
    authors' style prediction; encode: the command's check and packing. The authors' style decodes and encodes
    through the same schemas.
    """
    print(f"\nOne control tick in-process [µs] (decode state, query, encode command); load average "
          f"{' '.join(f'{v:.1f}' for v in os.getloadavg())}")
    print(f"{'n':>6} | {'decode':>6} {'ref decode':>10} {'policy':>7} {'encode':>6} | {'ours p50':>8} {'p99':>7} | "
          f"{'authors policy':>14} {'authors p50':>11} {'p99':>7} | {'ratio p50':>9} {'policy ratio':>12}")
    rng = np.random.default_rng(1)
    for n in sizes:
        p = make_policy(n)
        session = TeachingSession(policy=p, query_kernel=COMPILED_QUERY)
        session.handle("execute", {"tcp_quat": [0, 1, 0, 0]})
        base = AuthorsStyle(p)
        xs = p.gp.X[rng.integers(0, n, reps)] + 0.01 * rng.standard_normal((reps, 3))
        payloads = [state_payload(x, i) for i, x in enumerate(xs)]
        states = [schemas.decode("state", b) for b in payloads]

        def theirs_cmd(i, st):
            mean, var, grad = base.tick(st["tcp_pos"])
            return {"seq": i, "t": st["t"], "state_seq": i, "mode": "impedance", "attractor": st["tcp_pos"] + mean[:3],
                    "attractor_quat": None, "stiffness": np.clip(600 + mean[3:6], 0, 2000), "nullspace_q": None,
                    "nullspace_stiffness": 0.0}

        def ours(i):
            st = schemas.decode("state", payloads[i])
            schemas.encode("impedance", {**session.tick(st, [], []), "seq": i})

        def theirs(i):
            st = schemas.decode("state", payloads[i])
            schemas.encode("impedance", theirs_cmd(i, st))

        cmds = [{**session.tick(states[i], [], []), "seq": i} for i in range(reps)]
        (o50, o99), (b50, b99) = time_alternating([ours, theirs], reps)  # the whole ticks side by side
        (decode, _), (ref_decode, _) = time_alternating(
            [lambda i: schemas.decode("state", payloads[i]), lambda i: schemas.decode_reference("state", payloads[i])],
            reps)
        (policy, _), (their_policy, _) = time_alternating(
            [lambda i: session.tick(states[i], [], []), lambda i: theirs_cmd(i, states[i])], reps)
        encode = time_ticks(lambda i: schemas.encode("impedance", cmds[i]), reps)[0]
        print(f"{n:>6} | {decode:>6.1f} {ref_decode:>10.1f} {policy:>7.1f} {encode:>6.1f} | {o50:>8.1f} {o99:>7.1f} | "
              f"{their_policy:>14.1f} {b50:>11.1f} {b99:>7.1f} | {b50 / o50:>8.1f}× {their_policy / policy:>11.1f}×")


def table_query(sizes: list[int], reps: int) -> None:
    """Table 1b: one ``Policy.query``, compiled (services.policy.query_kernel) and numpy, alternating [µs]."""
    from ilosa.bench import bench_policy
    from ilosa.query import NUMPY_QUERY

    print(f"\nOne Policy.query [µs], compiled beside numpy, alternating; load average "
          f"{' '.join(f'{v:.1f}' for v in os.getloadavg())}")
    print(f"{'n':>6} {'rank':>5} | {'compiled p50':>12} {'p99':>7} | {'numpy p50':>9} {'p99':>7} | {'ratio p50':>9}")
    rng = np.random.default_rng(1)
    for n in sizes:
        ours, ref = bench_policy(n), bench_policy(n)
        ours.use_query_kernel(COMPILED_QUERY)
        ref.use_query_kernel(NUMPY_QUERY)
        X = ours.gp.X
        Q = X[rng.integers(0, n, 256)] + rng.normal(scale=0.01, size=(256, 3))
        (c50, c99), (r50, r99) = time_alternating([lambda i: ours.query(Q[i % 256]), lambda i: ref.query(Q[i % 256])],
                                                  reps)
        print(f"{n:>6} {ours._lr.rank:>5} | {c50:>12.1f} {c99:>7.1f} | {r50:>9.1f} {r99:>7.1f} | {r50 / c50:>8.1f}×")


def echo(argv: list[str]) -> int:
    """The transport floor: answer every ``state`` with a fixed ``impedance`` command, decoding and encoding
    both (the schemas' validation included) on Zenoh's thread, as cheap as a Python answer can be."""
    from ..session import add_session_arguments, session_options_from_args

    ap = argparse.ArgumentParser(prog="python -m services.tools.bench --echo")
    add_session_arguments(ap)
    ap.add_argument("--seconds", type=float, required=True)
    args = ap.parse_args(argv)
    with Node("echo", session_options_from_args(args)) as node:
        port = node.sender(node.keys.cmd_impedance, "impedance", express=True, real_time=True)

        def answer(_k, st):
            port.send({"t": st["t"], "state_seq": st["seq"], "mode": "hold", "attractor": st["tcp_pos"],
                       "attractor_quat": None, "stiffness": [0.0] * 3, "nullspace_q": None,
                       "nullspace_stiffness": 0.0})

        node.subscribe(node.keys.state, "state", answer)
        time.sleep(args.seconds)
    return 0


def drive(argv: list[str], x: np.ndarray, rate: float, seconds: float) -> dict:
    """Start the answering process ``argv`` (given its session words), send it states at ``rate`` Hz for
    ``seconds`` on loopback, and measure when each answer (``state_seq``) comes back."""
    ports = free_ports(2)
    eps = [f"tcp/127.0.0.1:{q}" for q in ports]
    opts = [SessionOptions(listen=(eps[i],), connect=(eps[1 - i],)) for i in range(2)]
    proc = subprocess.Popen([*argv, *session_argv(opts[0])])
    sent: dict[int, float] = {}
    lat: list[float] = []
    lock = threading.Lock()
    statuses: list[dict] = []
    seq = 0
    try:
        with Node("bench", opts[1]) as node:
            def on_cmd(_k, m):
                now = time.perf_counter()
                with lock:
                    t0 = sent.pop(m["state_seq"], None)
                    if t0 is not None:
                        lat.append(now - t0)
            node.subscribe(node.keys.cmd_impedance, "impedance", on_cmd)
            node.subscribe(node.keys.policy_status, "policy_status", lambda _k, m: statuses.append(m))
            node.serve(node.keys.plant_ctl("resume"), lambda _req: {"hold_reason": ""})  # as a plant would
            port = node.sender(node.keys.state, "state", express=True, real_time=True)  # as the plant's
            time.sleep(3.0)  # the process loads (a policy: and starts executing)
            period = 1.0 / rate
            t_end = time.perf_counter() + seconds
            nxt = time.perf_counter()
            msg = schemas.decode("state", state_payload(x, 0))
            while time.perf_counter() < t_end:
                msg["t"] = seq * period
                with lock:
                    sent[seq] = time.perf_counter()
                seq = port.send(msg) + 1
                nxt += period
                time.sleep(max(0.0, nxt - time.perf_counter()))
            time.sleep(0.3)
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    last = statuses[-1] if statuses else {}
    return {"sent": seq, "answered": len(lat), "q": quantiles(lat) if lat else {},
            "ticks": last.get("counters", {}).get("ticks"), "overruns": last.get("overruns")}


def table_process(n: int, rate: float, seconds: float) -> None:
    """Table 2: state→command latency of the policy process, beside the transport floor of the same run."""
    p = make_policy(n)
    x = p.gp.X[len(p.gp.X) // 2]
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        model = Path(tmp) / "model.npz"
        p.save(model)
        policy = drive([sys.executable, "-m", "services.policy.server", "--clock", "realtime", "--rate", str(rate),
                        "--load", str(model), "--execute", "--no-journal", "--log-level", "WARNING"], x, rate, seconds)
    floor = drive([sys.executable, "-m", "services.tools.bench", "--echo", "--seconds", str(seconds + 4)], x, rate, seconds)
    bare = {kind: ping_pong(kind, rate, seconds) for kind in KINDS}
    load1 = os.getloadavg()
    print(f"\nState→command on loopback, {rate:.0f} Hz states for {seconds:.0f} s each, realtime clock, n = {n}; "
          f"load average {load0[0]:.2f} before, {load1[0]:.2f} after (1 min)")
    print(f"{'answering process':<26} | {'answered':>8} | {'p50 ms':>7} {'p99 ms':>7} {'p99.9 ms':>8} {'max ms':>7} "
          f"| {'overruns':>16}")
    for name, r in (("policy server (ours)", policy), ("echo (transport floor)", floor),
                    ("bare zenoh-python echo", bare["zenoh"]), ("bare zenoh, shared memory", bare["zenoh-shm"]),
                    ("bare TCP echo (no Zenoh)", bare["tcp"])):
        q = r["q"] or dict.fromkeys(("p50", "p99", "p99.9", "max"), float("nan"))
        over = (f"{r['overruns']} of {r['ticks']} ({100 * r['overruns'] / max(r['ticks'], 1):.2f} %)"
                if r.get("ticks") else "—")
        print(f"{name:<26} | {100 * r['answered'] / max(r['sent'], 1):>7.1f}% | {q['p50']:>7.2f} {q['p99']:>7.2f} "
              f"{q['p99.9']:>8.2f} {q['max']:>7.1f} | {over:>16}")


def lockstep_session(mode: str, robot_s: float, out: Path) -> dict:
    """One lockstep teaching session (logger, plant, policy, scripted unplug teacher, as the experiments run
    them) for ``robot_s`` of robot time with the policy's ``--lockstep-answer mode``, watched from the
    launcher's session: per state ``k``, when it came, and when the last answer the plant waits for came."""
    from ..launcher import session_specs as demo_specs
    from ..launcher import Launcher

    specs = demo_specs(out, 0, "lockstep", 100.0, plant_args=["--max-time", str(robot_s)],
                       policy_args=["--lockstep-answer", mode, "--no-journal"])
    arrived: dict[str, dict[int, float]] = {"state": {}, "answer": {}}
    plant_status: list[dict] = []
    lock = threading.Lock()

    def stamp(kind):
        def on(_k, m):
            now = time.perf_counter()
            with lock:
                if kind == "state":
                    arrived["state"][m["seq"]] = now
                elif m["state_seq"] >= 0:
                    arrived["answer"][m["state_seq"]] = now  # the last of cmd, hand and feedback to k
        return on

    launcher = Launcher(specs, log_dir=out / "logs")
    try:
        launcher.start()
        node = launcher.node
        node.subscribe(node.keys.state, "state", stamp("state"))
        for key, kind in ((node.keys.cmd_impedance, "impedance"), (node.keys.sim_hand, "hand"),
                          (node.keys.teleop_feedback, "feedback")):
            node.subscribe(key, kind, stamp(kind))
        node.subscribe(node.keys.plant_status, "plant_status", lambda _k, m: plant_status.append(m))
        launcher.wait_alive([sp.name for sp in specs], timeout=120.0)
        code = launcher.wait_exit("plant", timeout=600.0)
        if code is None:
            raise RuntimeError(f"the plant did not finish {robot_s} s of robot time: {launcher.tail('plant')}")
    finally:
        launcher.stop()
    seqs = sorted(arrived["state"])[5:]  # past the start
    ticks = np.diff([arrived["state"][k] for k in seqs]) * 1e3
    waits = np.array([arrived["answer"][k] - arrived["state"][k] for k in seqs if k in arrived["answer"]]) * 1e3
    rtf = np.median([m["rtf"] for m in plant_status[len(plant_status) // 2:]]) if plant_status else float("nan")
    return {"ticks": ticks, "waits": waits, "physics_ms": 1e3 * 0.01 / rtf if rtf > 0 else float("nan")}


def table_lockstep(robot_s: float, repeats: int) -> None:
    """Table 3: the lockstep tick, the policy answering in parallel with the teacher beside the serial path."""
    load0 = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            for mode in ("serial", "parallel"):
                rows.append((mode, lockstep_session(mode, robot_s, Path(tmp) / f"{mode}{i}")))
    load1 = os.getloadavg()
    print(f"\nLockstep tick, 100 Hz, the unplug session's first {robot_s:.0f} s of robot time (logger, plant, policy, "
          f"teacher); load average {load0[0]:.2f} before, {load1[0]:.2f} after (1 min)")
    print(f"{'policy answers':<16} | {'ticks':>5} | {'tick p50 ms':>11} {'p90':>6} | {'state→answers p50 ms':>20} "
          f"{'p99':>6} | {'physics ms':>10}")
    for mode, r in rows:
        t, w = r["ticks"], r["waits"]
        print(f"{mode:<16} | {len(t):>5} | {np.percentile(t, 50):>11.2f} {np.percentile(t, 90):>6.2f} | "
              f"{np.percentile(w, 50):>20.2f} {np.percentile(w, 99):>6.2f} | {r['physics_ms']:>10.2f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.tools.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[250, 1000, 5000])
    ap.add_argument("--reps", type=int, default=400)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--process-n", type=int, default=1000)
    ap.add_argument("--seconds", type=float, default=60.0, help="table 2: seconds of states to each process")
    ap.add_argument("--only", choices=("inprocess", "query", "process", "lockstep"), default=None,
                    help="print one table only")
    ap.add_argument("--robot-seconds", type=float, default=5.0, help="table 3: robot time of each session [s]")
    ap.add_argument("--repeats", type=int, default=2, help="table 3: sessions of each kind, alternating")
    if argv is None:
        argv = sys.argv[1:]
    if argv[:1] == ["--echo"]:  # the transport floor's process (table 2)
        return echo(argv[1:])
    args = ap.parse_args(argv)
    if args.only == "query":
        table_query(args.sizes, args.reps)
        return 0
    if args.only == "lockstep":
        table_lockstep(args.robot_seconds, args.repeats)
        return 0
    if args.only != "process":
        table_inprocess(args.sizes, args.reps)
    if args.only == "inprocess":
        return 0
    table_process(args.process_n, args.rate, args.seconds)
    if args.only is None:
        table_lockstep(args.robot_seconds, args.repeats)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
