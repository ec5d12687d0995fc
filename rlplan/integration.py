"""Explicit Runge-Kutta steps with an embedded error estimate, built as CasADi graphs.

The planner and the simulator both integrate an ODE ``ydot = f(y, w(t), c)`` whose
time-varying input ``w`` is sampled by the caller at the stage times; the step is then a pure
function that ``mapaccum`` can repeat and the code generator can export as one C loop.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction as F

import casadi as ca
import numpy as np


@dataclass(frozen=True)
class Tableau:
    """An explicit Runge-Kutta method: nodes c, matrix a, weights b, error weights b - b_hat."""

    name: str
    order: int
    c: tuple[float, ...]
    a: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]
    e: tuple[float, ...]

    @property
    def stages(self) -> int:
        return len(self.c)

    @property
    def fsal(self) -> bool:
        """First-same-as-last: the last stage is the next step's first one."""
        return self.c[-1] == 1 and tuple(self.a[-1]) + (0.0,) == tuple(self.b)

    def sample_times(self) -> np.ndarray:
        """Fractions of a step at which a step reads its time-varying input (first stage excluded)."""
        return np.array(self.c[1:])


def _floats(rows):
    return tuple(tuple(float(x) for x in row) for row in rows)


_DP_B = (F(35, 384), 0, F(500, 1113), F(125, 192), F(-2187, 6784), F(11, 84), 0)
_DP_BHAT = (F(5179, 57600), 0, F(7571, 16695), F(393, 640), F(-92097, 339200), F(187, 2100), F(1, 40))

#: Dormand-Prince 5(4), the method of MATLAB's ode45 and SciPy's RK45
DOPRI5 = Tableau(
    name="dopri5",
    order=5,
    c=tuple(float(x) for x in (0, F(1, 5), F(3, 10), F(4, 5), F(8, 9), 1, 1)),
    a=_floats(
        (
            (),
            (F(1, 5),),
            (F(3, 40), F(9, 40)),
            (F(44, 45), F(-56, 15), F(32, 9)),
            (F(19372, 6561), F(-25360, 2187), F(64448, 6561), F(-212, 729)),
            (F(9017, 3168), F(-355, 33), F(46732, 5247), F(49, 176), F(-5103, 18656)),
            _DP_B[:6],
        )
    ),
    b=tuple(float(x) for x in _DP_B),
    e=tuple(float(b - bh) for b, bh in zip(_DP_B, _DP_BHAT)),
)


def rk_step(tableau: Tableau, rate: ca.Function, name: str) -> ca.Function:
    """One step ``(y, k1, W, C, h) -> (y_next, k_next, aux, err)``.

    ``rate(y, w, C) -> (ydot, aux)``. ``k1`` is the rate at ``y``, carried from the previous
    step (the tableau is first-same-as-last), so a step costs ``stages - 1`` rate evaluations;
    ``k_next`` is the rate at ``y_next`` and ``aux`` the auxiliary output there. ``W`` holds
    the input at the stage times after the first, one column per stage
    (``tableau.sample_times()``). ``err`` is the infinity norm of the embedded error estimate.
    """
    assert tableau.fsal, "the step carries k1 between steps, which needs an FSAL tableau"
    ny = rate.size1_in(0)
    nw = rate.size1_in(1)
    y = ca.MX.sym("y", ny)
    k1 = ca.MX.sym("k1", ny)
    W = ca.MX.sym("W", nw, tableau.stages - 1)
    C = ca.MX.sym("C", rate.size_in(2))
    h = ca.MX.sym("h")
    ks = [k1]
    aux = None
    for i in range(1, tableau.stages):
        yi = y + h * sum(tableau.a[i][j] * ks[j] for j in range(i) if tableau.a[i][j] != 0)
        ki, aux = rate(yi, W[:, i - 1], C)
        ks.append(ki)
    y_next = y + h * sum(tableau.b[i] * ks[i] for i in range(tableau.stages) if tableau.b[i] != 0)
    err = ca.norm_inf(h * sum(tableau.e[i] * ks[i] for i in range(tableau.stages) if tableau.e[i] != 0))
    return ca.Function(name, [y, k1, W, C, h], [y_next, ks[-1], aux, err], ["y", "k1", "W", "C", "h"], ["y_next", "k_next", "aux", "err"])


def chunk(step: ca.Function, n_steps: int, name: str) -> ca.Function:
    """``n_steps`` repeated steps as one function; inputs W stacked horizontally per step.

    Outputs have one column per step: the states after each step, the rates there, the
    auxiliary outputs and the error estimates.
    """
    stages = step.size2_in(2)
    nw = step.size1_in(2)
    # mapaccum maps a 2-D input by columns, so the per-step stage matrix is flattened to one column
    y = ca.MX.sym("y", step.size1_in(0))
    k1 = ca.MX.sym("k1", step.size1_in(1))
    w = ca.MX.sym("w", nw * stages)
    C = ca.MX.sym("C", step.size_in(3))
    h = ca.MX.sym("h")
    outs = step(y, k1, ca.reshape(w, nw, stages), C, h)
    flat = ca.Function(name + "_step", [y, k1, w, C, h], outs, ["y", "k1", "w", "C", "h"], ["y_next", "k_next", "aux", "err"])
    return flat.mapaccum(name, n_steps, 2)
