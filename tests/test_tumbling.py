"""The tumbling object: invariants, the axisymmetric body's exact motion, grapple twists."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rlplan.errors import ScenarioError
from rlplan.tumbling import GrapplePoint, TumblingObject, rotation, tumble
from spatial_robots import as_tuple, random_inertia, random_rotation

HORIZON = 120.0  # s, a capture horizon


def random_object(seed: int, rate: float = 0.1, moments=None) -> TumblingObject:
    """A triaxial body on random principal axes (random ``moments`` by default), spinning at
    ``rate`` about an axis well away from every principal axis, with two grapple frames."""
    rng = np.random.default_rng(seed)
    quat = rng.normal(size=4)
    grapple = tuple(GrapplePoint(f"g{k}", tuple(rng.uniform(-1.0, 1.0, 3)), as_tuple(random_rotation(rng))) for k in range(2))
    axes = random_rotation(rng)
    inertia = axes @ np.diag(moments) @ axes.T if moments is not None else random_inertia(rng, 300.0)
    principal = np.linalg.eigh(inertia)[1]
    omega = principal @ (np.array([0.5, 0.3, 0.8]) * rng.choice([-1.0, 1.0], 3))
    return TumblingObject(float(rng.uniform(100, 2000)), as_tuple(inertia), tuple(rate * omega / np.linalg.norm(omega)),
                          grapple, tuple(quat / np.linalg.norm(quat)), tuple(rng.uniform(-3, 3, 3)), tuple(rng.uniform(-0.02, 0.02, 3)))


def axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


@settings(max_examples=10)
@given(st.integers(0, 2**31), st.floats(0.02, 0.3))
def test_energy_and_world_angular_momentum_are_conserved(seed, rate):
    motion = tumble(random_object(seed, rate), HORIZON)
    energy, L = motion.energy(), motion.momentum()
    assert np.abs(energy / energy[0] - 1).max() <= 1e-12
    assert np.abs(L - L[0]).max() <= 1e-12 * np.linalg.norm(L[0])
    np.testing.assert_allclose(L[0], motion.object.L_world, rtol=0, atol=1e-14 * np.linalg.norm(L[0]))


@settings(max_examples=10)
@given(st.integers(0, 2**31))
def test_a_non_principal_spin_precesses_and_nutates(seed):
    """omega_b wanders in the body (nutation: its angle to L changes) and the body's axes turn
    about L (precession): the motion is a tumble, not a spin about a fixed axis."""
    obj = random_object(seed, 0.2, moments=(100.0, 200.0, 260.0))
    motion = tumble(obj, HORIZON)
    L = obj.L_world / np.linalg.norm(obj.L_world)
    times = np.linspace(0, HORIZON, 25)
    omega = np.array([motion.omega_world(t) for t in times])
    cosines = omega @ L / np.linalg.norm(omega, axis=1)
    assert cosines.max() - cosines.min() > 1e-3
    body_rates = np.array([motion.state(t)[4:7] for t in times])
    assert np.ptp(body_rates / np.linalg.norm(body_rates, axis=1)[:, None], axis=0).max() > 1e-2


@pytest.mark.parametrize("seed", range(3))
def test_axisymmetric_body_follows_the_exact_solution(seed):
    """I = diag(I1, I1, I3): omega_b turns about e3 at lambda = (I1 - I3) omega_3 / I1 and
    R(t) = Rot(L, |L| t / I1) R0 Rot(e3, lambda t) (omega_b = R^T L / I1 + lambda e3)."""
    rng = np.random.default_rng(seed)
    I1, I3 = 150.0, 260.0 if seed % 2 else 60.0  # oblate and prolate
    omega0 = rng.normal(size=3) * 0.08
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    obj = TumblingObject(500.0, ((I1, 0.0, 0.0), (0.0, I1, 0.0), (0.0, 0.0, I3)), tuple(omega0), (GrapplePoint("g", (0.0, 1.0, 0.0)),), tuple(quat))
    motion = tumble(obj, HORIZON)
    R0, L = rotation(quat), obj.L_world
    lam = (I1 - I3) * omega0[2] / I1
    for t in np.linspace(0.0, HORIZON, 13) + np.array([0.0] + [0.037] * 11 + [0.0]):
        exact = axis_rotation(L, np.linalg.norm(L) * t / I1) @ R0 @ axis_rotation(np.array([0.0, 0.0, 1.0]), lam * t)
        np.testing.assert_allclose(motion.rotation(t), exact, rtol=0, atol=1e-12)
        c, s = np.cos(lam * t), np.sin(lam * t)
        expected = [omega0[0] * c + omega0[1] * s, -omega0[0] * s + omega0[1] * c, omega0[2]]
        np.testing.assert_allclose(motion.state(t)[4:7], expected, rtol=0, atol=1e-14)


def test_grapple_twists_are_the_rates_of_the_grapple_poses():
    motion = tumble(random_object(4, 0.2), HORIZON)
    delta = 1e-4
    for k in range(2):
        for t in (0.5, 37.3, 119.0):
            (p1, R1), (p0, R0) = motion.grapple_pose(k, t + delta), motion.grapple_pose(k, t - delta)
            twist = motion.grapple_twist(k, t)
            np.testing.assert_allclose((p1 - p0) / (2 * delta), twist[:3], rtol=0, atol=1e-9)
            turn = R1 @ R0.T
            omega = np.array([turn[2, 1] - turn[1, 2], turn[0, 2] - turn[2, 0], turn[1, 0] - turn[0, 1]]) / (4 * delta)
            np.testing.assert_allclose(omega, twist[3:], rtol=0, atol=1e-9)
    pose, twist = motion.capture_target(60.0)
    assert pose.shape == (24,) and twist.shape == (12,)
    position, R = motion.grapple_pose(1, 60.0)
    np.testing.assert_array_equal(pose[12:15], position)
    np.testing.assert_array_equal(pose[15:].reshape(3, 3, order="F"), R)


def test_the_state_between_steps_is_as_accurate_as_the_steps():
    obj = random_object(5, 0.2)
    long, short = tumble(obj, HORIZON), tumble(obj, 43.21)
    np.testing.assert_allclose(long.state(43.21), short.state(43.21), rtol=0, atol=1e-13)
    with pytest.raises(ValueError, match="outside"):
        long.state(HORIZON + 1.0)


@pytest.mark.parametrize("change, field", [
    ({"inertia": ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 3.0))}, "inertia"),
    ({"mass": 0.0}, "mass"),
    ({"omega": (0.0, float("nan"), 0.0)}, "omega[1]"),
    ({"attitude": (0.0, 0.0, 0.0, 0.0)}, "attitude"),
    ({"grapple": ()}, "grapple"),
])
def test_invalid_objects_name_the_field(change, field):
    valid = dict(mass=10.0, inertia=((1.0, 0.0, 0.0), (0.0, 2.0, 0.0), (0.0, 0.0, 2.5)), omega=(0.1, 0.0, 0.0),
                 grapple=(GrapplePoint("g", (0.0, 1.0, 0.0)),))
    with pytest.raises(ScenarioError) as info:
        TumblingObject(**{**valid, **change})
    assert info.value.field == field
