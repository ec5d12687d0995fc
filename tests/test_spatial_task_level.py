"""The task-level planner in 3-D (eq 7, 15, 16, 17 for redundant arms) on the shipped robot.

Two 7-DOF arms: 14 joint rates, 3 reactionless rows, so at most 11 of the 12 hand twist
coordinates can be prescribed. The prescribed ones follow quintics (a hand's attitude along
R(t) = exp([r(t)]x) R(0)), the joint rates solve [J_g^i; Htilde_bm] phi_dot = [u^i; 0], and the
self-motion left over takes xi_dot (joint space). In process (compiling
the (7, 7) functions takes minutes).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rlplan import spatial
from rlplan.coordinates import coordinate_names, max_independent
from rlplan.errors import PlanError, ScenarioError
from rlplan.model import reactionless_task_rates
from rlplan.plan import SINGULAR
from rlplan.planner import PlannerOptions, SegmentSpec, ViaPoint, attitude_knot, plan_segments, validate_segment
from rlplan.profiles import Quintic
from rlplan.rotations import exp_map, left_jacobian, log_map
from rlplan.simulator import SimulationOptions, simulate_plan

NB = spatial.BASE_CONFIGURATION_DOF
DURATION = 20.0
#: hand 1's angular velocity at the end (rad/s, world frame)
OMEGA_END = np.array([0.005, 0.002, -0.002])
HAND1 = ("ee1.x", "ee1.y", "ee1.z", "ee1.rx", "ee1.ry", "ee1.rz")
POSITIONS2 = ("ee2.x", "ee2.y", "ee2.z")


# ------------------------------------------------------------------ attitudes and the rates themselves


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31), st.sampled_from([1e-9, 1e-4, 0.3, 1.0, 2.5, np.pi - 1e-3, np.pi - 1e-6, np.pi - 1e-9]))
def test_the_rotation_vector_maps_invert_each_other_at_every_angle(seed, angle):
    """log_map(exp_map(r)) = r for angles from 1e-9 rad to a hair below a half turn, and
    omega = J_l(r) r_dot against central differences of R(r(t)) R(r(t))^T."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    r = angle * axis / np.linalg.norm(axis)
    R = exp_map(r)
    assert np.abs(R.T @ R - np.eye(3)).max() <= 1e-14 and np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)  # rounding
    assert np.abs(log_map(R) - r).max() <= 1e-12
    if angle < np.pi - 1e-4:  # central differences past a half turn would cross it
        r_dot, h = rng.normal(size=3), 1e-6
        W = (exp_map(r + h * r_dot) - exp_map(r - h * r_dot)) / (2 * h) @ R.T
        assert np.abs(np.array([W[2, 1], W[0, 2], W[1, 0]]) - left_jacobian(r) @ r_dot).max() <= 1e-8


def test_an_attitude_knot_reaches_its_goal_attitude_and_angular_velocity():
    rng = np.random.default_rng(4)
    R_start, R_goal = exp_map(rng.normal(size=3)), exp_map(rng.normal(size=3))
    omega = rng.normal(size=3)
    r, r_dot = attitude_knot(R_start, R_goal, omega)
    assert np.abs(exp_map(r) @ R_start - R_goal).max() <= 1e-13
    assert np.abs(left_jacobian(r) @ r_dot - omega).max() <= 1e-13


# ------------------------------------------------------------------ the rates themselves


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31), st.integers(6, 16), st.integers(0, 13), st.sampled_from([(1, 1, 1), (0, 1, 1), (0, 0, 1)]))
def test_reactionless_task_rates_are_the_pseudo_inverse_solution_nearest_xi(seed, n, m, held):
    """phi_dot = A^+ [u^i; 0] + (E - A^+ A) xi with A = [J_g^i; Htilde_bm^held], against NumPy's
    pinv, for random matrices and partitions that leave the system solvable (m + rows <= n);
    rows not held are rounding-sized (a planar robot's out-of-plane ones) and dropped."""
    held = np.array(held, dtype=float)
    m = min(m, n - int(held.sum()), 12)
    rng = np.random.default_rng(seed)
    N = 12
    J, H = rng.normal(size=(N, n)), rng.normal(size=(3, n))
    H[held == 0] *= 1e-17
    mask = np.zeros(N)
    mask[rng.choice(N, m, replace=False)] = 1
    u, xi = rng.normal(size=N), rng.normal(size=n)
    symbols = [ca.SX.sym(name, *shape) for name, shape in
               (("J", (N, n)), ("H", (3, n)), ("m", (N, 1)), ("u", (N, 1)), ("xi", (n, 1)), ("rows", (3, 1)))]
    f = ca.Function("f", symbols, list(reactionless_task_rates(*symbols)))
    phi_dot, S = (np.asarray(x).ravel() for x in f(J, H, mask, u, xi, held))
    H = H[held > 0]
    A = np.vstack([J[mask > 0], H])
    pinv = np.linalg.pinv(A)
    expected = pinv @ np.concatenate([u[mask > 0], np.zeros(len(H))]) + (np.eye(n) - pinv @ A) @ xi
    assert np.abs(phi_dot - expected).max() <= 1e-10 * max(1.0, np.abs(expected).max())
    assert np.abs(H @ phi_dot).max() <= 1e-11 * max(1.0, np.abs(phi_dot).max())
    assert np.abs(J[mask > 0] @ phi_dot - u[mask > 0]).max(initial=0) <= 1e-10 * max(1.0, np.abs(u).max())
    assert S[0] == pytest.approx(np.sqrt(np.linalg.det(A @ A.T)), rel=1e-9)


