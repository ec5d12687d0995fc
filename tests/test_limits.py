"""Joint-rate and torque limits: declared per link in the scenario, reported for every plan and
simulation, and held by the optimal planner on the verified plan's fine grid."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rlplan.errors import ScenarioError
from rlplan.limits import joint_shares, limit_use, plan_torques
from rlplan.scenario import load_scenario

JOINTS = 6


def _limited(case: str, **limits) -> object:
    """The paper's case with every link given the same limits (max_rate=..., max_torque=...)."""
    overrides = tuple(f"robot.arms[{a}].links[{i}].{name}={value}" for a in range(2) for i in range(3) for name, value in limits.items())
    return load_scenario(f"paper:{case}", overrides=overrides)


def test_links_declare_limits_and_default_to_none():
    plain = load_scenario("paper:III-B")
    assert np.all(np.isinf(plain.robot.rate_limits())) and np.all(np.isinf(plain.robot.torque_limits()))
    s = load_scenario("paper:III-B", overrides=("robot.arms[1].links[2].max_torque=0.5", "robot.arms[0].links[1].max_rate=0.1"))
    rate, torque = s.robot.rate_limits(), s.robot.torque_limits()
    assert rate[1] == 0.1 and np.isinf(np.delete(rate, 1)).all()
    assert torque[5] == 0.5 and np.isinf(torque[:5]).all()
    assert s.robot.joint_labels()[5] == "arm2 joint 3"
    assert s.hash != plain.hash  # a limit is part of the scenario


@pytest.mark.parametrize("value, reason", [("-0.1", "positive"), ("0", "positive"), ('"fast"', "number"), ("inf", "finite")])
def test_a_bad_limit_is_refused_by_its_path(value, reason):
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper:III-B", overrides=(f"robot.arms[1].links[0].max_rate={value}",))
    assert info.value.field == "robot.arms[1].links[0].max_rate"
    assert reason in str(info.value)


def test_the_worst_share_names_the_joint_and_the_time():
    t = np.array([0.0, 1.0, 2.0])
    values = np.array([[0.0, 0.1, 5.0], [0.0, -0.3, 9.0], [0.0, 0.2, 1.0]])
    limits = np.array([1.0, 0.25, math.inf])  # the third joint, fastest, has no limit
    use = limit_use("joint rate", limits, t, values, ("a", "b", "c"))
    assert (use.joint, use.time, use.value, use.limit) == ("b", 1.0, 0.3, 0.25)
    assert use.share == pytest.approx(1.2) and use.exceeded
    assert "b at t = 1.0 s" in use.describe() and "120.0%" in use.describe()
    np.testing.assert_allclose(joint_shares(limits, values), [0.0, 1.2, 0.0])
    assert limit_use("joint torque", np.full(3, math.inf), t, values, ("a", "b", "c")) is None
    with pytest.raises(ValueError):
        limit_use("joint speed", limits, t, values, ("a", "b", "c"))


def test_plans_and_simulations_report_the_shares_of_their_limits(paper_backend):
    from rlplan.pipeline import run_scenario, summary

    s = _limited("III-B", max_rate=0.02, max_torque=0.01)
    run = run_scenario(s, paper_backend)
    row = summary(run)
    rates = np.abs(run.plan.qdot[:, 3:]).max()
    assert row["plan_joint_rate_limit_share"] == pytest.approx(rates / 0.02, rel=1e-12)
    assert row["sim_joint_torque_limit_share"] == pytest.approx(np.abs(run.sim.tau).max() / 0.01, rel=1e-12)
    assert "plan_joint_rate_limit_share" not in summary(run_scenario(load_scenario("paper:III-B"), paper_backend, simulate=False))


