"""``ilosa train DEMOS --out MODEL``: train a policy offline from saved demonstrations.

DEMOS is a demonstrations file the policy server keeps beside its model (``<model>.demos.npz``,
:mod:`services.policy.demos`), with the corrections and goal marks made to the trained policy; they are applied
after training, in their order, so the model is the one the server saved. Training is the server's own
(:func:`services.policy.teaching.train_policy`):
with the file's policy configuration and seed, or ``--policy-config FILE`` (JSON of
:class:`ilosa.PolicyConfig` fields) and ``--seed``, the model predicts what the server's does.
A demonstration too short to train on (fewer than 5 samples, or under 1 cm of path) is refused
with a warning; with none left nothing is written. The model is written to MODEL (beside, then
renamed) with the demonstrations it was trained on beside it, and one line of JSON is printed.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys

from ilosa import PolicyConfig
from ilosa.errors import IlosaError

from .config_files import load_json_config
from .policy.demos import demonstration_problem, demos_path_for, load_demos, save_demos
from .policy.journal import replay
from .runtime import (EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, add_log_argument, error_line, make_parser,
                      output_file, resolve_argv, setup_logging)
from .policy.teaching import train_policy

log = logging.getLogger("ilosa.train")


def _log_progress(done: int, runs: int, best_lml: float) -> None:
    log.info("training: %d of %d optimiser runs done, best log-likelihood %.6g", done, runs, best_lml)


def main(argv: list[str] | None = None) -> int:
    parser = make_parser("ilosa train", __doc__)
    parser.add_argument("demos", metavar="DEMOS", help="demonstrations file (<model>.demos.npz)")
    parser.add_argument("--out", required=True, metavar="MODEL", help="model file to write")
    parser.add_argument("--policy-config", default=None, metavar="FILE",
                        help="JSON file of PolicyConfig fields (default: the configuration in DEMOS)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the training restarts (default: DEMOS's)")
    add_log_argument(parser)
    args = parser.parse_args(resolve_argv(argv))
    setup_logging(args.log_level)
    try:
        return _train(args)
    except KeyboardInterrupt:
        log.error("interrupted: nothing written")
        return EXIT_INTERRUPTED


def _train(args: argparse.Namespace) -> int:
    try:  # every input checked before the fit, which takes a while
        output_file(args.out, "--out model file")
        output_file(demos_path_for(args.out), "demonstrations file beside --out")
        kept = load_demos(args.demos)
        config = PolicyConfig.from_dict(load_json_config(args.policy_config)) if args.policy_config else kept.config
    except (IlosaError, OSError) as exc:
        log.error("%s", error_line(exc))
        return EXIT_USAGE
    seed = kept.seed if args.seed is None else args.seed
    demos = []
    for i, d in enumerate(kept.demos):
        why = demonstration_problem(d.x)
        if why is None:
            demos.append(d)
        else:
            log.warning("demonstration %d refused, not trained: %s", i + 1, why)
    if not demos:
        log.error("nothing trained: no demonstration in %s is long enough", args.demos)
        return EXIT_FAILED
    edits = kept.edits if len(demos) == len(kept.demos) else ()
    if kept.edits and not edits:
        log.warning("%d correction(s) and goal mark(s) not applied: they were made to the policy trained on "
                    "every demonstration in %s, and %d of them were refused", len(kept.edits), args.demos,
                    len(kept.demos) - len(demos))
    log.info("training on %d demonstration(s), %d samples", len(demos), sum(len(d.x) for d in demos))
    try:
        policy = train_policy(demos, config, seed, progress=_log_progress)
        replay(policy, edits)  # the corrections and goal marks the server applied after training, in order
        tmp = f"{args.out}.tmp"
        policy.save(tmp)
        os.replace(tmp, args.out)
        save_demos(demos_path_for(args.out), demos, config, seed, edits)
    except (IlosaError, OSError) as exc:
        log.error("%s", error_line(exc))
        return EXIT_FAILED
    print(json.dumps({"out": str(args.out), "demos": len(demos), "n_points": policy.size, "seed": seed,
                      "edits": len(edits),
                      "hyperparameters": {k: float(v) for k, v in policy.hyperparameters.items()}}))
    sys.stdout.flush()
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
