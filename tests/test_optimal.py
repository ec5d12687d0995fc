"""The optimal planner's contract: options are validated, a failed solve is a result that names
the binding constraints (never a bare exception), and IPOPT obeys its time limit."""

from __future__ import annotations

import time

import pytest

from rlplan.errors import ScenarioError
from rlplan.optimal import OptimalOptions, optimize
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