def test_the_nlp_limit_rows_are_the_rates_and_torques_over_their_limits(paper_backend):
    """At the interval's end the independent rate rows are the next node's rates (RK4 is exact
    for linear accelerations), and the torque rows the inverse dynamics there over the limits."""
    from rlplan.optimal import OptimalOptions, _parameters, _transcription

    s = _limited("III-C", max_rate=0.2, max_torque=0.05)
    t = _transcription(s.robot.structure)
    dependent, rng = 0, np.random.default_rng(4)
    P = _parameters(s, OptimalOptions(), dependent, 10.0, 1.0, np.ones(JOINTS), 1.0)
    y = np.concatenate([s.q0[3:] + rng.uniform(-0.2, 0.2, JOINTS), rng.uniform(-0.02, 0.02, JOINTS)])
    y[JOINTS + dependent] = 0.0
    a0, a1 = rng.uniform(-1e-3, 1e-3, JOINTS), rng.uniform(-1e-3, 1e-3, JOINTS)
    a0[dependent] = a1[dependent] = 0.0
    out = t.interval(y, a0, a1, P, a0)  # the same accelerations before: no jerk jump (the limits do not depend on it)
    y_next, rows = np.asarray(out[0]).ravel(), np.asarray(out[5]).ravel()
    kinds = t.interval_limits
    end = [r for r, (quantity, joint, s_) in enumerate(kinds) if quantity == "rate" and s_ == 1.0 and joint >= 0]
    expected = y_next[JOINTS:] / 0.2
    expected[dependent] = 0.0
    np.testing.assert_allclose(rows[end], expected, rtol=1e-12, atol=1e-15)
    torque = [r for r, (quantity, _, s_) in enumerate(kinds) if quantity == "torque" and s_ == 0.5]
    assert len(torque) == JOINTS and len(rows) == len(kinds)


def test_a_violated_limit_row_is_reported_in_its_own_unit():
    from rlplan.optimal import OptimalOptions, _binding, _bounds, _nlp, _parameters

    s = _limited("III-C", max_rate=0.2)
    nlp = _nlp(s.robot.structure, 6, 1, pd=False, limits=True)
    P = _parameters(s, OptimalOptions(intervals=6), 0, 20.0, 1.0, np.ones(JOINTS), 1.0)
    lbg, ubg = _bounds(nlp, OptimalOptions(intervals=6))
    g = np.clip(np.zeros_like(lbg), lbg, ubg)
    a = nlp.rows["limits"][0]
    g[a + 1] = 1.5  # phi2's rate at the first rate point: half a limit over
    (violation,) = _binding(nlp, g, lbg, ubg, 20.0 * np.arange(7), P)
    assert violation.name == "joint-rate limit (phi2, rad/s)"
    assert violation.worst == pytest.approx(0.1) and violation.where == "t = 2.5 s"


def test_a_plan_over_a_limit_is_solved_again_with_only_that_bound_lowered():
    from rlplan.optimal import LIMIT_MARGIN, OptimalOptions, _limits_tightened, _parameters, _unpack

    s = _limited("III-C", max_rate=0.1, max_torque=0.01)
    P = _parameters(s, OptimalOptions(), 0, 10.0, 1.0, np.ones(JOINTS), 1.0)

    class Plan:  # the verified plan's rates: joint 3 at 103 % of its limit, the rest within
        qdot = np.zeros((5, 3 + JOINTS))

    Plan.qdot[2, 3 + 2] = -0.103
    tau = np.full((5, JOINTS), 0.005)
    tightened = _unpack(_limits_tightened(P, s.robot, Plan, tau), s.robot.structure)
    before = _unpack(P, s.robot.structure)
    expected = before["rate_scale"].copy()
    expected[2] *= 1.03 * (1 + LIMIT_MARGIN)
    np.testing.assert_allclose(tightened["rate_scale"], expected, rtol=1e-12)
    np.testing.assert_array_equal(tightened["torque_scale"], before["torque_scale"])
    rest = [name for name in before if name not in ("rate_scale",)]
    assert all(np.array_equal(tightened[name], before[name]) for name in rest)


@pytest.mark.parametrize("limits, quantity", [({"max_torque": 0.01}, "joint torque"), ({"max_rate": 0.07}, "joint rate")])
def test_the_optimal_plan_keeps_within_the_limits_on_the_fine_grid(paper_backend, limits, quantity):
    """Without limits the III-C optimum asks 0.0145 N m and 0.083 rad/s of its joints (README):
    both limits bind, and the verified plan keeps within them everywhere, under PD still."""
    from rlplan.optimal import OptimalOptions, optimize, strategy_plan

    s = _limited("III-C", **limits)
    result = optimize(s, paper_backend, OptimalOptions(), warm_start=strategy_plan("C", s, paper_backend), warm_label="C")
    assert result.success, result.describe()
    plan = result.plan
    limit = next(iter(limits.values()))
    values = plan_torques(paper_backend, s.robot.parameters(), plan) if quantity == "joint torque" else plan.qdot[:, 3:]
    assert np.abs(values).max() <= limit
    (use,) = [u for u in result.limits if u.quantity == quantity]
    assert use.share == pytest.approx(np.abs(values).max() / limit, rel=1e-12)
    assert use.share > 0.95  # it binds
    assert result.pd_max_omega_base <= 1e-5
    assert quantity in result.describe()
