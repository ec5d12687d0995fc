"""The simulator conserves what physics conserves, and verifies the paper's III-B plan."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import random_state
from rlplan.errors import PlanError, ScenarioError
from rlplan.planner import plan_segments
from rlplan.simulator import DIVERGED_FACTOR, SimulationOptions, hermite, simulate_free, simulate_plan


@pytest.fixture(scope="module")
def III_B(paper, paper_backend):
    p = paper.robot.parameters()
    return plan_segments(paper_backend, p, paper.q0, paper.segments, paper.planner)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_torque_free_motion_conserves_energy_and_momenta_over_120_s(paper, paper_backend, seed):
    q0, v0 = random_state(paper.robot, seed, speed=0.3)
    sim = simulate_free(paper_backend, paper.robot.parameters(), q0, v0, duration=120.0, dt=0.01)
    h0, T0 = sim.h[0], sim.T[0]
    assert np.abs(sim.h - h0).max() <= 1e-10 * np.abs(h0).max()
    assert np.abs(sim.T - T0).max() <= 1e-10 * T0
    assert sim.metrics.max_step_error <= 1e-10
    # the motion is not trivial: the base turns and the arms swing
    assert np.ptp(sim.q[:, 2]) > 1e-3 and np.ptp(sim.q[:, 3:], axis=0).min() > 0.1


def test_momentum_is_conserved_under_arbitrary_joint_torques(paper, paper_backend, III_B):
    """PD tracking applies large, varying joint torques; the free-floating system keeps its momentum."""
    p = paper.robot.parameters()
    sim = simulate_plan(paper_backend, p, III_B, SimulationOptions(law="pd", kp=400.0, kd=5.0))
    scale = np.abs(np.asarray(paper_backend["momentum"](sim.q[0], np.r_[0, 0, 0, np.ones(6)], p)[0])).max()
    assert np.abs(sim.h - sim.h[0]).max() <= 1e-10 * scale
    assert sim.metrics.peak_torque[0] > 0


def test_the_III_B_plan_under_pd_control_is_reactionless_and_reaches_the_targets(paper, paper_backend, III_B):
    p = paper.robot.parameters()
    pd = simulate_plan(paper_backend, p, III_B, SimulationOptions(law="pd", kp=49.0, kd=16.0))
    assert pd.metrics.max_omega_base < 1e-5  # the paper: O(1e-6)
    # the README's 5.1e-6 (measured 5.05e-6), of the parts tested on their own (the dynamics
    # against Pinocchio, eq 13, the integrator, the metrics: test_oracles.py); other gains move
    # it well outside: kp 25 gives 9.7e-6, kd 0 7.2e-6
    assert pd.metrics.max_omega_base == pytest.approx(5.05e-6, rel=0.02)
    assert max(pd.metrics.ee_position_error) < 1e-3 and max(pd.metrics.ee_velocity_error) < 1e-3
    np.testing.assert_allclose(pd.x_h[-1][[0, 1, 3, 4]], [2.0, 1.5, 2.0, 0.5], atol=1e-3)
    assert pd.metrics.momentum_change[1] < 1e-10  # the paper's ReDySim: O(1e-7)
    ct = simulate_plan(paper_backend, p, III_B, SimulationOptions(law="computed_torque", kp=49.0, kd=16.0))
    assert ct.metrics.max_omega_base < 1e-12  # rounding: measured 1.8e-13 (README)
    assert max(ct.metrics.ee_position_error) < 1e-8


def test_hermite_reference_reproduces_a_quintic_exactly():
    t = np.array([0.0, 0.5, 1.5])
    f = lambda x: (x**5 - 2 * x**3 + x, 5 * x**4 - 6 * x**2 + 1, 20 * x**3 - 12 * x)
    x, v, a = (np.array(c)[:, None] for c in f(t))
    interval = np.array([0, 0, 1, 1])
    s = np.array([0.0, 0.3, 0.5, 1.0])
    times = t[interval] + s * (t[interval + 1] - t[interval])
    got = hermite(t, x, v, a, interval, s)
    for g, e in zip(got, f(times)):
        np.testing.assert_allclose(g.ravel(), e, atol=1e-12)


def test_segment_boundaries_with_a_velocity_jump_are_integrated_without_refining_everywhere(paper_backend):
    from rlplan.scenario import load_scenario

    s = load_scenario("paper:IV-C")
    p = s.robot.parameters()
    plan = plan_segments(paper_backend, p, s.q0, s.segments, s.planner)
    sim = simulate_plan(paper_backend, p, plan, SimulationOptions())
    assert sim.metrics.max_step_error <= 1e-10
    assert sim.substeps <= 4
    assert sim.metrics.max_omega_base < 1e-3  # the notes: O(1e-4) for 40 s stages under PD


def test_output_on_any_time_grid_matches_the_plan_grid_run(paper, paper_backend, III_B):
    """Requested times are integrated through, not interpolated: at plan points they agree
    with the plan-grid run, and the run's metrics are the same."""
    p = paper.robot.parameters()
    full = simulate_plan(paper_backend, p, III_B, SimulationOptions())
    times = np.array([0.0, 0.005, 1.2345, 30.0, 59.999, 100.0, 120.0])
    some = simulate_plan(paper_backend, p, III_B, SimulationOptions(), times=times)
    np.testing.assert_array_equal(some.t, times)
    for t in (0.0, 30.0, 100.0, 120.0):
        i, j = int(np.flatnonzero(full.t == t)[0]), int(np.flatnonzero(some.t == t)[0])
        np.testing.assert_allclose(some.q[j], full.q[i], atol=1e-9)
    assert some.metrics.max_omega_base == pytest.approx(full.metrics.max_omega_base, rel=1e-3)
    with pytest.raises(Exception, match="times must increase"):
        simulate_plan(paper_backend, p, III_B, SimulationOptions(), times=np.array([5.0, 1.0]))


