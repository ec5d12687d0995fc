"""Attitude in 3-D: unit quaternions (scalar last) and rotation matrices, as CasADi expressions.

A quaternion is ``[x, y, z, w]`` (vector part first, as in Pinocchio, Eigen's ``coeffs()`` and
ROS), Hamilton's product, active rotations: ``R(quat) v`` turns a vector given in the body
frame into the world frame. Euler angles are never used: they lock at some attitudes.

Every function works on SX, MX and DM (and on NumPy arrays, which CasADi converts to DM).
"""

from __future__ import annotations

import casadi as ca


def skew(a) -> ca.SX:
    """[a]x: the matrix with [a]x b = a x b."""
    return ca.vertcat(
        ca.horzcat(0, -a[2], a[1]),
        ca.horzcat(a[2], 0, -a[0]),
        ca.horzcat(-a[1], a[0], 0),
    )


def normalized(quat):
    """``quat`` scaled to unit norm: integration lets the norm drift by its own error, and a
    rotation built from the normalized quaternion stays orthogonal whatever the drift."""
    return quat / ca.norm_2(quat)


def rotation_matrix(quat):
    """R(quat) of the normalized quaternion [x, y, z, w] (= I + 2w [u]x + 2 [u]x^2, u = (x, y, z))."""
    x, y, z, w = (normalized(quat)[i] for i in range(4))
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        ca.horzcat(2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        ca.horzcat(2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )


def quaternion_product(a, b):
    """a (x) b (Hamilton), scalar last: (a_w b_u + b_w a_u + a_u x b_u, a_w b_w - a_u . b_u)."""
    au, aw, bu, bw = a[0:3], a[3], b[0:3], b[3]
    return ca.vertcat(aw * bu + bw * au + ca.cross(au, bu), aw * bw - ca.dot(au, bu))


def quaternion_rate_world(quat, omega):
    """d/dt quat for an angular velocity ``omega`` in the world frame: 1/2 [omega; 0] (x) quat
    (R' = [omega]x R)."""
    return 0.5 * quaternion_product(ca.vertcat(omega, 0), quat)


def angular_velocity_world(quat, quat_rate):
    """The world-frame omega of a quaternion's rate: [omega; 0] = 2 quat_rate (x) quat^-1,
    quat^-1 = conj(quat) / |quat|^2 (the inverse of ``quaternion_rate_world``)."""
    inverse = ca.vertcat(-quat[0:3], quat[3]) / ca.sumsqr(quat)
    return 2 * quaternion_product(quat_rate, inverse)[0:3]


def quaternion_rate_body(quat, omega):
    """d/dt quat for an angular velocity ``omega`` in the body frame: 1/2 quat (x) [omega; 0]
    (R' = R [omega]x)."""
    return 0.5 * quaternion_product(quat, ca.vertcat(omega, 0))


def rotation_rows(R) -> list:
    """The 9 entries of a 3 x 3 matrix row by row (the layout of rotations in a parameter vector)."""
    return [R[i, j] for i in range(3) for j in range(3)]


def matrix_from_rows(values) -> ca.SX:
    """The 3 x 3 matrix of 9 entries given row by row (inverse of ``rotation_rows``)."""
    return ca.vertcat(*[ca.horzcat(*[values[3 * i + j] for j in range(3)]) for i in range(3)])
