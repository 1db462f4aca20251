"""The one registry of experiments and scripted teachers.

Each experiment folder ``services/experiments/<task>/`` registers, in its ``__init__.py``, its teacher
(:func:`register_teacher`: the task name a ``teacher_service --task`` and a spec's ``task`` use) and
its experiments (:func:`register`: a frozen :class:`ExperimentSpec` with the :class:`Experiment`
subclass that analyses its runs). :func:`load` imports every sub-package of ``services.experiments``
once, so adding a folder adds its experiments: no list to edit anywhere else. ``ilosa experiment``,
the teacher service and the tests all resolve names here.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Mapping

from ilosa.errors import ConfigError

if TYPE_CHECKING:
    from .teacher import Teacher


def _frozen(m: Mapping | None) -> Mapping:
    return MappingProxyType(dict(m or {}))


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return value


@dataclass(frozen=True)
class PhaseSpec:
    """A later phase of a run that executes the taught model with another teacher (e.g. disturbances)."""

    task: str
    teacher_config: Mapping = field(default_factory=dict)
    policy_config: Mapping = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "teacher_config", _frozen(self.teacher_config))
        object.__setattr__(self, "policy_config", _frozen(self.policy_config))

    def to_dict(self) -> dict[str, Any]:
        return {"task": self.task, "teacher_config": _plain(self.teacher_config),
                "policy_config": _plain(self.policy_config)}


@dataclass(frozen=True)
class ExperimentSpec:
    """What one experiment runs (SI units).

    name: the ``ilosa experiment <name>``; description: one line for ``ilosa experiment list``;
    scene: the plant's scene (``sim_bridge/scenes/<scene>``); task: the registered teacher;
    teacher_config / policy_config / sim_config: overrides of the teacher's config, ``PolicyConfig`` and
    ``SimConfig`` (the runner adds ``"seed"`` to teacher_config); runs: default number of runs (seeds
    base..base+runs-1); max_time_s: robot-time horizon of a run (0: until the teacher is done);
    phases, disturbed: a run that teaches first and then executes the saved model once per later phase
    name with the ``disturbed`` :class:`PhaseSpec` (phase "with_prior" switches the prior on);
    envelope: overrides of the plant's motion envelope (``services/plant/envelope.py`` fields, the plant's
    ``--envelope`` file; empty: the Panda's defaults with the scene's floor), for an experiment whose variant a
    default would stop (its report says which and why).
    """

    name: str
    description: str
    scene: str
    task: str
    teacher_config: Mapping = field(default_factory=dict)
    policy_config: Mapping = field(default_factory=dict)
    sim_config: Mapping = field(default_factory=dict)
    runs: int = 1
    max_time_s: float = 0.0
    phases: tuple[str, ...] = ()
    disturbed: PhaseSpec | None = None
    envelope: Mapping = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("name", "description", "scene", "task"):
            v = getattr(self, name)
            if not isinstance(v, str) or not v.strip() or "\n" in v:
                raise ConfigError(f"ExperimentSpec.{name}={v!r} must be a non-empty single line")
        if not isinstance(self.runs, int) or self.runs < 1:
            raise ConfigError(f"ExperimentSpec {self.name}: runs={self.runs!r} must be an integer >= 1")
        if not self.max_time_s >= 0:
            raise ConfigError(f"ExperimentSpec {self.name}: max_time_s={self.max_time_s} must be >= 0")
        if bool(self.phases) != (self.disturbed is not None):
            raise ConfigError(f"ExperimentSpec {self.name}: phases and disturbed go together")
        for name in ("teacher_config", "policy_config", "sim_config"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        object.__setattr__(self, "phases", tuple(self.phases))

    def tasks(self) -> tuple[str, ...]:
        """Every teacher this experiment uses."""
        return (self.task,) + ((self.disturbed.task,) if self.disturbed is not None else ())

    def to_dict(self) -> dict[str, Any]:
        """The configuration as ``metrics.json`` records it (without the default number of runs)."""
        out: dict[str, Any] = {"scene": self.scene, "task": self.task, "teacher_config": _plain(self.teacher_config),
                               "policy_config": _plain(self.policy_config), "sim_config": _plain(self.sim_config)}
        if self.max_time_s:
            out["max_time_s"] = self.max_time_s
        if self.phases:
            out["phases"] = self.phases
            out["disturbed"] = self.disturbed.to_dict()
        return out


class Experiment:
    """Analysis and report of one experiment; one instance per registered spec (``self.spec``).

    The runner calls :meth:`run` once per seed (by default one session, :func:`.runner.run_phase`),
    then :meth:`summarise` over the runs and :meth:`report` for the markdown section (PNG figures are
    written into ``out_dir``). ``doc`` heads the experiment's report.
    """

    doc: str = ""

    def __init__(self, spec: ExperimentSpec) -> None:
        self.spec = spec

    @property
    def name(self) -> str:
        return self.spec.name

    def run(self, seed: int, folder: Path, rate: float) -> tuple[dict, Any]:
        """One run: (JSON-able metrics, its recording or recordings)."""
        from .runner import run_single

        return run_single(self, seed, folder, rate)

    def analyse(self, rec: Any, teacher_rounds: list[dict]) -> dict[str, Any]:
        """Per-run metrics from the recording and the teacher's round records (as note details)."""
        raise NotImplementedError

    def summarise(self, runs: list[dict]) -> dict[str, Any]:
        raise NotImplementedError

    def report(self, summary: dict, runs: list[dict], out_dir: Path, recs: list[Any]) -> str:
        raise NotImplementedError


