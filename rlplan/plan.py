"""A plan as data: everything a planner produced, saved and loaded losslessly."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

OK, SINGULAR, INACCURATE = "ok", "singular", "inaccurate"


def norms(x: np.ndarray, axis: int) -> np.ndarray:
    """Euclidean norms along ``axis``: a plan's residual |Htilde_bm phi_dot| over its 1 (plane)
    or 3 (3-D) rows, a simulation's |omega_b|. hypot instead of sqrt(sum of squares): no
    underflow at residuals near 1e-160, and a single entry gives exactly its absolute value
    (the planar figures are unchanged)."""
    return np.hypot.reduce(np.abs(x), axis=axis)


def read_only(record) -> None:
    """Every array of the dataclass ``record`` made read-only in place."""
    for item in fields(record):
        value = getattr(record, item.name)
        if isinstance(value, np.ndarray):
            value.flags.writeable = False


@dataclass(frozen=True)
class Stop:
    """Why and where a planner stopped early.

    reason : "singular" (S fell below the threshold) or "inaccurate" (the step error estimate
             exceeded the tolerance even at the finest step)
    time : s, the first point that failed; S : the index there (below the threshold, or the
    value where the error estimate failed); q : configuration at the last valid point, where
    the plan ends; matrix : which matrix ("Htilde_bh^d" or "Htilde_bm^d"; "[J_g^i; Htilde_bm]" at
    the task level of a spatial robot)
    """

    reason: str
    time: float
    q: np.ndarray
    S: float
    matrix: str
    segment: int

    def describe(self) -> str:
        where = f"{self.reason} at t = {self.time:.3f} s in segment {self.segment}"
        if self.reason == INACCURATE:
            return (f"{where}: the step error estimate stayed over the tolerance at the finest step "
                    f"(S({self.matrix}) = {self.S:.3e} there)")
        return f"{where}: S({self.matrix}) = {self.S:.3e}"


@dataclass(frozen=True)
class SegmentRecord:
    """One planned segment: level, independent coordinates and its time span (s)."""

    level: str
    independent: tuple[str, ...]
    t0: float
    t1: float


@dataclass(frozen=True)
class Plan:
    """A reactionless plan sampled on its time grid (rows are time points).

    t : (M,) s; q : (M, 3+n) base pose (x_b, y_b, theta_b) and joint angles; qdot, qddot : (M, 3+n)
    their rates (a spatial robot: q (M, 7+n) with the base CoM and quaternion [x, y, z, w], and
    qdot its rate, not v: ``rlplan.spatial.velocity_of_rate`` gives v_b, omega_b);
    x_h, xdot_h : (M, N) end-effector poses and twists; S : (M,) singularity index of the
    active partition (eq 14); S_J_g : (M,) and S_J_g_arms : (M, k) dynamic singularity indices;
    segment : (M,) index of the segment each row belongs to (a boundary appears twice, once
    per segment); residual : (M,) |Htilde_bm phi_dot|, the norm of its 1 (3-D: 3) rows (zero for
    a reactionless plan);
    error : (M,) step error estimates; arm_links : links per arm of the robot it was made for
    (() when a file from before they were recorded does not say); base_dof : the base's
    entries in q (3 in the plane, 7 in 3-D).
    """

    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    qddot: np.ndarray
    x_h: np.ndarray
    xdot_h: np.ndarray
    S: np.ndarray
    S_J_g: np.ndarray
    S_J_g_arms: np.ndarray
    segment: np.ndarray
    residual: np.ndarray
    error: np.ndarray
    segments: tuple[SegmentRecord, ...]
    status: str
    stop: Stop | None
    backend: str
    scenario_hash: str = ""
    arm_links: tuple[int, ...] = ()
    base_dof: int = 3

    def __post_init__(self) -> None:
        # read-only, not copied (a 120,001-point plan's arrays are tens of MB): a plan is a
        # record, and an edit through one reference must not change what others hold
        read_only(self)
        if self.stop is not None:
            read_only(self.stop)

    @property
    def ok(self) -> bool:
        return self.status == OK

    @property
    def min_S(self) -> float:
        """The lowest singularity index the plan met: over its points and, when it stopped, at
        the stop (below every point's when the stop is singular)."""
        lowest = float(self.S.min())
        return min(lowest, float(self.stop.S)) if self.stop is not None else lowest

    def collapsed_arm(self, fraction: float = 0.05) -> tuple[int, float] | None:
        """The arm (index) whose dynamic singularity index S(J_g) ends below ``fraction`` of its
        start value, the lowest such, with that ratio; None when none does. An inaccurate stop
        with S(H~^d) healthy is usually this: one arm straightens, and its joint rates grow."""
        if self.S_J_g_arms.size == 0 or len(self.t) < 2:
            return None
        start, end = np.abs(self.S_J_g_arms[0]), np.abs(self.S_J_g_arms[-1])
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(start > 0, end / start, np.inf)
        arm = int(np.argmin(ratio))
        return (arm, float(ratio[arm])) if ratio[arm] < fraction else None

    @property
    def phi(self) -> np.ndarray:
        """(M, n) joint angles."""
        return self.q[:, self.base_dof :]

    @property
    def phi_dot(self) -> np.ndarray:
        """(M, n) joint rates."""
        return self.qdot[:, self.base_dof :]
