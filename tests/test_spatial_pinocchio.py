"""The spatial model against Pinocchio with a free-flyer root joint (an independent library).

Each random spatial robot is rebuilt in Pinocchio: a free-flyer root joint whose frame is the
base frame (origin at the base CoM), per arm a chain of ``JointModelRevoluteUnaligned`` joints
(the first placed at the mount pose plus the first offset, the others at their offsets, the
zero-configuration frames of ``rlplan.spatial_robot`` need no joint rotations), the links'
inertias at their CoMs, an operational frame at each end-effector. Pinocchio's algorithms
(CRBA, RNEA, ABA, centroidal momentum, frame Jacobians) then give what rlplan derives
symbolically.

Conventions. Pinocchio's free-flyer configuration is [position, quaternion x y z w], the same as
rlplan's q. Its velocity is the base frame's twist in the base frame:
v_pin = T v, T = blockdiag(R^T, R^T, I_n), R = R(quat_b), because rlplan's v_b and omega_b are
in the world frame. Power is frame-invariant, so generalized forces map as f = T^T f_pin and
H = T^T M T; with a_pin = T vdot + Tdot v and d/dt R^T = -R^T [omega_b]x,
Tdot v = [-R^T (omega_b x v_b); -R^T (omega_b x omega_b) = 0; 0], the equation
M a_pin + b = f_pin becomes H vdot + T^T (M Tdot v + b) = f, so c = T^T (M Tdot v + b).
``test_conventions`` checks these maps on Pinocchio alone, before anything is compared.
"""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np
import pinocchio as pin
from hypothesis import given, settings

from rlplan.spatial_robot import SpatialRobot
from spatial_robots import random_spatial_robot, random_spatial_state, spatial_cases
from test_pinocchio import evaluate, in_process

#: relative agreement demanded (rounding is ~1e-15 of the scales below)
RTOL = 1e-10


@dataclass(frozen=True)
class PinRobot:
    model: pin.Model
    data: pin.Data
    tips: tuple[int, ...]
    n: int


def pin_model(robot: SpatialRobot) -> PinRobot:
    model = pin.Model()
    model.gravity = pin.Motion.Zero()
    base = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "base")
    model.appendBodyToJoint(base, pin.Inertia(robot.base.mass, np.zeros(3), np.array(robot.base.inertia)), pin.SE3.Identity())
    tips = []
    for arm in robot.arms:
        parent = base
        R_m = np.array(arm.mount_rotation)
        for i, link in enumerate(arm.links):
            if i == 0:
                placement = pin.SE3(R_m, np.array(arm.mount) + R_m @ np.array(link.offset))
            else:
                placement = pin.SE3(np.eye(3), np.array(link.offset))
            parent = model.addJoint(parent, pin.JointModelRevoluteUnaligned(np.array(link.axis)), placement, f"{arm.name}.joint{i + 1}")
            model.appendBodyToJoint(parent, pin.Inertia(link.mass, np.array(link.com), np.array(link.inertia)), pin.SE3.Identity())
        tip = pin.SE3(np.array(arm.tip_rotation), np.array(arm.tip))
        tips.append(model.addFrame(pin.Frame(f"{arm.name}.tip", parent, tip, pin.FrameType.OP_FRAME)))
    assert model.nq == 7 + robot.n_joints and model.nv == 6 + robot.n_joints and not model.armature.any()
    return PinRobot(model, model.createData(), tuple(tips), robot.n_joints)


def base_rotation(q: np.ndarray) -> np.ndarray:
    return pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()  # (w, x, y, z) argument order


def velocity_map(q: np.ndarray, n: int) -> np.ndarray:
    """T with v_pin = T v."""
    R = base_rotation(q)
    T = np.eye(6 + n)
    T[0:3, 0:3] = R.T
    T[3:6, 3:6] = R.T
    return T


