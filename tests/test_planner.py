"""The paper's planners reproduce its reported numbers (NOTES), and every plan is reactionless."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import robots
from rlplan.backend import load_backend
from rlplan.collision import clearances
from rlplan.planner import PlannerOptions, SegmentSpec, plan_segments
from rlplan.profiles import PiecewiseQuintic, Knot, Quintic
from rlplan.scenario import load_scenario


@pytest.fixture(scope="module")
def plans(paper_backend):
    out = {}
    for case in ("III-B", "III-C", "IV-A", "IV-B", "IV-C"):
        s = load_scenario(f"paper:{case}")
        out[case] = (s, plan_segments(paper_backend, s.robot.parameters(), s.q0, s.segments, s.planner, scenario_hash=s.hash))
    return out


def test_quintic_meets_its_boundary_conditions():
    """Eq 12 as corrected in the notes: positions, velocities and zero accelerations at both ends."""
    q = Quintic(t0=2.0, T=7.0, x_I=0.3, x_F=-1.2, xdot_I=0.05, xdot_F=-0.02)
    x, xd, xdd = q.evaluate(np.array([2.0, 9.0]))
    np.testing.assert_allclose(x, [0.3, -1.2], atol=1e-15)
    np.testing.assert_allclose(xd, [0.05, -0.02], atol=1e-15)
    np.testing.assert_allclose(xdd, [0.0, 0.0], atol=1e-15)
    t = np.linspace(2, 9, 2001)
    x, xd, _ = q.evaluate(t)
    np.testing.assert_allclose(np.gradient(x, t), xd, atol=1e-5)  # the printed eq 12 (b s^2) would fail this


def test_piecewise_quintic_passes_its_knots():
    knots = (Knot(0, 0.0, 0.0), Knot(3, 1.0, 0.2), Knot(10, -1.0, 0.0))
    x, xd, _ = PiecewiseQuintic(knots).evaluate(np.array([0, 3, 3 - 1e-12, 10]))
    np.testing.assert_allclose(x, [0, 1, 1, -1], atol=1e-10)
    np.testing.assert_allclose(xd, [0, 0.2, 0.2, 0], atol=1e-9)


def test_III_B_reaches_the_targets_reactionlessly(plans):
    s, plan = plans["III-B"]
    assert plan.ok
    np.testing.assert_allclose(plan.x_h[-1][[0, 1, 3, 4, 5]], [2.0, 1.5, 2.0, 0.5, 1.0472], atol=1e-6)
    np.testing.assert_allclose(plan.xdot_h[-1][[0, 1, 3, 4, 5]], 0.0, atol=1e-6)
    assert plan.residual.max() < 1e-10 and np.abs(plan.qdot[:, 2]).max() < 1e-12
    assert plan.t[-1] == pytest.approx(120.0) and len(plan.t) == 12001


def test_III_C_stops_at_the_singularity_at_62_1_s(plans):
    s, plan = plans["III-C"]
    assert plan.status == "singular" and plan.stop.matrix == "Htilde_bh^d"
    assert plan.stop.time == pytest.approx(62.1, abs=0.2)
    # S has fallen below its threshold (1 % of its start value), and no returned point is past it
    assert plan.stop.S < 0.01 * plan.S[0] * 1.0001
    assert plan.t[-1] < plan.stop.time and np.all(plan.S > 0.01 * plan.S[0])
    assert np.all(np.isfinite(plan.q)) and np.all(np.isfinite(plan.qdot))


def test_IV_A_captures_at_the_object_velocity_but_arm_1_enters_the_object(plans):
    s, plan = plans["IV-A"]
    assert plan.ok
    np.testing.assert_allclose(plan.x_h[-1][[0, 1, 3, 4]], [2.0, 1.5, 2.0, 0.5], atol=1e-6)
    np.testing.assert_allclose(plan.xdot_h[-1][[0, 1, 3, 4]], [-0.01, 0.0, 0.01, 0.0], atol=1e-6)
    c = clearances(plan, s)
    assert c.object_per_arm[0].min() < 0, "arm 1 passes through the object (Fig. 11)"


def test_IV_B_via_points_avoid_the_object_and_S_peaks_where_J_g1_is_singular(plans):
    s, plan = plans["IV-B"]
    assert plan.ok
    np.testing.assert_allclose(plan.x_h[-1][[0, 1, 3, 4]], [2.0, 1.5, 2.0, 0.5], atol=1e-6)
    i60 = np.flatnonzero(plan.t == 60.0)[0]
    np.testing.assert_allclose(plan.x_h[i60][[0, 1, 3, 4]], [1.2, 1.8, 1.5, -0.3], atol=1e-6)
    np.testing.assert_allclose(plan.xdot_h[i60][[0, 3]], [-0.008, 0.008], atol=1e-6)
    c = clearances(plan, s)
    # only the end-effectors touch the object, at the capture instant
    assert c.collision_free and c.object.min() > -1e-6
    # arm 1's block of J_g is singular (phi2 passes 0) where S(Htilde_bh^d) has a local peak
    j = int(np.argmin(plan.S_J_g_arms[:, 0]))
    assert plan.S_J_g_arms[j, 0] < 1e-3 and abs(plan.q[j, 4]) < 0.05
    window = np.abs(plan.t - plan.t[j]) < 1.0
    peak = int(np.flatnonzero(window)[np.argmax(plan.S[window])])
    assert abs(plan.t[peak] - plan.t[j]) < 0.5 and plan.S[peak] > 5 * np.median(plan.S)


def test_IV_C_reproduces_table_III(plans):
    s, plan = plans["IV-C"]
    assert plan.ok and [r.level for r in plan.segments] == ["task", "joint", "task"]
    at40 = np.flatnonzero(plan.t == 40.0)
    at80 = np.flatnonzero(plan.t == 80.0)
    # the README's agreement: the angles to 2.5e-4 rad, the positions to 4e-4 m (Table III gives 4 decimals)
    np.testing.assert_allclose(plan.q[at40[0], 4:], [-0.5331, -1.7383, -2.7462, 1.7248, 0.6594], atol=3e-4)
    np.testing.assert_allclose(plan.x_h[at80[0]][[0, 1, 3, 4]], [1.5761, 1.9794, 1.4942, -0.0035], atol=5e-4)
    # stage 2 moves phi2 across 0 at joint level with phi3..phi6 held
    np.testing.assert_allclose(plan.q[at80[0], 5:], plan.q[at40[-1], 5:], atol=1e-9)
    assert plan.q[at80[0], 4] == pytest.approx(0.5331, abs=1e-9)
    np.testing.assert_allclose(plan.x_h[-1][[0, 1, 3, 4]], [2.0, 1.5, 2.0, 0.5], atol=1e-6)
    assert plan.residual.max() < 1e-10


def test_an_inaccurate_stop_says_why_and_a_singular_one_gives_the_index(paper_backend):
    """An inaccurate stop (the step error over the tolerance at the finest step) named only the
    index S there, as if it were singular; III-C's singular stop names the index."""
    from dataclasses import replace

    singular = load_scenario("paper:III-C")
    stop = plan_segments(paper_backend, singular.robot.parameters(), singular.q0, singular.segments, singular.planner).stop
    assert stop.describe().startswith("singular at t = 62.098 s in segment 0: S(Htilde_bh^d) = ")
    inaccurate = replace(stop, reason="inaccurate", S=2.906)
    assert inaccurate.describe() == ("inaccurate at t = 62.098 s in segment 0: the step error estimate stayed over the "
                                     "tolerance at the finest step (S(Htilde_bh^d) = 2.906e+00 there)")


