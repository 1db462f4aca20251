"""The gripper learned along the demonstration: the nearest demonstrated width, with hysteresis.

The authors' release records the hand's width with every demonstration point (``training_gripper``) and at
execution commands the width of the training point of largest k* (``ILoSA/ILoSA.py`` at
franzesegiovanni/ILoSA@00441ccf, ``Interactive_Control``: ``gripper_goal = training_gripper[index_max_k_star]``
then ``move_gripper(gripper_goal)``). This module keeps that rule and adds what it lacks: a dead band so the
hand does not chatter between open and closed where the two labels meet, and corrections.

Maths. Data: m points X (m, 3) [m] with widths w (m,) [m]; the policy kernel's lengthscales ℓ (3,) [m]. The
kernel's metric is the scaled distance

    d_i(x) = |(x − X_i) / ℓ|      (dimensionless, lengthscale units),

and for the RBF kernel k(x, X_i) = s² exp(−½ d_i²), so the largest k* is the smallest d_i: the release's rule
is the nearest point in this metric. Each width has a state, *open* when w_i ≥ open_width − open_margin, else
*closed* (closing, or holding something). With D_open(x), D_closed(x) the smallest d_i over the open and the
closed points (+∞ over none):

* stateless (:meth:`GripperModel.target`): the width of the nearest point, i* = argmin_i d_i (lowest index on
  a tie), exactly the release's rule;
* with hysteresis h ≥ 0 [lengthscales] and the state s the hand was last commanded
  (:meth:`GripperModel.command`): the state switches to the other one, s̄, only when D_s̄(x) + h < D_s(x);
  the width is that of the nearest point of the chosen state. h = 0 is the stateless rule (up to ties).
  Across the surface D_open = D_closed the command changes once, and only changes back after x has moved
  back by about h·ℓ/2: a hand at that surface does not chatter.

Corrections (:meth:`GripperModel.relabelled`): a button press at x asks for the state ``closed`` (True) or
open (False) there. Every point of the other state within ``relabel_radius`` r of x (d_i(x) ≤ r) gets the
width of the asked state (closed_width or open_width; points already in it keep theirs), and x itself is appended with it, so that from then on D_new(x) = 0 and the
command at x switches at once whatever h < r. Cost: O(m) per query and per correction; the model is
immutable (a correction returns a new one).

Units: widths in m (the Franka Hand: 0 to 0.08 m stroke), positions in m, d, h and r in lengthscales.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .errors import ConfigError, InputError


@dataclass(frozen=True)
class GripperConfig:
    """How demonstrated widths become commands (SI units: m; distances in kernel lengthscales).

    open_width: the width of an open hand and of a correction to open [m] (0.08, the Franka Hand's stroke).
    closed_width: the width a correction to closed commands [m] (0.0: close until the fingers meet the object;
      the hand's grasp force limit bounds the squeeze).
    open_margin: a width is *open* when ≥ open_width − open_margin [m] (0.005), else *closed*.
    hysteresis: h, how much nearer [lengthscales] the other state's nearest point must be before the command
      switches (0.2; 0 is the release's stateless nearest-point rule).
    relabel_radius: r, points within this scaled distance of a correction take its state [lengthscales]
      (0.5, where k/s² = e^(−1/8) ≈ 0.88: the command then switches about where the button was pressed, not a
      lengthscale before it); must exceed the hysteresis.
    """

    open_width: float = 0.08
    closed_width: float = 0.0
    open_margin: float = 0.005
    hysteresis: float = 0.2
    relabel_radius: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"GripperConfig.{f.name} must be a finite number >= 0, got {v!r}")
            object.__setattr__(self, f.name, float(v))
        if not self.closed_width < self.open_width - self.open_margin:
            raise ConfigError(f"GripperConfig: closed_width {self.closed_width} m must be below open_width − "
                              f"open_margin = {self.open_width - self.open_margin} m")
        if not self.relabel_radius > self.hysteresis:
            raise ConfigError(f"GripperConfig.relabel_radius {self.relabel_radius} must exceed the hysteresis "
                              f"{self.hysteresis} (a correction must switch the command where it was made)")

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: Any) -> "GripperConfig":
        """Build from :meth:`to_dict`'s form; unknown keys are refused."""
        if not isinstance(d, dict):
            raise ConfigError(f"gripper config must be a mapping, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"unknown gripper config keys {unknown}; valid keys are {sorted(known)}")
        return cls(**d)


@dataclass(frozen=True)
class GripperCommand:
    """A gripper command: ``width`` [m] and whether it is the *closed* state (grasp) or open (move)."""

    width: float
    closed: bool


def _array(a, shape_tail: tuple, name: str) -> np.ndarray:
    v = np.array(a, dtype=float)
    if v.ndim != 1 + len(shape_tail) or v.shape[1:] != shape_tail or not np.isfinite(v).all():
        raise InputError(f"{name} must be a finite (m{''.join(f', {s}' for s in shape_tail)}) array, "
                         f"got shape {v.shape}")
    v.flags.writeable = False
    return v


class GripperModel:
    """Widths along the demonstration (module docstring): X (m, 3) [m], widths (m,) [m], lengthscales (3,) [m]."""

    def __init__(self, X, widths, lengthscales, config: GripperConfig = GripperConfig()) -> None:
        if not isinstance(config, GripperConfig):
            raise ConfigError(f"config must be a GripperConfig, got {type(config).__name__}")
        self.X = _array(X, (3,), "gripper X [m]")
        self.widths = _array(widths, (), "gripper widths [m]")
        self.lengthscales = _array(lengthscales, (), "lengthscales [m]")
        if self.X.shape[0] != self.widths.shape[0] or self.X.shape[0] < 1:
            raise InputError(f"gripper X has {self.X.shape[0]} points and widths {self.widths.shape[0]}; "
                             "they must match and be at least 1")
        if self.lengthscales.shape != (3,) or not (self.lengthscales > 0).all():
            raise InputError(f"lengthscales must be 3 positive values [m], got {self.lengthscales!r}")
        lo, hi = 0.0, config.open_width
        if self.widths.min() < lo or self.widths.max() > hi:
            raise InputError(f"gripper widths must lie in [{lo}, {hi}] m, got {self.widths.min()} to "
                             f"{self.widths.max()}")
        self.config = config
        self._closed = self.widths < config.open_width - config.open_margin
        self._Xs = self.X / self.lengthscales

    @property
    def m(self) -> int:
        """Points held."""
        return int(self.X.shape[0])

    def is_closed(self, width: float) -> bool:
        """The state of a width [m]: closed below open_width − open_margin."""
        return bool(width < self.config.open_width - self.config.open_margin)

    def distances(self, x) -> np.ndarray:
        """Scaled distances d_i(x) = |(x − X_i)/ℓ| (m,) [lengthscales] of x (3,) [m]."""
        x = np.asarray(x, dtype=float)
        if x.shape != (3,) or not np.isfinite(x).all():
            raise InputError(f"x must be a finite (3,) vector [m], got {x!r}")
        diff = self._Xs - x / self.lengthscales
        return np.sqrt(np.einsum("ij,ij->i", diff, diff))

    def target(self, x) -> GripperCommand:
        """The release's rule: the width of the point nearest x (3,) [m] in the kernel's metric."""
        i = int(np.argmin(self.distances(x)))
        return GripperCommand(float(self.widths[i]), bool(self._closed[i]))

    def command(self, x, closed: bool | None = None) -> GripperCommand:
        """The command at x (3,) [m] for a hand last commanded ``closed`` (None: no previous command, the
        stateless :meth:`target`); switches state only when the other state is nearer by the hysteresis."""
        if closed is None:
            return self.target(x)
        d = self.distances(x)
        same = self._closed == bool(closed)
        d_same = np.where(same, d, np.inf)
        d_other = np.where(same, np.inf, d)
        keep = not (d_other.min() + self.config.hysteresis < d_same.min())
        pick = d_same if keep else d_other
        i = int(np.argmin(pick))
        return GripperCommand(float(self.widths[i]), bool(self._closed[i]))

    def relabelled(self, x, closed: bool) -> tuple["GripperModel", int]:
        """A correction at x (3,) [m] to the state ``closed``: the new model and how many points changed
        state (points within relabel_radius of x take the state's width; x is appended with it)."""
        if not isinstance(closed, (bool, np.bool_)):
            raise InputError(f"closed must be True or False, got {closed!r}")
        d = self.distances(x)
        c = self.config
        width = c.closed_width if closed else c.open_width
        near = (d <= c.relabel_radius) & (self._closed != bool(closed))
        widths = self.widths.copy()
        widths[near] = width
        model = GripperModel(np.vstack([self.X, np.asarray(x, dtype=float)]), np.append(widths, width),
                             self.lengthscales, c)
        return model, int(near.sum())
