"""Point-to-point profiles: the quintic of eq 12 (corrected, NOTES) and piecewise chains of it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Quintic:
    """x(t) on [t0, t0 + T] from (x_I, xdot_I) to (x_F, xdot_F), zero acceleration at both ends (eq 12).

    With s = (t - t0)/T, e = (x_F - x_I)/T, a = xdot_I, b = 10e - 6 xdot_I - 4 xdot_F,
    c = -15e + 8 xdot_I + 7 xdot_F, d = 6e - 3 xdot_I - 3 xdot_F:
    x = x_I + T (a s + b s^3 + c s^4 + d s^5), xdot = a + 3b s^2 + 4c s^3 + 5d s^4.
    """

    t0: float
    T: float
    x_I: float
    x_F: float
    xdot_I: float = 0.0
    xdot_F: float = 0.0

    def coefficients(self) -> tuple[float, float, float, float]:
        e = (self.x_F - self.x_I) / self.T
        a = self.xdot_I
        b = 10 * e - 6 * self.xdot_I - 4 * self.xdot_F
        c = -15 * e + 8 * self.xdot_I + 7 * self.xdot_F
        d = 6 * e - 3 * self.xdot_I - 3 * self.xdot_F
        return a, b, c, d

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, xdot, xddot) at times t (clipped to the interval)."""
        a, b, c, d = self.coefficients()
        s = np.clip((np.asarray(t, dtype=float) - self.t0) / self.T, 0.0, 1.0)
        x = self.x_I + self.T * (a * s + b * s**3 + c * s**4 + d * s**5)
        xdot = a + 3 * b * s**2 + 4 * c * s**3 + 5 * d * s**4
        xddot = (6 * b * s + 12 * c * s**2 + 20 * d * s**3) / self.T
        return x, xdot, xddot


@dataclass(frozen=True)
class Knot:
    """A point a coordinate passes through: time (s), position and velocity (SI units)."""

    t: float
    x: float
    xdot: float


@dataclass(frozen=True)
class PiecewiseQuintic:
    """Quintics joined at knots (eq 16): position and velocity continuous, zero acceleration at knots."""

    knots: tuple[Knot, ...]

    def __post_init__(self) -> None:
        times = [k.t for k in self.knots]
        if len(times) < 2 or any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError(f"knot times must increase, got {times}")

    @property
    def pieces(self) -> tuple[Quintic, ...]:
        return tuple(
            Quintic(a.t, b.t - a.t, a.x, b.x, a.xdot, b.xdot) for a, b in zip(self.knots, self.knots[1:])
        )

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        edges = np.array([k.t for k in self.knots])
        index = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, len(self.knots) - 2)
        out = [np.empty_like(t) for _ in range(3)]
        for i, piece in enumerate(self.pieces):
            sel = index == i
            if np.any(sel):
                for o, values in zip(out, piece.evaluate(t[sel])):
                    o[sel] = values
        return tuple(out)


@dataclass(frozen=True)
class PiecewiseQuadratic:
    """Constant acceleration between knots (a C1 path): x_k, xdot_k at times t_k, xddot_k on [t_k, t_k+1).

    The optimal planner's joint trajectories; times are relative to the segment start.
    """

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    xddot: np.ndarray

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        k = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 2)
        tau = t - self.t[k]
        a = self.xddot[k]
        return self.x[k] + self.xdot[k] * tau + 0.5 * a * tau**2, self.xdot[k] + a * tau, a
