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
        s2 = s * s  # Horner's form: a plan evaluates these at every output point
        x = self.x_I + self.T * s * (a + s2 * (b + s * (c + s * d)))
        xdot = a + s2 * (3 * b + s * (4 * c + s * (5 * d)))
        xddot = s * (6 * b + s * (12 * c + s * (20 * d))) / self.T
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


#: quintic Hermite basis: rows are the data [x_a, h xdot_a, h^2 xddot_a, x_b, h xdot_b, h^2 xddot_b],
#: columns the powers s^0 .. s^5 of the position s in [0, 1] along an interval of length h
HERMITE = np.array(
    [
        [1, 0, 0, -10, 15, -6],
        [0, 1, 0, -6, 8, -3],
        [0, 0, 0.5, -1.5, 1.5, -0.5],
        [0, 0, 0, 10, -15, 6],
        [0, 0, 0, -4, 7, -3],
        [0, 0, 0, 0.5, -1, 0.5],
    ]
)


def hermite_weights(s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weights (len(s), 6) of the six Hermite data at positions s for x, dx/ds and d2x/ds2."""
    powers = np.arange(6)
    s = np.asarray(s, dtype=float).reshape(-1, 1)
    basis = s**powers
    d_basis = np.where(powers > 0, powers * s ** np.maximum(powers - 1, 0), 0.0)
    dd_basis = np.where(powers > 1, powers * (powers - 1) * s ** np.maximum(powers - 2, 0), 0.0)
    return basis @ HERMITE.T, d_basis @ HERMITE.T, dd_basis @ HERMITE.T


def cubic_hermite_weights(s) -> np.ndarray:
    """Weights (len(s), 4) of a cubic Hermite at positions s in [0, 1] for the data
    (x_0, h xdot_0, x_1, h xdot_1)."""
    s = np.asarray(s, dtype=float).reshape(-1, 1)
    return np.hstack([2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, 3 * s**2 - 2 * s**3, s**3 - s**2])


def hermite(t_nodes, values, rates, accels, interval, s):
    """Quintic Hermite interpolation inside intervals: (x, xdot, xddot) per column.

    ``interval[j]`` is the index of the interval [t_i, t_i+1] of sample j and ``s[j]`` in [0, 1]
    its position there, so a segment boundary (a repeated time) never mixes two segments.
    """
    i = np.asarray(interval)
    h = (t_nodes[i + 1] - t_nodes[i])[:, None]
    data = np.stack([values[i], h * rates[i], h**2 * accels[i], values[i + 1], h * rates[i + 1], h**2 * accels[i + 1]], axis=1)
    w, dw, ddw = hermite_weights(s)
    x = np.einsum("tk,tkn->tn", w, data)
    return x, np.einsum("tk,tkn->tn", dw, data) / h, np.einsum("tk,tkn->tn", ddw, data) / h**2


@dataclass(frozen=True)
class QuinticSpline:
    """A C2 path through knots with given position, velocity and acceleration (quintic Hermite
    pieces; eq 16's via points with their accelerations). Times are relative to the segment start."""

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    xddot: np.ndarray

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        k = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 2)
        s = np.clip((t - self.t[k]) / (self.t[k + 1] - self.t[k]), 0.0, 1.0)
        x, xdot, xddot = hermite(self.t, self.x[:, None], self.xdot[:, None], self.xddot[:, None], k, s)
        return x[:, 0], xdot[:, 0], xddot[:, 0]