def test_an_exactly_dependent_row_gives_S_zero_not_nan():
    """A reactionless row that is exactly zero and still held (a planar robot's out-of-plane
    rows in the singularity index, which holds every row) makes S 0, not NaN."""
    rng = np.random.default_rng(3)
    n, N = 9, 12
    J, H = rng.normal(size=(N, n)), rng.normal(size=(3, n))
    H[1] = 0.0
    mask = np.zeros(N)
    mask[[0, 4, 7]] = 1
    symbols = [ca.SX.sym(name, *shape) for name, shape in (("J", (N, n)), ("H", (3, n)), ("m", (N, 1)), ("u", (N, 1)), ("xi", (n, 1)))]
    S = ca.Function("f", symbols, [reactionless_task_rates(*symbols)[1]])(J, H, mask, rng.normal(size=N), rng.normal(size=n))
    assert float(S) == 0.0
    H[1] = rng.normal(size=n)  # and the same rows, all independent, give S > 0
    S = ca.Function("f", symbols, [reactionless_task_rates(*symbols)[1]])(J, H, mask, rng.normal(size=N), rng.normal(size=n))
    assert float(S) > 1e-3


def test_the_degree_of_redundancy_bounds_the_prescribed_coordinates(shipped):
    structure = shipped.robot.structure
    assert max_independent("task", structure) == 11 and max_independent("joint", structure) == 11
    names = coordinate_names("task", structure)
    eleven = tuple(name for name in names if name != "ee2.z")
    validate_segment(SegmentSpec("task", 1.0, eleven), structure, PlannerOptions(), "segments[0]")
    with pytest.raises(ScenarioError) as info:
        validate_segment(SegmentSpec("task", 1.0, names), structure, PlannerOptions(), "segments[0]")
    assert info.value.field == "segments[0].independent"
    assert "cannot be reactionless" in info.value.reason and "at most 11" in info.value.reason
    assert "3 row(s) on 14 joint rates" in info.value.reason


def test_part_of_a_hands_attitude_is_refused(shipped):
    """A hand's rx, ry, rz are one rotation vector: prescribed, or at a via point, all three or none."""
    structure = shipped.robot.structure
    with pytest.raises(ScenarioError) as info:
        validate_segment(SegmentSpec("task", 1.0, ("ee1.x", "ee1.rx", "ee1.ry")), structure, PlannerOptions(), "segments[0]")
    assert info.value.field == "segments[0].independent" and "all three or none" in info.value.reason
    via = ViaPoint(0.5, {"ee2.rz": 0.1})
    with pytest.raises(ScenarioError) as info:
        validate_segment(SegmentSpec("task", 1.0, HAND1 + ("ee2.rx", "ee2.ry", "ee2.rz"), via=(via,)), structure,
                         PlannerOptions(), "segments[0]")
    assert info.value.field == "segments[0].via[0].position" and "ee2.rx, ee2.ry, ee2.rz" in info.value.reason


# ------------------------------------------------------------------ plans


def start_pose(spatial_backend, shipped):
    """Every hand's (position, rotation) at the start."""
    x_h = np.asarray(spatial_backend["observe"].call({"q": shipped.q0, "v": np.zeros(20), "p": shipped.robot.parameters()})["x_h"]).ravel()
    return [(x_h[12 * k : 12 * k + 3], x_h[12 * k + 3 : 12 * k + 12].reshape(3, 3, order="F")) for k in range(2)]


