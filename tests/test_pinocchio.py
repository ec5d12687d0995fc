"""rlplan's dynamics against Pinocchio: an independent rigid-body library, not a re-derivation.

Each rlplan robot is rebuilt as a Pinocchio model: a planar root joint for the base (inertia at
the joint origin, the base CoM) and, per arm, a chain of revolute z joints with the links'
inertias at their CoMs. Pinocchio computes everything with its own recursive algorithms (CRBA,
ABA, RNEA, centroidal momentum, forward kinematics), so agreement proves that rlplan's symbolic
Lagrangian model is the Newton-Euler physics of the robot it describes:

1. the mass matrix H,
2. the linear momentum and the angular momentum about the inertial origin (and the kinetic
   energy),
3. the free-floating forward dynamics, for random joint torques and end-effector wrenches
   (issue 3's independent check of ``forward_dynamics``),
4. the velocity terms c = (c_b, c_m),
5. the end-effector poses and their twist Jacobian [J_b J_m],

for random robots (1-3 arms, 1-4 links each) and states, and for the paper's robot with both
the compiled and the in-process CasADi backend.

Conventions. Pinocchio's planar joint has q = [x, y, cos th, sin th] and a BODY-frame velocity
v_pin = [v_x local, v_y local, omega]; rlplan's v is qdot (world-frame CoM velocity). With
R = R(theta), v_pin = T v, T = blockdiag(R^T, 1, I_n). Power is frame-invariant, so generalized
forces map as f = T^T f_pin, hence H = T^T M T; with a_pin = d/dt v_pin = T vdot + Tdot v,
Tdot v = [-omega R^T S v_lin; 0; 0] (S = [[0, -1], [1, 0]]), the equation M a_pin + b = f_pin
becomes H vdot + T^T (M Tdot v + b) = f, so c = T^T (M Tdot v + b). ``test_conventions`` checks
these maps on Pinocchio alone before anything is compared with rlplan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import random_state, robots
from rlplan.backend import load_backend
from rlplan.robot import Robot

S = np.array([[0.0, -1.0], [1.0, 0.0]])  # d/dt R(theta) = omega S R(theta)
#: relative agreement demanded of everything (rounding is ~1e-15; see the module docstring)
RTOL = 1e-10


# ---------------------------------------------------------------- the Pinocchio model


@dataclass(frozen=True)
class PinRobot:
    model: pin.Model
    data: pin.Data
    tips: tuple[int, ...]  # frame ids of the end-effectors, arm after arm
    n: int  # joints


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def planar_inertia(mass: float, inertia: float, com: float) -> pin.Inertia:
    """A body with its CoM at ``com`` along the local x axis; only Izz matters in the plane."""
    return pin.Inertia(mass, np.array([com, 0.0, 0.0]), np.diag([inertia, inertia, inertia]))


def pin_model(robot: Robot) -> PinRobot:
    """The Pinocchio model of ``robot``: planar base joint, a revolute-z chain per arm, tip frames."""
    model = pin.Model()
    model.gravity = pin.Motion.Zero()
    base = model.addJoint(0, pin.JointModelPlanar(), pin.SE3.Identity(), "base")
    model.appendBodyToJoint(base, planar_inertia(robot.base.mass, robot.base.inertia, 0.0), pin.SE3.Identity())
    tips = []
    for arm in robot.arms:
        parent = base
        placement = pin.SE3(rot_z(arm.mount_angle), np.array([arm.mount[0], arm.mount[1], 0.0]))
        for i, link in enumerate(arm.links):
            parent = model.addJoint(parent, pin.JointModelRZ(), placement, f"{arm.name}.joint{i + 1}")
            model.appendBodyToJoint(parent, planar_inertia(link.mass, link.inertia, link.com), pin.SE3.Identity())
            placement = pin.SE3(np.eye(3), np.array([link.length, 0.0, 0.0]))
        tips.append(model.addFrame(pin.Frame(f"{arm.name}.tip", parent, placement, pin.FrameType.OP_FRAME)))
    assert model.nv == 3 + robot.n_joints and not model.armature.any()
    return PinRobot(model, model.createData(), tuple(tips), robot.n_joints)


def pin_configuration(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[:2], [math.cos(q[2]), math.sin(q[2])], q[3:]])


def velocity_map(q: np.ndarray, n: int) -> np.ndarray:
    """T with v_pin = T v: the base's world-frame linear velocity into the base frame."""
    T = np.eye(3 + n)
    T[:2, :2] = rot_z(q[2])[:2, :2].T
    return T


