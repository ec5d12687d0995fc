"""Names of the coordinates a plan prescribes: end-effector task coordinates and joints.

Task level: ``ee1.x``, ``ee1.y``, ``ee1.theta``, ``ee2.x``, ... (inertial frame; the velocity of
``ee1.theta`` is omega_E1); for a spatial robot ``ee1.x`` .. ``ee1.z``, ``ee1.rx`` .. ``ee1.rz``
(the velocities of the last three are the components of omega_E1). Joint level: ``phi1`` ..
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


def mask_of(level: str, structure: tuple[int, ...] | SpatialStructure, independent: tuple[str, ...], field: str) -> np.ndarray:
    """1 at independent coordinates, 0 at dependent ones."""
    names = coordinate_names(level, structure)
    mask = np.zeros(len(names))
    for i, name in enumerate(independent):
        index = coordinate_index(level, structure, name, f"{field}[{i}]")
        if mask[index]:
            raise ScenarioError(f"{field}[{i}]", f"{name!r} is listed twice")
        mask[index] = 1.0
    dependent, rows = len(names) - int(mask.sum()), kinematics_of(structure).ANGULAR_DIM
    if dependent < rows:
        raise ScenarioError(field, f"{len(independent)} independent coordinates leave {dependent} dependent; the "
                                   f"reactionless condition has {rows} row(s), so at most "
                                   f"{len(names) - rows} can be independent (the degree of redundancy)")
    return mask
