"""Spatial kinematics of a 6-DOF floating base with serial arms: the only module with 3-D specifics.

The counterpart of ``rlplan.planar`` with the same interface, so ``rlplan.model`` derives the
same quantities from either (``rlplan.model.kinematics_of`` picks one by the structure's type).

Coordinates (all world-frame quantities in the inertial frame):

- configuration ``q = [r_b (3), quat_b (4), phi (n)]``: the base CoM position, the base
  attitude as a quaternion ``[x, y, z, w]`` (``rlplan.rotations``), the joint angles;
- generalized velocity ``v = [v_b (3), omega_b (3), phi_dot (n)]``: the base CoM velocity and
  the base angular velocity, both in the world frame, and the joint rates;
- ``q`` is advanced by ``qdot = [v_b, 1/2 [omega_b; 0] (x) quat_b, phi_dot]``
  (``configuration_rate``). Every function normalizes ``quat_b`` first, so the small drift of
  its norm under integration never distorts a rotation; only its direction matters.

Robot geometry as in ``rlplan.spatial_robot`` (zero-configuration frames: joint axis and
offset per link, a mount pose and an end-effector frame per arm). Each end-effector has the
twist ``(v_x, v_y, v_z, omega_x, omega_y, omega_z)`` of its frame (the linear velocity of its
point) and the pose ``(x, y, z, R)``, R's 9 entries column by column.

Jacobians are built geometrically (joint j moves a point x at ``a_j x (x - p_j)`` and turns
it at ``a_j``; the base at ``v_b + omega_b x (x - r_b)``), not differentiated: the base's
velocity is not the derivative of a quaternion, and the columns keep their structural zeros.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from .robot import joint_slices
from .rotations import (
    angular_velocity_world,
    matrix_from_rows,
    quaternion_product,
    quaternion_rate_world,
    rotation_matrix,
    skew,
)
from .spatial_robot import (  # noqa: F401 (the model asks the kinematics for the length of p)
    ARM_PARAMETERS,
    BASE_PARAMETERS,
    LINK_PARAMETERS,
    SpatialStructure,
    n_parameters,
)

#: size of the base part of v (v_b, omega_b)
BASE_DOF = 6
#: size of the base part of q (r_b, quat_b)
BASE_CONFIGURATION_DOF = 7
#: linear rows of the base block (H_bv is LINEAR x LINEAR)
LINEAR_DIM = 3
#: angular rows (H_bomega, Htilde_bm has this many rows)
ANGULAR_DIM = 3
#: twist coordinates per end-effector (v, omega)
TASK_DIM = 6
TASK_NAMES = ("x", "y", "z", "rx", "ry", "rz")
#: pose entries per end-effector in x_h (position, rotation column by column)
POSE_DIM = 12
#: prefix of the C identifiers of spatial builds
TAG_PREFIX = "s3"


@dataclass(frozen=True)
class Body:
    """A rigid body's inertial data, CoM position and attitude, and its Jacobians in v."""

    mass: ca.SX
    inertia: ca.SX  # (3, 3) about the CoM, world axes
    position: ca.SX  # (3,)
    rotation: ca.SX  # (3, 3)
    J_v: ca.SX  # (3, nv): CoM velocity
    J_w: ca.SX  # (3, nv): angular velocity


@dataclass(frozen=True)
class _Arm:
    mount: ca.SX
    mount_rotation: ca.SX
    tip: ca.SX
    tip_rotation: ca.SX
    links: tuple  # ((offset, axis, mass, com, inertia), ...)


def _symmetric(entries) -> ca.SX:
    xx, yy, zz, xy, xz, yz = entries
    return ca.vertcat(ca.horzcat(xx, xy, xz), ca.horzcat(xy, yy, yz), ca.horzcat(xz, yz, zz))


def unpack(p: ca.SX, structure: SpatialStructure):
    """Split ``p`` into (base mass, base inertia (3, 3), [_Arm]) by the layout of ``spatial_robot``."""
    base_mass, base_inertia = p[0], _symmetric([p[i] for i in range(1, 7)])
    k = len(BASE_PARAMETERS)
    arms = []
    for count in structure:
        a = [p[k + i] for i in range(len(ARM_PARAMETERS))]
        k += len(ARM_PARAMETERS)
        links = []
        for _ in range(count):
            e = [p[k + i] for i in range(len(LINK_PARAMETERS))]
            k += len(LINK_PARAMETERS)
            links.append((ca.vertcat(*e[0:3]), ca.vertcat(*e[3:6]), e[6], ca.vertcat(*e[7:10]), _symmetric(e[10:16])))
        arms.append(_Arm(ca.vertcat(*a[0:3]), matrix_from_rows(a[3:12]), ca.vertcat(*a[12:15]), matrix_from_rows(a[15:24]), tuple(links)))
    return base_mass, base_inertia, arms


