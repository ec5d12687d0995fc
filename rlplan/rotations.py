"""Attitude in 3-D: unit quaternions (scalar last) and rotation matrices, as CasADi expressions.

A quaternion is ``[x, y, z, w]`` (vector part first, as in Pinocchio, Eigen's ``coeffs()`` and
ROS), Hamilton's product, active rotations: ``R(quat) v`` turns a vector given in the body
frame into the world frame. Euler angles are never used: they lock at some attitudes.

Every function works on SX, MX and DM (and on NumPy arrays, which CasADi converts to DM).
"""

from __future__ import annotations

import casadi as ca
import numpy as np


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


# NumPy, for the planners' attitude profiles (rotation vectors r, R = exp([r]x))

def exp_map(r: np.ndarray) -> np.ndarray:
    """R = exp([r]x) (Rodrigues) of rotation vectors r, (..., 3) -> (..., 3, 3):
    E + sin t / t [r]x + (1 - cos t)/t^2 [r]x^2."""
    return _rodrigues(r, 1e-6, lambda t: np.sin(t) / t, lambda t: 1 - t**2 / 6,
                      lambda t: (1 - np.cos(t)) / t**2, lambda t: 0.5 - t**2 / 24)


def log_map(R: np.ndarray) -> np.ndarray:
    """The rotation vector r (angle below pi) with exp([r]x) = R, of one 3 x 3 rotation matrix.

    From the skew part (sin(angle) times the axis) and the trace (cos(angle)) through atan2;
    near a half turn, where the skew part vanishes, the axis comes from the symmetric part
    (R + R^T)/2 - cos(angle) E = (1 - cos(angle)) a a^T and its sign from the skew part."""
    R = np.asarray(R, dtype=float)
    w = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s, c = np.linalg.norm(w), 0.5 * (np.trace(R) - 1)
    angle = np.arctan2(s, c)
    if s < 1e-12 and c > 0:
        return w
    if c < -0.999:  # near a half turn: the dominant column of a a^T, its sign from the skew part
        B = 0.5 * (R + R.T) - c * np.eye(3)
        axis = B[:, int(np.argmax(np.diag(B)))]
        axis = axis / np.linalg.norm(axis)
        return angle * (axis if axis @ w >= 0 else -axis)
    return angle / s * w


def left_jacobian(r: np.ndarray) -> np.ndarray:
    """J_l(r), (..., 3) -> (..., 3, 3): the world-frame angular velocity of R = exp([r]x) R_0
    (R_0 fixed) is omega = J_l(r) rdot; J_l = E + (1 - cos t)/t^2 [r]x + (t - sin t)/t^3 [r]x^2."""
    return _rodrigues(r, 1e-5, lambda t: (1 - np.cos(t)) / t**2, lambda t: 0.5 - t**2 / 24,
                      lambda t: (t - np.sin(t)) / t**3, lambda t: 1 / 6 - t**2 / 120)


def _rodrigues(r: np.ndarray, small: float, a, a_series, b, b_series) -> np.ndarray:
    """E + a(t) [r]x + b(t) [r]x^2, t = |r|, with the coefficients' series below ``small``
    (where their next terms fall below rounding and the closed forms lose digits)."""
    r = np.asarray(r, dtype=float)
    theta = np.linalg.norm(r, axis=-1)[..., None, None]
    K = _skew_np(r)
    near = theta < small
    safe = np.where(near, 1.0, theta)
    return np.eye(3) + np.where(near, a_series(theta), a(safe)) * K + np.where(near, b_series(theta), b(safe)) * (K @ K)


def _skew_np(r: np.ndarray) -> np.ndarray:
    out = np.zeros(r.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -r[..., 2], r[..., 1], -r[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = r[..., 2], -r[..., 1], r[..., 0]
    return out
