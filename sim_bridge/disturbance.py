"""Random disturbance forces for the paper's robustness test: N(mean, std) N per axis, re-drawn every period."""

from __future__ import annotations

import numpy as np

from ilosa.errors import ConfigError


class RandomForce:
    """Per axis a magnitude ~ N(mean, std) [N] with a random sign, re-drawn every ``period`` [s] of robot time.

    Seeded, so a lockstep run is repeatable. :meth:`update` returns the new force (3,) when it is
    time to change it, else None.
    """

    def __init__(self, mean: float = 10.0, std: float = 5.0, period: float = 0.2, seed: int = 0) -> None:
        if std < 0 or period <= 0:
            raise ConfigError(f"disturbance std={std} must be >= 0 and period={period} > 0")
        self.mean, self.std, self.period = mean, std, period
        self._rng = np.random.default_rng(seed)
        self.on = False
        self._next = 0.0

    def start(self, t: float) -> None:
        self.on, self._next = True, t

    def stop(self) -> None:
        self.on = False

    def due(self, t: float) -> bool:
        """Whether :meth:`update` at robot time ``t`` [s] would draw a new force (it draws nothing itself)."""
        return self.on and not t < self._next - 1e-9

    def update(self, t: float) -> np.ndarray | None:
        if not self.on or t < self._next - 1e-9:
            return None
        self._next += self.period
        return self._rng.normal(self.mean, self.std, size=3) * self._rng.choice([-1.0, 1.0], size=3)