def axis_rotation(axis: ca.SX, angle: ca.SX) -> ca.SX:
    """Rotation by ``angle`` about the unit ``axis`` (Rodrigues): cos I + sin [a]x + (1 - cos) a a^T."""
    c, s = ca.cos(angle), ca.sin(angle)
    return c * ca.SX.eye(3) + s * skew(axis) + (1 - c) * (axis @ axis.T)


def configuration_rate(q: ca.SX, v: ca.SX) -> ca.SX:
    """qdot from v: [v_b, 1/2 [omega_b; 0] (x) quat_b, phi_dot]."""
    return ca.vertcat(v[0:3], quaternion_rate_world(q[3:7], v[3:6]), v[6:])


def velocity_of_rate(q: ca.SX, qdot: ca.SX) -> ca.SX:
    """v from qdot, the inverse of ``configuration_rate``: [omega_b; 0] = 2 quatdot (x) quat^-1."""
    return ca.vertcat(qdot[0:3], angular_velocity_world(q[3:7], qdot[3:7]), qdot[7:])


def attitude_change(q_start, q_end):
    """The angle (rad, in [0, pi]) of the base's rotation from ``q_start`` to ``q_end``: that of
    the relative quaternion quat_end (x) conj(quat_start); |w| because quat and -quat are the
    same attitude. atan2 of the two parts keeps small angles accurate (acos would not)."""
    quat_start, quat_end = q_start[3:7], q_end[3:7]
    relative = quaternion_product(quat_end, ca.vertcat(-quat_start[0:3], quat_start[3]))
    return 2 * ca.atan2(ca.norm_2(relative[0:3]), ca.fabs(relative[3]))


@dataclass(frozen=True)
class _Joint:
    axis: ca.SX  # world frame
    position: ca.SX
    column: int  # in v


@dataclass(frozen=True)
class _Chain:
    """One arm at a configuration: per link its rotation, CoM and the joints it hangs on."""

    joints: tuple[_Joint, ...]
    rotations: tuple[ca.SX, ...]
    coms: tuple[ca.SX, ...]
    tip: ca.SX
    tip_rotation: ca.SX


def _arm_chains(q: ca.SX, p: ca.SX, structure: SpatialStructure) -> list[_Chain]:
    _, _, arms = unpack(p, structure)
    r_b, R_b = q[0:3], rotation_matrix(q[3:7])
    column = BASE_DOF
    chains = []
    for phi_index, arm in zip(_first_joints(structure), arms):
        R = R_b @ arm.mount_rotation
        point = r_b + R_b @ arm.mount
        joints, rotations, coms = [], [], []
        for i, (offset, axis, _, com, _) in enumerate(arm.links):
            point = point + R @ offset
            joints.append(_Joint(R @ axis, point, column))
            column += 1
            R = R @ axis_rotation(axis, q[BASE_CONFIGURATION_DOF + phi_index + i])
            rotations.append(R)
            coms.append(point + R @ com)
        chains.append(_Chain(tuple(joints), tuple(rotations), tuple(coms), point + R @ arm.tip, R @ arm.tip_rotation))
    return chains


def _first_joints(structure: SpatialStructure) -> list[int]:
    return [arm.start for arm in joint_slices(structure)]


def _point_jacobians(x: ca.SX, r_b: ca.SX, joints: tuple[_Joint, ...], nv: int) -> tuple[ca.SX, ca.SX]:
    """(J_v, J_w) of a point x of a body carried by ``joints``: columns of v, structural zeros elsewhere."""
    J_v = ca.SX(3, nv)
    J_w = ca.SX(3, nv)
    J_v[:, 0:3] = ca.SX.eye(3)
    J_v[:, 3:6] = -skew(x - r_b)  # omega_b x (x - r_b)
    J_w[:, 3:6] = ca.SX.eye(3)
    for joint in joints:
        J_v[:, joint.column] = ca.cross(joint.axis, x - joint.position)
        J_w[:, joint.column] = joint.axis
    return J_v, J_w


def bodies(q: ca.SX, p: ca.SX, structure: SpatialStructure) -> list[Body]:
    """The base and every link, in the order base, arm 1 links, arm 2 links, ..."""
    base_mass, base_inertia, arms = unpack(p, structure)
    nv = BASE_DOF + sum(structure)
    r_b, R_b = q[0:3], rotation_matrix(q[3:7])
    J_v, J_w = _point_jacobians(r_b, r_b, (), nv)
    out = [Body(base_mass, R_b @ base_inertia @ R_b.T, r_b, R_b, J_v, J_w)]
    for arm, chain in zip(arms, _arm_chains(q, p, structure)):
        for i, ((_, _, mass, _, inertia), R, com) in enumerate(zip(arm.links, chain.rotations, chain.coms)):
            J_v, J_w = _point_jacobians(com, r_b, chain.joints[: i + 1], nv)
            out.append(Body(mass, R @ inertia @ R.T, com, R, J_v, J_w))
    return out


