"""Joint-rate and torque limits: what the robot's links allow (``max_rate``, ``max_torque`` in
the scenario), and how much of it a motion uses."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .calls import map_columns
from .planar import BASE_DOF

#: the two limited quantities, as reports name them, with their units
QUANTITIES = {"joint rate": "rad/s", "joint torque": "N m"}


@dataclass(frozen=True)
class LimitUse:
    """The largest share of its limit that a motion asks of any limited joint.

    quantity : "joint rate" or "joint torque"; share : max |value| / limit over the joints
    that have a limit (above 1: exceeded); joint : which joint ("arm1 joint 2"); time : when (s);
    value, limit : there, in rad/s or N m.
    """

    quantity: str
    share: float
    joint: str
    time: float
    value: float
    limit: float

    @property
    def exceeded(self) -> bool:
        return self.share > 1.0

    @property
    def key(self) -> str:
        """The quantity as a field name: "joint_rate", "joint_torque"."""
        return self.quantity.replace(" ", "_")

    def describe(self) -> str:
        unit = QUANTITIES[self.quantity]
        return (f"{self.quantity} {self.share:.1%} of its limit ({self.joint} at t = {self.time:.1f} s: "
                f"{self.value:.4g} of {self.limit:.4g} {unit})")


def limit_use(quantity: str, limits: np.ndarray, t: np.ndarray, values: np.ndarray, joints: tuple[str, ...]) -> LimitUse | None:
    """The worst share of ``limits`` (n,) that ``values`` (M, n) at times ``t`` (M,) use; None
    when no joint has a finite limit."""
    if quantity not in QUANTITIES:
        raise ValueError(f"quantity must be one of {', '.join(QUANTITIES)}, got {quantity!r}")
    limited = np.isfinite(limits)
    if not limited.any() or len(t) == 0:
        return None
    shares = np.abs(values[:, limited]) / limits[limited]
    row, column = np.unravel_index(int(np.argmax(shares)), shares.shape)
    joint = int(np.flatnonzero(limited)[column])
    return LimitUse(quantity, float(shares[row, column]), joints[joint], float(t[row]), float(abs(values[row, joint])),
                    float(limits[joint]))


def joint_shares(limits: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Each joint's largest |value| / limit over ``values`` (M, n); 0 for a joint without a limit."""
    return np.abs(values).max(axis=0, initial=0.0) / limits


def limit_uses(robot, t: np.ndarray, phi_dot: np.ndarray, tau: np.ndarray | None) -> tuple[LimitUse, ...]:
    """The rate and torque limits' worst shares along a motion (rates and torques (M, n)), for
    the limits the robot sets; the torque's only when ``tau`` is given."""
    joints = robot.joint_labels()
    uses = [limit_use("joint rate", robot.rate_limits(), t, phi_dot, joints)]
    if tau is not None:
        uses.append(limit_use("joint torque", robot.torque_limits(), t, tau, joints))
    return tuple(use for use in uses if use is not None)


def plan_torques(backend, p: np.ndarray, plan) -> np.ndarray:
    """The joint torques (M, n) a plan asks for, from the free-floating inverse dynamics (N m)."""
    return map_columns(backend, "inverse_dynamics", plan.q.T, plan.qdot.T, plan.qddot[:, BASE_DOF:].T, p)[0].T


def has_limits(robot) -> bool:
    """Whether any of the robot's links sets a rate or torque limit."""
    return bool(np.isfinite(robot.rate_limits()).any() or np.isfinite(robot.torque_limits()).any())


def plan_limit_uses(backend, robot, plan) -> tuple[LimitUse, ...]:
    """The shares of the robot's limits a plan uses: its rates, and the torques its motion asks
    for (the inverse dynamics run only when the robot has a limit)."""
    if not has_limits(robot):
        return ()
    return limit_uses(robot, plan.t, plan.qdot[:, BASE_DOF:], plan_torques(backend, robot.parameters(), plan))
