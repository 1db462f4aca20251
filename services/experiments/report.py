"""``ilosa report SESSION.mcap``: what a session learned, from its recording, as ``ilosa demo`` reports it.

For a session taught by hand (``ilosa up``) or any other recording: reads the MCAP (the last ``metrics`` the
logger published, the last ``policy/status``, the task's goal from the last ``state``, the demonstrations
between ``recording_started`` and ``recording_stopped``, the unplug task's success test applied to the
rounds it holds, :mod:`.unplug.outcome`) and the model beside it (``--model``, default
``model.npz`` in the recording's folder, with its journal's corrections replayed), and writes to ``--out``
(default: the recording's folder) ``report.md``, ``metrics.json``, ``attractor_field.png`` and
``scene3d.png``, the files ``ilosa demo`` writes. Without a model the figures are left out (said in the
report). Exit status: 0 written, 2 a bad file or folder (one line), 130 Ctrl-C (nothing half written: each
file is written whole or not at all).
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from ilosa.errors import ConfigError

from ..keys import DEFAULT_ROBOT, Keys
from ..runtime import (EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, add_log_argument, error_line, make_parser,
                      output_folder, resolve_argv, setup_logging)

log = logging.getLogger("ilosa.report")


def read_session(path: Path, robot: str = DEFAULT_ROBOT) -> dict[str, Any]:
    """The last metrics values, policy status and task of the recording at ``path``; ConfigError if unreadable."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    k = Keys(robot)
    wanted = {k.metrics: "metrics", k.policy_status: "status", k.state: "state"}
    last: dict[str, Any] = {}
    counts = {"messages": 0, "states": 0}
    try:
        with open(path, "rb") as f:
            for _schema, channel, message in make_reader(f).iter_messages():
                counts["messages"] += 1
                kind = wanted.get(channel.topic)
                if kind is None:
                    continue
                if kind == "state":
                    counts["states"] += 1
                last[kind] = message.data
    except (McapError, OSError, ValueError, EOFError) as exc:
        raise ConfigError(f"{path} is not a readable MCAP recording ({error_line(exc)})") from None
    if "metrics" not in last and "status" not in last:
        raise ConfigError(f"{path} holds no {k.metrics} or {k.policy_status} message: not a recorded ilosa "
                          f"session of robot {robot!r}")
    out = {kind: json.loads(data) for kind, data in last.items()}
    return {"metrics": (out.get("metrics") or {}).get("values", {}), "status": out.get("status") or {},
            "task": (out.get("state") or {}).get("task") or {}, **counts}


def session_report(metrics: dict[str, Any], source: Path, model: str | None, figure: str | None,
                   scene3d: str | None) -> str:
    """The markdown report of a recorded session (the sections of the demo's report that apply)."""
    from .metrics import fmt
    from .paper import TABLE_I_SINGLE
    from .unplug.report import LABELS

    demos = metrics.get("demo_times_s") or []
    lines = ["# ILoSA session report", "", f"From the recording `{source}`"
             + (f" and the model `{model}`." if model else " (no model found: no figures)."), "",
             "## What happened", "",
             f"- {len(demos)} demonstration(s) recorded, {sum(demos):.2f} s of robot time in all"
             + (f" ({', '.join(f'{d:.2f}' for d in demos)} s)." if demos else "."),
             f"- The policy: {metrics.get('n_points', '?')} points; {metrics.get('feedback_inputs', '?')} feedback "
             f"inputs, of which {metrics.get('appended', '?')} appended points (goal marks included); "
             f"{fmt('feedback_time_s', metrics.get('feedback_time_s'))} s of feedback in "
             f"{metrics.get('feedback_messages', '?')} device messages.",
             f"- Safe holds: {metrics.get('safe_holds', '?')}; session {metrics.get('session_time_s', 0.0):.1f} s "
             "of robot time."]
    if metrics.get("goal_error_m") is not None:
        lines += [f"- Goal error at the end: {fmt('goal_error_m', metrics['goal_error_m'])} m; plug "
                  f"{'out' if metrics.get('plug_out') else 'still seated'}."]
    lines += ["", "## Metrics beside the paper (Table I, single demonstration, real Panda, human teachers)", "",
              "| metric | this session | paper max | paper mean | paper min |", "|---|---|---|---|---|"]
    for key, (mx, mean, mn) in TABLE_I_SINGLE.items():
        lines.append(f"| {LABELS[key]} | {fmt(key, metrics.get(key))} | {fmt(key, mx)} | {fmt(key, mean)} "
                     f"| {fmt(key, mn)} |")
    lines += ["", "Demonstration and feedback times are robot time. Data efficiency is the share of feedback "
              "inputs that modified existing data instead of appending a point (paper §IV).", ""]
    if figure:
        lines += ["## Learned attractor field", "", f"![attractor field]({figure})", "",
                  "Arrows: the direction of K_s·Δx in the plane of the demonstrations, coloured by its magnitude; "
                  "shading: normalised variance; line: the demonstrations from their start (green).", ""]
    if scene3d:
        lines += ["## The 3D scene", "", f"![3D scene]({scene3d})", "",
                  "What Foxglove's 3D panel shows of the recording at its end, drawn headless.", ""]
    lines += ["## Files", "", "- `metrics.json`: the numbers above"]
    lines += [f"- `{figure}`: the field" if figure else "", f"- `{scene3d}`: the 3D scene" if scene3d else ""]
    return "\n".join(line for line in lines if line is not None) + "\n"


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.part")
    tmp.write_text(text)
    tmp.replace(path)


