"""The robot as data: a floating base with serial arms of revolute links (SI units).

The structure (how many arms, how many links each) shapes the generated code; the numbers
(masses, lengths, inertias, mounts) are a parameter vector ``p`` of the generated functions,
so one build serves every robot of the same structure.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from .checks import is_real
from .errors import ScenarioError

#: parameters per link in ``p``: length, mass, inertia about the CoM, CoM distance from the joint
LINK_PARAMETERS = ("length", "mass", "inertia", "com")
#: parameters per arm mount in ``p``: mount x, mount y (base frame), mount angle
MOUNT_PARAMETERS = ("mount_x", "mount_y", "mount_angle")
#: parameters of the base in ``p``
BASE_PARAMETERS = ("mass", "inertia")


def _require(condition: bool, field_name: str, reason: str) -> None:
    if not condition:
        raise ScenarioError(field_name, reason)


def _finite(value: float, field_name: str) -> float:
    _require(is_real(value), field_name, f"must be a number, got {value!r}")
    _require(math.isfinite(value), field_name, f"must be finite, got {value!r}")
    return float(value)


def _positive(value: float, field_name: str) -> float:
    value = _finite(value, field_name)
    _require(value > 0.0, field_name, f"must be positive, got {value!r}")
    return value


@dataclass(frozen=True)
class Link:
    """One rigid link behind a revolute joint.

    length : m, joint to the next joint (or to the end-effector for the last link)
    mass : kg
    inertia : kg m^2, about the link's centre of mass, axis normal to the plane
    com : m, distance of the centre of mass from the link's joint along the link
    max_rate : rad/s, the joint's rate limit (None: no limit); max_torque : N m, its torque limit
    """

    length: float
    mass: float
    inertia: float
    com: float
    max_rate: float | None = None
    max_torque: float | None = None

    def __post_init__(self) -> None:
        _positive(self.length, "length")
        _positive(self.mass, "mass")
        _positive(self.inertia, "inertia")
        com = _finite(self.com, "com")
        _require(0.0 <= com <= self.length, "com", f"must lie on the link, 0 <= com <= length={self.length}, got {com}")
        for name in ("max_rate", "max_torque"):
            if getattr(self, name) is not None:
                _positive(getattr(self, name), name)


@dataclass(frozen=True)
class Arm:
    """A serial arm mounted on the base.

    mount : m, (x, y) of the first joint in the base frame (origin at the base CoM)
    mount_angle : rad, direction of link 1 at zero joint angle, from the base's +x axis
    links : from the base outwards; the end-effector is the tip of the last link
    """

    name: str
    mount: tuple[float, float]
    mount_angle: float
    links: tuple[Link, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "links", tuple(self.links))  # a caller's list, appended to later, is not the arm
        _require(isinstance(self.name, str) and self.name != "", "name", "must be a non-empty string")
        _require(len(self.mount) == 2, "mount", f"must be [x, y], got {self.mount!r}")
        for i, value in enumerate(self.mount):
            _finite(value, f"mount[{i}]")
        _finite(self.mount_angle, "mount_angle")
        _require(len(self.links) >= 1, "links", "an arm needs at least one link")


@dataclass(frozen=True)
class Base:
    """The floating base (satellite).

    mass : kg
    inertia : kg m^2, about the base CoM, axis normal to the plane
    size : m, (width, height) of the base body, for drawing and collision only
    """

    mass: float
    inertia: float
    size: tuple[float, float] = (1.0, 1.0)

    def __post_init__(self) -> None:
        _positive(self.mass, "mass")
        _positive(self.inertia, "inertia")
        _require(len(self.size) == 2, "size", f"must be [width, height], got {self.size!r}")
        for i, value in enumerate(self.size):
            _positive(value, f"size[{i}]")


@dataclass(frozen=True)
class Robot:
    """A floating base carrying one or more serial arms."""

    base: Base
    arms: tuple[Arm, ...]
    dimension: int = field(default=2)

    def __post_init__(self) -> None:
        object.__setattr__(self, "arms", tuple(self.arms))
        _require(len(self.arms) >= 1, "arms", "a robot needs at least one arm")
        _require(self.dimension == 2, "dimension", "only the planar model (2) is available")
        names = [arm.name for arm in self.arms]
        _require(len(set(names)) == len(names), "arms", f"arm names must be unique, got {names}")
        mounts = [tuple(arm.mount) for arm in self.arms]
        for i in range(len(mounts)):
            for j in range(i):
                gap = math.dist(mounts[i], mounts[j])
                _require(gap > 1e-9, f"arms[{i}].mount", f"coincides with the mount of arms[{j}]")

    @property
    def structure(self) -> tuple[int, ...]:
        """Links per arm: everything that shapes the generated code."""
        return tuple(len(arm.links) for arm in self.arms)

    @property
    def n_joints(self) -> int:
        return sum(self.structure)

    def parameters(self) -> np.ndarray:
        """The parameter vector ``p`` of the generated functions (layout: ``parameter_names``)."""
        values = [self.base.mass, self.base.inertia]
        for arm in self.arms:
            values += [arm.mount[0], arm.mount[1], arm.mount_angle]
            for link in arm.links:
                values += [link.length, link.mass, link.inertia, link.com]
        return np.array(values, dtype=float)

    def parameter_names(self) -> list[str]:
        return parameter_names(self.structure, BASE_PARAMETERS, MOUNT_PARAMETERS, LINK_PARAMETERS)

    def rate_limits(self) -> np.ndarray:
        """Each joint's rate limit (rad/s), inf where its link sets none."""
        return _limits(self, "max_rate")

    def torque_limits(self) -> np.ndarray:
        """Each joint's torque limit (N m), inf where its link sets none."""
        return _limits(self, "max_torque")

    def joint_labels(self) -> tuple[str, ...]:
        """Each joint as a person names it: "arm1 joint 2"."""
        return tuple(f"{arm.name} joint {i + 1}" for arm in self.arms for i in range(len(arm.links)))

    def joint_slices(self) -> list[slice]:
        """Where each arm's joints sit in the joint vector phi."""
        return joint_slices(self.structure)


def _limits(robot, name: str) -> np.ndarray:
    values = [getattr(link, name) for arm in robot.arms for link in arm.links]
    return np.array([math.inf if v is None else v for v in values], dtype=float)


def parameter_names(structure: Iterable[int], base: tuple[str, ...], arm: tuple[str, ...], link: tuple[str, ...]) -> list[str]:
    """The name of every entry of ``p``: the base's, then per arm its own and its links'."""
    names = [f"base.{n}" for n in base]
    for a, count in enumerate(structure):
        names += [f"arms[{a}].{n}" for n in arm]
        for i in range(count):
            names += [f"arms[{a}].links[{i}].{n}" for n in link]
    return names


def joint_slices(structure: Iterable[int]) -> list[slice]:
    """Where each arm's joints sit in the joint vector phi."""
    out, start = [], 0
    for count in structure:
        out.append(slice(start, start + count))
        start += count
    return out


def n_parameters(structure: tuple[int, ...]) -> int:
    """Length of ``p`` for a structure."""
    return len(BASE_PARAMETERS) + sum(len(MOUNT_PARAMETERS) + len(LINK_PARAMETERS) * n for n in structure)
