"""``ilosa train DEMOS --out MODEL``: train a policy offline from saved demonstrations.

DEMOS is a demonstrations file the policy server keeps beside its model (``<model>.demos.npz``,
:mod:`services.demos`). Training is the server's own (:func:`services.teaching.train_policy`):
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
from .demos import demonstration_problem, demos_path_for, load_demos, save_demos
from .session import setup_logging
from .teaching import train_policy

log = logging.getLogger("ilosa.train")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ilosa train", description=__doc__.split("\n\n")[0])
    parser.add_argument("demos", metavar="DEMOS", help="demonstrations file (<model>.demos.npz)")
    parser.add_argument("--out", required=True, metavar="MODEL", help="model file to write")
    parser.add_argument("--policy-config", default=None, metavar="FILE",
                        help="JSON file of PolicyConfig fields (default: the configuration in DEMOS)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the training restarts (default: DEMOS's)")
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    try:
        kept = load_demos(args.demos)
        config = PolicyConfig.from_dict(load_json_config(args.policy_config)) if args.policy_config else kept.config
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
            return 1
        policy = train_policy(demos, config, seed)
        tmp = f"{args.out}.tmp"
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        policy.save(tmp)
        os.replace(tmp, args.out)
        save_demos(demos_path_for(args.out), demos, config, seed)
    except (IlosaError, OSError) as exc:
        log.error("%s", exc)
        return 1
    print(json.dumps({"out": str(args.out), "demos": len(demos), "n_points": policy.size, "seed": seed,
                      "hyperparameters": {k: float(v) for k, v in policy.hyperparameters.items()}}))
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
