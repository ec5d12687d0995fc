"""An independent NumPy model of a planar floating-base robot, written from the geometry alone.

No CasADi: positions from trigonometry, velocities by complex-step differentiation (exact to
rounding), so it checks rlplan's symbolic derivation rather than repeating it.
"""

from __future__ import annotations

import numpy as np

from rlplan.robot import Robot


def _links(robot: Robot, q: np.ndarray):
    """Per arm, per link: (arm index, link, joint point, absolute angle, tip point); q may be complex."""
    xb, yb, th = q[0], q[1], q[2]
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    i = 3
    for k, arm in enumerate(robot.arms):
        point = np.array([xb, yb]) + R @ np.asarray(arm.mount)
        angle = th + arm.mount_angle
        for link in arm.links:
            angle = angle + q[i]
            i += 1
            tip = point + link.length * np.array([np.cos(angle), np.sin(angle)])
            yield k, link, point, angle, tip
            point = tip


def bodies(robot: Robot, q: np.ndarray):
    """[(mass, inertia, CoM (2,), angle)] for the base and every link; q may be complex."""
    out = [(robot.base.mass, robot.base.inertia, np.array([q[0], q[1]]), q[2])]
    for _, link, point, angle, _ in _links(robot, q):
        out.append((link.mass, link.inertia, point + link.com * np.array([np.cos(angle), np.sin(angle)]), angle))
    return out


def ee_poses(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Stacked (x, y, theta) of every arm's end-effector."""
    last = {}
    for k, _, _, angle, tip in _links(robot, q):
        last[k] = [tip[0], tip[1], angle]
    return np.array([value for k in sorted(last) for value in last[k]])


def rates(robot: Robot, q: np.ndarray, v: np.ndarray):
    """[(mass, inertia, CoM, CoM velocity, angular velocity)] by complex step."""
    eps = 1e-30
    plain = bodies(robot, q.astype(float))
    stepped = bodies(robot, q + 1j * eps * v)
    return [(m, I, p, np.imag(ps) / eps, np.imag(a2) / eps) for (m, I, p, _), (_, _, ps, a2) in zip(plain, stepped)]


def kinetic_energy(robot: Robot, q, v) -> float:
    return sum(0.5 * m * pd @ pd + 0.5 * I * w**2 for m, I, _, pd, w in rates(robot, q, v))


def momentum(robot: Robot, q, v) -> np.ndarray:
    """[P_x, P_y, L_z about the inertial origin]."""
    P = sum(m * pd for m, _, _, pd, _ in rates(robot, q, v))
    L = sum(m * (p[0] * pd[1] - p[1] * pd[0]) + I * w for m, I, p, pd, w in rates(robot, q, v))
    return np.array([P[0], P[1], L])


def zero_momentum_base_velocity(robot: Robot, q, phi_dot) -> np.ndarray:
    """Base twist that makes the total momentum zero for the given joint rates (momentum is linear in v)."""
    n_q = len(q)
    columns = np.column_stack([momentum(robot, q, np.eye(n_q)[j]) for j in range(n_q)])
    return -np.linalg.solve(columns[:, :3], columns[:, 3:] @ phi_dot)
