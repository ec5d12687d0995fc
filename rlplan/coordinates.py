"""Names of the coordinates a plan prescribes: end-effector task coordinates and joints.

Task level: ``ee1.x``, ``ee1.y``, ``ee1.theta``, ``ee2.x``, ... (inertial frame; the velocity of
``ee1.theta`` is omega_E1); for a spatial robot ``ee1.x`` .. ``ee1.z``, ``ee1.rx`` .. ``ee1.rz``
(the hand's twist is their velocity: v_E1, then omega_E1; a profile of the last three is one
of the rotation vector r of R(t) R(0)^T, the attitude against the segment's start in the world
frame, with omega = J_l(r) rdot, see ``rlplan.planner``). Joint level: ``phi1`` ..
``phin``, numbered across arms as in the paper (arm 1 holds phi1..phi3, arm 2 phi4..phi6).
"""

from __future__ import annotations

import numpy as np

from .errors import ScenarioError
from .model import kinematics_of
from .spatial_robot import SpatialStructure

LEVELS = ("task", "joint")


def coordinate_names(level: str, structure: tuple[int, ...] | SpatialStructure) -> tuple[str, ...]:
    """The coordinates of a level for a structure (planar tuple or SpatialStructure)."""
    if level == "task":
        return tuple(f"ee{k + 1}.{c}" for k in range(len(structure)) for c in kinematics_of(structure).TASK_NAMES)
    if level == "joint":
        return tuple(f"phi{i + 1}" for i in range(sum(structure)))
    raise ScenarioError("level", f"must be one of {LEVELS}, got {level!r}")


def coordinate_index(level: str, structure: tuple[int, ...] | SpatialStructure, name: str, field: str) -> int:
    names = coordinate_names(level, structure)
    if name not in names:
        raise ScenarioError(field, f"unknown {level}-level coordinate {name!r}; expected one of {', '.join(names)}")
    return names.index(name)


def mask_of(level: str, structure: tuple[int, ...] | SpatialStructure, independent: tuple[str, ...], field: str,
            held: int | None = None) -> np.ndarray:
    """1 at independent coordinates, 0 at dependent ones; ``held``: how many reactionless rows
    are held (default all, ``max_independent``)."""
    names = coordinate_names(level, structure)
    mask = np.zeros(len(names))
    for i, name in enumerate(independent):
        index = coordinate_index(level, structure, name, f"{field}[{i}]")
        if mask[index]:
            raise ScenarioError(f"{field}[{i}]", f"{name!r} is listed twice")
        mask[index] = 1.0
    limit = max_independent(level, structure, held)
    if len(independent) > limit:
        rows, n = kinematics_of(structure).ANGULAR_DIM if held is None else held, sum(structure)
        raise ScenarioError(field, f"{len(independent)} independent coordinates cannot be reactionless: with the "
                                   f"condition's {rows} row(s) on {n} joint rates, at most {limit} can be "
                                   f"prescribed (the degree of redundancy)")
    return mask


def max_independent(level: str, structure: tuple[int, ...] | SpatialStructure, held: int | None = None) -> int:
    """How many of a level's coordinates a reactionless plan can prescribe: the n joint rates
    must also meet the reactionless rows (``held`` of them, default all the base's angular
    ones), so at most n - held, and no more than there are."""
    rows = kinematics_of(structure).ANGULAR_DIM if held is None else held
    return max(0, min(len(coordinate_names(level, structure)), sum(structure) - rows))


def xi_size(level: str, structure: tuple[int, ...] | SpatialStructure) -> int:
    """Entries of a level's null-space velocity xi_dot: one per coordinate of the level (eq 15,
    17), except at the task level of a spatial robot, whose self-motion is in joint space
    (``rlplan.model.reactionless_task_rates``): one per joint."""
    if level == "task" and isinstance(structure, SpatialStructure):
        return sum(structure)
    return len(coordinate_names(level, structure))