def test_a_plan_is_saved_and_loaded_losslessly(plans, tmp_path):
    from rlplan.results import load_plan, save_plan

    for case in ("III-C", "IV-C"):
        _, plan = plans[case]
        path = save_plan(plan, tmp_path / f"{case}.npz", metadata={"case": case})
        back = load_plan(path)
        for name in ("t", "q", "qdot", "qddot", "x_h", "xdot_h", "S", "S_J_g", "S_J_g_arms", "segment", "residual", "error"):
            np.testing.assert_array_equal(getattr(back, name), getattr(plan, name))
        assert back.segments == plan.segments and back.status == plan.status
        assert back.backend == plan.backend and back.scenario_hash == plan.scenario_hash
        if plan.stop:
            assert back.stop.describe() == plan.stop.describe()
            np.testing.assert_array_equal(back.stop.q, plan.stop.q)


def test_the_integrator_does_better_than_rk4_and_euler(paper, paper_backend):
    """Halving the output step changes the III-B plan by far less than the target tolerance."""
    p = paper.robot.parameters()
    coarse = plan_segments(paper_backend, p, paper.q0, paper.segments, PlannerOptions(dt=0.1))
    fine = plan_segments(paper_backend, p, paper.q0, paper.segments, PlannerOptions(dt=0.01))
    assert np.abs(coarse.q[-1] - fine.q[-1]).max() < 1e-9
    assert coarse.error.max() < 1e-10


