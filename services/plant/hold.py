"""The one safe-hold policy of every plant backend: when the policy's command may reach the arm.

Pure and Zenoh-free: a :class:`HoldPolicy` is told what happened (a command received, the policy's
liveliness, a resume, a failure of the plant itself) and answers, once per tick, whether the latest
command is forwarded or the arm holds, with one :class:`HoldReason`. Every backend (``sim``,
``ros2``, ``franka``, ...) runs the same instance type, so a hold means the same on every robot.

Rules, in order (the first that fires is the reason):

1. ``no_state`` / ``state_stale``: the backend has no measured state, or it is older than
   ``max_state_age_s``, or the backend found one of its state topics stale (``stale``, judged per
   topic by :mod:`services.plant.freshness`) (real arms only; the simulator's state is always current).
2. **latched** hold -- ``not_resumed`` (the plant has just started or restarted), ``send_failed``
   (the plant could not send its own state), ``plant_fault`` (the backend failed), ``hold_only``:
   the arm holds until an explicit :meth:`HoldPolicy.resume` *and* then a command received after
   that resume (a *fresh* one). A command older than the resume never releases it.
3. ``policy_lost``: the policy's liveliness token went away while commands were flowing. It
   **latches**, as the start-up hold does: a token that comes back (a router outage that ends, a
   restarted policy) never resumes motion by itself; the arm holds until :meth:`HoldPolicy.resume`
   (``plant/ctl/resume``, which a policy server sends when it starts recording or executing) and then
   a fresh command.
4. ``no_command``: resumed (or never latched) but no command received yet.
5. ``command_invalid``: the latest command failed validation.
6. ``command_timeout``: the latest command is older than ``command_timeout_s`` (realtime clocks;
   under lockstep the plant's clock is frozen while it waits, so the service calls
   :meth:`HoldPolicy.hold` itself when an answer is late).

A backend may add a reason from the command shaping of a real arm (``attractor_jump``, a
``command_invalid`` found late) or from its motion envelope (:mod:`services.plant.envelope`:
``workspace``, ``speed_limit``, ``joint_limit``); it reports it through :meth:`HoldPolicy.hold`.
Whatever the reason, a real arm's hold latches the pose measured when it began
(:mod:`services.plant.equilibrium`).
``hold_only`` is a backend started never to forward commands.

The text a plant publishes in ``state.hold_reason`` and ``plant_status.hold_reason`` is
``"<reason>: <detail>"`` (see :meth:`Verdict.text`), so a reader may match on the code before
the colon. A command in mode ``hold`` from the policy is forwarded, not a safe hold: the plant
reports ``safe_hold`` only for holds it imposes.

Times are seconds on one monotonic clock chosen by the caller (wall or robot time).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from ilosa.errors import ConfigError


class HoldReason(str, enum.Enum):
    """Why a plant holds (the code before the colon of ``hold_reason``)."""

    NOT_RESUMED = "not_resumed"
    SEND_FAILED = "send_failed"
    PLANT_FAULT = "plant_fault"
    NO_STATE = "no_state"
    STATE_STALE = "state_stale"
    POLICY_LOST = "policy_lost"
    NO_COMMAND = "no_command"
    COMMAND_INVALID = "command_invalid"
    COMMAND_TIMEOUT = "command_timeout"
    ATTRACTOR_JUMP = "attractor_jump"
    HOLD_ONLY = "hold_only"
    WORKSPACE = "workspace"
    SPEED_LIMIT = "speed_limit"
    JOINT_LIMIT = "joint_limit"

    def __str__(self) -> str:
        return self.value


#: reasons that only :meth:`HoldPolicy.resume` followed by a fresh command can clear
LATCHED = frozenset({HoldReason.NOT_RESUMED, HoldReason.SEND_FAILED, HoldReason.PLANT_FAULT,
                     HoldReason.HOLD_ONLY, HoldReason.POLICY_LOST})
HOLD_REASONS: tuple[str, ...] = tuple(r.value for r in HoldReason)


def reason_code(text: str) -> str:
    """The reason code of a published ``hold_reason`` text ("" when not holding)."""
    return text.split(":", 1)[0].strip()


@dataclass(frozen=True)
class Verdict:
    """One tick's answer: forward the latest command (``reason`` None) or hold for ``reason``."""

    reason: HoldReason | None
    detail: str = ""

    @property
    def hold(self) -> bool:
        return self.reason is not None

    @property
    def text(self) -> str:
        """``"<reason>: <detail>"``, or "" when forwarding."""
        if self.reason is None:
            return ""
        return f"{self.reason.value}: {self.detail}" if self.detail else self.reason.value


