"""Capture of a tumbling object by the spatial robot: redundancy counts, the grasp configuration,
capture errors and the clearance of a plan from the object's and the base's boxes."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from rlplan import capture, spatial
from rlplan.errors import ScenarioError
from rlplan.tumbling import tumble


def _with_arms(scenario, links_per_arm: int):
    arms = tuple(dataclasses.replace(arm, links=arm.links[:links_per_arm]) for arm in scenario.robot.arms)
    return dataclasses.replace(scenario, robot=dataclasses.replace(scenario.robot, arms=arms))


def test_redundancy_of_two_seven_joint_arms(shipped):
    r = capture.redundancy(shipped)
    assert (r.joints, r.arms, r.free_rates, r.self_motion, r.twist_codimension) == (14, 2, 11, 2, 1)


def test_six_joint_arms_cannot_capture_every_twist_reactionlessly(shipped):
    # 12 joints: 9 reactionless rates for 12 twist coordinates, no self-motion to make up 3
    with pytest.raises(ScenarioError, match="robot.arms.*9 reactionless joint rates.*3 missing"):
        capture.redundancy(_with_arms(shipped, 6))
    with pytest.raises(ScenarioError, match=r"arm\(s\) \[1, 2\] have fewer than 6 joints"):
        capture.redundancy(_with_arms(shipped, 5))


@pytest.mark.parametrize("seed", range(4))
def test_a_link_whose_points_keep_outside_the_inflated_ball_keeps_its_clearance(seed):
    """The NLP keeps a link's points, at most ``spacing`` apart, outside the p-norm ball of
    ``inflated_half``; then every point of the link between them is at least ``clearance`` from
    the box, corners included (with the ball of half + clearance, as before, the shipped plan's
    links came 0.034 m from the object against 0.05 m). And the ball is no bigger than that
    needs: it reaches the grown box's corner sphere."""
    rng = np.random.default_rng(seed)
    half, clearance, spacing = rng.uniform(0.05, 2.0, 3), rng.uniform(0.01, 0.3), rng.uniform(0.02, 0.2)
    H = capture.inflated_half(half, clearance, spacing)
    p = capture.LINK_NORM
    directions = rng.normal(size=(20000, 3))
    surface = directions / ((np.abs(directions / H) ** p).sum(axis=1) ** (1 / p))[:, None]  # on the ball: |x / H|_p = 1
    d = np.hypot(clearance, spacing / 2)
    box = lambda x: capture.box_signed_distance(x, np.zeros(3), np.eye(3), half)
    assert box(surface).min() >= d - 1e-9
    # segments between points on the ball at most ``spacing`` apart: their middles come nearest
    near = surface + rng.normal(size=surface.shape) * spacing / 3
    near /= ((np.abs(near / H) ** p).sum(axis=1) ** (1 / p))[:, None]
    pairs = np.linalg.norm(near - surface, axis=1) <= spacing
    along = np.linspace(0.0, 1.0, 21)
    points = surface[pairs, None, :] + along[None, :, None] * (near[pairs] - surface[pairs])[:, None, :]
    assert pairs.sum() > 1000 and box(points.reshape(-1, 3)).min() >= clearance - 1e-9
    # tight: some point of the grown box's corner sphere lies within 0.2 mm of the ball's surface
    octant = np.abs(directions) / np.linalg.norm(directions, axis=1)[:, None]
    assert ((np.abs((half + d * octant) / H) ** p).sum(axis=1) ** (1 / p)).max() >= 1 - 2e-4 / H.min()


def test_box_signed_distance_matches_a_brute_force_distance():
    rng = np.random.default_rng(3)
    half = np.array([0.6, 0.4, 0.3])
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    center = np.array([2.0, -1.0, 0.5])
    points = center + rng.uniform(-1.5, 1.5, (400, 3))
    got = capture.box_signed_distance(points, center, R, half)
    # brute force: the nearest of a dense grid on the box's surface, signed by containment
    g = np.linspace(-1, 1, 81)
    faces = []
    for axis in range(3):
        a, b = np.meshgrid(g, g)
        for sign in (-1.0, 1.0):
            f = np.empty((a.size, 3))
            others = [i for i in range(3) if i != axis]
            f[:, axis] = sign
            f[:, others[0]], f[:, others[1]] = a.ravel(), b.ravel()
            faces.append(f * half)
    surface = center + np.vstack(faces) @ R.T
    nearest = np.min(np.linalg.norm(points[:, None, :] - surface[None, :, :], axis=2), axis=1)
    inside = np.all(np.abs((points - center) @ R) <= half, axis=1)
    expected = np.where(inside, -nearest, nearest)
    spacing = 2 * half.max() / 80
    assert np.abs(got - expected).max() <= spacing  # the grid's own resolution
    assert np.any(inside) and np.any(~inside)


def test_grasp_configuration_puts_each_hand_on_its_grapple_frame(shipped, spatial_backend):
    q = capture.grasp_configuration(shipped)
    b = spatial_backend
    p = shipped.robot.parameters()
    x_h = np.asarray(b["ee_pose"](q, p)).ravel()
    pose, twist = tumble(shipped.object, shipped.capture_time).capture_target(shipped.capture_time)
    errors = capture.capture_errors(x_h, twist, pose, twist, 2)
    assert errors["position"] <= 1e-9 and errors["orientation"] <= 1e-7
    assert errors["velocity"] == 0.0 and errors["angular velocity"] == 0.0
    # the base where zero momentum puts it: the same attitude, the same system centre of mass
    np.testing.assert_array_equal(q[3:7], shipped.q0[3:7])
    centres = [np.asarray(ca.evalf(sum(body.mass * body.position for body in spatial.bodies(ca.DM(qq), ca.DM(p), shipped.robot.structure))))
               for qq in (shipped.q0, q)]
    np.testing.assert_allclose(centres[1], centres[0], rtol=0, atol=1e-10)
    # each joint on the turn nearest its start
    assert np.abs(q[7:] - shipped.q0[7:]).max() <= np.pi


