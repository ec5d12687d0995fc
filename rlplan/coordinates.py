"""Names of the coordinates a plan prescribes: end-effector task coordinates and joints.

Task level: ``ee1.x``, ``ee1.y``, ``ee1.theta``, ``ee2.x``, ... (inertial frame; the velocity of
``ee1.theta`` is omega_E1). Joint level: ``phi1`` .. ``phin``, numbered across arms as in the
paper (arm 1 holds phi1..phi3, arm 2 phi4..phi6).
"""

from __future__ import annotations

import numpy as np

from . import planar as kin
from .errors import ScenarioError

LEVELS = ("task", "joint")


def coordinate_names(level: str, structure: tuple[int, ...]) -> tuple[str, ...]:
    if level == "task":
        return tuple(f"ee{k + 1}.{c}" for k in range(len(structure)) for c in kin.TASK_NAMES)
    if level == "joint":
        return tuple(f"phi{i + 1}" for i in range(sum(structure)))
    raise ScenarioError("level", f"must be one of {LEVELS}, got {level!r}")


def coordinate_index(level: str, structure: tuple[int, ...], name: str, field: str) -> int:
    names = coordinate_names(level, structure)
    if name not in names:
        raise ScenarioError(field, f"unknown {level}-level coordinate {name!r}; expected one of {', '.join(names)}")
    return names.index(name)


def mask_of(level: str, structure: tuple[int, ...], independent: tuple[str, ...], field: str) -> np.ndarray:
    """1 at independent coordinates, 0 at dependent ones."""
    names = coordinate_names(level, structure)
    mask = np.zeros(len(names))
    for i, name in enumerate(independent):
        index = coordinate_index(level, structure, name, f"{field}[{i}]")
        if mask[index]:
            raise ScenarioError(f"{field}[{i}]", f"{name!r} is listed twice")
        mask[index] = 1.0
    dependent = len(names) - int(mask.sum())
    if dependent < kin.ANGULAR_DIM:
        raise ScenarioError(field, f"{len(independent)} independent coordinates leave {dependent} dependent; the "
                                   f"reactionless condition has {kin.ANGULAR_DIM} row(s), so at most "
                                   f"{len(names) - kin.ANGULAR_DIM} can be independent (the degree of redundancy)")
    return mask