FORWARD = Verdict(None)


@dataclass(frozen=True)
class HoldConfig:
    """Limits of the hold policy.

    command_timeout_s: hold when the latest command is older than this [s] (None: never, lockstep).
    max_state_age_s: hold when the measured state is older than this [s] (None: the state is
      always current, as in simulation).
    start_latched: start in the ``not_resumed`` hold (a plant that comes up must be told to move).
    """

    command_timeout_s: float | None = 0.05
    max_state_age_s: float | None = None
    start_latched: bool = True

    def __post_init__(self) -> None:
        for name in ("command_timeout_s", "max_state_age_s"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))
                                  or not math.isfinite(v) or v <= 0):
                raise ConfigError(f"{name}={v!r} must be a finite number of seconds > 0, or None")


class HoldPolicy:
    """The hold state machine of one plant; the caller serialises the calls (one plant thread).

    Commands are numbered by the caller in the order they are received (``index`` 1, 2, ...); a
    resume remembers the newest index received so far, and only a later one is fresh.
    """

    def __init__(self, config: HoldConfig = HoldConfig()) -> None:
        self.config = config
        self._latched: Verdict | None = Verdict(HoldReason.NOT_RESUMED, "started in hold; waiting for resume") \
            if config.start_latched else None
        self._resumed_at: int | None = None
        self._held: Verdict | None = None  # a hold imposed from outside until the next fresh command
        self.current: Verdict = self._latched or Verdict(HoldReason.NO_COMMAND, "no command yet")

    # -- what happened ------------------------------------------------------------------------------
    def resume(self, newest_index: int) -> None:
        """An explicit resume: the next command received after ``newest_index`` releases a latched hold."""
        self._resumed_at = int(newest_index)

    def latch(self, reason: HoldReason, detail: str = "") -> Verdict:
        """Hold for ``reason`` until a resume and then a fresh command (see rule 1); returns the verdict."""
        self._latched, self._resumed_at = Verdict(HoldReason(reason), detail), None
        self.current = self._latched
        return self.current

    def hold(self, reason: HoldReason, detail: str = "", latest_index: int = 0) -> Verdict:
        """Hold for ``reason`` until a command received after ``latest_index`` (a transient hold)."""
        self._held = (Verdict(HoldReason(reason), detail), int(latest_index))
        if self._latched is None:
            self.current = self._held[0]
        return self.current

    @property
    def latched(self) -> bool:
        return self._latched is not None

    # -- the verdict of one tick ----------------------------------------------------------------------
    def check(self, *, now: float, index: int, received_at: float = -math.inf, valid: bool = True,
              detail: str = "", policy_alive: bool = True, state_age: float | None = 0.0,
              stale: str = "") -> Verdict:
        """The verdict for the latest command (``index`` 0: none yet) received at ``received_at``.

        valid/detail: whether it passed validation (and why not). policy_alive: the liveliness
        token is present. state_age: age of the measured state [s] (None: no state yet).
        stale: why a state topic is stale ("" when all are fresh or the backend does not judge per topic).
        """
        if self._latched is not None and self._resumed_at is not None and index > self._resumed_at:
            self._latched = None  # resumed, and a fresh command since
        if state_age is None:
            return self._set(Verdict(HoldReason.NO_STATE, "no robot state received yet"))
        limit = self.config.max_state_age_s
        if limit is not None and not (state_age <= limit):
            return self._set(Verdict(HoldReason.STATE_STALE,
                                     f"robot state {1e3 * state_age:.0f} ms old > {1e3 * limit:.0f} ms"))
        if stale:
            return self._set(Verdict(HoldReason.STATE_STALE, stale))
        if self._latched is not None:
            return self._set(self._latched)
        if not policy_alive and index > 0:  # latched: a returning token does not resume by itself
            return self._set(self.latch(HoldReason.POLICY_LOST, "policy liveliness token lost; waiting for resume"))
        if index <= 0:
            return self._set(Verdict(HoldReason.NO_COMMAND, "no command yet"))
        if self._held is not None:
            if index <= self._held[1]:
                return self._set(self._held[0])
            self._held = None
        if not valid:
            return self._set(Verdict(HoldReason.COMMAND_INVALID, detail))
        timeout = self.config.command_timeout_s
        if timeout is not None and now - received_at > timeout:
            return self._set(Verdict(HoldReason.COMMAND_TIMEOUT,
                                     f"no command for more than {1e3 * timeout:.0f} ms"))
        return self._set(FORWARD)

    def _set(self, verdict: Verdict) -> Verdict:
        self.current = verdict
        return verdict
