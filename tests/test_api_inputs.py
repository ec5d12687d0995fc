"""The library used from Python: bad arguments are refused up front with the argument and the
reason (not a shape error from inside CasADi, nor a NaN that comes out as a 'singular' plan or
'stiff gains'), and what a caller holds cannot change a scenario, a robot or an optimum behind
its back."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rlplan import PlannerOptions, PlanError, ScenarioError, SegmentSpec, SimulationOptions, ViaPoint, load_backend, load_scenario
from rlplan import plan_segments, simulate_free, simulate_plan
from rlplan.optimal import OptimalOptions, Optimum
from rlplan.robot import Arm, Link
from rlplan.spatial_robot import SpatialStructure
from rlplan.sweep import Axis, Sweep

TASK = ("ee1.x", "ee1.y", "ee2.x", "ee2.y")


@pytest.fixture(scope="module")
def iii_b(paper_backend):
    s = load_scenario("paper:III-B")
    short = SegmentSpec("task", 2.0, TASK)
    return s, s.robot.parameters(), plan_segments(paper_backend, s.robot.parameters(), s.q0, (short,))


@pytest.mark.parametrize("edit, message", [
    (lambda p: p[:-1], r"p: must hold the 32 parameters of a robot with arms of \(3, 3\) links \(Robot.parameters\(\)\), "
                       r"got shape \(31,\): are the model functions \(the backend\) made for this robot's structure\?"),
    (lambda p: np.where(np.arange(len(p)) == 5, np.nan, p), r"p: entry 5 is nan"),
    (lambda p: np.where(np.arange(len(p)) == 0, np.inf, p), r"p: entry 0 is inf"),
    (lambda p: "masses", r"p: must be 32 numbers"),
])
def test_a_bad_parameter_vector_is_refused_by_the_planner_and_the_simulator(paper_backend, iii_b, edit, message):
    s, p, plan = iii_b
    with pytest.raises(ScenarioError, match=message):
        plan_segments(paper_backend, edit(p), s.q0, (SegmentSpec("task", 2.0, TASK),))
    with pytest.raises(ScenarioError, match=message):
        simulate_plan(paper_backend, edit(p), plan)
    np.testing.assert_array_equal(plan_segments(paper_backend, p[:, None], s.q0, (SegmentSpec("task", 2.0, TASK),)).q, plan.q)


@pytest.mark.parametrize("spec, field, message", [
    (SegmentSpec("task", 2.0, TASK, end={"ee1.x": math.nan}), "segments[0].end.ee1.x", "must be a finite number, got nan"),
    (SegmentSpec("task", 2.0, TASK, end={"ee1.x": math.inf}), "segments[0].end.ee1.x", "must be a finite number"),
    (SegmentSpec("task", 2.0, TASK, end={"ee1.x": "1.0"}), "segments[0].end.ee1.x", "must be a finite number, got '1.0'"),
    (SegmentSpec("task", 2.0, TASK, end_velocity={"ee2.y": math.nan}), "segments[0].end_velocity.ee2.y", "finite"),
    (SegmentSpec("task", 2.0, TASK, start_velocity={"ee2.y": math.nan}), "segments[0].start_velocity.ee2.y", "finite"),
    (SegmentSpec("task", 2.0, TASK, via=(ViaPoint(1.0, {"ee1.x": math.nan}),)), "segments[0].via[0].position.ee1.x", "finite"),
    (SegmentSpec("task", 2.0, TASK, via=(ViaPoint(math.nan, {"ee1.x": 1.0}),)), "segments[0].via[0].time", "number of seconds"),
    (SegmentSpec("task", 2.0, TASK, via=ViaPoint(1.0, {"ee1.x": 1.0})), "segments[0].via", "must be a list of ViaPoint"),
    (SegmentSpec("joint", 2.0, "phi1"), "segments[0].independent", "must be a list of coordinate names, got 'phi1'"),
    (SegmentSpec("task", True, TASK), "segments[0].duration", "must be positive, got True"),
    (SegmentSpec("task", 2.0, TASK, profiles={"ee1.theta": object()}), "segments[0].profiles.ee1.theta",
     "is not an independent coordinate"),
    (SegmentSpec("task", 2.0, TASK, profiles={"ee1.x": 3}), "segments[0].profiles.ee1.x", "must have evaluate"),
])
def test_a_segment_made_in_code_is_checked_like_one_read_from_a_file(paper_backend, iii_b, spec, field, message):
    s, p, _ = iii_b
    with pytest.raises(ScenarioError, match=message) as info:
        plan_segments(paper_backend, p, s.q0, (spec,))
    assert info.value.field == field


def test_numpy_numbers_are_numbers_and_bools_are_not(paper_backend, iii_b):
    s, p, plan = iii_b
    assert plan_segments(paper_backend, p, s.q0, (SegmentSpec("task", np.float32(2.0), TASK),)).ok
    assert OptimalOptions(intervals=np.int64(12)).intervals == 12 and type(OptimalOptions(intervals=np.int64(12)).intervals) is int
    assert SimulationOptions(substeps=np.int64(2)).substeps == 2
    assert Link(np.float32(1.0), 10.0, 1.0, 0.5).length == 1.0
    assert PlannerOptions(dt=np.float32(0.01), max_refinements=np.int64(3)).max_refinements == 3
    assert SpatialStructure((np.int64(7), 7)).links == (7, 7) and type(SpatialStructure((np.int64(7), 7)).links[0]) is int
    for make, field in ((lambda: SimulationOptions(substeps=True), "simulation.substeps"),
                        (lambda: SimulationOptions(max_refinements=-1), "simulation.max_refinements"),
                        (lambda: SimulationOptions(max_refinements=2.5), "simulation.max_refinements"),
                        (lambda: OptimalOptions(verbose="no"), "optimal.verbose"),
                        (lambda: OptimalOptions(keep_J_sign="yes"), "optimal.keep_J_sign"),
                        (lambda: OptimalOptions(intervals=True), "optimal.intervals")):
        with pytest.raises(ScenarioError) as info:
            make()
        assert info.value.field == field


def test_a_plan_of_another_robot_is_not_simulated(iii_b):
    """(2, 4) has as many joints and parameters as (3, 3): only the recorded arms tell them apart."""
    s, p, plan = iii_b
    assert plan.arm_links == (3, 3) and plan.base_dof == 3 and plan.phi.shape == (len(plan.t), 6)
    other = load_backend((2, 4), prefer="casadi")
    with pytest.raises(PlanError, match=r"made for arms of \[3, 3\] links; this robot has arms of \[2, 4\] links"):
        simulate_plan(other, p, plan)


def test_the_simulator_refuses_what_it_cannot_integrate(paper_backend, paper, iii_b):
    s, p, plan = iii_b
    with pytest.raises(PlanError, match="times must increase"):
        simulate_plan(paper_backend, p, plan, times=[1.0, math.nan])
    q0, v0 = s.q0, np.zeros(9)
    for kwargs, message in (({"duration": -1.0}, "duration must be a positive"), ({"duration": 1.0, "dt": 0.0}, "dt must be"),
                            ({"duration": math.nan}, "duration must be"), ({"duration": 1.0, "v0": np.full(9, np.nan)}, "v0 must be 9"),
                            ({"duration": 1.0, "q0": q0[:-1]}, "q0 must be 9")):
        args = {"q0": q0, "v0": v0, "dt": 0.01, **kwargs}
        with pytest.raises(PlanError, match=message):
            simulate_free(paper_backend, p, args["q0"], args["v0"], args["duration"], dt=args["dt"])


@pytest.mark.parametrize("structure", [(0,), (), (-1,), "33", (3.7, 3.2), (True, True), 3])
def test_a_structure_that_is_not_links_per_arm_is_refused(structure):
    with pytest.raises(ScenarioError) as info:
        load_backend(structure, prefer="casadi")
    assert info.value.field == "structure"


def test_an_optimum_made_in_code_is_checked_and_kept_as_it_was_given():
    phi = np.zeros((5, 6))
    with pytest.raises(ScenarioError, match="warm_start: an optimum's nodes and energy must be finite"):
        Optimum(np.full((5, 6), np.nan), phi, phi, 0.1)
    with pytest.raises(ScenarioError, match="of one shape"):
        Optimum(phi, np.zeros((4, 6)), phi, 0.1)
    optimum = Optimum(phi, phi, phi, 0.1)
    phi[0, 0] = 1.0  # the caller's array, not the optimum's
    assert optimum.phi[0, 0] == 0.0 and not optimum.phi.flags.writeable


def test_what_a_caller_holds_cannot_change_a_scenario_or_a_robot():
    s = load_scenario("paper:III-B")
    with pytest.raises(ValueError, match="read-only"):
        s.q0[:] = 0.0
    mine = np.zeros(9)
    variant = dataclasses.replace(s, q0=mine)
    mine[0] = 1.0  # the caller's array, not the scenario's
    assert variant.q0[0] == 0.0 and not variant.q0.flags.writeable
    assert s == s and s != load_scenario("paper:III-B") and len({s, s}) == 1  # identity, not a ValueError
    links = [Link(1.0, 10.0, 1.0, 0.5), Link(1.0, 10.0, 1.0, 0.5)]
    arm = Arm("a", (0.0, 0.5), 0.0, links)
    links.append(Link(1.0, 10.0, 1.0, 0.5))
    assert len(arm.links) == 2 and isinstance(arm.links, tuple)


def test_a_plan_is_a_record_no_caller_can_edit(paper_backend, iii_b, tmp_path):
    """Planned, stopped early, or loaded from its file: every array of a plan is read-only."""
    from rlplan.results import load_plan, save_plan

    s, p, plan = iii_b
    c = load_scenario("paper:III-C")
    stopped = plan_segments(paper_backend, p, c.q0, c.segments, c.planner)  # the baseline's singularity at 62.1 s
    assert stopped.stop is not None
    loaded = load_plan(save_plan(plan, tmp_path / "plan.npz"))
    for record in (plan, stopped, loaded, stopped.stop):
        arrays = {f.name: getattr(record, f.name) for f in dataclasses.fields(record)
                  if isinstance(getattr(record, f.name), np.ndarray)}
        assert arrays and not any(a.flags.writeable for a in arrays.values()), type(record).__name__
    with pytest.raises(ValueError, match="read-only"):
        plan.q[0, 0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        plan.phi[:] += 1.0  # a view of q


def test_a_case_given_twice_must_agree():
    assert load_scenario("paper:III-C", case="III-C").case == load_scenario("paper:III-C").case
    with pytest.raises(ScenarioError, match=r"case: paper:III-B names case 'III-B', and case= names 'III-C'"):
        load_scenario("paper:III-B", case="III-C")


def test_a_sweep_made_in_code_refuses_an_unknown_strategy():
    with pytest.raises(ScenarioError, match="sweep.strategies: must be some of baseline, A, B, C, optimal, got"):
        Sweep("x", "paper:III-C", "paper:III-C", (Axis("object.spin_rate", (0.01,), "values"),), ("baseline", "Z"))


def test_the_optimal_planner_and_the_sweeps_are_reached_from_the_package():
    import rlplan.optimal
    import rlplan.sweep

    assert rlplan.optimize is rlplan.optimal.optimize and rlplan.OptimalOptions is rlplan.optimal.OptimalOptions
    assert rlplan.run_sweep is rlplan.sweep.run_sweep and "optimize" in rlplan.__all__
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        rlplan.nothing  # noqa: B018


def test_an_override_replaces_an_angle_in_either_form_and_may_be_one_string():
    """``--set object.spin_rate_deg=1`` on a file that gives ``spin_rate`` replaces it (a file
    giving both is refused, tests/test_scenario_fuzz.py); ``overrides`` as one string is one
    override."""
    deg = load_scenario("paper:III-C", overrides=("object.spin_rate_deg=1.0",))
    assert deg.object.spin_rate == pytest.approx(math.radians(1.0), rel=1e-15)
    back = load_scenario("paper:III-C", overrides=("object.spin_rate_deg=1.0", "object.spin_rate=0.03"))
    assert back.object.spin_rate == 0.03
    assert load_scenario("paper:III-C", overrides="object.spin_rate=0.03").object.spin_rate == 0.03
    mounted = load_scenario("paper:III-B", overrides=("robot.arms[0].mount_angle=1.5",))
    assert mounted.robot.arms[0].mount_angle == 1.5


@pytest.mark.parametrize("fraction", [1.0, 2.0])
def test_a_relative_threshold_of_one_or_more_is_refused(fraction):
    """``S_relative`` is a fraction of S at the segment start: 1 or more would stop every plan
    at its first point as "singular"."""
    with pytest.raises(ScenarioError) as info:
        PlannerOptions(S_relative=fraction)
    assert info.value.field == "planner.S_relative" and "below 1" in info.value.reason