def goals(spatial_backend, shipped):
    """Each hand 0.1 m toward the other, rolled by 0.1 rad about x (the two mirror images), at
    the end moving on at 2 mm/s and turning at OMEGA_END (hand 2 mirrored): (end, end_velocity,
    goal rotations). The turn at the end is off the roll axis, so r(t) changes direction."""
    end, velocity, rotations = {}, {}, []
    for k, ((position, R0), sign) in enumerate(zip(start_pose(spatial_backend, shipped), (1, -1))):
        R_goal = exp_map(np.array([0.1 * sign, 0.0, 0.0])) @ R0
        r, r_dot = attitude_knot(R0, R_goal, OMEGA_END * [sign, 1, sign])
        rotations.append(R_goal)
        for j, c in enumerate("xyz"):
            end[f"ee{k + 1}.{c}"] = position[j] + (-0.1 * sign if c == "y" else 0.0)
            velocity[f"ee{k + 1}.{c}"] = -0.002 * sign if c == "y" else 0.0
        for j, c in enumerate(("rx", "ry", "rz")):
            end[f"ee{k + 1}.{c}"], velocity[f"ee{k + 1}.{c}"] = r[j], r_dot[j]
    return end, velocity, rotations


def task_segment(spatial_backend, shipped, independent, **extra) -> SegmentSpec:
    end, velocity, _ = goals(spatial_backend, shipped)
    return SegmentSpec("task", DURATION, independent, {k: end[k] for k in independent},
                       {k: velocity[k] for k in independent}, **extra)


def plan_of(spatial_backend, shipped, *segments):
    return plan_segments(spatial_backend, shipped.robot.parameters(), shipped.q0, segments, PlannerOptions(dt=0.01))


def omega_base(plan) -> np.ndarray:
    return np.array([np.asarray(spatial.velocity_of_rate(q, qdot)).ravel()[3:6] for q, qdot in zip(plan.q, plan.qdot)])


@pytest.fixture(scope="module")
def hand_plan(spatial_backend, shipped):
    """Hand 1's whole pose and hand 2's position prescribed (9 of 11): two degrees of self-motion."""
    return plan_of(spatial_backend, shipped, task_segment(spatial_backend, shipped, HAND1 + POSITIONS2))


def test_a_task_plan_brings_the_hand_to_its_pose_and_twist_reactionlessly(hand_plan, spatial_backend, shipped):
    end, velocity, rotations = goals(spatial_backend, shipped)
    assert hand_plan.ok and hand_plan.t[-1] == DURATION and len(hand_plan.t) == 2001
    x_h, xdot_h = hand_plan.x_h[-1], hand_plan.xdot_h[-1]
    assert np.abs(x_h[:3] - [end[f"ee1.{c}"] for c in "xyz"]).max() <= 1e-12
    assert np.abs(x_h[3:12].reshape(3, 3, order="F") - rotations[0]).max() <= 1e-12
    assert np.abs(x_h[12:15] - [end[f"ee2.{c}"] for c in "xyz"]).max() <= 1e-12
    assert np.abs(xdot_h[:6] - [0.0, -0.002, 0.0, *OMEGA_END]).max() <= 1e-12
    assert np.abs(xdot_h[6:9] - [0.0, 0.002, 0.0]).max() <= 1e-12
    # reactionless at every output point, the base still
    assert hand_plan.residual.max() <= 1e-13 and np.abs(omega_base(hand_plan)).max() <= 1e-13
    assert hand_plan.S.min() > 0.9 * hand_plan.S[0]


