"""The joint-level planner (eq 17) and the simulator (eq 13, computed torque) on the shipped
spatial robot: two 7-DOF arms on a 3-D base, through the planar code path.

In 3-D the reactionless condition Htilde_bm phi_dot = 0 has three rows, so three joints are
dependent; the other eleven follow quintics (eq 12). The in-process CasADi spatial_backend is used:
compiling the (7, 7) functions takes minutes.
"""

from __future__ import annotations

import numpy as np
import pytest

from rlplan import spatial
from rlplan.capture import dependent_joints
from rlplan.coordinates import coordinate_names
from rlplan.errors import PlanError
from rlplan.planner import PlannerOptions, SegmentSpec, plan_segments
from rlplan.simulator import SimulationOptions, simulate_free, simulate_plan

NB = spatial.BASE_CONFIGURATION_DOF  # the joints follow [r_b, quat_b] in q
#: largest change of each independent joint (rad), drawn once with a seeded generator
AMPLITUDE = 0.3


def joint_segment(spatial_backend, shipped, duration: float) -> SegmentSpec:
    """Every independent joint to a seeded offset within AMPLITUDE of its start, at rest at both ends."""
    names = coordinate_names("joint", shipped.robot.structure)
    dependent = dependent_joints(spatial_backend, shipped)
    independent = tuple(name for i, name in enumerate(names) if i not in dependent)
    offsets = np.random.default_rng(9).uniform(-AMPLITUDE, AMPLITUDE, len(independent))
    end = {name: float(shipped.q0[NB + names.index(name)] + d) for name, d in zip(independent, offsets)}
    return SegmentSpec("joint", duration, independent, end)


def plan_of(spatial_backend, shipped, duration: float):
    return plan_segments(spatial_backend, shipped.robot.parameters(), shipped.q0, (joint_segment(spatial_backend, shipped, duration),),
                         PlannerOptions(dt=0.01), scenario_hash=shipped.hash)


@pytest.fixture(scope="module")
def plan(spatial_backend, shipped):
    return plan_of(spatial_backend, shipped, 5.0)


def base_velocity(plan) -> np.ndarray:
    """v_b and omega_b (world) at every point, from the rate of q (the quaternion's rate)."""
    return np.array([np.asarray(spatial.velocity_of_rate(q, qdot)).ravel()[:6] for q, qdot in zip(plan.q, plan.qdot)])


def test_the_dependent_joints_are_a_well_conditioned_block(spatial_backend, shipped):
    # shoulder pitch of both arms and one elbow roll; never both first joints, which turn
    # about one world axis at the start (a singular block)
    dependent = dependent_joints(spatial_backend, shipped)
    assert 1 in dependent and 8 in dependent and not {0, 7} <= set(dependent)


def test_joint_plan_is_reactionless_at_every_output_point(plan, spatial_backend, shipped):
    assert plan.ok, plan.stop.describe()
    assert plan.q.shape == (501, NB + 14) and plan.qdot.shape == plan.q.shape
    assert plan.residual.shape == (501,) and plan.residual.max() <= 1e-10
    # independently of the residual: the base does not turn, and the momentum stays zero
    v_b = base_velocity(plan)
    assert np.abs(v_b[:, 3:6]).max() <= 1e-10
    p = shipped.robot.parameters()
    for q, qdot in zip(plan.q[::50], plan.qdot[::50]):
        v = np.asarray(spatial.velocity_of_rate(q, qdot)).ravel()
        assert np.abs(np.asarray(spatial_backend["momentum"](q=q, v=v, p=p)["h"])).max() <= 1e-10
    # the reaction is cancelled, not absent: the base translates (the arms' 92 kg against the
    # servicer's 1592: about 6 % of the links' speeds, which here reach a few mm/s) and the
    # dependent joints move
    assert np.abs(v_b[:, 0:3]).max() > 3e-5
    dependent = [NB + i for i in dependent_joints(spatial_backend, shipped)]
    assert np.ptp(plan.q[:, dependent], axis=0).min() > 1e-3
    assert plan.S.min() > 0.5 * plan.S[0]


def test_joint_plan_meets_its_boundary_conditions_and_keeps_the_quaternion_unit(plan, spatial_backend, shipped):
    spec = joint_segment(spatial_backend, shipped, 5.0)
    names = coordinate_names("joint", shipped.robot.structure)
    np.testing.assert_allclose(plan.q[0], shipped.q0, rtol=0, atol=1e-15)
    for name, target in spec.end.items():
        assert abs(plan.q[-1, NB + names.index(name)] - target) <= 1e-8
    # at rest at both ends: the dependent joints and the base stop with the independent ones
    assert np.abs(plan.qdot[[0, -1]]).max() <= 1e-8
    assert np.abs(np.linalg.norm(plan.q[:, 3:7], axis=1) - 1).max() <= 1e-12


