"""The policy server's settings (:class:`ServerConfig`, frozen and validated) and its command line.

:func:`add_arguments` is the ``ilosa policy`` options besides the session's (the service template's);
:func:`services.policy.server.prepare` turns them into a :class:`ServerConfig`.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from ilosa.errors import ConfigError

from ..datadir import DEFAULT as DEFAULT_DATA_DIR

#: the clocks the server runs by, and how it answers a lockstep state when a teacher takes part
CLOCKS = ("realtime", "lockstep")
LOCKSTEP_ANSWERS = ("parallel", "serial")


@dataclass(frozen=True)
class ServerConfig:
    """Settings of the policy server process.

    rate_hz: control rate, commands per second (paper: 100 Hz; up to 1 kHz).
    record_hz: demonstration recording rate (authors: 10 Hz).
    clock: ``realtime`` or ``lockstep``.
    model_path: where the model is saved on request without a path, after training and at shutdown.
    journal_path: the append-only journal of corrections (None: no journal).
    journal_fsync: force every journal record to the disk (survives a power loss, not only a crash).
    data_dir: the only directory ``save`` and ``load`` requests may name files in (:mod:`services.datadir`).
    status_hz: status messages per second (by the state clock).
    state_timeout_s: realtime only; no command is sent from a state older than this.
    seed: seed of the training restarts.
    expect_teacher: lockstep only; wait for a teacher's answer to every state from the very first
      one, before its liveliness token has been seen (the plant starts time only when it has
      joined), until that token is seen to go.
    lockstep_answer: lockstep with a teacher: ``parallel`` (a provisional command while the teacher
      answers) or ``serial`` (the command only after the teacher's answer); the same numbers either way.
    job_timeout_s: realtime; a background save or load still running after this is abandoned
      (:mod:`services.policy.background`), and shutdown waits at most this for a save being written [s].
    train_timeout_s: realtime; the same for a training fit [s].
    journal_checkpoint: realtime with ``model_path``; once the journal holds this many records the model
      is saved there (in the background), which starts the journal afresh: a restart replays at most about
      this many records, however long a flood of corrections went on.
    """

    rate_hz: float = 100.0
    record_hz: float = 10.0
    clock: str = "realtime"
    model_path: str | None = None
    status_hz: float = 10.0
    state_timeout_s: float = 0.1
    seed: int = 0
    expect_teacher: bool = False
    journal_path: str | None = None
    journal_fsync: bool = False
    data_dir: str = DEFAULT_DATA_DIR
    lockstep_answer: str = "parallel"
    job_timeout_s: float = 60.0
    train_timeout_s: float = 1800.0
    journal_checkpoint: int = 2000

    def __post_init__(self) -> None:
        if not 1 <= self.journal_checkpoint <= 10**6:
            raise ConfigError(f"journal_checkpoint={self.journal_checkpoint} outside [1, 1000000] records")
        if not (0.0 < self.job_timeout_s <= 3600.0 and 0.0 < self.train_timeout_s <= 86400.0):
            raise ConfigError(f"job_timeout_s={self.job_timeout_s} must be in (0, 3600] and "
                              f"train_timeout_s={self.train_timeout_s} in (0, 86400]")
        if self.lockstep_answer not in LOCKSTEP_ANSWERS:
            raise ConfigError(f"lockstep_answer {self.lockstep_answer!r} unknown; valid: {', '.join(LOCKSTEP_ANSWERS)}")
        if not 1.0 <= self.rate_hz <= 1000.0:
            raise ConfigError(f"rate_hz={self.rate_hz} outside [1, 1000] Hz")
        if not 0.5 <= self.record_hz <= self.rate_hz:
            raise ConfigError(f"record_hz={self.record_hz} must be in [0.5, rate_hz={self.rate_hz}]")
        if self.clock not in CLOCKS:
            raise ConfigError(f"clock {self.clock!r} unknown; valid: {', '.join(CLOCKS)}")
        if not 0.1 <= self.status_hz <= 100.0:
            raise ConfigError(f"status_hz={self.status_hz} outside [0.1, 100]")
        if not self.state_timeout_s > 0:
            raise ConfigError(f"state_timeout_s={self.state_timeout_s} must be > 0")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The policy server's own options (the session options are the template's)."""
    g = parser.add_argument_group("policy server")
    g.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                   help="control rate [Hz], at most 1000 (default: %(default)s)")
    g.add_argument("--record-rate", type=float, default=10.0, metavar="HZ",
                   help="rate of recorded demonstration points [Hz] (default: %(default)s)")
    g.add_argument("--clock", choices=CLOCKS, default="realtime",
                   help="realtime: tick on the wall clock; lockstep: answer every plant state (default: %(default)s)")
    g.add_argument("--model", default=None, metavar="FILE",
                   help="model file: saved on request and at shutdown (default: none)")
    g.add_argument("--load", default=None, metavar="FILE", help="load a saved model at start (default: none)")
    g.add_argument("--journal", default=None, metavar="FILE",
                   help="append-only journal of corrections, replayed at start with --load "
                        "(default: <model>.journal with --model)")
    g.add_argument("--no-journal", action="store_true", help="keep no journal")
    g.add_argument("--journal-recover", action="store_true",
                   help="start even if the journal is corrupt: apply its intact records (it is copied aside first)")
    g.add_argument("--journal-fsync", action="store_true",
                   help="force every journal record to the disk (survives a power loss, slower)")
    g.add_argument("--execute", action="store_true", help="start executing right away (with --load)")
    g.add_argument("--policy-config", default=None, metavar="FILE",
                   help="JSON file of PolicyConfig fields; with --load only the execution fields "
                        "(use_stabilisation, max_stabilising_force, stabilising_gain, theta, nullspace_stiffness) "
                        "(default: none)")
    g.add_argument("--seed", type=int, default=0, help="seed of the training restarts (default: %(default)s)")
    g.add_argument("--data-dir", default=DEFAULT_DATA_DIR, metavar="DIR",
                   help="the only folder remote save/load requests may name files in (default: %(default)s)")
    g.add_argument("--journal-checkpoint", type=int, default=2000, metavar="N",
                   help="realtime with --model: save the model once the journal holds N records, which starts it "
                        "afresh, so a restart replays at most about N (default: %(default)s)")
    g.add_argument("--job-timeout", type=float, default=60.0, metavar="S",
                   help="realtime: a background save or load still running after S seconds is abandoned, and "
                        "shutdown waits at most S for a save (default: %(default)s)")
    g.add_argument("--expect-teacher", action="store_true",
                   help="lockstep: wait for the teacher's answer to every state from the first one")
    g.add_argument("--lockstep-answer", choices=LOCKSTEP_ANSWERS, default="parallel",
                   help="lockstep with a teacher: parallel sends a provisional command while the teacher answers "
                        "(the plant applies it if the answer is quiet); serial waits for the teacher first; the "
                        "numbers are the same (default: %(default)s)")