def reaction_blocks(q: ca.SX, p: ca.SX, structure: SpatialStructure) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """(Htilde_bm, V, W, Itilde_b) of H_b's block elimination (eq 3b) by composite bodies,
    without the mass matrix: ``rlplan.model.BaseElimination``.

    A unit rate of joint j, the base held, turns the links outboard of it (composite mass M,
    first moment s and inertia K about the base's CoM r_b) about the axis z through p: their
    linear momentum is z x (s - M d) and their angular momentum about r_b is K z - s x (z x d),
    d = p - r_b: the columns of H_bmv and H_bmw. With H_bv = M_total E, H_bc = [s_total]x and
    c = s_total / M_total (the system's CoM from r_b): V = H_bmv / M_total, W = -[c]x,
    Htilde_bm = H_bmw - c x H_bmv (the angular momentum about the system's CoM) and Itilde_b
    = H_bw - M_total [c]x^T [c]x (the inertia about it). Tip to root, each link is added to the
    composite once: O(n) work where the rows of H take a product of Jacobians per body.
    """
    base, *links = bodies(q, p, structure)  # their masses, CoMs and world-axis inertias
    r_b = q[0:3]
    linear, angular = [], []
    mass, first_moment, inertia_about_base = base.mass, 0, base.inertia
    for chain in _arm_chains(q, p, structure):
        arm, links = links[: len(chain.joints)], links[len(chain.joints) :]
        M, s, K = 0, ca.SX.zeros(3), ca.SX.zeros(3, 3)
        columns = []
        for body, joint in reversed(list(zip(arm, chain.joints))):
            rho = body.position - r_b
            M, s = M + body.mass, s + body.mass * rho
            K = K + body.inertia + body.mass * (ca.dot(rho, rho) * ca.SX.eye(3) - rho @ rho.T)
            z, d = joint.axis, joint.position - r_b
            columns.append((ca.cross(z, s - M * d), K @ z - ca.cross(s, ca.cross(z, d))))
        linear += [L for L, _ in reversed(columns)]
        angular += [h for _, h in reversed(columns)]
        mass, first_moment, inertia_about_base = mass + M, first_moment + s, inertia_about_base + K
    H_bmv, H_bmw = ca.horzcat(*linear), ca.horzcat(*angular)
    W = -skew(first_moment / mass)
    return H_bmw + W @ H_bmv, H_bmv / mass, W, inertia_about_base + mass * (W @ W)


def body_jacobians(body: Body, q: ca.SX) -> tuple[ca.SX, ca.SX]:
    """(J_v, J_omega) of a body's CoM velocity and angular velocity with respect to v."""
    return body.J_v, body.J_w


def ee_pose(q: ca.SX, p: ca.SX, structure: SpatialStructure) -> ca.SX:
    """x_h: stacked (x, y, z, R column by column) of every end-effector frame in the inertial frame."""
    return ca.vertcat(*[ca.vertcat(chain.tip, ca.vec(chain.tip_rotation)) for chain in _arm_chains(q, p, structure)])


def ee_twist_jacobian(q: ca.SX, p: ca.SX, structure: SpatialStructure) -> ca.SX:
    """[J_b J_m]: stacked end-effector twists (v, omega) = J v, v of the end-effector point."""
    nv = BASE_DOF + sum(structure)
    rows = []
    for chain in _arm_chains(q, p, structure):
        J_v, J_w = _point_jacobians(chain.tip, q[0:3], chain.joints, nv)
        rows += [J_v, J_w]
    return ca.vertcat(*rows)


def chain_points(q: ca.SX, p: ca.SX, structure: SpatialStructure) -> ca.SX:
    """3 x (n + arms) matrix: for each arm its joints and tip, arm after arm."""
    columns = []
    for chain in _arm_chains(q, p, structure):
        columns += [joint.position for joint in chain.joints] + [chain.tip]
    return ca.horzcat(*columns)


def angular_momentum_about_origin(bodies_: list[Body], q: ca.SX, v: ca.SX) -> ca.SX:
    """Sum of m p x pdot + I omega over all bodies, about the inertial origin (world axes)."""
    total = 0
    for body in bodies_:
        total += body.mass * ca.cross(body.position, body.J_v @ v) + body.inertia @ (body.J_w @ v)
    return total