def test_computed_torque_tracks_the_plan_with_the_base_still_and_momentum_conserved(plan, spatial_backend, shipped):
    sim = simulate_plan(spatial_backend, shipped.robot.parameters(), plan, SimulationOptions(law="computed_torque"))
    m = sim.metrics
    assert sim.q.shape == plan.q.shape and sim.v.shape == (501, 6 + 14) and sim.h.shape == (501, 6)
    assert m.max_omega_base <= 1e-10 and m.attitude_drift <= 1e-10
    assert max(m.momentum_change) <= 1e-12  # N s, N m s; the arms carry about 1 N s
    assert m.tracking_error <= 1e-10 and max(m.ee_position_error) <= 1e-9
    assert m.max_step_error <= 1e-10 and max(m.peak_torque) > 1e-2


@pytest.mark.slow
def test_pd_tracking_of_a_plan_at_the_shipped_capture_time_keeps_omega_base_below_1e_5(spatial_backend, shipped):
    """Eq 13 with the scenario's gains (the spatial scenario has none: the paper's kp = 49 N m/rad,
    kd = 16 N m s/rad) on a plan as long as the shipped capture (60 s).

    The joints lag the reactionless reference by about H_m phi_ddot / kp, and the base turns
    by what that lag leaves unbalanced; both scale as the path's jerk, 1 / T^3 for a given
    path, so the shipped duration is what the issue's 1e-5 rad/s concerns. Those gains are
    stiff for the 2 kg wrist (kd / I of 4.4e3 1/s): the simulator refines past the
    explicit method's stability limit (16 steps per 10 ms) by itself. About 90 s in process.
    """
    plan = plan_of(spatial_backend, shipped, shipped.capture_time)
    assert plan.ok
    sim = simulate_plan(spatial_backend, shipped.robot.parameters(), plan, SimulationOptions(law="pd", kp=49.0, kd=16.0))
    m = sim.metrics
    print(f"PD, {shipped.capture_time:g} s plan: max |omega_b| = {m.max_omega_base:.3g} rad/s, "
          f"tracking error {m.tracking_error:.3g} rad, substeps {sim.substeps}")
    assert m.max_omega_base <= 1e-5
    assert max(m.momentum_change) <= 1e-12
    # the lag is real (PD, not computed torque) and small: H_m phi_ddot / kp ~ 1e-5 rad
    assert 1e-7 < m.tracking_error < 1e-3


def test_torque_free_spatial_motion_conserves_momentum_and_energy_while_the_base_tumbles(spatial_backend, shipped):
    """The simulator's 3-D bookkeeping (v of 6 + n, momenta of 6, the attitude angle) on a
    free motion whose base really turns."""
    v0 = np.concatenate([[0.0, 0.0, 0.0], [0.01, -0.02, 0.015], np.random.default_rng(3).uniform(-0.05, 0.05, 14)])
    sim = simulate_free(spatial_backend, shipped.robot.parameters(), shipped.q0, v0, duration=2.0, dt=0.02)
    m = sim.metrics
    assert sim.h.shape == (101, 6) and m.max_step_error <= 1e-10
    assert max(m.momentum_change) <= 1e-10 * np.abs(sim.h[0]).max() and m.energy_change <= 1e-10 * sim.T[0]
    assert 0.02 < m.max_omega_base < 0.1  # |omega_b(0)| = 0.027 rad/s, changed by the arms
    # the angle of the base's rotation is that of its quaternions, whatever their signs
    R0, R1 = (np.asarray(spatial.rotation_matrix(q[3:7])) for q in (sim.q[0], -sim.q[-1]))
    angle = np.arccos(np.clip((np.trace(R1 @ R0.T) - 1) / 2, -1, 1))
    assert m.attitude_drift > 0.02 and abs(m.attitude_drift - angle) <= 1e-7


def test_a_planar_sized_start_is_refused_for_the_spatial_robot(spatial_backend, shipped):
    with pytest.raises(PlanError, match="21 finite numbers"):
        plan_segments(spatial_backend, shipped.robot.parameters(), np.zeros(3 + 14), (joint_segment(spatial_backend, shipped, 1.0),))


def test_a_dropped_reactionless_row_that_does_not_stay_zero_is_refused(spatial_backend, shipped, monkeypatch):
    """``held_rows`` drops rows that vanish at a segment's start (a planar robot's); were one
    dropped for this robot, whose arms react about every axis, the plan would turn the base:
    the planner refuses it by name instead of returning it."""
    from rlplan import planner

    held_rows = planner.held_rows
    monkeypatch.setattr(planner, "held_rows", lambda backend, q, p: (np.array([0.0, 1.0, 1.0]), held_rows(backend, q, p)[1]))
    with pytest.raises(PlanError, match=r"segments\[0\]: the reactionless row\(s\) about x"):
        plan_of(spatial_backend, shipped, 1.0)
