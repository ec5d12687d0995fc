"""The optimal planner's contract: options are validated, a failed solve is a result that names
the binding constraints (never a bare exception), IPOPT obeys its time limit; and on III-C the
verified optimum is reactionless, collision-free, captures at the object's velocity and uses
less energy than the paper's strategies A, B and C."""

from __future__ import annotations

import time

import numpy as np
import pytest

from rlplan.errors import ScenarioError
from rlplan.optimal import OptimalOptions, optimize, plan_energy
from rlplan.scenario import load_scenario


@pytest.mark.parametrize("bad", [{"intervals": 2}, {"objective": "speed"}, {"clearance": -1.0}, {"S_margin": float("nan")}])
def test_invalid_options_name_the_field(bad):
    with pytest.raises(ScenarioError) as info:
        OptimalOptions(**bad)
    assert info.value.field.startswith("optimal.")


def test_an_infeasible_problem_returns_the_binding_constraints(paper_backend):
    """A clearance of 3 m from the object cannot be met while grasping it."""
    scenario = load_scenario("paper:III-C")
    started = time.perf_counter()
    result = optimize(scenario, paper_backend, OptimalOptions(intervals=8, final=15.0, clearance=3.0, max_time=8.0))
    assert time.perf_counter() - started < 30
    assert not result.success and result.plan is None
    names = [v.name for v in result.binding]
    assert "object clearance" in names or "capture position" in names
    assert "binding constraints" in result.describe()


def test_a_scenario_without_an_object_is_refused_before_solving(paper_backend):
    scenario = load_scenario("paper:III-C")
    from dataclasses import replace

    with pytest.raises(ScenarioError) as info:
        optimize(replace(scenario, object=None), paper_backend)
    assert info.value.field == "object"


@pytest.fixture(scope="module")
def iii_c_optimum(paper_backend):
    """The optimal plan of III-C warm-started from strategy C (12 intervals), with the strategies."""
    from rlplan.optimal import strategy_plan

    scenario = load_scenario("paper:III-C")
    strategies = {s: strategy_plan(s, scenario, paper_backend) for s in "ABC"}
    result = optimize(scenario, paper_backend, OptimalOptions(intervals=12, max_time=120.0), warm_start=strategies["C"],
                      warm_label="C")
    return scenario, strategies, result


def test_the_iii_c_optimum_is_verified_collision_free_and_captures_at_the_object_velocity(iii_c_optimum, paper_backend):
    scenario, _, result = iii_c_optimum
    assert result.success, result.describe()
    plan = result.plan
    assert plan.ok and np.max(plan.residual) < 1e-10  # reactionless at every output point
    assert np.max(np.abs(plan.qdot[:, 2])) < 1e-12  # the base does not turn
    obj = scenario.object
    for arm in range(2):
        np.testing.assert_allclose(plan.x_h[-1, 3 * arm : 3 * arm + 2], obj.grapple[arm], atol=1e-8)
        np.testing.assert_allclose(plan.xdot_h[-1, 3 * arm : 3 * arm + 2], obj.grapple_velocity(arm), atol=1e-8)
    from rlplan.collision import clearances

    assert clearances(plan, scenario, paper_backend).collision_free
    # S of the dependent block stays above the margin relative to its start, on the fine grid
    options = OptimalOptions()
    final = plan.segment == plan.segment.max()
    assert plan.S[~final].min() >= options.S_margin * plan.S[0] * (1 - 1e-6)


def test_the_iii_c_optimum_uses_less_energy_than_strategies_a_b_and_c(iii_c_optimum, paper_backend):
    scenario, strategies, result = iii_c_optimum
    p = scenario.robot.parameters()
    energies = {s: plan_energy(paper_backend, p, plan) for s, plan in strategies.items()}
    assert result.energy < min(energies.values()), (result.energy, energies)
    # the NLP's own energy integral agrees with the verified plan's (no collocation artefact)
    reference = plan_energy(paper_backend, p, strategies["C"])
    assert abs(result.cost * reference - result.energy) < 0.05 * result.energy


def test_the_iii_c_optimum_is_reactionless_in_simulation(iii_c_optimum, paper_backend):
    """Under computed torque the base stays still to integration accuracy (the PD figure is in
    the README: tracking error, not the plan, turns the base)."""
    from rlplan.simulator import SimulationOptions, simulate_plan

    scenario, _, result = iii_c_optimum
    sim = simulate_plan(paper_backend, scenario.robot.parameters(), result.plan, SimulationOptions(law="computed_torque"))
    assert sim.metrics.max_omega_base < 1e-10
