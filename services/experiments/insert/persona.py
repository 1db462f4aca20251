"""The fifteen participants of the insertion study: how the inserting person behaves, and who each one is.

:class:`InsertTeacherConfig` holds the person's settings, most as (low, high) ranges; :func:`persona` draws
one participant (:class:`Persona`) from the config's seed, so seed k is always the same person.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from ilosa.errors import ConfigError

from ..teacher import require_positive

HABITS = ("down", "align", "mixed")
#: the persona traits drawn uniformly from the config's (low, high) ranges
TRAITS = ("gain", "direction_noise", "reaction_s", "patience_s", "deflection", "demo_speed", "wobble", "nudge",
          "align_error", "lead_in_trust")


@dataclass(frozen=True)
class InsertTeacherConfig:
    """How the inserting person behaves (SI units: m, s); ranges are (low, high) for :func:`persona`.

    seed: which participant (draws the persona); vary: False gives every seed the middle of each range
      and the "mixed" habit (a nominal person, for tests).
    feedback_hz, device_scale, dead_band: the SpaceNavigator: message rate [Hz], attractor increment at
      full deflection [m] (0.04), normalised deflection below which an axis reads zero (0.05).
    gain: share of the seen error a burst adds up to; direction_noise: std of the noise added to the
      unit direction of a push; nudge: the sideways part of a push is at most this [m] (the person knows
      the hole is small and nudges until the peg slides); reaction_s: perception and reaction delay; patience_s: how long a stuck
      peg is watched before a push, and between pushes; deflection: how far the cap is pushed (0..1);
      demo_speed: hand speed while carrying the peg [m/s]; wobble: lateral wander of the carrying hand
      [m]; align_error: std of where the person thinks the hole's centre is when lining up the peg
      [m]; habit: "down" pushes mostly down and only a little sideways, "align" lines up first and
      then pushes down, "mixed" does both in one push once the peg is within ``mixed_within`` [m] of the
      hole ("random": the habits in turn by seed, so any three consecutive participants have all three).
      A "down" person presses a stuck peg at most ``stubborn`` times in a round before lining it up, and
      presses again only if the last press took it ``press_progress`` deeper [m]; a press that did not help
      is not repeated.
    seat_margin, presses_home: a careful person labels the goal with the peg pressed home, seen within
      ``seat_margin`` of the hole's floor [m], and presses a peg that is in but stops short down first
      (at most ``stubborn`` times); the others press the goal button as soon as the peg is in (past the
      success depth). ``presses_home`` is the share of careful people among the participants.
    hover: height of the peg tip above the mouth where the demonstrating hand lines it up [m].
    lift: a peg seen resting beside the hole (its tip outside the mouth) is lifted by this much while it is
      moved over the hole, whatever the person's habit [m].
    approach: height of the peg tip above the mouth where the carry ends, over the hole [m].
    insert_speed: hand speed pushing the peg down in the demonstration [m/s].
    lateral_tolerance: a peg whose tip is seen within this of the hole's centre counts as lined up [m].
    lead_in_trust: the socket's mouth is visibly bevelled (``chamfer`` in the scene); a person trusts
      this share of the bevel (plus half the clearance) to guide a pressed peg in, and presses instead
      of lining up once the peg is seen that close to the hole's centre (a trait: some are careful).
    stuck_speed: below this TCP speed [m/s] the peg is seen as stuck; settle_s: an inserted peg this
      long still ends the round; round_timeout_s: a round lasting longer fails; max_rounds: the
      person gives up after this many rounds; between_rounds_s: pause between rounds.
    burst_messages: at most this many messages in one push; push_depth: a downward push adds this
      much beyond the remaining depth [m].
    drift_speed, counter_s: a peg near the mouth seen sliding away from the hole faster than this [m/s]
      gets a counter-push of its velocity times counter_s [s] (and a little toward the hole); the velocity
      is judged over memory_s [s], and only beyond counter_beyond [m] from the hole's centre.
    hand_stiffness, hand_damping: the virtual hand [N/m, N s/m].
    """

    seed: int = 0
    vary: bool = True
    feedback_hz: float = 20.0
    device_scale: float = 0.04
    dead_band: float = 0.05
    gain: tuple = (0.5, 1.2)
    direction_noise: tuple = (0.05, 0.35)
    reaction_s: tuple = (0.2, 0.5)
    patience_s: tuple = (0.4, 1.5)
    deflection: tuple = (0.05, 0.1)
    demo_speed: tuple = (0.05, 0.12)
    wobble: tuple = (0.0, 0.008)
    nudge: tuple = (0.002, 0.005)
    align_error: tuple = (0.0005, 0.003)
    lead_in_trust: tuple = (0.2, 0.7)
    habit: str = "random"
    hover: float = 0.01
    lift: float = 0.01
    approach: float = 0.03
    insert_speed: float = 0.03
    lateral_tolerance: float = 0.0004
    stuck_speed: float = 0.0015
    settle_s: float = 0.5
    round_timeout_s: float = 12.0
    max_rounds: int = 6
    between_rounds_s: float = 0.3
    burst_messages: int = 6
    push_depth: float = 0.005
    drift_speed: float = 0.005
    counter_s: float = 0.25
    memory_s: float = 0.2
    counter_beyond: float = 0.002
    stubborn: int = 3
    press_progress: float = 0.001
    seat_margin: float = 0.0015
    presses_home: float = 0.5
    mixed_within: float = 0.004
    hand_stiffness: float = 1000.0
    hand_damping: float = 60.0

    def __post_init__(self) -> None:
        for name in TRAITS:
            v = getattr(self, name)
            try:
                lo, hi = (float(a) for a in v)
            except (TypeError, ValueError):
                raise ConfigError(f"InsertTeacherConfig.{name}={v!r} must be a range (low, high)") from None
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
                raise ConfigError(f"InsertTeacherConfig.{name}={v!r} must satisfy 0 <= low <= high")
            object.__setattr__(self, name, (lo, hi))
        if not 0 < self.deflection[1] <= 1:
            raise ConfigError(f"InsertTeacherConfig.deflection={self.deflection} must lie in (0, 1]")
        require_positive(self, ("feedback_hz", "device_scale", "hover", "lift", "insert_speed", "lateral_tolerance",
                                "stuck_speed", "settle_s", "round_timeout_s", "hand_stiffness", "approach"))
        if self.demo_speed[0] <= 0 or self.patience_s[0] <= 0 or self.gain[0] <= 0:
            raise ConfigError("InsertTeacherConfig: demo_speed, patience_s and gain must be > 0")
        if not 0 <= self.dead_band < 1:
            raise ConfigError(f"InsertTeacherConfig.dead_band={self.dead_band} must be in [0, 1)")
        if self.habit not in HABITS + ("random",):
            raise ConfigError(f"InsertTeacherConfig.habit={self.habit!r}; valid: {', '.join(HABITS)}, random")
        if not 0 <= self.presses_home <= 1:
            raise ConfigError(f"InsertTeacherConfig.presses_home={self.presses_home} must be in [0, 1]")
        if self.max_rounds < 1 or self.burst_messages < 1:
            raise ConfigError("InsertTeacherConfig.max_rounds and burst_messages must be >= 1")


@dataclass(frozen=True)
class Persona:
    """One participant (units as in :class:`InsertTeacherConfig`)."""

    gain: float
    direction_noise: float
    reaction_s: float
    patience_s: float
    deflection: float
    demo_speed: float
    wobble: float
    nudge: float
    align_error: float
    lead_in_trust: float
    habit: str
    presses_home: bool = True

    def to_dict(self) -> dict:
        return {f.name: (getattr(self, f.name) if isinstance(getattr(self, f.name), (str, bool))
                         else round(float(getattr(self, f.name)), 6)) for f in fields(self)}


def persona(config: InsertTeacherConfig) -> Persona:
    """The participant for ``config.seed``: each trait uniform in its range (the middle if not ``vary``)."""
    rng = np.random.default_rng([config.seed, 0x1A5E27])
    traits = {}
    for name in TRAITS:
        lo, hi = getattr(config, name)
        u = float(rng.uniform()) if config.vary else 0.5
        traits[name] = lo + u * (hi - lo)
    habit = config.habit
    if habit == "random":  # balanced like a study's groups: seeds 0, 3, 6, ... push down first, and so on
        habit = HABITS[config.seed % len(HABITS)] if config.vary else "mixed"
    home = bool(rng.uniform() < config.presses_home) if config.vary else True
    return Persona(habit=habit, presses_home=home, **traits)
