"""The spatial model: the planar robot through the spatial path, physics invariants of random
spatial robots, finite differences, and the generated C against in-process CasADi."""

from __future__ import annotations

import math
from functools import lru_cache

import casadi as ca
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from conftest import random_state, robots
from rlplan import planar as planar_kinematics
from rlplan import spatial as spatial_kinematics
from rlplan.backend import load_backend
from rlplan.functions import build_functions
from rlplan.model import SYMBOLS, base_elimination, base_twist, expressions, reactionless_task_rates
from rlplan.spatial_robot import SpatialStructure, from_planar
from spatial_robots import random_spatial_robot, random_spatial_state, spatial_cases

#: the planar coordinates inside the spatial ones: (x, y, omega_z) of the base, then the joints
PLANAR_BASE = [0, 1, 5]
#: (v_x, v_y, omega_z) of an end-effector twist inside (v, omega)
PLANAR_TWIST = [0, 1, 5]


def evaluate(backend, name: str, **inputs) -> dict[str, np.ndarray]:
    return {k: np.asarray(v, dtype=float) for k, v in backend[name](**inputs).items()}


@lru_cache(maxsize=None)
def in_process(structure):
    return load_backend(structure, prefer="casadi")


def spatial_state_of_planar(q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The spatial (q, v) of a planar state: the base turned by theta about z."""
    quat = [0.0, 0.0, math.sin(q[2] / 2), math.cos(q[2] / 2)]
    return np.concatenate([q[:2], [0.0], quat, q[3:]]), np.concatenate([v[:2], [0.0, 0.0, 0.0], [v[2]], v[3:]])


def zero_momentum_velocity(backend, p, q, phi_dot) -> np.ndarray:
    """v with the base twist from H_b v_b + H_bm phi_dot = 0 (eq 1, free floating)."""
    inertia = evaluate(backend, "inertia", q=q, p=p)
    v_b = -np.linalg.solve(inertia["H_b"], inertia["H_bm"] @ phi_dot)
    return np.concatenate([v_b, phi_dot])


def configuration_rate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """qdot of a spatial state, written out here: quatdot = 1/2 [omega; 0] (x) quat (scalar last)."""
    x, y, z, w = q[3:7]
    wx, wy, wz = v[3:6]
    quat_dot = 0.5 * np.array([wx * w + wy * z - wz * y, wy * w + wz * x - wx * z, wz * w + wx * y - wy * x,
                               -(wx * x + wy * y + wz * z)])
    return np.concatenate([v[0:3], quat_dot, v[6:]])


# ---------------------------------------------------------------- the planar robot through the spatial path


#: planar robots of structures (1,), (3,) and (3, 3): each structure costs two builds
PLANAR_ROBOTS = st.sampled_from([(1, 1, 1, 1), (1, 1, 3, 3), (2, 2, 3, 3)]).flatmap(lambda shape: robots(*shape))


@settings(max_examples=12)
@given(PLANAR_ROBOTS, st.integers(0, 2**31), st.tuples(st.floats(0.6, 1.0), st.floats(0.6, 1.0), st.floats(-0.2, 0.2)))
def test_planar_robot_through_the_spatial_path_gives_the_planar_model(robot, seed, out_of_plane):
    """H, J_g, Htilde_bm, c and the momentum of the planar model are the planar rows of the
    spatial ones (to 1e-9 of their scale); the out-of-plane rows of Htilde_bm vanish."""
    spatial = from_planar(robot, out_of_plane)
    q, v = random_state(robot, seed)
    qs, vs = spatial_state_of_planar(q, v)
    planar_b, spatial_b = in_process(robot.structure), in_process(spatial.structure)
    p, ps = robot.parameters(), spatial.parameters()
    n = robot.n_joints
    coordinates = PLANAR_BASE + list(range(6, 6 + n))
    rows = [6 * k + i for k in range(len(robot.arms)) for i in PLANAR_TWIST]

    def close(actual, expected, what):
        scale = max(1.0, np.abs(expected).max())
        assert np.abs(actual - expected).max() <= 1e-9 * scale, f"{what}: {np.abs(actual - expected).max():.2e}"

    H, Hs = evaluate(planar_b, "inertia", q=q, p=p)["H"], evaluate(spatial_b, "inertia", q=qs, p=ps)["H"]
    close(Hs[np.ix_(coordinates, coordinates)], H, "H")
    J_g, J_gs = evaluate(planar_b, "jacobians", q=q, p=p)["J_g"], evaluate(spatial_b, "jacobians", q=qs, p=ps)["J_g"]
    close(J_gs[rows], J_g, "J_g")
    Ht = evaluate(planar_b, "reaction_rows", q=q, p=p)["Htilde_bm"]
    Hts = evaluate(spatial_b, "reaction_rows", q=qs, p=ps)["Htilde_bm"]
    close(Hts[2:3], Ht, "Htilde_bm")
    close(Hts[0:2], np.zeros((2, n)), "out-of-plane rows of Htilde_bm")
    c = evaluate(planar_b, "velocity_terms", q=q, v=v, p=p)
    cs = evaluate(spatial_b, "velocity_terms", q=qs, v=vs, p=ps)
    close(np.concatenate([cs["c_b"].ravel(), cs["c_m"].ravel()])[coordinates], np.concatenate([c["c_b"].ravel(), c["c_m"].ravel()]), "c")
    h, hs = evaluate(planar_b, "momentum", q=q, v=v, p=p)["h"].ravel(), evaluate(spatial_b, "momentum", q=qs, v=vs, p=ps)["h"].ravel()
    close(hs[[0, 1, 5]], h, "momentum")
    x_h = evaluate(planar_b, "ee_pose", q=q, p=p)["x_h"].reshape(-1, planar_kinematics.POSE_DIM)
    x_hs = evaluate(spatial_b, "ee_pose", q=qs, p=ps)["x_h"].reshape(len(robot.arms), spatial_kinematics.POSE_DIM)
    close(x_hs[:, 0:2], x_h[:, 0:2], "end-effector positions")
    close(np.angle(np.exp(1j * (np.arctan2(x_hs[:, 4], x_hs[:, 3]) - x_h[:, 2]))), np.zeros(len(robot.arms)), "end-effector angles")


def test_paper_robot_through_the_spatial_path_gives_the_task_rows(paper):
    """Htilde_bh (eq 8) of the paper's robot: the spatial J_g is 12 x 6, so its least-squares
    Htilde_bh equals the planar one only through the planar rows; checked through
    Htilde_bh J_g = Htilde_bm, which holds for both."""
    spatial = from_planar(paper.robot)
    qs, _ = spatial_state_of_planar(paper.q0, np.zeros(9))
    b = in_process(spatial.structure)
    rows = evaluate(b, "reaction_rows", q=qs, p=spatial.parameters())
    J_g = evaluate(b, "jacobians", q=qs, p=spatial.parameters())["J_g"]
    np.testing.assert_allclose(rows["Htilde_bh"] @ J_g, rows["Htilde_bm"], rtol=0, atol=1e-9 * np.abs(rows["Htilde_bm"]).max())


def test_the_spatial_model_agrees_with_the_planar_one_along_the_papers_plan(paper, paper_backend):
    """III-B planned by the planar planner, every 100th point taken into the spatial model of the
    same robot: the joint rates are reactionless for all three rows of the spatial Htilde_bm,
    the spatial momentum balance gives the plan's own base twist, the spatial end-effector
    twists are the plan's and the spatial inverse dynamics its torques, each to 1e-12 of its
    scale over the plan. (Its task level prescribes theta alone of a hand's attitude, which the
    spatial task level refuses: the spatial joint level re-plans planar robots, below.)"""
    from rlplan.planner import plan_segments

    p = paper.robot.parameters()
    plan = plan_segments(paper_backend, p, paper.q0, paper.segments, paper.planner)
    assert plan.ok and len(plan.t) == 12001
    spatial = from_planar(paper.robot)
    b, ps = in_process(spatial.structure), spatial.parameters()
    planar_b = in_process(paper.robot.structure)
    pairs = {name: ([], []) for name in ("reactionless rows", "base twist", "end-effector twists", "torques")}
    momentum_scale = 0.0  # |Htilde_bm| |phi_dot|: what the reactionless rows are small against
    for i in range(0, len(plan.t), 100):
        qs, vs = spatial_state_of_planar(plan.q[i], plan.qdot[i])
        phi_dot = vs[6:]
        rows = evaluate(b, "reaction_rows", q=qs, p=ps)["Htilde_bm"]
        momentum_scale = max(momentum_scale, np.linalg.norm(rows) * np.linalg.norm(phi_dot))
        checks = {
            "reactionless rows": (rows @ phi_dot, np.zeros(3)),
            "base twist": (zero_momentum_velocity(b, ps, qs, phi_dot)[:6], vs[:6]),
            "end-effector twists": (evaluate(b, "observe", q=qs, v=vs, p=ps)["xdot_h"].reshape(-1, 6)[:, PLANAR_TWIST].ravel(),
                                    plan.xdot_h[i]),
            "torques": (evaluate(b, "inverse_dynamics", q=qs, v=vs, phi_ddot=plan.qddot[i, 3:], p=ps)["tau"].ravel(),
                        evaluate(planar_b, "inverse_dynamics", q=plan.q[i], v=plan.qdot[i], phi_ddot=plan.qddot[i, 3:], p=p)["tau"].ravel()),
        }
        for name, (actual, expected) in checks.items():
            pairs[name][0].append(actual), pairs[name][1].append(expected)
    worst = {}
    for name, (actual, expected) in pairs.items():
        actual, expected = np.array(actual), np.array(expected)
        scale = momentum_scale if name == "reactionless rows" else np.abs(expected).max()
        assert np.all(np.isfinite(actual)) and scale > 0, name
        worst[name] = float(np.abs(actual - expected).max() / scale)
    print({name: f"{value:.1e}" for name, value in worst.items()})
    assert max(worst.values()) <= 1e-12  # measured 2e-15: the same numbers to rounding


def test_the_spatial_joint_level_planner_gives_the_planar_plan_of_a_planar_robot(paper, paper_casadi):
    """The paper's robot through the spatial path, planned by the spatial joint-level planner
    (eq 17): its out-of-plane reactionless rows vanish, so they are dropped (``held_rows``), and
    the plan is the planar planner's, joints, base, S and all, to 1e-12 (measured 2e-16). Five
    joints on quintics and arm 2's elbow dependent."""
    from rlplan.planner import SegmentSpec, held_rows, plan_segments

    spatial = from_planar(paper.robot)
    b, ps, p = in_process(spatial.structure), spatial.parameters(), paper.robot.parameters()
    qs0, _ = spatial_state_of_planar(paper.q0, np.zeros(9))
    np.testing.assert_array_equal(held_rows(b, qs0, ps)[0], [0.0, 0.0, 1.0])
    names = tuple(f"phi{i}" for i in (1, 2, 3, 4, 6))
    end = {name: float(paper.q0[3 + int(name[3:]) - 1] + 0.2 * (-1) ** i) for i, name in enumerate(names)}
    planar = plan_segments(paper_casadi, p, paper.q0, (SegmentSpec("joint", 10.0, names, end),))
    mine = plan_segments(b, ps, qs0, (SegmentSpec("joint", 10.0, names, end),))
    assert planar.ok and mine.ok and np.array_equal(planar.t, mine.t)
    assert np.abs(mine.q[:, 7:] - planar.q[:, 3:]).max() <= 1e-12
    assert np.abs(mine.q[:, 0:2] - planar.q[:, 0:2]).max() <= 1e-12 and np.abs(mine.q[:, 2]).max() <= 1e-12
    theta = 2 * np.arctan2(mine.q[:, 5], mine.q[:, 6])
    assert np.abs(np.angle(np.exp(1j * (theta - planar.q[:, 2])))).max() <= 1e-12
    assert np.abs(mine.S - planar.S).max() <= 1e-12 * planar.S.max()  # the same index, S(Htilde_bm^d)
    assert mine.residual.max() <= 1e-12 and np.abs(mine.q[:, 7 + 4] - mine.q[0, 7 + 4]).max() > 0.3  # phi5 moved
    assert mine.S.min() < 0.5 * mine.S[0]  # and S with it: a comparison along a changing index


# ---------------------------------------------------------------- invariants of random spatial robots


@settings(max_examples=30)
@given(spatial_cases())
def test_mass_matrix_is_symmetric_positive_definite(case):
    robot, seed = case
    q, v = random_spatial_state(robot, seed)
    out = evaluate(in_process(robot.structure), "inertia", q=q, p=robot.parameters())
    H = out["H"]
    assert H.shape == (6 + robot.n_joints,) * 2 and out["H_b"].shape == (6, 6) and out["H_bm"].shape == (6, robot.n_joints)
    assert np.abs(H - H.T).max() <= 1e-13 * np.abs(H).max()
    assert np.linalg.eigvalsh(H).min() > 1e-9 * np.abs(H).max()
    # H_bv is the total mass times the identity, whatever the attitude
    total = robot.base.mass + sum(link.mass for arm in robot.arms for link in arm.links)
    np.testing.assert_allclose(out["H_b"][:3, :3], total * np.eye(3), rtol=0, atol=1e-12 * total)


@settings(max_examples=30)
@given(spatial_cases())
def test_base_motion_from_zero_momentum_gives_zero_momentum(case):
    """H_b v_b + H_bm phi_dot = 0 makes both the linear momentum and the angular momentum about
    the inertial origin (computed body by body, not from H) vanish."""
    robot, seed = case
    q, v = random_spatial_state(robot, seed)
    b, p = in_process(robot.structure), robot.parameters()
    v0 = zero_momentum_velocity(b, p, q, v[6:])
    h = evaluate(b, "momentum", q=q, v=v0, p=p)["h"].ravel()
    scale = np.abs(evaluate(b, "inertia", q=q, p=p)["H"]).max() * np.abs(v).max() * (1 + np.abs(q[:3]).max())
    assert np.abs(h).max() <= 1e-12 * scale
    # the check can fail: the base at rest leaves momentum behind
    assert np.abs(evaluate(b, "momentum", q=q, v=np.concatenate([np.zeros(6), v[6:]]), p=p)["h"]).max() > 1e-6 * scale


@settings(max_examples=30)
@given(spatial_cases())
def test_reaction_null_space_gives_zero_base_angular_velocity(case):
    """Htilde_bm phi_dot = 0 (eq 3b, 3 x n) and zero momentum imply omega_b = 0."""
    robot, seed = case
    q, v = random_spatial_state(robot, seed)
    b, p = in_process(robot.structure), robot.parameters()
    Ht = evaluate(b, "reaction_rows", q=q, p=p)["Htilde_bm"]
    assert Ht.shape == (3, robot.n_joints)
    phi_dot = v[6:] - np.linalg.pinv(Ht) @ (Ht @ v[6:])  # a random reactionless joint motion
    if robot.n_joints > 3:
        assert np.abs(phi_dot).max() > 1e-3 * np.abs(v[6:]).max()  # not trivially zero
    omega_b = zero_momentum_velocity(b, p, q, phi_dot)[3:6]
    assert np.abs(omega_b).max() <= 1e-12 * max(1.0, np.abs(phi_dot).max())
    # and without the projection the base does turn
    assert np.abs(zero_momentum_velocity(b, p, q, v[6:])[3:6]).max() > 1e-6 * np.abs(Ht @ v[6:]).max() / np.abs(Ht).max()


@settings(max_examples=20, deadline=None)
@given(spatial_cases())
def test_composite_body_reaction_rows_are_those_of_the_mass_matrix(case):
    """Htilde_bm, V, W and Itilde_b by composite bodies (``spatial.reaction_blocks``) against
    the blocks of H = sum of Jacobian products (eq 3b, ``model.base_elimination``), and the base
    twist by blocks against the solve with H_b."""
    robot, seed = case
    q, v = random_spatial_state(robot, seed)
    ex, kin = expressions(robot.structure), spatial_kinematics
    from_H = base_elimination(ex.H, kin)
    blocks = [*kin.reaction_blocks(ex.sym.q, ex.sym.p, robot.structure), from_H.Htilde_bm, from_H.V, from_H.W, from_H.Itilde_b]
    values = [np.asarray(x) for x in ca.Function("f", [ex.sym.q, ex.sym.p], blocks)(q, robot.parameters())]
    for name, mine, theirs in zip(("Htilde_bm", "V", "W", "Itilde_b"), values[:4], values[4:]):
        assert np.abs(mine - theirs).max() <= 1e-13 * np.abs(theirs).max(), name
    phi_dot = ca.SX.sym("phi_dot", robot.n_joints)
    twist = ca.Function("g", [ex.sym.q, ex.sym.p, phi_dot], [base_twist(ex.elimination, phi_dot)])
    expected = zero_momentum_velocity(in_process(robot.structure), robot.parameters(), q, v[6:])[:6]
    mine = np.asarray(twist(q, robot.parameters(), v[6:])).ravel()
    assert np.abs(mine - expected).max() <= 1e-12 * np.abs(expected).max()


@settings(max_examples=20, deadline=None)
@given(spatial_cases(structures=((3, 2), (2, 1, 1))))
def test_the_reactionless_jacobian_is_J_g_on_reactionless_motion_with_the_same_task_rates(case):
    """J_r phi_dot = J_g phi_dot whenever Htilde_bm phi_dot = 0, and not otherwise; so
    [J_r^i; Htilde_bm] gives the task level the rates and the S of [J_g^i; Htilde_bm] (a unit
    block-triangular factor between them). Robots of 4 and 5 joints: 1 or 2 coordinates can be
    prescribed on top of the 3 reactionless rows."""
    robot, seed = case
    q, v = random_spatial_state(robot, seed)
    b, p = in_process(robot.structure), robot.parameters()
    J = evaluate(b, "jacobians", q=q, p=p)
    Ht = evaluate(b, "reaction_rows", q=q, p=p)["Htilde_bm"]
    reactionless = v[6:] - np.linalg.pinv(Ht) @ (Ht @ v[6:])
    assert np.abs(reactionless).max() > 1e-3 * np.abs(v[6:]).max()  # not trivially zero
    scale = np.abs(J["J_g"]).max() * np.abs(v[6:]).max()
    assert np.abs((J["J_r"] - J["J_g"]) @ reactionless).max() <= 1e-12 * scale
    assert np.abs((J["J_r"] - J["J_g"]) @ v[6:]).max() > 1e-6 * np.abs(Ht @ v[6:]).max() / np.abs(Ht).max() * np.abs(J["J_g"]).max()
    rng = np.random.default_rng(seed)
    n, N = robot.n_joints, J["J_g"].shape[0]
    mask = np.zeros(N)
    mask[rng.choice(N, rng.integers(1, n - 2), replace=False)] = 1
    A = np.vstack([J["J_g"][mask > 0], Ht])
    hadamard = np.prod(np.linalg.norm(A, axis=1))  # S <= the product of the rows' norms
    assume(np.sqrt(np.linalg.det(A @ A.T)) > 1e-6 * hadamard)  # not near a singularity
    u, xi = rng.normal(size=N), rng.normal(size=n)
    m, uu, xx = ca.SX.sym("m", N), ca.SX.sym("u", N), ca.SX.sym("xi", n)
    by = {name: ca.Function("f", [m, uu, xx], list(reactionless_task_rates(ca.DM(J[name]), ca.DM(Ht), m, uu, xx)))
          for name in ("J_g", "J_r")}
    (phi_g, S_g), (phi_r, S_r) = ([np.asarray(x).ravel() for x in by[name](mask, u, xi)] for name in ("J_g", "J_r"))
    assert abs(S_r[0] - S_g[0]) <= 1e-12 * hadamard
    assert np.abs(phi_r - phi_g).max() <= 1e-9 * max(1.0, np.abs(phi_g).max())


@settings(max_examples=30)
@given(spatial_cases())
def test_generalized_jacobian_matches_finite_differences_of_a_zero_momentum_motion(case):
    """J_g phi_dot is the end-effector twist (linear and angular) when the base moves so that
    the momentum stays zero (eq 5, 6)."""
    robot, seed = case
    q, v = random_spatial_state(robot, seed)
    b, p = in_process(robot.structure), robot.parameters()
    v0 = zero_momentum_velocity(b, p, q, v[6:])
    qdot = configuration_rate(q, v0)
    delta = 1e-6
    plus = evaluate(b, "ee_pose", q=q + delta * qdot, p=p)["x_h"].reshape(-1, 12)
    minus = evaluate(b, "ee_pose", q=q - delta * qdot, p=p)["x_h"].reshape(-1, 12)
    twists = []
    for a, m in zip(plus, minus):
        linear = (a[:3] - m[:3]) / (2 * delta)
        turn = a[3:].reshape(3, 3, order="F") @ m[3:].reshape(3, 3, order="F").T  # exp(2 delta [omega]x)
        angular = np.array([turn[2, 1] - turn[1, 2], turn[0, 2] - turn[2, 0], turn[1, 0] - turn[0, 1]]) / (4 * delta)
        twists.append(np.concatenate([linear, angular]))
    fd = np.concatenate(twists)
    J_g = evaluate(b, "jacobians", q=q, p=p)["J_g"]
    np.testing.assert_allclose(J_g @ v[6:], fd, rtol=0, atol=1e-7 * max(1.0, np.abs(fd).max()))


@settings(max_examples=20)
@given(spatial_cases())
def test_forward_dynamics_conserves_momentum_instantaneously(case):
    """With joint torques only, d/dt of the momentum is zero: gyroscopic terms included."""
    robot, seed = case
    q, v = random_spatial_state(robot, seed)
    b, p = in_process(robot.structure), robot.parameters()
    tau = 10.0 * np.random.default_rng(seed).normal(size=robot.n_joints)
    vdot = evaluate(b, "forward_dynamics", q=q, v=v, tau=tau, F_h=np.zeros(6 * len(robot.arms)), p=p)["vdot"].ravel()
    qdot, delta = configuration_rate(q, v), 1e-6

    def h(sign):
        return evaluate(b, "momentum", q=q + sign * delta * qdot, v=v + sign * delta * vdot, p=p)["h"].ravel()

    scale = max(1.0, np.abs(h(0)).max(), np.abs(tau).max())
    np.testing.assert_allclose((h(1) - h(-1)) / (2 * delta), 0.0, atol=1e-7 * scale)
    # the check can fail: c without its velocity terms would change the momentum
    c = evaluate(b, "velocity_terms", q=q, v=v, p=p)
    H = evaluate(b, "inertia", q=q, p=p)["H"]
    wrong = vdot + np.linalg.solve(H, np.concatenate([c["c_b"].ravel(), c["c_m"].ravel()]))
    off = evaluate(b, "momentum", q=q + delta * qdot, v=v + delta * wrong, p=p)["h"].ravel()
    back = evaluate(b, "momentum", q=q - delta * qdot, v=v - delta * wrong, p=p)["h"].ravel()
    assert np.abs((off - back) / (2 * delta)).max() > 1e-5 * scale


def test_six_joint_arm_has_task_rows():
    """A square J_g (one 6-joint arm): Htilde_bh J_g = Htilde_bm (eq 8) and S(J_g) = |det J_g| (eq 14)."""
    robot = random_spatial_robot(3, (6,))
    b, p = in_process(robot.structure), robot.parameters()
    q, _ = random_spatial_state(robot, 4)
    rows = evaluate(b, "reaction_rows", q=q, p=p)
    J_g = evaluate(b, "jacobians", q=q, p=p)["J_g"]
    np.testing.assert_allclose(rows["Htilde_bh"] @ J_g, rows["Htilde_bm"], rtol=0, atol=1e-10 * np.abs(rows["Htilde_bm"]).max())
    mask = np.zeros(6)
    S = evaluate(b, "singularity", q=q, mask_task=mask, mask_joint=mask, p=p)
    assert S["S_J_g"].item() == pytest.approx(abs(np.linalg.det(J_g)), rel=1e-10)


def test_joint_rate_is_reactionless_and_advances_the_quaternion():
    """The joint-level planner rate (eq 17) of a spatial robot: the joints it prescribes, base
    rates of zero momentum and zero angular velocity, and qdot carrying the quaternion's rate."""
    robot = random_spatial_robot(5, (3, 2))
    b, p = in_process(robot.structure), robot.parameters()
    q, v = random_spatial_state(robot, 6)
    n = robot.n_joints
    mask = np.array([1.0, 1.0, 0.0, 0.0, 0.0])  # two independent joints, three dependent: square H^d
    out = evaluate(b, "joint_rate", q=q, w=np.concatenate([v[6:], np.zeros(n)]), C=np.concatenate([mask, np.ones(3), p]))
    qdot = out["qdot"].ravel()
    np.testing.assert_array_equal(qdot[7:][mask == 1], v[6:][mask == 1])
    v_plan = zero_momentum_velocity(b, p, q, qdot[7:])
    np.testing.assert_allclose(qdot, configuration_rate(q, v_plan), rtol=0, atol=1e-12 * np.abs(qdot).max())
    assert np.abs(v_plan[3:6]).max() <= 1e-12 * np.abs(qdot[7:]).max()
    assert np.abs(v_plan[0:3]).max() > 1e-6 * np.abs(qdot[7:]).max()  # the base translates: not a trivial pass


# ---------------------------------------------------------------- generated C and the symbol table


def test_compiled_spatial_functions_agree_with_in_process(cache_dir):
    """A spatial structure through the same generation, compilation and loading as the planar
    ones; every function compiled against the CasADi interpreter."""
    structure = SpatialStructure((1,))
    robot = random_spatial_robot(9, structure.links)
    compiled = load_backend(structure, prefer="compiled", cache_dir=cache_dir)
    assert compiled.kind == "compiled" and compiled.library.name.startswith("s3_a1-")
    reference = in_process(structure)
    rng = np.random.default_rng(1)
    p = robot.parameters()
    compared = 0
    for name, f in reference.functions.items():
        args = []
        for i in range(f.n_in()):
            x = rng.normal(size=f.size_in(i))
            if f.name_in(i) in ("p", "C"):
                x[-len(p):, :] = p[:, None]
            if f.name_in(i) == "C" and f.name().endswith("_rate") and "sim" not in f.name():
                x[: f.size1_in(i) - len(p), :] = 1.0 * (rng.random((f.size1_in(i) - len(p), f.size2_in(i))) < 0.5)
            args.append(x)
        for x, y in zip(f.call(args), compiled[name].call(args)):
            x, y = np.asarray(x), np.asarray(y)
            finite = np.isfinite(x)
            assert np.array_equal(finite, np.isfinite(y)), name
            assert np.abs(x[finite] - y[finite]).max(initial=0) <= 1e-12 * max(1.0, np.abs(x[finite]).max(initial=0)), name
            compared += finite.sum()
    assert compared > 1000


def test_symbol_table_holds_for_the_spatial_functions():
    functions = build_functions(SpatialStructure((1,)))
    for latex, code, function, _ in SYMBOLS:
        assert code in functions[function].name_out(), (latex, code, function)
    assert functions["inertia"].name() == "s3_a1_inertia"


def test_generated_simulation_chunk_conserves_momentum_and_turns_the_quaternion():
    """250 Dormand-Prince steps of the generated free-floating dynamics under PD control (internal
    torques only): the momentum stays at its start value, and the integrated quaternion keeps
    its unit norm up to the integration error, while the base turns."""
    robot = random_spatial_robot(8, (3, 2))
    b, p = in_process(robot.structure), robot.parameters()
    q, v = random_spatial_state(robot, 9, speed=0.3)
    n, f = robot.n_joints, b["sim_chunk"]
    y = np.concatenate([q, v])
    w = np.concatenate([q[7:] + 0.05, np.zeros(2 * n)])  # a small step in the joint reference
    C = np.concatenate([np.full(n, 49.0), np.full(n, 16.0), [0.0], p])
    k1 = np.asarray(b["sim_rate"](y, w, C)[0]).ravel()
    steps, h = f.size2_in(4), 0.004
    stages = f.size1_in(2) // len(w)
    Y, _, _, err = (np.asarray(x) for x in f(y, k1, np.tile(w, stages)[:, None].repeat(steps, 1), C, h))
    assert err.max() <= 1e-9
    end = Y[:, -1]
    h0 = evaluate(b, "momentum", q=q, v=v, p=p)["h"].ravel()
    h1 = evaluate(b, "momentum", q=end[: 7 + n], v=end[7 + n :], p=p)["h"].ravel()
    assert np.abs(h1 - h0).max() <= 1e-12 * max(1.0, np.abs(h0).max())
    assert abs(np.linalg.norm(end[3:7]) - 1.0) <= 1e-12
    assert np.abs(end[3:7] - q[3:7]).max() > 1e-3  # the base did turn: the check is not trivial


def test_without_a_compiler_a_spatial_robot_falls_back_to_in_process_casadi(tmp_path, monkeypatch):
    from rlplan.backend import BackendWarning

    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc-for-the-spatial-fallback"))
    with pytest.warns(BackendWarning, match="in-process CasADi"):
        backend = load_backend(SpatialStructure((1,)), cache_dir=tmp_path / "cache")
    assert backend.kind == "casadi" and not (tmp_path / "cache").exists()
    robot = random_spatial_robot(2, (1,))
    q, _ = random_spatial_state(robot, 3)
    H = evaluate(backend, "inertia", q=q, p=robot.parameters())["H"]
    np.testing.assert_array_equal(H, evaluate(in_process(robot.structure), "inertia", q=q, p=robot.parameters())["H"])