def tdot_v(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(d/dt T) v = [-omega R^T S v_lin; 0]."""
    out = np.zeros_like(v)
    out[:2] = -v[2] * rot_z(q[2])[:2, :2].T @ S @ v[:2]
    return out


def rlplan_acceleration(q: np.ndarray, v: np.ndarray, a_pin: np.ndarray) -> np.ndarray:
    """vdot from a_pin: d/dt (R v_local) = omega S v_world + R a_local."""
    vdot = np.array(a_pin, dtype=float)
    vdot[:2] = v[2] * S @ v[:2] + rot_z(q[2])[:2, :2] @ a_pin[:2]
    return vdot


def pin_mass_matrix(pr: PinRobot, q: np.ndarray) -> np.ndarray:
    """H = T^T M T (Pinocchio's CRBA fills the upper triangle)."""
    M = pin.crba(pr.model, pr.data, pin_configuration(q))
    M = np.triu(M) + np.triu(M, 1).T
    T = velocity_map(q, pr.n)
    return T.T @ M @ T


def pin_velocity_terms(pr: PinRobot, q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """c = T^T (M Tdot v + b), b = Pinocchio's nonlinear effects (RNEA at zero acceleration)."""
    qp, T = pin_configuration(q), velocity_map(q, pr.n)
    b = pin.nonLinearEffects(pr.model, pr.data, qp, T @ v)
    M = pin.crba(pr.model, pr.data, qp)
    M = np.triu(M) + np.triu(M, 1).T
    return T.T @ (M @ tdot_v(q, v) + b)


def pin_momentum(pr: PinRobot, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, float, float]:
    """(P (2,), L_z about the inertial origin, kinetic energy) from the centroidal momentum."""
    qp, vp = pin_configuration(q), velocity_map(q, pr.n) @ v
    hg = pin.computeCentroidalMomentum(pr.model, pr.data, qp, vp)  # about the CoM, world axes
    com = pr.data.com[0]
    P = hg.linear[:2]
    L_origin = hg.angular[2] + com[0] * P[1] - com[1] * P[0]
    energy = pin.computeKineticEnergy(pr.model, pr.data, qp, vp)
    return P, L_origin, energy


def tip_wrenches(pr: PinRobot, q: np.ndarray, F_h: np.ndarray):
    """Pinocchio's fext (per joint, local frame) of world-frame wrenches (F_x, F_y, M_z) at the tips."""
    qp = pin_configuration(q)
    pin.forwardKinematics(pr.model, pr.data, qp)
    pin.updateFramePlacements(pr.model, pr.data)
    fext = pin.StdVec_Force()
    for _ in range(pr.model.njoints):
        fext.append(pin.Force.Zero())
    for k, tip in enumerate(pr.tips):
        Fx, Fy, Mz = F_h[3 * k : 3 * k + 3]
        at_tip = pin.Force(np.array([Fx, Fy, 0.0]), np.array([0.0, 0.0, Mz]))  # world axes, about the tip
        in_world = pin.SE3(np.eye(3), pr.data.oMf[tip].translation).act(at_tip)
        joint = pr.model.frames[tip].parentJoint
        fext[joint] = fext[joint] + pr.data.oMi[joint].actInv(in_world)
    return fext


def pin_forward_dynamics(pr: PinRobot, q: np.ndarray, v: np.ndarray, tau: np.ndarray, F_h: np.ndarray) -> np.ndarray:
    """rlplan's vdot from Pinocchio's ABA: no force on the base, joint torques tau, tip wrenches F_h."""
    qp, vp = pin_configuration(q), velocity_map(q, pr.n) @ v
    a_pin = pin.aba(pr.model, pr.data, qp, vp, np.concatenate([np.zeros(3), tau]), tip_wrenches(pr, q, F_h))
    return rlplan_acceleration(q, v, a_pin)


def pin_ee_poses(pr: PinRobot, q: np.ndarray) -> np.ndarray:
    """Stacked (x, y, theta) of the tip frames; theta in (-pi, pi]."""
    pin.framesForwardKinematics(pr.model, pr.data, pin_configuration(q))
    rows = []
    for tip in pr.tips:
        placement = pr.data.oMf[tip]
        rows += [placement.translation[0], placement.translation[1],
                 math.atan2(placement.rotation[1, 0], placement.rotation[0, 0])]
    return np.array(rows)


def pin_ee_jacobian(pr: PinRobot, q: np.ndarray) -> np.ndarray:
    """Stacked (v_x, v_y, omega) rows of the tip twists (world axes) per rlplan v."""
    qp = pin_configuration(q)
    pin.computeJointJacobians(pr.model, pr.data, qp)
    pin.updateFramePlacements(pr.model, pr.data)
    rows = [pin.getFrameJacobian(pr.model, pr.data, tip, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[[0, 1, 5]]
            for tip in pr.tips]
    return np.vstack(rows) @ velocity_map(q, pr.n)


# ---------------------------------------------------------------- rlplan side


def evaluate(backend, name: str, **inputs) -> dict[str, np.ndarray]:
    """A backend function's outputs as NumPy; vectors flattened."""
    out = {}
    for key, value in backend[name](**inputs).items():
        array = np.asarray(value, dtype=float)
        out[key] = array.ravel() if 1 in array.shape else array
    return out


@lru_cache(maxsize=None)
def in_process(structure: tuple[int, ...]):
    return load_backend(structure, prefer="casadi")


def extent(robot: Robot, q: np.ndarray) -> float:
    """A length bounding every point of the robot's distance from the inertial origin."""
    reach = max(math.hypot(*arm.mount) + sum(link.length for link in arm.links) for arm in robot.arms)
    return 1.0 + math.hypot(q[0], q[1]) + reach


def assert_close(actual: np.ndarray, expected: np.ndarray, scale: float, what: str) -> None:
    error = np.abs(np.asarray(actual) - np.asarray(expected)).max()
    assert error <= RTOL * scale, f"{what}: max|diff| = {error:.3e} > {RTOL:.0e} * {scale:.3e}\n{actual}\n{expected}"


# ---------------------------------------------------------------- the checks (pure functions)


def check_mass_matrix(robot, backend, q, v, rng):
    out = evaluate(backend, "inertia", q=q, p=robot.parameters())
    H_pin = pin_mass_matrix(pin_model(robot), q)
    assert_close(out["H"], H_pin, np.abs(H_pin).max(), "H")
    H_bm = out["H_bm"].reshape(3, robot.n_joints)
    blocks = np.block([[out["H_b"], H_bm], [H_bm.T, out["H_m"].reshape(robot.n_joints, robot.n_joints)]])
    assert_close(blocks, H_pin, np.abs(H_pin).max(), "[H_b H_bm; H_bm^T H_m]")


def check_momentum(robot, backend, q, v, rng):
    out = evaluate(backend, "momentum", q=q, v=v, p=robot.parameters())
    P, L, energy = pin_momentum(pin_model(robot), q, v)
    H_max = np.abs(pin_mass_matrix(pin_model(robot), q)).max()
    scale = H_max * np.abs(v).max() * extent(robot, q)  # bounds |P| and |L_z| about the origin
    assert_close(out["h"][:2], P, scale, "linear momentum")
    assert_close(out["h"][2], L, scale, "angular momentum about the origin")
    assert_close(out["T"], energy, H_max * (v @ v), "kinetic energy")


def check_forward_dynamics(robot, backend, q, v, rng):
    n, N = robot.n_joints, 3 * len(robot.arms)
    pr = pin_model(robot)
    tau = 10.0 * rng.normal(size=n)
    for F_h in (np.zeros(N), 10.0 * rng.normal(size=N)):
        vdot = evaluate(backend, "forward_dynamics", q=q, v=v, tau=tau, F_h=F_h, p=robot.parameters())["vdot"]
        expected = pin_forward_dynamics(pr, q, v, tau, F_h)
        assert_close(vdot, expected, np.abs(expected).max(), f"vdot (|F_h| = {np.abs(F_h).max():.2g})")


def check_velocity_terms(robot, backend, q, v, rng):
    out = evaluate(backend, "velocity_terms", q=q, v=v, p=robot.parameters())
    c = np.concatenate([out["c_b"], out["c_m"]])
    pr = pin_model(robot)
    c_pin = pin_velocity_terms(pr, q, v)
    # c is quadratic in v with coefficients of H's size over a length (lengths >= 0.3 m here)
    scale = np.abs(pin_mass_matrix(pr, q)).max() * (v @ v)
    assert_close(c, c_pin, scale, "c")


def check_ee_pose(robot, backend, q, v, rng):
    x_h = evaluate(backend, "ee_pose", q=q, p=robot.parameters())["x_h"].reshape(-1, 3)
    expected = pin_ee_poses(pin_model(robot), q).reshape(-1, 3)
    assert_close(x_h[:, :2], expected[:, :2], extent(robot, q), "end-effector positions")
    wrapped = np.angle(np.exp(1j * (x_h[:, 2] - expected[:, 2])))  # rlplan's angle is not wrapped
    assert_close(wrapped, 0.0 * wrapped, 1.0, "end-effector angles")


def check_ee_jacobian(robot, backend, q, v, rng):
    J = evaluate(backend, "jacobians", q=q, p=robot.parameters())
    J_pin = pin_ee_jacobian(pin_model(robot), q)
    J_rlplan = np.hstack([J["J_b"].reshape(-1, 3), J["J_m"].reshape(J_pin.shape[0], robot.n_joints)])
    assert_close(J_rlplan, J_pin, extent(robot, q), "[J_b J_m]")


CHECKS = {
    "mass_matrix": check_mass_matrix,
    "momentum": check_momentum,
    "forward_dynamics": check_forward_dynamics,
    "velocity_terms": check_velocity_terms,
    "ee_pose": check_ee_pose,
    "ee_jacobian": check_ee_jacobian,
}


def run_check(name, robot, backend, seed, speed=1.0):
    q, v = random_state(robot, seed, speed)
    CHECKS[name](robot, backend, q, v, np.random.default_rng(seed + 1))


# ---------------------------------------------------------------- the tests


@settings(max_examples=10)
@given(robots(1, 2, 1, 4), st.integers(0, 2**31))
def test_conventions(robot, seed):
    """The velocity and force maps of the docstring, on Pinocchio alone."""
    pr = pin_model(robot)
    q, v = random_state(robot, seed)
    qp, T = pin_configuration(q), velocity_map(q, pr.n)
    # the planar joint's velocity is the base-frame twist: integrating it moves the base by R v_local dt
    dt = 1e-7
    moved = pin.integrate(pr.model, qp, T @ v * dt)
    assert np.allclose((moved[:2] - qp[:2]) / dt, v[:2], rtol=0, atol=1e-6 * (1 + np.abs(v).max()))
    assert np.allclose(moved[4:], qp[4:] + v[3:] * dt, rtol=0, atol=1e-15)
    # c from RNEA's nonlinear effects equals -H vdot for ABA's free motion (tau = 0)
    free = pin_forward_dynamics(pr, q, v, np.zeros(pr.n), np.zeros(3 * len(robot.arms)))
    H = pin_mass_matrix(pr, q)
    assert_close(-H @ free, pin_velocity_terms(pr, q, v), np.abs(H).max() * (v @ v), "c two ways")


@pytest.mark.parametrize("check", sorted(CHECKS))
@settings(max_examples=20)
@given(robot=robots(1, 2, 1, 4), seed=st.integers(0, 2**31))
def test_random_robots_agree_with_pinocchio(check, robot, seed):
    run_check(check, robot, in_process(robot.structure), seed)


@pytest.mark.parametrize("check", sorted(CHECKS))
@settings(max_examples=5)
@given(robot=robots(3, 3, 2, 2), seed=st.integers(0, 2**31))
def test_three_arm_robots_agree_with_pinocchio(check, robot, seed):
    # one structure, (2, 2, 2): building a three-arm structure's functions takes ~15 s
    run_check(check, robot, in_process(robot.structure), seed)


@pytest.mark.parametrize("check", sorted(CHECKS))
@pytest.mark.parametrize("which", ["paper_backend", "paper_casadi"])
def test_paper_robot_agrees_with_pinocchio(check, which, paper, request):
    backend = request.getfixturevalue(which)
    robot = paper.robot
    v0 = random_state(robot, 7)[1]
    CHECKS[check](robot, backend, np.asarray(paper.q0, dtype=float), v0, np.random.default_rng(7))
    for seed in range(5):
        run_check(check, robot, backend, seed, speed=2.0)
