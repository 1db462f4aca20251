"""PolicyConfig: every tunable of the policy, with the paper's and the authors' defaults.

Defaults follow ``REFERENCE.md`` §2 (the authors' released code) and the paper §III.
Frozen and validated on construction; ``from_dict``/``to_dict`` give a JSON-able form.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any

from .errors import ConfigError

FEEDBACK_MODES = ("ilosa", "attractor_only")
GOAL_RULES = ("exact", "append")
CORRECTION_RULES = ("pseudoinverse", "kernel")
STABILISING_GAINS = ("isotropic", "per_axis")
ORIENTATIONS = ("hold", "nearest_demo", "learned")


@dataclass(frozen=True)
class PolicyConfig:
    """Configuration of an ILoSA policy (SI units: m, N/m, N, Hz).

    Stiffness and attractor:
      k_mean: prior mean of the stiffness GP, K_mean [N/m] (600).
      k_max, k_min: saturation of stiffness [N/m] (2000, 0).
      delta_lim: limit of the attractor distance per axis, Δ_lim [m] (0.04).
      goal_stiffness: stiffness given to a marked goal [N/m] (K_max).
      goal_rule: "exact" (default): the goal is appended and then the residual at the goal is
        spread with eq. 3, so that the prediction there is exactly Δx = 0 and K = goal_stiffness,
        as the paper's label intends; "append": the goal point is only appended (the authors'
        code), which with the default noise pulls the prediction only part of the way.
    Corrections:
      append_threshold: a correction appends a point when the normalised variance
        (Σ − σn²)/(Σ_max − σn²) exceeds this (0.4, the authors' code). The paper's text uses
        0.2·Σ_max on the raw variance; set 0.2 here for a close equivalent.
      correction_rule: "pseudoinverse" (paper eq. 3, y ← y + A⁺ε, default) or "kernel"
        (authors' released code, y ← y + ε·k(X,x)/Σ_max).
      feedback_mode: "ilosa" (directional interpretation, attractor capped at Δ_lim) or
        "attractor_only" (box ablation: feedback only moves the attractor, stiffness constant at
        K_mean; the commanded Δx is bounded at K_max·Δ_lim/K_mean per axis, so both modes have the same
        force ceiling K_max·Δ_lim, ilosa.modulation).
    Safety (paper §III-C, §III-D):
      theta: relative-variance threshold θ of the stiffness modulation (0.99).
      max_stabilising_force: bound on |f_stable| [N] (10).
      use_stabilisation: add f_stable = −α∇Σ (False for the disturbance ablation).
      stabilising_gain: how α is set so that |f_stable| never exceeds max_stabilising_force:
        "isotropic" (one α = f_max / max|∇Σ| over candidate points, the paper's literal form) or
        "per_axis" (α_i = f_max / max|∂Σ/∂x_i| per axis, so f_i = −α_i ∂Σ/∂x_i; |f| still clipped at
        f_max). ∂Σ/∂x_i scales as 1/ℓ_i, so with one α the axis of the longest lengthscale gets only
        about ℓ_min/ℓ_i of the bound (ilosa.policy.Policy._stabilising_gain).
    Demonstrations:
      lookahead: h, target Δx = x[t+h] − x[t] (2); recording_rate [Hz] (10, informative).
    Kernel (initial values and training bounds, linear units):
      signal_variance 0.01 in [5e-4, 0.04]; lengthscale 0.1 m per axis in [0.025, 0.2] m;
      noise_variance 2.5e-4 in [1e-4, 5e-4]; n_restarts 20; jitter 1e-10 (added to the diagonal).
      lowrank_tolerance: relative residual of the low-rank variance cache (1e-8; see ilosa.lowrank
        for the accuracy/speed trade-off).
      lowrank_spread_from: database size n from which a pseudoinverse correction decides between
        append and spread from exact bounds on the variance, and spreads along the low-rank cache's
        direction (ilosa.lowrank, O(n r) instead of passes over the n²/2 factor); μ(x*) still moves
        by exactly the requested increment (2000, where four passes cost ~5 ms here).
    Null space:
      nullspace_stiffness: joint-space stiffness at zero variance (5), scaled by (1 − variance).
    Orientation of the attractor (applied by the caller; the GPs are position-only):
      orientation: "hold" (default): the TCP orientation when execution starts, held; "nearest_demo":
        the orientation recorded at the demonstration point nearest the TCP in the kernel's metric
        (largest k(x, x_i)), approached by at most orientation_step [rad] per command (the authors'
        released code: ILoSA/ILoSA.py, quat_goal = training_ori[index_max_k_star], slerp_sat 0.1);
        "learned" (beyond the paper, :mod:`ilosa.rotation`): a second GP over position learns a rotation
        offset from the demonstrations' orientations and a rotational stiffness, and the ``rotation`` of a
        correction moves them by eq. 3's rules.
      rotation_lim: per-axis bound of the orientation attractor's offset from the TCP orientation, the Δ_lim
        of rotations [rad] (0.15; √3·0.15 = 0.26 rad stays inside the plant's 0.3 rad max_orientation_offset).
      kr_mean, kr_min, kr_max: prior mean and saturation of the learned rotational stiffness [N m/rad]
        (30, the authors' constant; 0; 60, the plant's ``max_rotational_stiffness``).
    """

    k_mean: float = 600.0
    k_max: float = 2000.0
    k_min: float = 0.0
    delta_lim: float = 0.04
    goal_stiffness: float = 2000.0
    append_threshold: float = 0.4
    correction_rule: str = "pseudoinverse"
    feedback_mode: str = "ilosa"
    goal_rule: str = "exact"
    theta: float = 0.99
    max_stabilising_force: float = 10.0
    use_stabilisation: bool = True
    stabilising_gain: str = "isotropic"
    lookahead: int = 2
    recording_rate: float = 10.0
    signal_variance: float = 0.01
    signal_variance_bounds: tuple = (5e-4, 0.04)
    lengthscale: tuple = (0.1, 0.1, 0.1)
    lengthscale_bounds: tuple = (0.025, 0.2)
    noise_variance: float = 2.5e-4
    noise_variance_bounds: tuple = (1e-4, 5e-4)
    n_restarts: int = 20
    jitter: float = 1e-10
    lowrank_tolerance: float = 1e-8
    lowrank_spread_from: int = 2000
    nullspace_stiffness: float = 5.0
    orientation: str = "hold"
    orientation_step: float = 0.1
    rotation_lim: float = 0.15
    kr_mean: float = 30.0
    kr_min: float = 0.0
    kr_max: float = 60.0

    def __post_init__(self) -> None:
        def number(name, lo=None, hi=None, lo_open=False, hi_open=False):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{name} must be a finite number, got {v!r}")
            lo_bad = lo is not None and (v <= lo if lo_open else v < lo)
            hi_bad = hi is not None and (v >= hi if hi_open else v > hi)
            if lo_bad or hi_bad:
                lb = "(" if lo_open else "["
                rb = ")" if hi_open else "]"
                raise ConfigError(f"{name} must be in {lb}{lo}, {hi if hi is not None else 'inf'}{rb}, got {v!r}")
            object.__setattr__(self, name, float(v))

        def pair(name):
            v = getattr(self, name)
            try:
                lo, hi = (float(a) for a in v)
            except (TypeError, ValueError):
                raise ConfigError(f"{name} must be a pair (lower, upper), got {v!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
                raise ConfigError(f"{name} must satisfy 0 < lower < upper, got {v!r}")
            object.__setattr__(self, name, (lo, hi))
            return lo, hi

        number("k_min", 0.0)
        number("k_max", self.k_min, lo_open=True)
        number("k_mean", self.k_min, self.k_max)
        number("goal_stiffness", self.k_min, self.k_max)
        number("delta_lim", 0.0, lo_open=True)
        number("append_threshold", 0.0, 1.0, True, True)
        number("theta", 0.0, 1.0, True, True)
        number("max_stabilising_force", 0.0)
        number("recording_rate", 0.0, lo_open=True)
        number("jitter", 0.0)
        number("lowrank_tolerance", 0.0, 1.0, True, True)
        number("nullspace_stiffness", 0.0)
        for name in ("lookahead", "n_restarts"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < (1 if name == "lookahead" else 0):
                raise ConfigError(f"{name} must be an integer >= {1 if name == 'lookahead' else 0}, got {v!r}")
        v = self.lowrank_spread_from
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ConfigError(f"lowrank_spread_from must be an integer >= 1 (a database size), got {v!r}")
        if not isinstance(self.use_stabilisation, bool):
            raise ConfigError(f"use_stabilisation must be true or false, got {self.use_stabilisation!r}")
        if self.stabilising_gain not in STABILISING_GAINS:
            raise ConfigError(f"stabilising_gain must be one of {STABILISING_GAINS}, got {self.stabilising_gain!r}")
        if self.correction_rule not in CORRECTION_RULES:
            raise ConfigError(f"correction_rule must be one of {CORRECTION_RULES}, got {self.correction_rule!r}")
        if self.goal_rule not in GOAL_RULES:
            raise ConfigError(f"goal_rule must be one of {GOAL_RULES}, got {self.goal_rule!r}")
        if self.orientation not in ORIENTATIONS:
            raise ConfigError(f"orientation must be one of {ORIENTATIONS}, got {self.orientation!r}")
        number("orientation_step", 0.0, math.pi, lo_open=True)
        number("rotation_lim", 0.0, 0.5, lo_open=True)
        number("kr_min", 0.0)
        number("kr_max", self.kr_min, lo_open=True)
        number("kr_mean", self.kr_min, self.kr_max)
        if self.feedback_mode not in FEEDBACK_MODES:
            raise ConfigError(f"feedback_mode must be one of {FEEDBACK_MODES}, got {self.feedback_mode!r}")
        slo, shi = pair("signal_variance_bounds")
        number("signal_variance", slo, shi)
        llo, lhi = pair("lengthscale_bounds")
        try:
            ls = tuple(float(a) for a in self.lengthscale)
        except (TypeError, ValueError):
            raise ConfigError(f"lengthscale must be 3 numbers [m], got {self.lengthscale!r}") from None
        if len(ls) != 3 or not all(llo <= a <= lhi for a in ls):
            raise ConfigError(f"lengthscale must be 3 values in [{llo}, {lhi}] m, got {self.lengthscale!r}")
        object.__setattr__(self, "lengthscale", ls)
        nlo, nhi = pair("noise_variance_bounds")
        number("noise_variance", nlo, nhi)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (tuples become lists)."""
        return {f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PolicyConfig":
        """Build from a dict such as ``to_dict()`` produced; unknown keys are refused."""
        if not isinstance(d, dict):
            raise ConfigError(f"config must be a mapping, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"unknown config keys {unknown}; valid keys are {sorted(known)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

    def replace(self, **changes) -> "PolicyConfig":
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)


