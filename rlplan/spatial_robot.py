"""A spatial robot as data: a 6-DOF floating base with serial arms of revolute joints (SI units).

Geometry by joint axis and offset, in *zero-configuration frames*: at zero joint angles every
link frame of an arm is parallel to the arm's mount frame, so each joint is given by its
position (``offset``, in the previous link's frame) and its axis (``axis``, a unit vector in the
previous link's frame), and each link's CoM and inertia tensor are given in its own frame.
Every serial chain of revolute joints can be written this way (``rlplan.urdf`` converts URDF's
joint frames by absorbing their fixed rotations into the axes, offsets and inertias).

As in the plane, the structure (links per arm) shapes the generated code and the numbers are
the parameter vector ``p``; rotations enter ``p`` as their 9 entries row by row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .checks import is_integer
from .robot import _finite, _positive, _require, joint_slices, parameter_names
from .robot import Base as PlanarBase
from .robot import Robot as PlanarRobot

Vector3 = tuple[float, float, float]
Matrix3 = tuple[Vector3, Vector3, Vector3]
IDENTITY: Matrix3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

#: parameters of the base in ``p``: mass, then the inertia tensor's six entries
INERTIA_ENTRIES = ("xx", "yy", "zz", "xy", "xz", "yz")
BASE_PARAMETERS = ("mass", *(f"inertia.{e}" for e in INERTIA_ENTRIES))
#: parameters per arm in ``p``: mount position and rotation, end-effector point and rotation
ROTATION_ENTRIES = tuple(f"[{i}][{j}]" for i in range(3) for j in range(3))
ARM_PARAMETERS = (*(f"mount[{i}]" for i in range(3)), *(f"mount_rotation{e}" for e in ROTATION_ENTRIES),
                  *(f"tip[{i}]" for i in range(3)), *(f"tip_rotation{e}" for e in ROTATION_ENTRIES))
#: parameters per link in ``p``
LINK_PARAMETERS = (*(f"offset[{i}]" for i in range(3)), *(f"axis[{i}]" for i in range(3)), "mass",
                   *(f"com[{i}]" for i in range(3)), *(f"inertia.{e}" for e in INERTIA_ENTRIES))
#: rotations must be orthonormal to this (the TOML and URDF readers give 1e-15 or better)
ORTHONORMAL_TOL = 1e-9


@dataclass(frozen=True)
class SpatialStructure:
    """Links per arm of a spatial robot: what shapes its generated code.

    Iterates like the planar structure (a tuple of link counts), so ``len`` and ``sum`` mean the
    same; its type is what selects the spatial kinematics (``rlplan.model.kinematics_of``).
    """

    links: tuple[int, ...]

    def __post_init__(self) -> None:
        _require(len(self.links) >= 1 and all(is_integer(n) and n >= 1 for n in self.links),
                 "structure", f"needs at least one arm of at least one link, got {self.links!r}")
        object.__setattr__(self, "links", tuple(int(n) for n in self.links))  # plain ints: the structure keys caches

    def __iter__(self):
        return iter(self.links)

    def __len__(self) -> int:
        return len(self.links)


def check_vector3(value, field_name: str) -> Vector3:
    _require(len(value) == 3, field_name, f"must be [x, y, z], got {value!r}")
    return tuple(_finite(x, f"{field_name}[{i}]") for i, x in enumerate(value))


def check_size(value, field_name: str) -> None:
    """None, or three positive edge lengths (m)."""
    if value is None:
        return
    check_vector3(value, field_name)
    for i, x in enumerate(value):
        _positive(x, f"{field_name}[{i}]")


def _matrix3(value, field_name: str) -> np.ndarray:
    _require(len(value) == 3 and all(len(row) == 3 for row in value), field_name, f"must be a 3 x 3 matrix, got {value!r}")
    return np.array([[_finite(x, f"{field_name}[{i}][{j}]") for j, x in enumerate(row)] for i, row in enumerate(value)])


def check_inertia(value, field_name: str) -> None:
    """A physical inertia tensor about the CoM: symmetric, positive definite, and its principal
    moments obey the triangle inequality (each at most the sum of the other two)."""
    I = _matrix3(value, field_name)
    scale = np.abs(I).max()
    _require(np.abs(I - I.T).max() <= 1e-12 * scale, field_name, f"must be symmetric, got {I.tolist()}")
    moments = np.linalg.eigvalsh(I)
    _require(moments[0] > 1e-12 * scale, field_name, f"must be positive definite, principal moments {moments.tolist()}")
    _require(moments[2] <= moments[0] + moments[1] + 1e-12 * scale, field_name,
             f"principal moments {moments.tolist()} break the triangle inequality: no rigid body has them")


def check_rotation(value, field_name: str) -> None:
    R = _matrix3(value, field_name)
    error = np.abs(R @ R.T - np.eye(3)).max()
    _require(error <= ORTHONORMAL_TOL, field_name, f"must be a rotation matrix (R R^T = I to {ORTHONORMAL_TOL:g}), off by {error:.2e}")
    _require(np.linalg.det(R) > 0, field_name, "must be a rotation (det +1), got a reflection")


def inertia_entries(I: Matrix3) -> list[float]:
    """(xx, yy, zz, xy, xz, yz) of a symmetric tensor: its layout in ``p``."""
    return [I[0][0], I[1][1], I[2][2], I[0][1], I[0][2], I[1][2]]


@dataclass(frozen=True)
class SpatialLink:
    """A rigid link behind a revolute joint (zero-configuration frames, see the module docstring).

    offset : m, the joint's position in the previous link's frame (the mount frame for link 1)
    axis : unit joint axis in the previous link's frame (positive rotation by the right hand)
    mass : kg
    com : m, the CoM in this link's frame, whose origin is the joint
    inertia : kg m^2, 3 x 3 tensor about the CoM, in this link's frame
    """

    offset: Vector3
    axis: Vector3
    mass: float
    com: Vector3
    inertia: Matrix3

    def __post_init__(self) -> None:
        check_vector3(self.offset, "offset")
        axis = np.array(check_vector3(self.axis, "axis"))
        _require(abs(np.linalg.norm(axis) - 1.0) <= ORTHONORMAL_TOL, "axis", f"must be a unit vector, |axis| = {np.linalg.norm(axis)!r}")
        _positive(self.mass, "mass")
        check_vector3(self.com, "com")
        check_inertia(self.inertia, "inertia")


@dataclass(frozen=True)
class SpatialArm:
    """A serial arm on the base.

    mount : m, the mount frame's origin in the base frame (origin at the base CoM)
    mount_rotation : the mount frame's axes in the base frame (columns)
    links : from the base outwards
    tip : m, the end-effector point in the last link's frame
    tip_rotation : the end-effector frame's axes in the last link's frame
    """

    name: str
    mount: Vector3
    mount_rotation: Matrix3
    links: tuple[SpatialLink, ...]
    tip: Vector3
    tip_rotation: Matrix3 = IDENTITY

    def __post_init__(self) -> None:
        _require(isinstance(self.name, str) and self.name != "", "name", "must be a non-empty string")
        check_vector3(self.mount, "mount")
        check_rotation(self.mount_rotation, "mount_rotation")
        _require(len(self.links) >= 1, "links", "an arm needs at least one link")
        check_vector3(self.tip, "tip")
        check_rotation(self.tip_rotation, "tip_rotation")


@dataclass(frozen=True)
class SpatialBase:
    """The floating base (satellite): mass (kg) and inertia tensor (kg m^2) about its CoM, base
    frame; size: the edge lengths (m) of the box it occupies, centred on its CoM and along the
    base axes (None: no shape, nothing to collide with)."""

    mass: float
    inertia: Matrix3
    size: Vector3 | None = None

    def __post_init__(self) -> None:
        _positive(self.mass, "mass")
        check_inertia(self.inertia, "inertia")
        check_size(self.size, "size")


@dataclass(frozen=True)
class SpatialRobot:
    """A 6-DOF floating base carrying one or more serial arms of revolute joints."""

    base: SpatialBase
    arms: tuple[SpatialArm, ...]

    def __post_init__(self) -> None:
        _require(len(self.arms) >= 1, "arms", "a robot needs at least one arm")
        names = [arm.name for arm in self.arms]
        _require(len(set(names)) == len(names), "arms", f"arm names must be unique, got {names}")

    @property
    def structure(self) -> SpatialStructure:
        return SpatialStructure(tuple(len(arm.links) for arm in self.arms))

    @property
    def n_joints(self) -> int:
        return sum(self.structure)

    def parameters(self) -> np.ndarray:
        """The parameter vector ``p`` of the generated functions (layout: ``parameter_names``)."""
        values = [self.base.mass, *inertia_entries(self.base.inertia)]
        for arm in self.arms:
            values += [*arm.mount, *np.ravel(arm.mount_rotation), *arm.tip, *np.ravel(arm.tip_rotation)]
            for link in arm.links:
                values += [*link.offset, *link.axis, link.mass, *link.com, *inertia_entries(link.inertia)]
        return np.array(values, dtype=float)

    def parameter_names(self) -> list[str]:
        return parameter_names(self.structure, BASE_PARAMETERS, ARM_PARAMETERS, LINK_PARAMETERS)

    def joint_slices(self) -> list[slice]:
        """Where each arm's joints sit in the joint vector phi."""
        return joint_slices(self.structure)