def test_a_prescribed_attitude_follows_its_rotation_vector_path(hand_plan, spatial_backend, shipped):
    """R(t) = exp([r(t)]x) R(0), r on the quintics from 0 to r_end, and omega = J_l(r) r_dot, at
    every output point."""
    end, velocity, _ = goals(spatial_backend, shipped)
    R0 = start_pose(spatial_backend, shipped)[0][1]
    profile = [Quintic(0.0, DURATION, 0.0, end[f"ee1.{c}"], 0.0, velocity[f"ee1.{c}"]).evaluate(hand_plan.t) for c in ("rx", "ry", "rz")]
    r, r_dot = np.stack([x for x, _, _ in profile], axis=1), np.stack([x for _, x, _ in profile], axis=1)
    R = hand_plan.x_h[:, 3:12].reshape(-1, 3, 3).transpose(0, 2, 1)
    assert np.abs(R - exp_map(r) @ R0).max() <= 1e-9
    assert np.abs(hand_plan.xdot_h[:, 3:6] - np.einsum("tij,tj->ti", left_jacobian(r), r_dot)).max() <= 1e-9
    # it turned, about an axis that moved: omega is not r_dot there
    assert np.abs(r[len(r) // 2]).max() > 0.02 and np.abs(hand_plan.xdot_h[:, 3:6] - r_dot).max() > 1e-5


def test_xi_dot_moves_the_joints_and_not_the_prescribed_coordinates(hand_plan, spatial_backend, shipped):
    """Strategy A in 3-D: the same prescription with a joint-space xi_dot (eq 15)."""
    def xi_dot(t):
        return 0.01 * np.outer(np.sin(0.3 * np.asarray(t)), np.linspace(-1.0, 1.0, 14))

    plan = plan_of(spatial_backend, shipped, task_segment(spatial_backend, shipped, HAND1 + POSITIONS2, xi_dot=xi_dot))
    assert plan.ok and np.array_equal(plan.t, hand_plan.t)
    assert np.abs(plan.x_h[:, :15] - hand_plan.x_h[:, :15]).max() <= 1e-9
    assert np.abs(plan.xdot_h[:, :9] - hand_plan.xdot_h[:, :9]).max() <= 1e-9
    assert np.abs(plan.q[:, NB:] - hand_plan.q[:, NB:]).max() > 1e-3  # the self-motion differs
    assert plan.residual.max() <= 1e-13 and np.abs(omega_base(plan)).max() <= 1e-13


def test_via_points_take_a_hand_through_an_intermediate_pose(spatial_backend, shipped):
    """Strategy B in 3-D (eq 16): hand 1 through a via pose at 8 s, its attitude included."""
    end, velocity, rotations = goals(spatial_backend, shipped)
    (p0, R0) = start_pose(spatial_backend, shipped)[0]
    R_via = exp_map(np.array([0.06, 0.0, 0.01])) @ R0
    r_via, _ = attitude_knot(R0, R_via, np.zeros(3))
    via = ViaPoint(8.0, {"ee1.y": p0[1] - 0.03, "ee1.rx": r_via[0], "ee1.ry": r_via[1], "ee1.rz": r_via[2]})
    spec = task_segment(spatial_backend, shipped, HAND1 + POSITIONS2, via=(via,))
    plan = plan_of(spatial_backend, shipped, spec)
    assert plan.ok
    at = int(np.flatnonzero(np.isclose(plan.t, 8.0))[0])
    assert abs(plan.x_h[at, 1] - (p0[1] - 0.03)) <= 1e-12
    assert np.abs(plan.x_h[at, 3:12].reshape(3, 3, order="F") - R_via).max() <= 1e-9
    assert np.abs(plan.xdot_h[at, 3:6]).max() <= 1e-12  # the via point's angular velocity, 0
    assert np.abs(plan.x_h[-1, 3:12].reshape(3, 3, order="F") - rotations[0]).max() <= 1e-12
    assert plan.residual.max() <= 1e-13


def test_a_hybrid_plan_joins_task_and_joint_level_segments(hand_plan, spatial_backend, shipped):
    """Strategy C in 3-D: task level, a joint-level stage (eq 17), task level again; the state
    is continuous across the changes of level and every stage is reactionless."""
    names = coordinate_names("joint", shipped.robot.structure)
    first = task_segment(spatial_backend, shipped, HAND1 + POSITIONS2)
    # the joint stage turns arm 2's wrist joints; phi1, phi2 and phi9 are left dependent
    joint_names = tuple(name for name in names if name not in ("phi1", "phi2", "phi9"))
    second = SegmentSpec("joint", 5.0, joint_names, {"phi13": float(hand_plan.q[-1, NB + 12] + 0.2)})
    third = SegmentSpec("task", 5.0, HAND1, {"ee1.x": float(hand_plan.x_h[-1, 0] - 0.02)})
    plan = plan_of(spatial_backend, shipped, first, second, third)
    assert plan.ok and [s.level for s in plan.segments] == ["task", "joint", "task"]
    assert plan.t[-1] == pytest.approx(DURATION + 10.0)
    for boundary in (DURATION, DURATION + 5.0):
        at = np.flatnonzero(np.isclose(plan.t, boundary))
        assert len(at) == 2 and np.abs(np.diff(plan.q[at], axis=0)).max() <= 1e-12  # same point, both sides
        assert np.abs(np.diff(plan.qdot[at], axis=0)).max() <= 1e-9
    assert plan.residual.max() <= 1e-13 and np.abs(omega_base(plan)).max() <= 1e-13
    assert abs(plan.x_h[-1, 0] - (hand_plan.x_h[-1, 0] - 0.02)) <= 1e-12


def test_a_task_plan_stops_where_its_partition_turns_singular(spatial_backend, shipped):
    """Hand 1 0.14 m out and turned by 0.27 rad about an oblique axis, hand 2 0.12 m out: arm
    2's joints take up the reaction and the matrix [J_g^i; Htilde_bm] loses rank on the way."""
    (p1, R0), (p2, _) = start_pose(spatial_backend, shipped)
    r, r_dot = attitude_knot(R0, exp_map(np.array([0.1, -0.15, 0.2])) @ R0, np.array([0.01, 0.0, -0.02]))
    end = {**{f"ee1.{c}": p1[j] + d for j, (c, d) in enumerate(zip("xyz", (0.1, -0.05, 0.08)))},
           **{f"ee1.{c}": r[j] for j, c in enumerate(("rx", "ry", "rz"))},
           **{f"ee2.{c}": p2[j] + d for j, (c, d) in enumerate(zip("xyz", (0.1, 0.05, -0.05)))}}
    plan = plan_of(spatial_backend, shipped, SegmentSpec("task", DURATION, HAND1 + POSITIONS2, end,
                                                         {f"ee1.{c}": r_dot[j] for j, c in enumerate(("rx", "ry", "rz"))}))
    assert plan.status == SINGULAR and plan.stop.matrix == "[J_g^i; Htilde_bm]"
    assert 1.0 < plan.stop.time < 10.0 and plan.residual.max() <= 1e-13
    # the matrix itself, from J_g and Htilde_bm at the start and at the stop: its smallest
    # singular value falls 25 times (6.8e-3 to 2.7e-4; the largest stays near 47)
    p = shipped.robot.parameters()

    def smallest_singular_value(q):
        J_g = np.asarray(spatial_backend["jacobians"].call({"q": q, "p": p})["J_g"])
        rows = np.asarray(spatial_backend["reaction_rows"].call({"q": q, "p": p})["Htilde_bm"])
        return np.linalg.svd(np.vstack([J_g[:9], rows]), compute_uv=False)[-1]

    start, stop = smallest_singular_value(shipped.q0), smallest_singular_value(plan.stop.q)
    print(f"singular stop at {plan.stop.time:.2f} s; smallest singular value of [J_g^i; Htilde_bm]: {start:.3g} at the start, "
          f"{stop:.3g} at the stop")
    assert stop < 0.1 * start
    # a start whose S is below the absolute threshold is refused by name, not planned through
    with pytest.raises(PlanError, match=r"before its first step.*S\(\[J_g\^i; Htilde_bm\]\)"):
        plan_segments(spatial_backend, shipped.robot.parameters(), plan.stop.q, (SegmentSpec("task", 1.0, HAND1 + POSITIONS2),),
                      PlannerOptions(dt=0.01, S_min=0.01))


def test_computed_torque_tracks_a_task_plan_with_the_base_still(hand_plan, spatial_backend, shipped):
    exact = simulate_plan(spatial_backend, shipped.robot.parameters(), hand_plan, SimulationOptions(law="computed_torque")).metrics
    assert exact.max_omega_base <= 1e-10 and max(exact.momentum_change) <= 1e-12 and max(exact.ee_position_error) <= 1e-9


def test_out_and_back_along_one_line_returns_every_joint(spatial_backend, shipped):
    """With xi_dot = 0 the joint rates are A^+(phi) times the hands' rates: along a line traced
    out and back (both rest to rest) the joints follow one path in phi and come back to their
    start, base attitude included, whatever the self-motion did on the way."""
    (p1, _), (p2, _) = start_pose(spatial_backend, shipped)
    names = HAND1[:3] + POSITIONS2
    start = dict(zip(names, np.concatenate([p1, p2])))
    out = {**start, "ee1.x": p1[0] + 0.03, "ee2.y": p2[1] + 0.03}
    plan = plan_of(spatial_backend, shipped, SegmentSpec("task", 10.0, names, out), SegmentSpec("task", 10.0, names, start))
    assert plan.ok
    assert np.linalg.norm(plan.q[:, NB:] - shipped.q0[NB:], axis=1).max() > 0.1  # it went somewhere
    assert np.abs(plan.q[-1] - shipped.q0).max() <= 1e-9
