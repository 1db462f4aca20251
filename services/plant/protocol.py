"""The :class:`Plant` protocol: what every robot backend implements, and nothing more.

A plant is driven from one thread (the plant service's), once per tick of period ``dt`` [s]:

1. :meth:`Plant.reading` -- the measured state: a dict with the ``state`` message's robot fields
   ``t`` [s], ``tcp_pos`` (3,) [m], ``tcp_quat`` (4,) wxyz, ``twist`` (6,) [m/s, rad/s], ``q`` (7,)
   [rad], ``dq`` (7,) [rad/s], ``f_ext`` (3,) [N], ``mode``, ``task`` (a JSON-able map), and for a
   real arm ``age`` [s] (time since the sample was measured). None before the first sample.
2. the service asks the shared :class:`services.plant.hold.HoldPolicy` whether the latest command
   may pass, then calls :meth:`Plant.command` with it (a decoded ``impedance`` message:
   ``mode``, ``attractor`` (3,) [m], ``attractor_quat`` (4,) or None, ``stiffness`` (3,) [N/m],
   ``nullspace_q`` (7,) [rad] or None, ``nullspace_stiffness`` [N m/rad]) or :meth:`Plant.hold`.
   ``command`` returns False when the backend refuses it (its own limits); the previous command
   then stays in force. ``hold`` is a compliant hold at the pose measured when it began (latched
   while it lasts) and is never refused.
3. :meth:`Plant.advance` -- a simulator steps ``dt`` of physics; a real arm does nothing.
   :attr:`Plant.time` is robot time [s], the ``t`` of events.

Actions are named (:meth:`Plant.actions`, :meth:`Plant.act`): the simulator's ``reset``,
``disturbance_on``/``off`` and what its scene declares (``remove_box`` in ``box``). An unknown
name raises :class:`ilosa.errors.ConfigError` naming the valid ones. :meth:`Plant.close` releases
the backend. ``clocks`` says which plant clocks the backend supports (``lockstep`` needs a plant
that only moves when told to).

A simulator offers more (:class:`SimExtras`): the teacher's virtual ``hand``, pictures (``render``,
``renderer_of_now``), its scene's ``info`` and ``workspace_floor``, the physics ``substeps`` of a tick, a clock of its
own (``owns_its_clock``: its time stands still for a late command instead of holding) and the simulator's
refusal counters (``sim``). The plant service asks once, at construction, whether its plant has them.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Protocol, runtime_checkable


@runtime_checkable
class Plant(Protocol):
    """One robot backend (see the module docstring)."""

    scene: str
    clocks: tuple[str, ...]

    @property
    def time(self) -> float:
        """Robot time now [s] (the simulator's: simulated time across resets; a real arm's: its clock)."""
        ...

    def reading(self) -> dict[str, Any] | None: ...

    def command(self, cmd: Mapping[str, Any]) -> bool: ...

    def hold(self) -> None: ...

    def actions(self) -> tuple[str, ...]: ...

    def act(self, name: str, request: Mapping[str, Any] | None = None) -> str | None: ...

    def advance(self, dt: float) -> None: ...

    def close(self) -> None: ...


@runtime_checkable
class SimExtras(Protocol):
    """What a simulated plant offers besides :class:`Plant` (:class:`sim_bridge.SimPlant`; see the module docstring).

    sim: the simulator, whose ``refused_commands``, ``hands_refused`` and ``hand_force_capped`` counters the
    plant's status carries.
    """

    owns_its_clock: bool
    info: Mapping[str, Any]
    workspace_floor: float | None
    sim: Any

    def substeps(self, dt: float) -> int: ...

    def hand(self, target: Any, stiffness: float | None = None, damping: float | None = None) -> bool: ...

    def check_action(self, name: str) -> str: ...

    def render(self, path: str, width: int = 640, height: int = 480) -> str: ...

    def renderer_of_now(self) -> Callable[..., str]: ...
