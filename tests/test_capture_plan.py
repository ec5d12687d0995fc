"""The capture planner on the shipped spatial scenario: two 7-DOF arms capture a box tumbling
about a non-principal axis, reactionlessly, verified by the exact planner and in simulation.

One solve (about a minute and a half in process on 2026-12-24: IPOPT 20 s for the smooth solve
and the minimum-energy one from it, building the NLPs, the closing Gauss-Newton and the
verification the rest) and one simulation serve every test. The
simulation tracks by computed torque (inverse dynamics plus eq 13's PD on the error, the
paper's future work 3): eq 13 alone is stiff for the 2 kg wrists (kd / I of 4.4e3 1/s) and
takes more than ten minutes in process.
"""

from __future__ import annotations

import numpy as np
import pytest

from rlplan import capture
from rlplan.simulator import SimulationOptions, simulate_plan
from rlplan.tumbling import tumble


@pytest.fixture(scope="module")
def result(shipped, spatial_backend):
    return capture.capture_plan(shipped, spatial_backend)


@pytest.fixture(scope="module")
def tracked(result, shipped, spatial_backend):
    """Computed torque with eq 13's gains on the error, kp = 49, kd = 16."""
    return simulate_plan(spatial_backend, shipped.robot.parameters(), result.plan, SimulationOptions(law="computed_torque"))


def test_the_capture_is_planned_and_verified(result):
    assert result.success, result.describe()
    assert result.plan.ok and result.min_clearance >= 0.0
    assert result.redundancy.twist_codimension == 1 and result.min_S >= 0.1


def test_the_links_keep_the_clearance_asked_and_the_summary_gives_links_and_hands_apart(result, shipped, spatial_backend):
    """Measured exactly on the verified plan (31 points a link, every 10 ms): the links' surfaces
    stay the 0.05 m asked from the object and the base (0.058 m measured; 0.034 m before the
    NLP's rows allowed for the points' spacing and the p-norm's corners), while the hands come to
    their grapple points (about 0). The summary says both: one number, the hands', read as if
    the links touched."""
    asked = capture.CaptureOptions().clearance
    assert result.clearance.links >= asked and result.clearance_asked == asked
    assert 0.0 <= result.clearance.hands < 5e-4 and result.min_clearance == result.clearance.least  # "0.000 m" below
    motion = tumble(shipped.object, shipped.capture_time)
    assert capture.plan_clearances(result.plan, shipped, spatial_backend, motion, 0.06) == result.clearance
    text = result.describe()
    assert f"clearance of the links {result.clearance.links:.3f} m (0.05 m asked), of the hands 0.000 m" in text


def test_every_hand_is_on_its_grapple_frame_with_its_twist_at_the_capture_time(result, shipped):
    plan = result.plan
    assert plan.t[-1] == pytest.approx(shipped.capture_time, abs=1e-12)
    pose, twist = tumble(shipped.object, shipped.capture_time).capture_target(shipped.capture_time)
    errors = capture.capture_errors(plan.x_h[-1], plan.xdot_h[-1], pose, twist, 2)
    assert errors["position"] <= 1e-9 and errors["orientation"] <= 1e-9
    assert errors["velocity"] <= 1e-9 and errors["angular velocity"] <= 1e-9
    # and the object does move: the grapple points travel and turn at capture
    assert np.linalg.norm(twist[0:3]) > 1e-3 and np.linalg.norm(twist[3:6]) > 0.03


def test_the_plan_is_reactionless_at_every_output_point_and_starts_at_rest(result, shipped, spatial_backend):
    plan = result.plan
    assert plan.residual.max() <= 1e-10
    v = capture.spatial_velocities(plan.q, plan.qdot)
    assert np.abs(v[:, 3:6]).max() <= 1e-10  # the base does not turn
    assert np.abs(plan.qdot[0]).max() <= 1e-12
    np.testing.assert_array_equal(plan.q[0], shipped.q0)
    p = shipped.robot.parameters()
    for q, vv in zip(plan.q[::500], v[::500]):
        assert np.abs(np.asarray(spatial_backend["momentum"](q=q, v=vv, p=p)["h"])).max() <= 1e-10


def test_the_simulated_capture_keeps_the_base_still_and_reaches_the_grapple_frames(tracked, result, shipped):
    m = tracked.metrics
    print(f"capture under computed torque: max |omega_b| {m.max_omega_base:.3g} rad/s, tracking {m.tracking_error:.3g} rad, "
          f"energy {result.energy:.4g}")
    assert m.max_omega_base <= 1e-10  # the issue asks for 1e-5
    assert max(m.momentum_change) <= 1e-10 and m.max_step_error <= 1e-10
    assert m.tracking_error <= 1e-10
    # the simulated hands, not only the plan's, meet the grapple frames and their twists
    pose, twist = tumble(shipped.object, shipped.capture_time).capture_target(shipped.capture_time)
    errors = capture.capture_errors(tracked.x_h[-1], tracked.xdot_h[-1], pose, twist, 2)
    assert max(errors.values()) <= 1e-9
    assert max(m.peak_torque) > 1e-2  # the arms do work