def n_parameters(structure: SpatialStructure) -> int:
    """Length of ``p`` for a spatial structure."""
    return len(BASE_PARAMETERS) + sum(len(ARM_PARAMETERS) + len(LINK_PARAMETERS) * n for n in structure)


def rot_z(angle: float) -> Matrix3:
    c, s = math.cos(angle), math.sin(angle)
    return ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))


def from_planar(robot: PlanarRobot, out_of_plane: Vector3 = (1.0, 1.0, 0.0)) -> SpatialRobot:
    """The planar ``robot`` as a spatial one lying in the plane z = 0, every joint axis along z.

    In-plane motion of it is the planar robot's motion. ``out_of_plane`` = (I_xx, I_yy, I_xy)
    of every body's tensor as fractions of its I_zz (the planar inertia); the planar model
    never sees them. No body gets xz or yz products, so planar motion stays planar.
    """

    def tensor(inertia: float) -> Matrix3:
        ixx, iyy, ixy = (inertia * f for f in out_of_plane)
        return ((ixx, ixy, 0.0), (ixy, iyy, 0.0), (0.0, 0.0, inertia))

    arms = []
    for arm in robot.arms:
        links, previous = [], 0.0
        for link in arm.links:
            links.append(SpatialLink((previous, 0.0, 0.0), (0.0, 0.0, 1.0), link.mass, (link.com, 0.0, 0.0), tensor(link.inertia)))
            previous = link.length
        arms.append(SpatialArm(arm.name, (*arm.mount, 0.0), rot_z(arm.mount_angle), tuple(links), (previous, 0.0, 0.0)))
    base: PlanarBase = robot.base
    return SpatialRobot(SpatialBase(base.mass, tensor(base.inertia)), tuple(arms))
