"""Random spatial robots and states for the spatial tests (seeded, through hypothesis)."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from rlplan.spatial_robot import SpatialArm, SpatialBase, SpatialLink, SpatialRobot


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix (QR of a Gaussian matrix, signs fixed)."""
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q @ np.diag(np.sign(np.diag(R)))
    return Q if np.linalg.det(Q) > 0 else -Q


def random_inertia(rng: np.random.Generator, scale: float) -> np.ndarray:
    """A physical tensor: principal moments (b + c, a + c, a + b) of a, b, c > 0 (the second
    moments of some mass distribution) on random principal axes."""
    a, b, c = scale * rng.uniform(0.05, 1.0, 3)
    R = random_rotation(rng)
    return R @ np.diag([b + c, a + c, a + b]) @ R.T


def as_tuple(M: np.ndarray) -> tuple:
    return tuple(tuple(float(x) for x in row) for row in M)


def random_spatial_robot(seed: int, structure: tuple[int, ...]) -> SpatialRobot:
    """Random axes, offsets, masses, CoMs, tensors, mounts and end-effector frames."""
    rng = np.random.default_rng(seed)
    arms = []
    for k, count in enumerate(structure):
        links = []
        for _ in range(count):
            axis = rng.normal(size=3)
            links.append(SpatialLink(tuple(rng.uniform(-0.6, 0.6, 3)), tuple(axis / np.linalg.norm(axis)),
                                     float(rng.uniform(1.0, 30.0)), tuple(rng.uniform(-0.4, 0.4, 3)),
                                     as_tuple(random_inertia(rng, 2.0))))
        arms.append(SpatialArm(f"arm{k + 1}", tuple(rng.uniform(-0.8, 0.8, 3)), as_tuple(random_rotation(rng)),
                               tuple(links), tuple(rng.uniform(-0.5, 0.5, 3)), as_tuple(random_rotation(rng))))
    return SpatialRobot(SpatialBase(float(rng.uniform(50.0, 1000.0)), as_tuple(random_inertia(rng, 100.0))), tuple(arms))


def random_spatial_state(robot: SpatialRobot, seed: int, speed: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A random configuration (unit base quaternion [x, y, z, w]) and velocity (seeded)."""
    rng = np.random.default_rng(seed)
    n = robot.n_joints
    quat = rng.normal(size=4)
    q = np.concatenate([rng.uniform(-1, 1, 3), quat / np.linalg.norm(quat), rng.uniform(-np.pi, np.pi, n)])
    return q, speed * rng.normal(size=6 + n)


#: small structures: each new one costs a second or two of symbolic work
STRUCTURES = ((1,), (3,), (3, 2), (2, 1, 1))


@st.composite
def spatial_cases(draw, structures=STRUCTURES):
    """(robot, seed of its state) for a random robot of one of ``structures``."""
    structure = draw(st.sampled_from(structures))
    return random_spatial_robot(draw(st.integers(0, 2**31)), structure), draw(st.integers(0, 2**31))