def test_the_energy_stage_more_than_halves_the_energy_of_the_smooth_optimum(result):
    smooth, energy = result.stages
    assert smooth["objective"] == "smooth" and energy["objective"] == "energy"
    assert smooth["status"] == energy["status"] == "Solve_Succeeded" and smooth["success"] and energy["success"]
    assert result.status == "Solve_Succeeded"
    print(f"∫ τᵀτ dt: smooth optimum {smooth['energy']:.4g}, energy optimum {energy['energy']:.4g} (NLP quadrature), "
          f"verified plan {result.energy:.4g} N^2 m^2 s; iterations {smooth['iterations']} + {energy['iterations']}")
    assert energy["energy"] < 0.5 * smooth["energy"] and result.energy < 0.5 * smooth["energy"]
    assert result.iterations == smooth["iterations"] + energy["iterations"]


def test_the_status_says_when_the_energy_stage_failed_and_the_smooth_optimum_stands():
    smooth = {"objective": "smooth", "status": "Solve_Succeeded", "success": True}
    failed = {"objective": "energy", "status": "Maximum_WallTime_Exceeded", "success": False}
    assert capture.stages_status([smooth, {**failed, "status": "Solve_Succeeded", "success": True}]) == "Solve_Succeeded"
    assert capture.stages_status([smooth, failed]) == \
        "Solve_Succeeded; the energy stage ended Maximum_WallTime_Exceeded, so this is the smooth optimum"
    assert capture.stages_status([{**failed, "objective": "smooth"}]) == "Maximum_WallTime_Exceeded"


def test_the_nlp_torques_agree_with_the_inverse_dynamics_of_the_verified_plan(result):
    """The NLP's ∫ τᵀτ dt (3 Gauss-Legendre points on each of 8 intervals, τ from the path's own
    phi_ddot) against the trapezoid of the exact inverse dynamics on the verified plan's 10 ms
    grid, whose last two nodes the closing Gauss-Newton moved: measured 0.0422 against 0.0448
    (2026-12-24), 6 % apart; the test allows 10 %."""
    assert abs(result.energy - result.stages[-1]["energy"]) <= 0.1 * result.energy


def test_at_capture_each_tip_is_on_the_objects_face(result, shipped, spatial_backend):
    motion = tumble(shipped.object, shipped.capture_time)
    chain = np.asarray(spatial_backend["chain_points"](result.plan.q[-1], shipped.robot.parameters()))
    tips = chain[:, [7, 15]].T
    R, c = motion.rotation(shipped.capture_time), motion.center(shipped.capture_time)
    # at capture each tip is on the face (the grapple points lie on it)
    np.testing.assert_allclose(capture.box_signed_distance(tips, c, R, np.array(shipped.object.size) / 2), 0.0, atol=1e-9)
    assert result.min_clearance >= 0.0


def test_an_unknown_option_value_is_refused_by_name():
    from rlplan.errors import ScenarioError

    with pytest.raises(ScenarioError, match="capture.intervals"):
        capture.CaptureOptions(intervals=1)
    with pytest.raises(ScenarioError, match="capture.degree"):
        capture.CaptureOptions(degree=0)
    with pytest.raises(ScenarioError, match="capture.clearance"):
        capture.CaptureOptions(clearance=-0.1)
    with pytest.raises(ScenarioError, match="capture.objective"):
        capture.CaptureOptions(objective="jerk")


def test_the_capture_command_writes_plan_simulation_and_figures(result, tmp_path, monkeypatch, capsys):
    """``rlplan capture`` end to end, the NLP replaced by the fixture's solution (solved above)."""
    from rlplan import cli
    from rlplan.results import load_plan, plan_metadata

    asked = []
    monkeypatch.setattr(capture, "capture_plan", lambda scenario, backend, options: asked.append(options) or result)
    code = cli.main(["capture", "spatial", "--backend", "casadi", "--law", "computed_torque", "--out", str(tmp_path)])
    assert code == 0 and asked[0].objective == "energy"
    out = capsys.readouterr().out
    assert "max |omega_base|" in out and "capture errors" in out
    loaded = load_plan(tmp_path / "spatial-capture.npz")
    np.testing.assert_array_equal(loaded.q, result.plan.q)
    assert [stage["objective"] for stage in plan_metadata(tmp_path / "spatial-capture.npz")["capture"]["stages"]] == ["smooth", "energy"]
    assert (tmp_path / "spatial-capture-sim.npz").exists()
    pngs = sorted(path.name for path in tmp_path.glob("*.png"))
    assert pngs == sorted(f"{name}.png" for name in ("capture_3d", "base_rate", "momentum", "torques_arm1", "torques_arm2",
                                                     "singularity", "capture_errors"))
    assert all(path.read_bytes().startswith(b"\x89PNG") for path in tmp_path.glob("*.png"))