def test_a_plan_ending_on_a_repeated_time_carries_the_last_state(paper, paper_backend):
    """A last segment that stops at its first steps ends the plan on a repeated time; the
    simulation's final row is the state there, not uninitialised memory (review finding)."""
    from dataclasses import replace as with_

    from rlplan.planner import SegmentSpec
    from rlplan.scenario import load_scenario

    s = load_scenario("paper:III-C")
    hold = SegmentSpec(s.segments[0].level, 1.0, s.segments[0].independent)
    plan = plan_segments(paper_backend, s.robot.parameters(), s.q0, (hold, s.segments[0]),
                         with_(s.planner, S_relative=1 - 1e-9))
    assert plan.status == "singular" and plan.stop.segment == 1
    sim = simulate_plan(paper_backend, s.robot.parameters(), plan, SimulationOptions())
    last_positive = int(np.flatnonzero(np.diff(plan.t) > 0)[-1]) + 1
    np.testing.assert_array_equal(sim.q[last_positive:], np.repeat(sim.q[last_positive : last_positive + 1], len(sim.t) - last_positive, 0))
    np.testing.assert_allclose(sim.q[-1], plan.q[-1], atol=1e-6)


def test_times_off_the_grid_by_rounding_are_the_grid_points(paper, paper_backend, III_B):
    """np.arange's 0.30000000000000004 is the plan's 0.3: no 1e-16 s interval, no runaway refinement."""
    p = paper.robot.parameters()
    times = np.arange(0.0, 10.0001, 0.1)
    some = simulate_plan(paper_backend, p, III_B, SimulationOptions(), times=times)
    grid = simulate_plan(paper_backend, p, III_B, SimulationOptions())
    assert some.substeps == grid.substeps and some.metrics.max_step_error <= 1e-10
    rows = np.searchsorted(grid.t, np.round(times, 9))
    np.testing.assert_allclose(some.q, grid.q[rows], atol=1e-12)


def test_map_columns_refuses_inputs_of_different_widths(paper_backend, III_B, paper):
    from rlplan.calls import map_columns

    q, v = III_B.q.T, III_B.qdot.T
    with pytest.raises(ValueError, match="columns"):
        map_columns(paper_backend, "observe", q[:, :300], v[:, :200], paper.robot.parameters())
    one = map_columns(paper_backend, "observe", q[:, :1], v[:, :300], paper.robot.parameters())
    assert one[0].shape[1] == 300  # a one-column input is a constant beside a varying one


def test_a_diverging_step_is_refined_and_a_run_that_still_diverges_says_so(paper, paper_backend):
    """Damping far beyond any step's stability limit (kd / inertia ~ 1e9 1/s): the first pass
    blows up, the refinement multiplies the steps by DIVERGED_FACTOR, and when that is not
    enough the simulator raises, naming the steps it tried, instead of returning non-finite states."""
    q0, v0 = random_state(paper.robot, 4, speed=0.3)
    options = SimulationOptions(law="pd", kp=0.0, kd=1e9, max_refinements=1)
    with pytest.raises(PlanError, match=f"diverged .* up to {DIVERGED_FACTOR} steps per plan interval"):
        simulate_free(paper_backend, paper.robot.parameters(), q0, v0, duration=0.1, dt=0.01, options=options)


def test_gains_too_stiff_for_any_step_budget_are_refused_before_the_memory_runs_out(paper, paper_backend, monkeypatch):
    """kp 1e9 on III-B would refine to 49 million steps (11 GB): the pass that would exceed
    MAX_STEPS is not started, and the error names the gains. The budget is lowered here so the
    refusal comes after the first refinement instead of the fourth."""
    import rlplan.simulator as simulator

    monkeypatch.setattr(simulator, "MAX_STEPS", 50_000)
    q0, v0 = random_state(paper.robot, 4, speed=0.3)
    started = []
    passed = simulator._pass

    def counted(backend, y0, t_nodes, m, *args, **kwargs):
        started.append(int(m.sum()))
        return passed(backend, y0, t_nodes, m, *args, **kwargs)

    monkeypatch.setattr(simulator, "_pass", counted)
    with pytest.raises(ScenarioError, match=r"control: the simulation would take 160,000 steps \(16 in a plan interval\), over its budget "
                                            r"of 50,000: the gains \(kp 0, kd 1e\+09\) are too stiff.*computed_torque"):
        simulate_free(paper_backend, paper.robot.parameters(), q0, v0, duration=100.0, dt=0.01,
                      options=SimulationOptions(law="pd", kp=0.0, kd=1e9))
    assert started == [10_000]  # the refused pass never ran
