"""Every Zenoh key expression the system uses, in one place.

All keys live under ``ilosa/<robot>/``, so several robots can share one mesh.
The README's contract section lists the same table; keep both in step.

=================================  ===================  =====================================
key                                from -> to           payload (``services.schemas`` kind)
=================================  ===================  =====================================
``ilosa/<r>/state``                plant -> all         ``state``
``ilosa/<r>/cmd/impedance``        policy -> plant      ``impedance``
``ilosa/<r>/teleop/feedback``      teleop -> policy     ``feedback``
``ilosa/<r>/teleop/buttons``       teleop -> policy     ``buttons``
``ilosa/<r>/teleop/status``        teleop -> all        ``teleop_status``
``ilosa/<r>/sim/hand``             teacher -> plant     ``hand`` (simulation only)
``ilosa/<r>/policy/status``        policy -> all        ``policy_status``
``ilosa/<r>/plant/status``         plant -> all         ``plant_status``
``ilosa/<r>/events/<source>``      any -> logger        ``event``
``ilosa/<r>/metrics``              logger -> all        ``metrics``
``ilosa/<r>/policy/ctl/<verb>``    queryable            request/reply maps (``ctl``)
``ilosa/<r>/plant/ctl/<verb>``     queryable            request/reply maps (``ctl``): every plant backend
``ilosa/<r>/sim/ctl/<verb>``       queryable            request/reply maps (``ctl``): the simulator
``ilosa/<r>/logger/ctl/<verb>``    queryable            request/reply maps (``ctl``)
``ilosa/<r>/alive/<service>``      liveliness token     (none)
``ilosa/<r>/lockstep/<role>``      liveliness token     (none): a lockstep participant (policy, teacher, logger)
=================================  ===================  =====================================
"""

from __future__ import annotations

import re

from ilosa.errors import ConfigError

ROOT = "ilosa"
DEFAULT_ROBOT = "panda"
#: every key of every robot (``ilosa/**``): what the access-control lists let everyone read
EVERY_KEY = f"{ROOT}/**"
#: the transport floor's own ping and pong (``services.tools.transport_floor``): outside ``ilosa/``, so no
#: service ever hears them
FLOOR_PING, FLOOR_PONG = "floor/ping", "floor/pong"

#: verbs the policy server answers on ``policy/ctl/<verb>``
POLICY_VERBS = ("record", "train", "execute", "stop", "goal", "discard", "save", "load", "status", "reset",
                "configure")
#: verbs a plant backend answers on ``plant/ctl/<verb>`` (``resume``, every backend: leave the start-up hold;
#: ``recover``, the Franka backend: libfranka's error recovery after a reflex)
PLANT_VERBS = ("resume", "recover")
#: verbs the simulated plant answers on ``sim/ctl/<verb>``; scene actions go by name through ``act``
SIM_VERBS = ("reset", "act", "disturbance", "info", "render")
#: verbs the logger answers on ``logger/ctl/<verb>``
LOGGER_VERBS = ("metrics", "flush")
#: roles that take part in the lockstep clock; ``logger`` only joins (time starts once it records) and
#: answers nothing
LOCKSTEP_ROLES = ("policy", "teacher", "logger")

_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")


def check_name(name: str, what: str = "robot id") -> str:
    """Return ``name`` if it is a single safe key chunk, else raise ConfigError."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ConfigError(f"{what} {name!r} must be letters, digits, '_' or '-' (one key chunk)")
    return name


class Keys:
    """Key expressions for one robot id.

    >>> Keys("panda").state
    'ilosa/panda/state'
    >>> Keys.any_robot().policy_ctl_all
    'ilosa/*/policy/ctl/*'
    """

    def __init__(self, robot: str = DEFAULT_ROBOT, *, _any: bool = False) -> None:
        self.robot = "*" if _any else check_name(robot)
        base = f"{ROOT}/{self.robot}"
        self.base = base
        self.all = f"{base}/**"
        self.state = f"{base}/state"
        self.cmd_impedance = f"{base}/cmd/impedance"
        self.teleop_feedback = f"{base}/teleop/feedback"
        self.teleop_buttons = f"{base}/teleop/buttons"
        self.teleop_status = f"{base}/teleop/status"
        self.teleop_all = f"{base}/teleop/*"
        self.sim_hand = f"{base}/sim/hand"
        self.policy_status = f"{base}/policy/status"
        self.plant_status = f"{base}/plant/status"
        self.events_all = f"{base}/events/*"
        self.events_prefix = f"{base}/events/"  # every events/<source> key begins so
        self.metrics = f"{base}/metrics"
        self.alive_all = f"{base}/alive/*"
        self.lockstep_all = f"{base}/lockstep/*"
        self.policy_ctl_all = f"{base}/policy/ctl/*"
        self.plant_ctl_all = f"{base}/plant/ctl/*"
        self.sim_ctl_all = f"{base}/sim/ctl/*"
        self.logger_ctl_all = f"{base}/logger/ctl/*"

    @classmethod
    def any_robot(cls) -> "Keys":
        """The same key expressions for every robot (``ilosa/*/...``): for access-control lists and for
        listening to a whole fleet (:meth:`robot_of` tells a concrete key's robot)."""
        return cls(_any=True)

    @staticmethod
    def robot_of(key: str) -> str:
        """The robot id of a concrete key ``ilosa/<robot>/...``."""
        return str(key).split("/", 2)[1]

    def events(self, source: str) -> str:
        return f"{self.base}/events/{check_name(source, 'event source')}"

    def _chosen(self, path: str, value: str, valid: tuple[str, ...], what: str) -> str:
        """``<base>/<path>/<value>`` when value is one of ``valid``, else ConfigError listing them."""
        if value not in valid:
            raise ConfigError(f"{what} {value!r} unknown; valid: {', '.join(valid)}")
        return f"{self.base}/{path}/{value}"

    def policy_ctl(self, verb: str) -> str:
        return self._chosen("policy/ctl", verb, POLICY_VERBS, "policy control verb")

    def plant_ctl(self, verb: str) -> str:
        return self._chosen("plant/ctl", verb, PLANT_VERBS, "plant control verb")

    def sim_ctl(self, verb: str) -> str:
        return self._chosen("sim/ctl", verb, SIM_VERBS, "sim control verb")

    def logger_ctl(self, verb: str) -> str:
        return self._chosen("logger/ctl", verb, LOGGER_VERBS, "logger control verb")

    def alive(self, service: str) -> str:
        return f"{self.base}/alive/{check_name(service, 'service name')}"

    def lockstep(self, role: str) -> str:
        return self._chosen("lockstep", role, LOCKSTEP_ROLES, "lockstep role")

    @staticmethod
    def last_chunk(key: str) -> str:
        """The final chunk of a key, e.g. the service name of an ``alive/<service>`` token."""
        return str(key).rsplit("/", 1)[-1]

    def kind_of(self, key: str) -> str | None:
        """The schema kind carried on a concrete key, or None for keys without a schema."""
        key = str(key)
        table = {
            self.state: "state",
            self.cmd_impedance: "impedance",
            self.teleop_feedback: "feedback",
            self.teleop_buttons: "buttons",
            self.teleop_status: "teleop_status",
            self.sim_hand: "hand",
            self.policy_status: "policy_status",
            self.plant_status: "plant_status",
            self.metrics: "metrics",
        }
        if key in table:
            return table[key]
        if key.startswith(self.events_prefix):
            return "event"
        return None
