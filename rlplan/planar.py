"""Planar kinematics of a floating base with serial arms: the only module with planar specifics.

Configuration ``q = [x_b, y_b, theta_b, phi_1 .. phi_n]`` (base CoM position and attitude in
the inertial frame, relative joint angles). In the plane the generalized velocity is simply
``v = qdot``. The absolute angle of link i of an arm is
``theta_b + mount_angle + phi_1 + ... + phi_i``. Each end-effector (tip of the arm's last
link) has the task coordinates ``(x, y, theta)`` in the inertial frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from .robot import BASE_PARAMETERS, LINK_PARAMETERS, MOUNT_PARAMETERS, n_parameters  # noqa: F401 (the model asks the kinematics for the length of p)

#: size of the base part of v (x, y, theta)
BASE_DOF = 3
#: size of the base part of q: the same as of v in the plane
BASE_CONFIGURATION_DOF = 3
#: linear rows of the base block (H_bv is LINEAR x LINEAR)
LINEAR_DIM = 2
#: angular rows (H_bomega, Htilde_bm has this many rows)
ANGULAR_DIM = 1
#: task coordinates per end-effector (x, y, theta)
TASK_DIM = 3
TASK_NAMES = ("x", "y", "theta")
#: pose entries per end-effector in x_h (x, y, theta)
POSE_DIM = 3
#: prefix of the C identifiers of planar builds
TAG_PREFIX = "p2"


@dataclass(frozen=True)
class Body:
    """A rigid body's inertial data and its CoM position and attitude, symbolic in q and p."""

    mass: ca.SX
    inertia: ca.SX
    position: ca.SX  # (2,)
    angle: ca.SX  # scalar


def configuration_rate(q: ca.SX, v: ca.SX) -> ca.SX:
    """qdot from v: v itself in the plane."""
    return v


def velocity_of_rate(q: ca.SX, qdot: ca.SX) -> ca.SX:
    """v from qdot: qdot itself in the plane."""
    return qdot


def attitude_change(q_start, q_end):
    """The base's rotation from ``q_start`` to ``q_end`` (rad, signed: theta_b's change)."""
    return q_end[2] - q_start[2]


def _direction(angle: ca.SX) -> ca.SX:
    return ca.vertcat(ca.cos(angle), ca.sin(angle))


def _rotate(angle: ca.SX, vector: ca.SX) -> ca.SX:
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.vertcat(c * vector[0] - s * vector[1], s * vector[0] + c * vector[1])


def unpack(p: ca.SX, structure: tuple[int, ...]):
    """Split ``p`` into (base mass, base inertia, [(mount (2,), mount_angle, [(l, m, I, c)])])."""
    base_mass, base_inertia = p[0], p[1]
    k = len(BASE_PARAMETERS)
    arms = []
    for count in structure:
        mount = ca.vertcat(p[k], p[k + 1])
        mount_angle = p[k + 2]
        k += len(MOUNT_PARAMETERS)
        links = []
        for _ in range(count):
            links.append(tuple(p[k + j] for j in range(len(LINK_PARAMETERS))))
            k += len(LINK_PARAMETERS)
        arms.append((mount, mount_angle, links))
    return base_mass, base_inertia, arms


def _arm_chains(q: ca.SX, p: ca.SX, structure: tuple[int, ...]):
    """Per arm: the points (mount, joints, tip) and each link's absolute angle and CoM."""
    _, _, arms = unpack(p, structure)
    base_position, theta_b = q[0:2], q[2]
    phi_index = BASE_DOF
    chains = []
    for mount, mount_angle, links in arms:
        point = base_position + _rotate(theta_b, mount)
        angle = theta_b + mount_angle
        points, angles, coms = [point], [], []
        for length, _, _, com in links:
            angle = angle + q[phi_index]
            phi_index += 1
            coms.append(point + com * _direction(angle))
            point = point + length * _direction(angle)
            points.append(point)
            angles.append(angle)
        chains.append((points, angles, coms))
    return chains


def bodies(q: ca.SX, p: ca.SX, structure: tuple[int, ...]) -> list[Body]:
    """The base and every link, in the order base, arm 1 links, arm 2 links, ..."""
    base_mass, base_inertia, arms = unpack(p, structure)
    out = [Body(base_mass, base_inertia, q[0:2], q[2])]
    for (_, _, links), (_, angles, coms) in zip(arms, _arm_chains(q, p, structure)):
        for (_, mass, inertia, _), angle, com in zip(links, angles, coms):
            out.append(Body(mass, inertia, com, angle))
    return out


def body_jacobians(body: Body, q: ca.SX) -> tuple[ca.SX, ca.SX]:
    """(J_v, J_omega) of a body's CoM velocity and angular velocity with respect to v."""
    return ca.jacobian(body.position, q), ca.jacobian(body.angle, q)


def ee_pose(q: ca.SX, p: ca.SX, structure: tuple[int, ...]) -> ca.SX:
    """x_h: stacked (x, y, theta) of every end-effector in the inertial frame."""
    rows = []
    for points, angles, _ in _arm_chains(q, p, structure):
        rows += [points[-1], angles[-1]]
    return ca.vertcat(*rows)


def ee_twist_jacobian(q: ca.SX, p: ca.SX, structure: tuple[int, ...]) -> ca.SX:
    """[J_b J_m]: stacked end-effector twists (v_x, v_y, omega) = J v."""
    return ca.jacobian(ee_pose(q, p, structure), q)


def chain_points(q: ca.SX, p: ca.SX, structure: tuple[int, ...]) -> ca.SX:
    """2 x (n + arms) matrix: for each arm its mount, joints and tip, arm after arm."""
    columns = []
    for points, _, _ in _arm_chains(q, p, structure):
        columns += points
    return ca.horzcat(*columns)


def base_corners(q: ca.SX, size: tuple[float, float]) -> ca.SX:
    """2 x 4 corners of the base rectangle in the inertial frame."""
    w, h = size[0] / 2, size[1] / 2
    local = [(w, h), (-w, h), (-w, -h), (w, -h)]
    return ca.horzcat(*[q[0:2] + _rotate(q[2], ca.vertcat(x, y)) for x, y in local])


def angular_momentum_about_origin(bodies_: list[Body], q: ca.SX, v: ca.SX) -> ca.SX:
    """Sum of m p x pdot + I omega over all bodies, about the inertial origin."""
    total = 0
    for body in bodies_:
        J_v, J_w = body_jacobians(body, q)
        velocity, omega = J_v @ v, J_w @ v
        total += body.mass * (body.position[0] * velocity[1] - body.position[1] * velocity[0]) + body.inertia * omega
    return total