def write_report(mcap: Path, out: Path, model: Path | None, robot: str = DEFAULT_ROBOT) -> dict[str, Any]:
    """Read ``mcap`` (and ``model``), write the report's files into ``out``; returns the metrics written."""
    from .metrics import rounded
    from .recording import from_mcap
    from .unplug.outcome import outcome
    from .unplug.report import demos_from_mcap, plot_attractor_field

    session = read_session(mcap, robot)
    metrics = dict(session["metrics"])
    status = session["status"]
    for key, field in (("n_points", "n_points"), ("feedback_inputs", "n_corrections"), ("appended", "n_appended")):
        if key not in metrics and field in status:
            metrics[key] = status[field]
    metrics["messages"], metrics["source"] = session["messages"], str(mcap)
    # the unplug task's success test, on the recording (the logger's live metrics know no task)
    from mcap.exceptions import McapError
    try:
        judged = outcome(from_mcap(mcap, robot))
    except (McapError, OSError, ValueError, KeyError, TypeError, EOFError) as exc:
        raise ConfigError(f"{mcap}: its states and events cannot be read ({error_line(exc)})") from None
    metrics.update({k: judged[k] for k in ("goal_error_m", "plug_out", "success")})
    if math.isnan(metrics["goal_error_m"]):  # no round was finished (a session taught by hand): no goal error
        metrics["goal_error_m"] = None
    goal = session["task"].get("goal")
    goal = np.asarray(goal, float) if goal is not None else None
    policy = None
    if model is not None:
        from ..foxglove.scene import load_policy
        try:
            policy, replayed = load_policy(str(model))
        except Exception as exc:  # the report still says what the recording holds
            raise ConfigError(f"model {model} cannot be read: {error_line(exc)}") from None
        metrics["journal_records_replayed"] = replayed
    figure = scene3d = None
    if policy is not None:
        log.info("drawing the learned attractor field")
        demos = demos_from_mcap(mcap, robot)
        try:
            figure = Path(plot_attractor_field(policy, demos, out / "attractor_field.png", goal=goal)).name
        except Exception as exc:  # a missing figure must not lose the report
            log.warning("attractor field figure not written: %s", exc)
        log.info("drawing the 3D scene")
        try:
            from ..foxglove.scene_png import moment, render
            scene3d = Path(render(moment(mcap), policy, out / "scene3d.png", goal)).name
        except Exception as exc:
            log.warning("3D scene figure not written: %s", exc)
    _write_text(out / "metrics.json", json.dumps(rounded(metrics), indent=2, default=float))
    _write_text(out / "report.md", session_report(metrics, mcap, str(model) if model else None, figure, scene3d))
    return metrics


def main(argv: list[str] | None = None) -> int:
    parser = make_parser("ilosa report", __doc__)
    parser.add_argument("mcap", metavar="SESSION.mcap", help="a recording (ilosa up's out/up/session.mcap, say)")
    parser.add_argument("--model", default=None, metavar="FILE",
                        help="the policy to draw (default: model.npz beside the recording, if there is one)")
    parser.add_argument("--out", default=None, metavar="DIR", help="folder to write into (default: the recording's)")
    parser.add_argument("--robot", default=DEFAULT_ROBOT, help="robot id of the recorded keys (default: %(default)s)")
    add_log_argument(parser)
    args = parser.parse_args(resolve_argv(argv))
    setup_logging(args.log_level)
    try:
        mcap = Path(args.mcap)
        if not mcap.is_file():
            raise ConfigError(f"{mcap}: no such recording (give a session.mcap file)")
        out = output_folder(args.out or mcap.parent)
        model = Path(args.model) if args.model else (mcap.parent / "model.npz")
        if args.model and not model.is_file():
            raise ConfigError(f"--model {model}: no such model file")
        metrics = write_report(mcap, out, model if model.is_file() else None, args.robot)
    except KeyboardInterrupt:
        log.error("interrupted: the report is not (completely) written")
        return EXIT_INTERRUPTED
    except (ConfigError, OSError) as exc:
        log.error("%s", error_line(exc))
        return EXIT_USAGE
    log.info("%d point(s), %s feedback input(s)", metrics.get("n_points", 0), metrics.get("feedback_inputs", "?"))
    print(f"report: {out / 'report.md'}")
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