def test_an_unreachable_grapple_frame_is_refused_by_name(shipped):
    far = dataclasses.replace(shipped, object=dataclasses.replace(shipped.object, center=(6.0, 0.0, 0.0)))
    with pytest.raises(ScenarioError, match="object.grapple.*out of reach"):
        capture.grasp_configuration(far)


def test_capture_errors_are_zero_on_the_frame_and_measure_each_row():
    R = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    pose = np.concatenate([[1.0, 2.0, 3.0], R.ravel(order="F")])
    twist = np.array([0.1, 0.2, 0.3, 0.01, 0.02, 0.03])
    assert capture.capture_errors(pose, twist, pose, twist, 1) == {name: 0.0 for name in capture.CAPTURE_ROWS}
    turn = np.array([[np.cos(0.1), -np.sin(0.1), 0], [np.sin(0.1), np.cos(0.1), 0], [0, 0, 1]])
    moved = np.concatenate([[1.0, 2.0, 3.5], (R @ turn).ravel(order="F")])
    errors = capture.capture_errors(moved, twist + [0, 0.3, 0, 0, 0, 0.4], pose, twist, 1)
    assert errors == pytest.approx({"position": 0.5, "orientation": 0.1, "velocity": 0.3, "angular velocity": 0.4}, abs=1e-12)


def test_plan_clearance_sees_the_object_moved_onto_the_arm(shipped, spatial_backend):
    from tests.test_spatial_planning import plan_of

    b = spatial_backend
    plan = plan_of(b, shipped, 2.0)
    motion = tumble(shipped.object, 2.0)
    clear = capture.plan_clearance(plan, shipped, b, motion, link_radius=0.06)
    assert 0.0 < clear < 1.0
    # the object centred on arm 1's fourth joint at the start: the arm is inside it
    chain = np.asarray(b["chain_points"](plan.q[0], shipped.robot.parameters()))
    onto = dataclasses.replace(shipped, object=dataclasses.replace(shipped.object, center=tuple(chain[:, 3])))
    assert capture.plan_clearance(plan, onto, b, tumble(onto.object, 2.0), link_radius=0.06) < -0.2
    # without sizes nothing is checked
    bare = dataclasses.replace(shipped, object=dataclasses.replace(shipped.object, size=None),
                               robot=dataclasses.replace(shipped.robot, base=dataclasses.replace(shipped.robot.base, size=None)))
    assert capture.plan_clearance(plan, bare, b, motion, link_radius=0.06) == np.inf


def test_dependent_joints_at_both_ends_are_the_best_worst_case_block(shipped, spatial_backend):
    import itertools

    b = spatial_backend
    p = shipped.robot.parameters()
    goal = capture.grasp_configuration(shipped)
    chosen = capture.dependent_joints(b, shipped, goal)
    relative = []
    for q in (shipped.q0, goal):
        Ht = np.asarray(b["reaction_rows"](q=q, p=p)["Htilde_bm"])
        dets = {c: abs(np.linalg.det(Ht[:, c])) for c in itertools.combinations(range(14), 3)}
        relative.append({c: d / max(dets.values()) for c, d in dets.items()})
    worst = {c: min(r[c] for r in relative) for c in relative[0]}
    assert worst[chosen] == max(worst.values()) > 0.0
    # at the start alone: the largest |det| there
    assert capture.dependent_joints(b, shipped) == max(relative[0], key=relative[0].get)


def test_spatial_energy_is_the_integral_of_the_inverse_dynamics_torques(shipped, spatial_backend):
    from tests.test_spatial_planning import plan_of

    b = spatial_backend
    plan = plan_of(b, shipped, 2.0)
    p = shipped.robot.parameters()
    tau = []
    for q, qdot, qddot in zip(plan.q, plan.qdot, plan.qddot):
        v = np.asarray(spatial.velocity_of_rate(q, qdot)).ravel()
        tau.append(np.asarray(b["inverse_dynamics"](q=q, v=v, phi_ddot=qddot[7:], p=p)["tau"]).ravel())
    expected = np.trapezoid(np.sum(np.square(tau), axis=1), plan.t)
    assert expected > 0 and capture.spatial_energy(b, shipped, plan) == pytest.approx(expected, rel=1e-12)


def test_capture_says_when_a_box_it_would_keep_clear_of_has_no_size(shipped, monkeypatch):
    """A URDF robot has no base box, and an object may be given without a size: the capture
    cannot keep the links clear of what has no size, and says so before it solves."""
    class Stop(Exception):
        pass

    def stop(*args, **kwargs):
        raise Stop

    monkeypatch.setattr(capture, "tumble", stop)  # what comes after the check: end the test there
    sizeless = dataclasses.replace(shipped, object=dataclasses.replace(shipped.object, size=None))
    with pytest.warns(UserWarning, match="the object has no size: the links' clearance from it is not constrained"):
        with pytest.raises(Stop):
            capture.capture_plan(sizeless)