_EXPERIMENTS: dict[str, Experiment] = {}
_TEACHERS: dict[str, type] = {}
_loaded = False


def register_teacher(task: str, cls: type) -> None:
    """Make ``cls`` (a :class:`~.teacher.Teacher` subclass with a ``Config``) the teacher of ``task``."""
    if not task or task in _TEACHERS and _TEACHERS[task] is not cls:
        raise ConfigError(f"teacher task {task!r} is empty or already registered")
    if not hasattr(cls, "Config"):
        raise ConfigError(f"teacher {cls.__name__} has no Config")
    _TEACHERS[task] = cls


def register(spec: ExperimentSpec, experiment: type[Experiment]) -> Experiment:
    """Register ``spec`` analysed by an instance of ``experiment``; returns that instance."""
    if spec.name in ("all", "list"):
        raise ConfigError(f"experiment name {spec.name!r} is reserved")
    old = _EXPERIMENTS.get(spec.name)
    if old is not None and (old.spec != spec or type(old) is not experiment):
        raise ConfigError(f"experiment {spec.name!r} is already registered")
    _EXPERIMENTS[spec.name] = inst = old or experiment(spec)
    return inst


def unregister(name: str) -> None:
    """Forget an experiment (for a test's throw-away experiment)."""
    _EXPERIMENTS.pop(name, None)


def unregister_teacher(task: str) -> None:
    _TEACHERS.pop(task, None)


def load() -> None:
    """Import every experiment folder (sub-package of ``services.experiments``) once."""
    global _loaded
    if _loaded:
        return
    here = Path(__file__).parent
    for info in sorted(pkgutil.iter_modules([str(here)]), key=lambda i: i.name):
        if info.ispkg:
            importlib.import_module(f"{__package__}.{info.name}")
    _loaded = True


def experiments() -> dict[str, Experiment]:
    """Every registered experiment by name, sorted; ConfigError if a spec names an unknown teacher."""
    load()
    for exp in _EXPERIMENTS.values():
        for task in exp.spec.tasks():
            if task not in _TEACHERS:
                raise ConfigError(f"experiment {exp.name!r} uses teacher {task!r}; known: {', '.join(sorted(_TEACHERS))}")
    return dict(sorted(_EXPERIMENTS.items()))


def experiment(name: str) -> Experiment:
    """The experiment registered as ``name``; ConfigError naming the known ones."""
    known = experiments()
    if name not in known:
        raise ConfigError(f"unknown experiment {name!r}; known: {', '.join(known)}")
    return known[name]


def teachers() -> dict[str, type]:
    """Every registered teacher class by task name, sorted."""
    load()
    return dict(sorted(_TEACHERS.items()))


def make_teacher(task: str, scene: dict, overrides: dict | None = None) -> "Teacher":
    """The registered teacher of ``task`` for the scene info ``scene``, its ``Config`` fields overridden."""
    known = teachers()
    if task not in known:
        raise ConfigError(f"no scripted teacher for task {task!r}; known: {', '.join(known)}")
    cls = known[task]
    try:
        cfg = cls.Config(**(overrides or {}))
    except TypeError as exc:
        raise ConfigError(f"bad teacher config for {task!r}: {exc}") from None
    return cls(scene, cfg)