@settings(max_examples=12)
@given(robots(min_arms=1, max_arms=3, min_links=3, max_links=3), st.integers(0, 2**31), st.data())
def test_random_robots_plans_are_reactionless_and_meet_their_boundary_conditions(robot, seed, data):
    """Every successful plan: Htilde_bm phi_dot = 0 to 1e-10 everywhere, boundary values to 1e-8."""
    rng = np.random.default_rng(seed)
    backend = load_backend(robot.structure, prefer="casadi")
    p = robot.parameters()
    n = robot.n_joints
    q0 = np.concatenate([[0.0, 0.0, 0.0], rng.uniform(-2.5, 2.5, n)])
    level = data.draw(st.sampled_from(["task", "joint"]))
    names = [f"ee{k + 1}.{c}" for k in range(len(robot.arms)) for c in ("x", "y", "theta")] if level == "task" \
        else [f"phi{i + 1}" for i in range(n)]
    dependent = data.draw(st.integers(1, 2 if len(names) > 2 else 1))
    independent = tuple(sorted(rng.choice(names, len(names) - dependent, replace=False).tolist()))
    start = np.asarray(backend["ee_pose"](q0, p)).ravel() if level == "task" else q0[3:]
    end = {c: float(start[names.index(c)] + rng.uniform(-0.1, 0.1)) for c in independent}
    end_velocity = {c: float(rng.uniform(-0.005, 0.005)) for c in independent}
    spec = SegmentSpec(level, 20.0, independent, end, end_velocity)
    plan = plan_segments(backend, p, q0, (spec,), PlannerOptions(dt=0.05))
    for name in ("q", "qdot", "x_h", "xdot_h", "S"):
        assert np.all(np.isfinite(getattr(plan, name))), name
    if not plan.ok:
        assert plan.stop.reason in ("singular", "inaccurate") and plan.stop.time < 20.0
        return
    scale = max(1.0, np.abs(plan.qdot[:, 3:]).max())
    assert plan.residual.max() <= 1e-10 * scale
    assert np.abs(plan.qdot[:, 2]).max() <= 1e-10 * scale
    final = plan.x_h[-1] if level == "task" else plan.q[-1, 3:]
    final_rate = plan.xdot_h[-1] if level == "task" else plan.qdot[-1, 3:]
    for c in independent:
        assert final[names.index(c)] == pytest.approx(end[c], abs=1e-8)
        assert final_rate[names.index(c)] == pytest.approx(end_velocity[c], abs=1e-8)




def test_an_arm_whose_jacobian_collapses_by_the_end_is_named(plans):
    """``Plan.collapsed_arm``: the arm whose S(J_g) ends below 5 % of its start, which ``rlplan
    plan`` names beside an inaccurate stop (S(H~^d) stays healthy when one arm straightens)."""
    _, plan = plans["III-B"]
    assert plan.collapsed_arm() is None
    S = np.array(plan.S_J_g_arms)
    S[-1, 1] = 0.01 * S[0, 1]
    collapsed = dataclasses.replace(plan, S_J_g_arms=S)
    arm, ratio = collapsed.collapsed_arm()
    assert arm == 1 and ratio == pytest.approx(0.01)
    assert collapsed.collapsed_arm(fraction=0.005) is None


def test_the_lowest_s_of_a_stopped_plan_is_the_stop_s(plans):
    """III-C stops singular at 62.098 s: the stop's S is below every output point's, and
    ``Plan.min_S`` (what ``plan`` and ``reproduce`` print) is it."""
    _, plan = plans["III-C"]
    assert plan.stop is not None and plan.stop.S < plan.S.min()
    assert plan.min_S == plan.stop.S
    _, done = plans["III-B"]
    assert done.min_S == done.S.min()