def tdot_v(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(d/dt T) v = [-R^T (omega_b x v_b); 0; 0]."""
    out = np.zeros_like(v)
    out[0:3] = -base_rotation(q).T @ np.cross(v[3:6], v[0:3])
    return out


def mass_matrix(pr: PinRobot, q: np.ndarray) -> np.ndarray:
    M = pin.crba(pr.model, pr.data, q)
    return np.triu(M) + np.triu(M, 1).T


def pin_H(pr: PinRobot, q: np.ndarray) -> np.ndarray:
    T = velocity_map(q, pr.n)
    return T.T @ mass_matrix(pr, q) @ T


def pin_c(pr: PinRobot, q: np.ndarray, v: np.ndarray) -> np.ndarray:
    T = velocity_map(q, pr.n)
    b = pin.nonLinearEffects(pr.model, pr.data, q, T @ v)
    return T.T @ (mass_matrix(pr, q) @ tdot_v(q, v) + b)


def pin_J(pr: PinRobot, q: np.ndarray) -> np.ndarray:
    """Stacked end-effector twists (v, omega), world axes, per rlplan v."""
    pin.computeJointJacobians(pr.model, pr.data, q)
    pin.updateFramePlacements(pr.model, pr.data)
    rows = [pin.getFrameJacobian(pr.model, pr.data, tip, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED) for tip in pr.tips]
    return np.vstack(rows) @ velocity_map(q, pr.n)


def pin_J_g(pr: PinRobot, q: np.ndarray) -> np.ndarray:
    """J_m - J_b H_b^-1 H_bm (eq 5, 6) from Pinocchio's mass matrix and frame Jacobians."""
    H, J = pin_H(pr, q), pin_J(pr, q)
    return J[:, 6:] - J[:, :6] @ np.linalg.solve(H[:6, :6], H[:6, 6:])


def pin_momentum(pr: PinRobot, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, float]:
    """([P; L about the inertial origin], kinetic energy)."""
    vp = velocity_map(q, pr.n) @ v
    hg = pin.computeCentroidalMomentum(pr.model, pr.data, q, vp)  # about the CoM, world axes
    P = hg.linear
    L = hg.angular + np.cross(pr.data.com[0], P)
    return np.concatenate([P, L]), pin.computeKineticEnergy(pr.model, pr.data, q, vp)


def tip_wrenches(pr: PinRobot, q: np.ndarray, F_h: np.ndarray):
    """Pinocchio's fext (per joint, local frame) of world-axes wrenches (f, m) at the tips."""
    pin.forwardKinematics(pr.model, pr.data, q)
    pin.updateFramePlacements(pr.model, pr.data)
    fext = pin.StdVec_Force()
    for _ in range(pr.model.njoints):
        fext.append(pin.Force.Zero())
    for k, tip in enumerate(pr.tips):
        at_tip = pin.Force(F_h[6 * k : 6 * k + 3], F_h[6 * k + 3 : 6 * k + 6])
        in_world = pin.SE3(np.eye(3), pr.data.oMf[tip].translation).act(at_tip)
        joint = pr.model.frames[tip].parentJoint
        fext[joint] = fext[joint] + pr.data.oMi[joint].actInv(in_world)
    return fext


def pin_vdot(pr: PinRobot, q: np.ndarray, v: np.ndarray, tau: np.ndarray, F_h: np.ndarray) -> np.ndarray:
    """rlplan's vdot from ABA: a_pin = T vdot + Tdot v, T^-1 = blockdiag(R, R, I)."""
    T = velocity_map(q, pr.n)
    a_pin = pin.aba(pr.model, pr.data, q, T @ v, np.concatenate([np.zeros(6), tau]), tip_wrenches(pr, q, F_h))
    return T.T @ (a_pin - tdot_v(q, v))


# ---------------------------------------------------------------- rlplan side


def extent(robot: SpatialRobot, q: np.ndarray) -> float:
    """Bounds every point's distance from the inertial origin."""
    reach = max(np.linalg.norm(arm.mount) + sum(np.linalg.norm(l.offset) + np.linalg.norm(l.com) for l in arm.links)
                + np.linalg.norm(arm.tip) for arm in robot.arms)
    return 1.0 + np.linalg.norm(q[0:3]) + reach


def assert_close(actual, expected, scale: float, what: str) -> None:
    error = np.abs(np.asarray(actual) - np.asarray(expected)).max()
    assert error <= RTOL * scale, f"{what}: max|diff| = {error:.3e} > {RTOL:.0e} * {scale:.3e}"


def check_all(robot: SpatialRobot, backend, q: np.ndarray, v: np.ndarray, rng: np.random.Generator) -> None:
    pr, p, n = pin_model(robot), robot.parameters(), robot.n_joints
    H_pin = pin_H(pr, q)
    H_scale = np.abs(H_pin).max()
    inertia = evaluate(backend, "inertia", q=q, p=p)
    assert_close(inertia["H"], H_pin, H_scale, "H")
    assert_close(inertia["H_bm"].reshape(6, n), H_pin[:6, 6:], H_scale, "H_bm")

    momentum = evaluate(backend, "momentum", q=q, v=v, p=p)
    h_pin, energy = pin_momentum(pr, q, v)
    assert_close(momentum["h"], h_pin, H_scale * np.abs(v).max() * extent(robot, q), "momentum [P; L about the origin]")
    assert_close(momentum["T"], energy, H_scale * (v @ v), "kinetic energy")

    c = evaluate(backend, "velocity_terms", q=q, v=v, p=p)
    assert_close(np.concatenate([c["c_b"], c["c_m"]]), pin_c(pr, q, v), H_scale * (v @ v) * extent(robot, q), "c")

    J = evaluate(backend, "jacobians", q=q, p=p)
    J_pin = pin_J(pr, q)
    rows = J_pin.shape[0]
    assert_close(np.hstack([J["J_b"].reshape(rows, 6), J["J_m"].reshape(rows, n)]), J_pin, extent(robot, q), "[J_b J_m]")
    J_g_pin = pin_J_g(pr, q)
    assert_close(J["J_g"].reshape(rows, n), J_g_pin, np.abs(J_g_pin).max(), "J_g")

    pin.framesForwardKinematics(pr.model, pr.data, q)
    x_h = evaluate(backend, "ee_pose", q=q, p=p)["x_h"].reshape(-1, 12)
    for k, tip in enumerate(pr.tips):
        assert_close(x_h[k, :3], pr.data.oMf[tip].translation, extent(robot, q), "end-effector position")
        assert_close(x_h[k, 3:].reshape(3, 3, order="F"), pr.data.oMf[tip].rotation, 1.0, "end-effector rotation")

    tau, F_h = 10.0 * rng.normal(size=n), 10.0 * rng.normal(size=rows)
    vdot = evaluate(backend, "forward_dynamics", q=q, v=v, tau=tau, F_h=F_h, p=p)["vdot"]
    expected = pin_vdot(pr, q, v, tau, F_h)
    assert_close(vdot, expected, np.abs(expected).max(), "vdot")


# ---------------------------------------------------------------- the tests


@settings(max_examples=10)
@given(spatial_cases())
def test_conventions(case):
    """The maps of the docstring on Pinocchio alone: T v integrates like rlplan's qdot, and c
    from RNEA equals -H vdot of ABA's free motion."""
    robot, seed = case
    pr = pin_model(robot)
    q, v = random_spatial_state(robot, seed)
    dt = 1e-7
    moved = pin.integrate(pr.model, q, velocity_map(q, pr.n) @ v * dt)
    assert np.allclose((moved[0:3] - q[0:3]) / dt, v[0:3], rtol=0, atol=1e-6 * (1 + np.abs(v).max()))
    # the world-frame omega_b turns the base: R(t + dt) = exp([omega_b]x dt) R(t)
    turned = base_rotation(moved) @ base_rotation(q).T
    assert np.allclose((turned - turned.T) / (2 * dt), pin.skew(v[3:6]), rtol=0, atol=1e-6 * (1 + np.abs(v).max()))
    assert np.allclose(moved[7:], q[7:] + v[6:] * dt, rtol=0, atol=1e-15)
    free = pin_vdot(pr, q, v, np.zeros(pr.n), np.zeros(6 * len(robot.arms)))
    H = pin_H(pr, q)
    assert_close(-H @ free, pin_c(pr, q, v), np.abs(H).max() * (v @ v) * extent(robot, q), "c two ways")


@settings(max_examples=25)
@given(spatial_cases())
def test_random_spatial_robots_agree_with_pinocchio(case):
    """H, H_bm, momentum, kinetic energy, c, [J_b J_m], J_g, end-effector poses and the forward
    dynamics with tip wrenches."""
    robot, seed = case
    q, v = random_spatial_state(robot, seed)
    check_all(robot, in_process(robot.structure), q, v, np.random.default_rng(seed))


def test_two_seven_dof_arms_agree_with_pinocchio():
    robot = random_spatial_robot(11, (7, 7))
    for seed in range(3):
        q, v = random_spatial_state(robot, seed)
        check_all(robot, in_process(robot.structure), q, v, np.random.default_rng(seed))
