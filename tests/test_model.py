"""The symbolic model against physics: an independent NumPy model, invariants, finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import reference_model as ref
from conftest import random_state, robots
from rlplan.backend import load_backend
from rlplan.model import SYMBOLS
from rlplan.functions import build_functions


def evaluate(backend, name, **inputs):
    return {k: np.asarray(v) for k, v in backend[name](**inputs).items()}


def in_process(robot):
    return load_backend(robot.structure, prefer="casadi")


@settings(max_examples=40)
@given(robots(), st.integers(0, 2**31))
def test_mass_matrix_is_spd_and_gives_the_kinetic_energy(robot, seed):
    q, v = random_state(robot, seed)
    H = evaluate(in_process(robot), "inertia", q=q, p=robot.parameters())["H"]
    assert np.abs(H - H.T).max() <= 1e-12 * np.abs(H).max()
    assert np.linalg.eigvalsh(H).min() > 0
    T_ref = ref.kinetic_energy(robot, q, v)
    assert 0.5 * v @ H @ v == pytest.approx(T_ref, rel=1e-12)


@settings(max_examples=40)
@given(robots(), st.integers(0, 2**31))
def test_blocks_and_momentum_match_the_reference(robot, seed):
    q, v = random_state(robot, seed)
    b, p = in_process(robot), robot.parameters()
    out = evaluate(b, "inertia", q=q, p=p)
    H = out["H"]
    assert np.array_equal(out["H_b"], H[:3, :3]) and np.array_equal(out["H_bm"], H[:3, 3:]) and np.array_equal(out["H_m"], H[3:, 3:])
    # H_bv is the total mass times the identity (the reason eq 3b's printed order works)
    total = robot.base.mass + sum(link.mass for arm in robot.arms for link in arm.links)
    assert out["H_b"][:2, :2] == pytest.approx(total * np.eye(2), rel=1e-14)
    h = evaluate(b, "momentum", q=q, v=v, p=p)["h"].ravel()
    np.testing.assert_allclose(h, ref.momentum(robot, q, v), rtol=0, atol=1e-11 * max(1.0, np.abs(h).max()))


@settings(max_examples=40)
@given(robots(), st.integers(0, 2**31))
def test_ee_pose_matches_the_reference(robot, seed):
    q, _ = random_state(robot, seed)
    x_h = evaluate(in_process(robot), "ee_pose", q=q, p=robot.parameters())["x_h"].ravel()
    np.testing.assert_allclose(x_h, ref.ee_poses(robot, q), rtol=0, atol=1e-13)


@settings(max_examples=30)
@given(robots(), st.integers(0, 2**31))
def test_generalized_jacobian_matches_finite_differences_of_a_zero_momentum_motion(robot, seed):
    """J_g phi_dot is the end-effector twist when the base moves so that momentum stays zero."""
    q, v = random_state(robot, seed)
    phi_dot = v[3:]
    b, p = in_process(robot), robot.parameters()
    qdot = np.concatenate([ref.zero_momentum_base_velocity(robot, q, phi_dot), phi_dot])
    delta = 1e-6
    fd = (ref.ee_poses(robot, q + delta * qdot) - ref.ee_poses(robot, q - delta * qdot)) / (2 * delta)
    J_g = evaluate(b, "jacobians", q=q, p=p)["J_g"]
    np.testing.assert_allclose(J_g @ phi_dot, fd, rtol=0, atol=1e-8 * max(1.0, np.abs(fd).max()))
    # and J_g is the joint block of [J_b J_m] with the momentum-conserving base twist substituted
    J = evaluate(b, "jacobians", q=q, p=p)
    np.testing.assert_allclose(J["J_b"] @ qdot[:3] + J["J_m"] @ phi_dot, J_g @ phi_dot, atol=1e-11 * max(1.0, np.abs(fd).max()))


@settings(max_examples=40)
@given(robots(), st.integers(0, 2**31))
def test_reaction_null_space_gives_zero_base_angular_velocity(robot, seed):
    """Htilde_bm phi_dot = 0 (eq 3b) and zero momentum imply omega_b = 0; Htilde_bh J_g = Htilde_bm (eq 8)."""
    q, v = random_state(robot, seed)
    b, p = in_process(robot), robot.parameters()
    rows = evaluate(b, "reaction_rows", q=q, p=p)
    Ht = rows["Htilde_bm"].ravel()
    phi_dot = v[3:] - Ht * (Ht @ v[3:]) / (Ht @ Ht)  # a random reactionless joint motion
    omega_b = ref.zero_momentum_base_velocity(robot, q, phi_dot)[2]
    assert abs(omega_b) <= 1e-12 * max(1.0, np.abs(phi_dot).max())
    # and without the projection the base does turn: the check can fail
    assert abs(ref.zero_momentum_base_velocity(robot, q, v[3:])[2]) > 1e-6 * abs(Ht @ v[3:]) / (Ht @ Ht) ** 0.5
    if "Htilde_bh" in rows:
        J_g = evaluate(b, "jacobians", q=q, p=p)["J_g"]
        lhs = rows["Htilde_bh"].ravel() @ (J_g @ v[3:])
        assert lhs == pytest.approx(Ht @ v[3:], rel=1e-8, abs=1e-10 * np.abs(Ht).max())


@settings(max_examples=25)
@given(robots(max_links=3), st.integers(0, 2**31))
def test_forward_dynamics_conserves_momentum_instantaneously(robot, seed):
    """With joint torques only, d/dt of the momentum is zero: the base is free floating (eq 1)."""
    q, v = random_state(robot, seed)
    b, p = in_process(robot), robot.parameters()
    rng = np.random.default_rng(seed)
    tau = rng.normal(size=robot.n_joints) * 10
    vdot = evaluate(b, "forward_dynamics", q=q, v=v, tau=tau, F_h=np.zeros(3 * len(robot.arms)), p=p)["vdot"].ravel()
    delta = 1e-6
    h_plus = ref.momentum(robot, q + delta * v, v + delta * vdot)
    h_minus = ref.momentum(robot, q - delta * v, v - delta * vdot)
    scale = max(1.0, np.abs(ref.momentum(robot, q, v)).max(), np.abs(tau).max())
    np.testing.assert_allclose((h_plus - h_minus) / (2 * delta), 0.0, atol=1e-7 * scale)


def _random_arguments(f, parameters: np.ndarray, rng) -> list[np.ndarray]:
    """Random inputs for ``f``; physical parameters where it takes them (it divides by masses),
    0/1 masks where a planner rate takes a partition."""
    args = []
    for i in range(f.n_in()):
        name, shape = f.name_in(i), f.size_in(i)
        x = rng.normal(size=shape)
        if name == "h":
            x = np.abs(x) * 0.01
        if name == "p" or (name == "C" and shape[0] >= len(parameters)):
            x[-len(parameters):, :] = parameters[:, None]
        if name == "C" and shape[0] > len(parameters) and "_rate" in f.name() and "sim" not in f.name():
            x[: shape[0] - len(parameters), :] = 1.0 * (rng.random((shape[0] - len(parameters), shape[1])) < 0.7)
        args.append(x)
    return args


def test_compiled_and_in_process_agree(paper, paper_backend, paper_casadi):
    """Every generated function, compiled C against the CasADi interpreter, on random inputs."""
    rng = np.random.default_rng(7)
    parameters = paper.robot.parameters()
    compared = 0
    for name, f in paper_casadi.functions.items():
        for _ in range(3):
            args = _random_arguments(f, parameters, rng)
            expected, actual = f.call(args), paper_backend[name].call(args)
            for x, y in zip(expected, actual):
                x, y = np.asarray(x), np.asarray(y)
                assert np.array_equal(np.isfinite(x), np.isfinite(y)), name
                finite = np.isfinite(x)
                scale = max(1.0, np.abs(x[finite]).max(initial=0))
                assert np.abs(x[finite] - y[finite]).max(initial=0) <= 1e-12 * scale, name
                compared += finite.sum()
    assert compared > 10_000


def test_paper_start_configuration_from_table_II(paper):
    """The IK of Table II's start poses gives the configuration reconstructed in the notes."""
    expected = [0.8736, -1.4760, -2.0156, -3.8601, 1.7503, 1.5861]
    np.testing.assert_allclose(paper.q0[3:], expected, atol=5e-5)
    np.testing.assert_array_equal(paper.q0[:3], 0.0)
    x_h = ref.ee_poses(paper.robot, paper.q0)
    np.testing.assert_allclose(x_h, [0.3, 1.1, -1.0472, 0.7, -0.9, 1.0472], atol=1e-12)


def test_symbol_table_agrees_with_the_functions(paper):
    functions = build_functions(paper.robot.structure)
    for latex, code, function, equation in SYMBOLS:
        assert code in functions[function].name_out(), (latex, code, function)
        assert equation
    import rlplan.model as model
    for _, code, _, equation in SYMBOLS:
        assert f"``{code}``" in model.__doc__, code


def test_paper_robot_matches_table_I(paper):
    robot = paper.robot
    assert robot.structure == (3, 3)
    assert robot.base.mass == 500.0 and robot.base.inertia == 83.61
    for arm in robot.arms:
        for link in arm.links:
            assert (link.length, link.mass, link.inertia, link.com) == (1.0, 10.0, 1.05, 0.5)
    assert [arm.mount for arm in robot.arms] == [(0.0, 0.5), (0.0, -0.5)]
    assert all(arm.mount_angle == pytest.approx(math.pi / 2) for arm in robot.arms)
