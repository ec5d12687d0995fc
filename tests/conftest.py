"""Shared fixtures: the paper's scenario, compiled backends in a temporary cache, random robots."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from rlplan.backend import load_backend
from rlplan.robot import Arm, Base, Link, Robot
from rlplan.scenario import load_scenario

settings.register_profile(
    "rlplan",
    deadline=None,
    derandomize=True,  # seeded and reproducible: the same examples on every run
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
settings.load_profile("rlplan")

PAPER_CASES = ("III-B", "III-C", "IV-A", "IV-B", "IV-C")


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("generated")


@pytest.fixture(scope="session")
def paper():
    return load_scenario("paper:III-B")


@pytest.fixture(scope="session")
def paper_backend(paper, cache_dir):
    backend = load_backend(paper.robot.structure, prefer="compiled", cache_dir=cache_dir)
    assert backend.kind == "compiled"
    return backend


@pytest.fixture(scope="session")
def paper_casadi(paper):
    return load_backend(paper.robot.structure, prefer="casadi")


def links(min_links: int = 1, max_links: int = 4):
    link = st.builds(
        lambda length, mass, inertia, frac: Link(length, mass, inertia, frac * length),
        st.floats(0.3, 2.0), st.floats(1.0, 30.0), st.floats(0.05, 3.0), st.floats(0.0, 1.0),
    )
    return st.lists(link, min_size=min_links, max_size=max_links).map(tuple)


@st.composite
def robots(draw, min_arms: int = 1, max_arms: int = 3, min_links: int = 1, max_links: int = 4):
    """Random planar robots: masses, lengths, inertias, CoM offsets and mounts on the base."""
    n_arms = draw(st.integers(min_arms, max_arms))
    # mounts spread around the base at distinct angles, so they never coincide
    start = draw(st.floats(0, 2 * math.pi))
    arms = []
    for k in range(n_arms):
        around = start + 2 * math.pi * k / n_arms + draw(st.floats(-0.3, 0.3))
        radius = draw(st.floats(0.3, 0.8))
        arms.append(Arm(f"arm{k + 1}", (radius * math.cos(around), radius * math.sin(around)),
                        draw(st.floats(-math.pi, math.pi)), draw(links(min_links, max_links))))
    base = Base(draw(st.floats(50.0, 1000.0)), draw(st.floats(5.0, 200.0)))
    return Robot(base, tuple(arms))


def random_state(robot: Robot, seed: int, speed: float = 1.0):
    """A random configuration and velocity of ``robot`` (seeded)."""
    rng = np.random.default_rng(seed)
    n = robot.n_joints
    q = np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi, 1), rng.uniform(-math.pi, math.pi, n)])
    v = speed * rng.normal(size=3 + n)
    return q, v


@pytest.fixture(scope="session")
def shipped():
    """The shipped spatial scenario: two 7-DOF arms and a tumbling box."""
    from rlplan.scenario import load_spatial_scenario

    return load_spatial_scenario("spatial")


@pytest.fixture(scope="session")
def spatial_backend(shipped):
    """The shipped spatial robot's functions in process (compiling its C takes minutes)."""
    from rlplan.backend import load_backend

    return load_backend(shipped.robot.structure, prefer="casadi")
