"""The optimal planner's contract: options are validated, a failed solve is a result that names
the binding constraints (never a bare exception), IPOPT obeys its time limit; and on III-C the
verified optimum is reactionless, collision-free, captures at the object's velocity and uses
less energy than the paper's strategies A, B and C."""

from __future__ import annotations

import dataclasses
import time
import tomllib
from importlib import resources

import numpy as np
import pytest

from rlplan.errors import ScenarioError
from rlplan.optimal import OptimalOptions, optimize, plan_energy
from rlplan.scenario import OPTIMAL_KEYS, build_scenario, load_scenario, optimal_options, optimal_table

PAPER_TEXT = resources.files("rlplan.data").joinpath("paper.toml").read_text(encoding="utf-8")


@pytest.mark.parametrize("bad", [{"intervals": 2}, {"objective": "speed"}, {"clearance": -1.0}, {"S_margin": float("nan")},
                                 {"jerk_weight": -1.0}, {"pd_base_rate": 0.0}, {"pd_base_rate": "1e-5"},
                                 {"mu_strategy": "probing"}, {"max_time": 0.0}, {"tolerance": 0.0},
                                 {"mu_init": 0.0}, {"mu_init": "0.01"}, {"capture_angular_velocity": (1, 1)},
                                 {"capture_angular_velocity": "1"}, {"capture_angular_velocity": (True,)},
                                 {"capture_angular_velocity": (-1,)}, {"orientation": {True: 0.5}}, {"orientation": {-1: 0.5}}])
def test_invalid_options_name_the_field(bad):
    with pytest.raises(ScenarioError) as info:
        OptimalOptions(**bad)
    assert info.value.field.startswith("optimal.")


def test_a_scenario_s_optimal_table_sets_the_options():
    """The ``[optimal]`` table's keys are OptimalOptions' fields, arms numbered from 1 (ee1) as on
    the command line; ``pd_base_rate = false`` imposes none. Written back (``optimal_table``, a
    plan file's record) and read again, the options are the same."""
    assert load_scenario("paper:III-C").optimal == OptimalOptions()
    table = ("optimal.intervals=10", "optimal.clearance=0.08", "optimal.pd_base_rate=false", "optimal.objective='kinetic'",
             "optimal.orientation={1=0.25}", "optimal.capture_angular_velocity=[2]", "optimal.keep_J_sign=true",
             "optimal.final=24", "optimal.quick_start=false")
    options = load_scenario("paper:III-C", overrides=table).optimal
    assert options == OptimalOptions(intervals=10, clearance=0.08, pd_base_rate=None, objective="kinetic", orientation={0: 0.25},
                                     capture_angular_velocity=(1,), keep_J_sign=True, final=24.0, quick_start=False)
    assert optimal_options(optimal_table(options), (3, 3)) == options
    # every field has its key (but verbose, a run's choice): a new option cannot be missed here
    assert OPTIMAL_KEYS == {f.name for f in dataclasses.fields(OptimalOptions)} - {"verbose"}
    assert optimal_table(options)["pd_base_rate"] is False and optimal_table(options)["capture_angular_velocity"] == [2]
    # false is "none" for every option that may be None: a case can set a top-level value back
    reset = load_scenario("paper:III-C", overrides=("optimal.final=24", "optimal.J_margin_path=0.1", "optimal.final=false",
                                                    "optimal.J_margin_path=false")).optimal
    assert reset.final is None and reset.J_margin_path is None


def test_a_robot_with_no_task_rate_to_spare_still_loads():
    """Two 2-link arms: a reactionless plan prescribing both hands' translations has no task
    rate left for a hand's angle (3 - 1 - 4 < 0), which matters only when one is asked for."""
    document = tomllib.loads(PAPER_TEXT)
    for arm in document["robot"]["arms"]:
        arm["links"] = arm["links"][:2]
    segment = {"level": "joint", "duration": 10.0, "independent": ["phi2", "phi3", "phi4"], "end": {"phi2": 0.5}}
    resolved = {"robot": document["robot"], "start": {"base": [0.0, 0.0, 0.0], "joints": [1.2, -0.6, -1.2, 0.6]},
                "segments": [segment]}
    assert build_scenario(resolved).optimal == OptimalOptions()
    with pytest.raises(ScenarioError, match="cannot all turn") as info:
        build_scenario({**resolved, "optimal": {"capture_angular_velocity": [1]}})
    assert info.value.field == "optimal.capture_angular_velocity"


@pytest.mark.parametrize("override, field", [
    ("optimal.intervals=2", "optimal.intervals"), ("optimal.margin=0.1", "optimal.margin"),
    ("optimal.verbose=true", "optimal.verbose"), ("optimal.clearance=-0.1", "optimal.clearance"),
    ("optimal.clearance='far'", "optimal.clearance"), ("optimal.pd_base_rate=true", "optimal.pd_base_rate"),
    ("optimal.keep_J_sign=1", "optimal.keep_J_sign"), ("optimal.quick_start='no'", "optimal.quick_start"),
    ("optimal.orientation={3=0.1}", "optimal.orientation.3"),
    ("optimal.orientation=0.1", "optimal.orientation"), ("optimal.orientation={1='up'}", "optimal.orientation.1"),
    ("optimal.capture_angular_velocity=[0]", "optimal.capture_angular_velocity[0]"),
    ("optimal.capture_angular_velocity=[true]", "optimal.capture_angular_velocity[0]"),
    ("optimal.capture_angular_velocity=2", "optimal.capture_angular_velocity"),
    ("optimal.capture_angular_velocity=[2, 2]", "optimal.capture_angular_velocity"),
    ("optimal.capture_angular_velocity=['2']", "optimal.capture_angular_velocity[0]"),
    ("optimal.orientation={1=0.1, 01=0.2}", "optimal.orientation.01"), ("optimal.final=true", "optimal.final"),
    ("optimal.tolerance=0", "optimal.tolerance"),
    # the redundancy allows one turning hand on the paper's robot
    ("optimal.capture_angular_velocity=[1, 2]", "optimal.capture_angular_velocity"),
    ("optimal=3", "optimal")])
def test_a_bad_optimal_table_is_refused_when_the_scenario_is_read(override, field):
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper:III-C", overrides=(override,))
    assert info.value.field == field


def test_optimize_without_options_takes_the_scenario_s():
    """``final`` is checked against the intervals when solving (a flag may set them): 7 s is not
    a whole number of III-C's 10 s intervals, and the error shows the table's value was used.
    Beyond the duration it is refused when the scenario is read."""
    scenario = load_scenario("paper:III-C", overrides=("optimal.final=7",))
    with pytest.raises(ScenarioError, match="got 7.0") as info:
        optimize(scenario)
    assert info.value.field == "optimal.final"
    with pytest.raises(ScenarioError, match=r"optimal.final: must be shorter than the duration \(120 s\), got 130.0"):
        load_scenario("paper:III-C", overrides=("optimal.final=130",))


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


#: the solves a start from a plan makes when no quick solve is kept (``quick_start``): the tests of
#: the re-solves after the first force them on that path
EXACT_PATH = OptimalOptions(intervals=12, max_time=120.0, quick_start=False)


@pytest.fixture(scope="module")
def iii_c_optimum(paper_backend):
    """The optimal plan of III-C warm-started from strategy C (12 intervals), with the strategies."""
    from rlplan.optimal import strategy_plan

    scenario = load_scenario("paper:III-C")
    strategies = {s: strategy_plan(s, scenario, paper_backend) for s in "ABC"}
    result = optimize(scenario, paper_backend, OptimalOptions(intervals=12, max_time=120.0), warm_start=strategies["C"],
                      warm_label="C")
    return scenario, strategies, result


@pytest.fixture(scope="module")
def iii_c_exact(iii_c_optimum, paper_backend):
    """III-C from strategy C without the quick solve: the solves with the exact Hessian from IPOPT's 0.1."""
    scenario, strategies, _ = iii_c_optimum
    return optimize(scenario, paper_backend, EXACT_PATH, warm_start=strategies["C"], warm_label="C")


def test_from_strategy_c_the_quick_solve_is_kept_at_the_exact_paths_optimum(iii_c_optimum, iii_c_exact):
    """From strategy C the quick first solve (IPOPT's barrier from 1e-4, the clearance rows'
    curvature left out of the Hessian) ends at the optimum the exact path reaches from 0.1, in
    fewer iterations (67 against 112 measured), and its verified plan meets every target: it is
    the answer, with no re-solve. The two stop within IPOPT's tolerance of one optimum, not at
    one point: measured 1.5e-6 apart in energy and cost, 6.9e-5 rad in the nodes' angles."""
    _, _, quick = iii_c_optimum
    exact = iii_c_exact
    assert quick.quick == "kept" and quick.refinements == 0 and "the quick solve" in quick.describe()
    assert exact.quick == "" and exact.success and "quick" not in exact.describe()
    assert quick.energy == pytest.approx(exact.energy, rel=1e-5) and quick.cost == pytest.approx(exact.cost, rel=1e-5)
    np.testing.assert_allclose(quick.phi, exact.phi, rtol=0, atol=3e-4)
    assert quick.iterations < exact.iterations


def test_a_quick_solve_that_misses_a_target_is_set_aside_for_the_exact_path(iii_c_optimum, iii_c_exact, paper_backend, monkeypatch):
    """A quick solve whose plan is reported over the PD target is set aside: the answer is the
    exact path's from the same start, bit for bit, and the quick solve's iterations are
    counted in the result's."""
    import re

    import rlplan.optimal as optimal

    scenario, strategies, _ = iii_c_optimum
    real_rate, rates = optimal.pd_base_rate, []

    def first_too_fast(backend, scenario, plan):
        rates.append(real_rate(backend, scenario, plan))
        return 2e-5 if len(rates) == 1 else rates[-1]

    real_solver, settings = optimal._solver, []

    def solver(nlp, max_time, tolerance, verbose, refine=False, mu_strategy="monotone", mu_init=0.1, fixed=(), max_iter=3000,
               thread=0, clearance_curvature=True):
        settings.append((max_time, mu_init, max_iter, clearance_curvature, refine))
        return real_solver(nlp, max_time, tolerance, verbose, refine, mu_strategy, mu_init, fixed, max_iter, thread,
                           clearance_curvature=clearance_curvature)

    monkeypatch.setattr(optimal, "pd_base_rate", first_too_fast)
    monkeypatch.setattr(optimal, "_solver", solver)
    result = optimize(scenario, paper_backend, OptimalOptions(intervals=12, max_time=120.0), warm_start=strategies["C"], warm_label="C")
    exact = iii_c_exact
    # the quick solve: IPOPT's barrier from QUICK_MU, its caps, the Hessian without the clearance
    # rows' curvature; then the exact path's first solve, as with quick_start off
    assert settings[0] == (120.0 * optimal.QUICK_TIME, optimal.QUICK_MU, optimal.QUICK_ITERATIONS, False, False)
    assert settings[1] == (120.0, 0.1, 3000, True, False) and all(s[3] for s in settings[1:])
    assert result.success and result.quick.startswith("set aside: ") and "PD max |ω_b| 2e-05" in result.quick, result.quick
    assert "after a quick solve set aside" in result.describe()
    np.testing.assert_array_equal(result.phi, exact.phi)
    assert (result.energy, result.refinements, result.pd_max_omega_base) == (exact.energy, exact.refinements, exact.pd_max_omega_base)
    quick_iterations = int(re.search(r"(\d+) iterations", result.quick).group(1))
    assert quick_iterations > 0 and result.iterations == exact.iterations + quick_iterations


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


def test_the_iii_c_optimum_keeps_the_base_still_under_pd(iii_c_optimum, paper_backend):
    """The issue's figure: under the paper's PD law (eq 13, gains 49/16) the base turns at most
    1e-5 rad/s, and the result reports that simulation's figure."""
    from rlplan.simulator import SimulationOptions, simulate_plan

    scenario, _, result = iii_c_optimum
    control = scenario.control
    assert (control.law, control.kp, control.kd) == ("pd", 49.0, 16.0)
    sim = simulate_plan(paper_backend, scenario.robot.parameters(), result.plan,
                        SimulationOptions(law="pd", kp=control.kp, kd=control.kd))
    assert sim.metrics.max_omega_base <= 1e-5
    assert sim.metrics.tracking_error > 1e-5  # PD lags (it is not computed torque in disguise)
    assert result.pd_max_omega_base == pytest.approx(sim.metrics.max_omega_base, rel=1e-9)
    assert "under PD max |ω_b|" in result.describe()


def test_the_verified_plan_is_the_nlps_own_path(iii_c_optimum):
    """The NLP's accelerations are linear between nodes, so its independent joints are cubics
    there, which the verified plan's quintic splines reproduce; and the arms start from rest
    without an acceleration (no torque step for PD to chase)."""
    scenario, _, result = iii_c_optimum
    plan = result.plan
    dependent = int(result.dependent[3:]) - 1
    independent = [i for i in range(plan.q.shape[1] - 3) if i != dependent]
    joint_level = result.node_times <= plan.t[plan.segment == 0][-1] + 1e-9
    rows = [int(np.argmin(np.abs(plan.t - t))) for t in result.node_times[joint_level]]
    np.testing.assert_allclose(plan.q[rows][:, 3:][:, independent], result.phi[joint_level][:, independent], atol=1e-9)
    np.testing.assert_allclose(plan.qdot[rows][:, 3:][:, independent], result.phi_dot[joint_level][:, independent], atol=1e-9)
    assert np.abs(result.phi_ddot[0]).max() == 0.0 and np.abs(plan.qddot[0]).max() < 1e-12


def test_a_neighbouring_case_starts_from_the_optimum_and_converges_in_a_few_iterations(iii_c_optimum, iii_c_exact, paper_backend):
    """A trade study's next case (the object spinning 5 % faster) warm-started from III-C's
    optimum: it is solved, verified and PD-tracked like any other, in a fraction of the
    iterations the exact path from strategy C took (14 against 112 when measured; the quick
    solve took 67)."""
    scenario, _, result = iii_c_optimum
    faster = load_scenario("paper:III-C", overrides=("object.spin_rate=0.021",))
    near = optimize(faster, paper_backend, OptimalOptions(intervals=12, max_time=120.0), warm_start=result, warm_label="III-C")
    assert near.success and near.warm_start == "III-C", near.describe()
    assert near.iterations < iii_c_exact.iterations / 4 and near.quick == ""  # no quick solve from an optimum
    for arm in range(2):  # the faster object's grapple velocity, not III-C's
        np.testing.assert_allclose(near.plan.xdot_h[-1, 3 * arm : 3 * arm + 2], faster.object.grapple_velocity(arm), atol=1e-8)
    assert not np.allclose(faster.object.grapple_velocity(0), scenario.object.grapple_velocity(0))
    assert near.pd_max_omega_base <= 1e-5
    with pytest.raises(ScenarioError) as info:
        optimize(faster, paper_backend, OptimalOptions(intervals=8), warm_start=result)
    assert info.value.field == "warm_start" and "12 intervals" in str(info.value)


def test_optimisations_run_in_threads_give_each_the_serial_result(iii_c_optimum, paper_backend):
    """Two trade-study cases optimised at once on two threads, as a thread pool runs them: each
    is bitwise the case optimised alone. One IPOPT solver shared by two threads crashed the
    process (a segmentation fault), so every thread solves with its own."""
    from concurrent.futures import ThreadPoolExecutor

    _, _, result = iii_c_optimum
    options = OptimalOptions(intervals=12, max_time=120.0)

    def run(spin):
        case = load_scenario("paper:III-C", overrides=(f"object.spin_rate={spin}",))
        return optimize(case, paper_backend, options, warm_start=result, warm_label="III-C")

    spins = (0.021, 0.019)
    serial = [run(spin) for spin in spins]  # first: the threads then find the solvers made
    with ThreadPoolExecutor(max_workers=2) as pool:
        threaded = list(pool.map(run, spins))
    for at_once, alone in zip(threaded, serial):
        assert at_once.success and alone.success, at_once.describe()
        assert (at_once.iterations, at_once.status) == (alone.iterations, alone.status)
        np.testing.assert_array_equal(at_once.optimum.phi, alone.optimum.phi)
        assert at_once.energy == alone.energy


def test_the_iii_c_optimum_is_reached_from_strategy_b(iii_c_optimum, paper_backend):
    """A start from strategy B, feasible at 18 times the optimum's energy. On the exact path its
    first solve's plan collides between the NLP's points, and the refinements (which start from
    the previous solve's multipliers) end clear, at another optimum (before they did, the first
    refinement ran to the time limit and the start from B failed). The quick solve reaches C's
    optimum from B (71 iterations, 1.99 s measured) and is kept."""
    scenario, strategies, from_c = iii_c_optimum
    quick = optimize(scenario, paper_backend, OptimalOptions(intervals=12, max_time=120.0), warm_start=strategies["B"],
                     warm_label="B")
    assert quick.success and quick.quick == "kept" and quick.energy == pytest.approx(from_c.energy, rel=1e-5), quick.describe()
    result = optimize(scenario, paper_backend, EXACT_PATH, warm_start=strategies["B"], warm_label="B")
    assert result.success and result.refinements >= 1, result.describe()
    assert np.max(result.plan.residual) < 1e-10 and result.pd_max_omega_base <= 1e-5
    from rlplan.collision import clearances

    assert clearances(result.plan, scenario, paper_backend).collision_free
    assert result.energy < plan_energy(paper_backend, scenario.robot.parameters(), strategies["B"]) / 5


def test_the_summary_prints_a_grasps_clearance_as_zero_not_minus_zero(iii_c_optimum):
    _, _, result = iii_c_optimum
    assert "clearance 0.000 m" in dataclasses.replace(result, min_clearance=-1e-14).describe()
    assert "clearance -0.013 m" in dataclasses.replace(result, min_clearance=-0.013).describe()


def test_a_refinement_starts_from_the_previous_solves_multipliers():
    """Rows both problems have keep their multipliers (the margins by the point they are at);
    rows only the refinement has (the quarter points, the PD jumps, the approach) start at zero."""
    from rlplan.optimal import _multipliers, _nlp, _Round

    first, dense = _nlp((3, 3), 6, 1, False), _nlp((3, 3), 6, 1, True, pd_jump=True)
    rows = max(b for _, b in first.rows.values())
    lam_g, lam_x = np.arange(1.0, rows + 1.0), np.arange(first.problem["x"].numel()) / 7.0
    previous = _Round(first, None, None, None, None, None, 0.0, "Solve_Succeeded", True, 1, 0.0, lam_g=lam_g, lam_x=lam_x)
    start = _multipliers(previous, dense)
    assert start["lam_x0"] is lam_x and len(start["lam_g0"]) == max(b for _, b in dense.rows.values())
    for name, (a, b) in dense.rows.items():
        got = start["lam_g0"][a:b]
        if name in ("pd_jump", "approach"):
            assert len(got) and not got.any()
        elif name == "margins":
            per = len(first.node_names)
            got = got.reshape(-1, per)
            old = lam_g[slice(*first.rows["margins"])].reshape(-1, per)
            for j, w in enumerate(dense.margin_points):
                expected = old[first.margin_points.index(w)] if w in first.margin_points else 0.0
                np.testing.assert_array_equal(got[j], expected, err_msg=f"margins at {w}")
            assert len(dense.margin_points) == 2 * len(first.margin_points)
        else:
            np.testing.assert_array_equal(got, lam_g[slice(*first.rows[name])], err_msg=name)
    again = _multipliers(dataclasses.replace(previous, nlp=dense, lam_g=start["lam_g0"]), dense)
    np.testing.assert_array_equal(again["lam_g0"], start["lam_g0"])  # onto the same rows: unchanged


def test_an_optimum_round_trips_through_its_file_form(iii_c_optimum):
    """``rlplan optimize`` saves the nodes with the plan, for ``--warm-start FILE``."""
    import json

    from rlplan.optimal import Optimum

    _, _, result = iii_c_optimum
    data = json.loads(json.dumps(result.optimum.as_dict()))
    back = Optimum.from_dict(data, "here")
    for name in ("phi", "phi_dot", "phi_ddot"):
        np.testing.assert_array_equal(getattr(back, name), getattr(result, name))
    assert back.energy == result.energy and back.intervals == result.intervals == 12
    with pytest.raises(ScenarioError) as info:
        Optimum.from_dict({**data, "phi_dot": data["phi_dot"][:-1]}, "here")
    assert info.value.field == "here" and "malformed" in str(info.value)


def test_the_pd_estimate_uses_the_base_rate_per_joint_rate():
    """The transcription's reaction row times any joint rates is minus the base's angular rate
    that zero momentum gives (H_b v_b + H_bm φ̇ = 0), rates that are not reactionless included."""
    import casadi as ca

    from rlplan.backend import load_backend
    from rlplan.optimal import _configuration, _parameters, _transcription, _unpack

    scenario = load_scenario("paper:III-C")
    structure, p = scenario.robot.structure, scenario.robot.parameters()
    inertia = load_backend(structure, prefer="casadi")["inertia"]
    P = _parameters(scenario, OptimalOptions(), 0, 10.0, 1.0, np.ones(6), 1.0)
    rng = np.random.default_rng(5)
    for _ in range(5):
        phi = scenario.q0[3:] + rng.normal(scale=0.5, size=6)
        reaction = np.asarray(_transcription(structure).rate(phi, np.zeros(6), np.zeros(6), P)[4]).ravel()
        q = np.asarray(_configuration(ca.DM(phi), _unpack(ca.DM(P), structure), structure)).ravel()
        H = np.asarray(inertia(q, p)[0])
        phi_dot = rng.normal(size=6)
        v_b = -np.linalg.solve(H[:3, :3], H[:3, 3:] @ phi_dot)
        assert reaction @ phi_dot == pytest.approx(-v_b[2], rel=1e-10, abs=1e-14)


def test_the_pd_target_is_only_set_for_a_pd_law():
    from dataclasses import replace

    from rlplan.optimal import _pd_bound

    scenario = load_scenario("paper:III-C")
    assert _pd_bound(scenario, OptimalOptions()) == 1e-5
    assert _pd_bound(scenario, OptimalOptions(pd_base_rate=None)) is None
    assert _pd_bound(replace(scenario, control=replace(scenario.control, law="computed_torque")), OptimalOptions()) is None


def test_a_plan_too_fast_for_pd_is_solved_again_with_a_lower_bound(iii_c_optimum, paper_backend, monkeypatch):
    """The first verified plan is reported turning the base at twice the target under PD: the
    NLP is solved again from it with the estimate's bound lowered in proportion (and a first
    solve's barrier), and the answer meets the target in simulation."""
    import rlplan.optimal as optimal

    scenario, strategies, first = iii_c_optimum
    simulated, ratios = [], []
    real_rate, real_tightened = optimal.pd_base_rate, optimal._tightened

    def first_too_fast(backend, scenario, plan):
        simulated.append(real_rate(backend, scenario, plan))
        return 2e-5 if len(simulated) == 1 else simulated[-1]

    def tightened(P, structure, ratio):
        ratios.append(ratio)
        return real_tightened(P, structure, ratio)

    real_round, layouts, refined = optimal._solve_round, [], []

    def solve_round(nlp, *args, **kwargs):
        layouts.append(set(nlp.rows))
        refined.append(kwargs["refine"])
        return real_round(nlp, *args, **kwargs)

    monkeypatch.setattr(optimal, "pd_base_rate", first_too_fast)
    monkeypatch.setattr(optimal, "_tightened", tightened)
    monkeypatch.setattr(optimal, "_solve_round", solve_round)
    result = optimize(scenario, paper_backend, EXACT_PATH, warm_start=strategies["C"], warm_label="C")
    assert ratios == [pytest.approx(0.5)] and result.refinements == len(layouts) - 1 >= 1, result.describe()
    assert result.success and result.pd_max_omega_base == simulated[-1] <= 1e-5
    # the re-solve also bounds the estimate's jumps at the nodes, where the loop rings, and every solve after it
    assert ["pd_jump" in rows for rows in layouts] == [False] + [True] * (len(layouts) - 1)
    assert all("pd_rate" in rows for rows in layouts)
    # the lowered bound may be far from the first optimum: a first solve's barrier, not a refinement's
    assert refined[:2] == [False, False]


def test_the_pd_jump_row_is_the_verified_plans_torque_rate_jump(iii_c_optimum, paper_backend):
    """At every joint-level node the jump row (times k_p and its bound) is the jump of
    H̃_bm τ̇ / Ĩ_b that the verified plan's torques show there: τ̇ measured by central
    differences on the plan's 10 ms grid a few samples either side, extrapolated to the node.
    (The node's own sample is left out: the plan's accelerations are its rates' central
    differences, which smear the jerk's jump over it.)"""
    from rlplan.limits import plan_torques
    from rlplan.optimal import _parameters, _transcription, _unpack

    scenario, _, result = iii_c_optimum
    structure, optimum, plan = scenario.robot.structure, result.optimum, result.plan
    dependent = int(result.dependent[3:]) - 1
    N, h = optimum.intervals, scenario.duration / optimum.intervals
    P = _parameters(scenario, OptimalOptions(), dependent, h, 1.0, np.ones(6), 1.0)
    kp, bound = _unpack(P, structure)["kp"][0], _unpack(P, structure)["pd_bound"][0]
    mask = 1.0 - np.eye(6)[dependent]
    u, A = optimum.phi_dot * mask, optimum.phi_ddot * mask
    t = _transcription(structure)
    tau, dt = plan_torques(paper_backend, scenario.robot.parameters(), plan), 0.01
    assert np.allclose(np.diff(plan.t[: int(round((N - 1) * h / dt))]), dt)

    def rate(i):  # τ̇ at sample i
        return (tau[i + 1] - tau[i - 1]) / (2 * dt)

    rows, measured = [], []
    for k in range(1, N - 1):  # the joint-level nodes (the last window is task level)
        rows.append(float(t.interval(np.concatenate([optimum.phi[k], u[k]]), A[k], A[k + 1], P, A[k - 1])[6]) * kp * bound)
        reaction = np.asarray(t.rate(optimum.phi[k], u[k], A[k], P)[4]).ravel()
        i = int(np.flatnonzero(np.isclose(plan.t, k * h))[0])
        after, before = 2 * rate(i + 3) - rate(i + 6), 2 * rate(i - 3) - rate(i - 6)
        measured.append(reaction @ (after - before))
    measured = np.array(measured)
    # the largest jump turns the base at a tenth of the target (1e-5 rad/s) or more: the rows are not vacuous
    assert np.abs(measured).max() / kp > 1e-6
    np.testing.assert_allclose(rows, measured, rtol=0, atol=1e-4 * np.abs(measured).max())


def test_the_nlps_jump_rows_are_its_intervals_own_with_the_previous_accelerations():
    """g's jump rows are each interval's (ordinary and final window) at the previous node's
    accelerations, and the first interval's at its own start's: no jerk before the start."""
    import casadi as ca

    from rlplan.optimal import _nlp, _transcription

    N, n = 5, 6
    nlp = _nlp((3, 3), N, 2, pd=True, limits=True, pd_jump=True)
    t = _transcription((3, 3))
    rng = np.random.default_rng(7)
    Y, A = 0.3 * rng.normal(size=(N + 1, 2 * n)), 1e-3 * rng.normal(size=(N + 1, n))
    P = rng.uniform(0.5, 1.5, nlp.problem["p"].numel())
    g = np.asarray(ca.Function("g", [nlp.problem["x"], nlp.problem["p"]], [nlp.problem["g"]])(
        np.concatenate([Y.ravel(), A.ravel()]), P)).ravel()
    a, b = nlp.rows["pd_jump"]
    direct = [float((t.interval if k < N - 2 else t.final_interval)(Y[k], A[k], A[k + 1], P, A[max(k - 1, 0)])[6])
              for k in range(N)]
    assert np.abs(direct).max() > 0
    np.testing.assert_allclose(g[a:b], direct, rtol=1e-12, atol=1e-14 * np.abs(direct).max())


def test_the_pd_jump_rows_are_named_at_their_nodes():
    from rlplan.optimal import PD_JUMP, _binding, _bounds, _nlp, _parameters

    scenario = load_scenario("paper:III-C")
    nlp = _nlp((3, 3), 4, 1, limits=True, pd_jump=True)
    assert nlp.rows["pd_jump"][1] - nlp.rows["pd_jump"][0] == 4
    lbg, ubg = _bounds(nlp, OptimalOptions())
    a, _ = nlp.rows["pd_jump"]
    assert lbg[a] == -1.0 and ubg[a] == 1.0
    g = np.clip(np.zeros_like(lbg), lbg, ubg)
    g[a + 2] = 1.5  # the jump at node 2
    P = _parameters(scenario, OptimalOptions(), 0, 30.0, 1.0, np.ones(6), 1.0)
    (violation,) = _binding(nlp, g, lbg, ubg, 30.0 * np.arange(5), P)
    assert violation.name == PD_JUMP and violation.where == "t = 60.0 s" and violation.worst == pytest.approx(0.5)


def test_the_capture_rate_row_is_named_and_an_equality():
    from rlplan.optimal import CAPTURE_RATE, _binding, _bounds, _nlp, _parameters

    scenario = load_scenario("paper:III-C")
    nlp = _nlp((3, 3), 4, 1, angular=(1,))
    a, b = nlp.rows["capture_rate"]
    assert b - a == 1 and "capture_rate" not in _nlp((3, 3), 4, 1).rows
    lbg, ubg = _bounds(nlp, OptimalOptions())
    assert lbg[a] == ubg[a] == 0.0
    g = np.clip(np.zeros_like(lbg), lbg, ubg)
    g[a] = -0.3
    P = _parameters(scenario, OptimalOptions(capture_angular_velocity=(1,)), 0, 30.0, 1.0, np.ones(6), 1.0)
    (violation,) = _binding(nlp, g, lbg, ubg, 30.0 * np.arange(5), P)
    assert violation.name == CAPTURE_RATE and violation.where == "t = end" and violation.worst == pytest.approx(0.3)


def test_tightening_lowers_only_the_pd_bound():
    from rlplan.optimal import TIGHTEN, _layout, _tightened, _unpack

    structure = (3, 3)
    P = np.arange(1.0, 1.0 + sum(size for _, size in _layout(structure)))
    after = _unpack(_tightened(P, structure, 0.5), structure)
    for name, value in _unpack(P, structure).items():
        np.testing.assert_allclose(after[name], value * (TIGHTEN * 0.5 if name == "pd_bound" else 1.0), err_msg=name)


def test_the_path_det_rows_are_in_the_nlp_only_when_imposed():
    from rlplan.optimal import _bounds, _nlp

    plain, with_J = _nlp((3, 3), 6, 1, False, False), _nlp((3, 3), 6, 1, False, True)
    assert with_J.node_names == plain.node_names + ("S(J_g1) margin", "S(J_g2) margin")
    a, b = with_J.rows["margins"]
    lbg = _bounds(with_J, OptimalOptions(intervals=6, J_margin_path=0.03))[0][a:b]
    names = np.tile(with_J.node_names, (b - a) // len(with_J.node_names))
    assert np.all(lbg[np.char.startswith(names, "S(J_g")] == 0.03)
    assert plain.rows["margins"][1] - plain.rows["margins"][0] == (b - a) - 2 * len(plain.margin_points)


def test_backing_off_raises_only_the_violated_clearances():
    from rlplan.collision import Contact
    from rlplan.optimal import BACK_OFF, _backed_off, _layout, _unpack

    structure = (3, 3)
    P = np.arange(sum(size for _, size in _layout(structure)), dtype=float)
    before = {name: value.copy() for name, value in _unpack(P, structure).items()}
    after = _unpack(_backed_off(P, structure, (Contact("arm1 link 3 / object", 53.3, 54.5, 1e-4),)), structure)
    for name, value in after.items():
        np.testing.assert_allclose(value, before[name] + (2e-4 + BACK_OFF if name in ("keep_out", "radius") else 0.0), err_msg=name)
    assert after["half"].tolist() == before["half"].tolist()
    after = _unpack(_backed_off(P, structure, (Contact("arm2 link 2 / base", 1.0, 2.0, 3e-3),)), structure)
    np.testing.assert_allclose(after["base_back_off"], before["base_back_off"] + (6e-3 + BACK_OFF) / before["half"].min())
    np.testing.assert_array_equal(after["radius"], before["radius"])
    np.testing.assert_array_equal(P, np.arange(len(P)))  # the caller's parameters are untouched


def test_the_end_effector_point_itself_keeps_out_of_the_object(paper_backend):
    """The hand's tip is a constraint point: with the tip a centimetre inside the object (the
    grapple point is on the rim), the end-effector row is exactly its clearance, negative."""
    import casadi as ca

    from rlplan import planar as kin
    from rlplan.optimal import END_EFFECTOR_CLEARANCE, _configuration, _grasp_pose, _parameters, _transcription, _unpack

    scenario = load_scenario("paper:III-C")
    obj, q0, structure = scenario.object, scenario.q0, scenario.robot.structure
    centre = np.asarray(obj.center)
    outward = np.asarray(obj.grapple[0]) - centre
    tip = centre + (obj.radius - 0.01) * outward / np.linalg.norm(outward)
    arm = scenario.robot.arms[0]
    mount = (q0[0] + arm.mount[0], q0[1] + arm.mount[1])  # the base's start attitude is zero
    assert q0[2] == 0.0
    phi = np.concatenate([_grasp_pose(arm, q0, tuple(tip), mount, obj.center, "positive", None), q0[6:]])
    P = _parameters(scenario, OptimalOptions(), 0, 10.0, 1.0, np.ones(6), 1.0)
    # the base where the IK put it: the centre of mass of that configuration
    bodies = kin.bodies(ca.DM(np.concatenate([q0[:3], phi])), ca.DM(scenario.robot.parameters()), structure)
    _unpack(P, structure)["com"][:] = np.asarray(sum(b.mass * b.position for b in bodies) / sum(b.mass for b in bodies)).ravel()
    t = _transcription(structure)
    names = np.array(t.node_names)
    end_effector = np.asarray(t.node(phi, P)).ravel()[names == END_EFFECTOR_CLEARANCE]
    assert end_effector.shape == (2,)
    q = np.asarray(_configuration(ca.DM(phi), _unpack(ca.DM(P), structure), structure)).ravel()
    x_h = np.asarray(paper_backend["ee_pose"](q, scenario.robot.parameters())).ravel()
    np.testing.assert_allclose(end_effector, [np.linalg.norm(x_h[3 * a : 3 * a + 2] - centre) - obj.radius for a in range(2)],
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(q[:3], q0[:3], atol=1e-12)
    np.testing.assert_allclose(end_effector[0], -0.01, atol=1e-9)


def test_a_plan_that_collides_between_the_constraint_points_is_solved_again(iii_c_optimum, paper_backend, monkeypatch):
    """The first verified plan is reported colliding (a stand-in for a link cutting through the
    object between the NLP's points): the NLP is solved again from its solution with the
    margins at every quarter point, and that plan is the answer."""
    import rlplan.optimal as optimal
    from rlplan.collision import Contact, clearances

    scenario, strategies, first = iii_c_optimum
    seen = []

    def first_collides(plan, scenario, backend=None):
        c = clearances(plan, scenario, backend)
        seen.append(plan)
        if len(seen) == 1:
            from dataclasses import replace

            return replace(c, contacts=(Contact("arm1 link 3 / object", 100.0, 101.0, 1e-3),))
        return c

    rounds = []
    real_round = optimal._solve_round

    def solve_round(*args, **kwargs):
        rounds.append(real_round(*args, **kwargs))
        return rounds[-1]

    monkeypatch.setattr(optimal, "clearances", first_collides)
    monkeypatch.setattr(optimal, "_solve_round", solve_round)
    result = optimize(scenario, paper_backend, EXACT_PATH, warm_start=strategies["C"], warm_label="C")
    assert result.success and result.refinements == 1 and len(seen) == 2, result.describe()
    assert result.plan is seen[1] and "1 refinements" in result.describe()
    assert np.max(result.plan.residual) < 1e-10 and clearances(result.plan, scenario, paper_backend).collision_free
    assert result.energy < 1.05 * first.energy  # the quarter points cost little: the optimum was clear of them
    # the refinement's approach rows are each end-effector's r''(T) h^2 / r, r its distance from
    # the object's centre: the verified plan's, by a second-order one-sided difference at capture
    assert "approach" not in rounds[0].nlp.rows and "approach" in rounds[1].nlp.rows
    a, b = rounds[1].nlp.rows["approach"]
    h, dt = scenario.duration / 12, result.plan.t[-1] - result.plan.t[-2]
    for arm, row in enumerate(rounds[1].g[a:b]):
        r = np.linalg.norm(result.plan.x_h[-4:, 3 * arm : 3 * arm + 2] - scenario.object.center, axis=1)
        r_ddot = (2 * r[-1] - 5 * r[-2] + 4 * r[-3] - r[-4]) / dt**2
        assert row > 0 and row * r[-1] / h**2 == pytest.approx(r_ddot, rel=1e-4)


def _second_solve_fails(monkeypatch, calls: list) -> None:
    """optimize's solves recorded in ``calls`` as (nlp, x0, keyword arguments), the second reported failed."""
    import rlplan.optimal as optimal

    real_round = optimal._solve_round

    def solve_round(nlp, options, x0, *args, **kwargs):
        calls.append((nlp, np.array(x0), kwargs))
        solved = real_round(nlp, options, x0, *args, **kwargs)
        return dataclasses.replace(solved, success=False, status="Maximum_Iterations_Exceeded") if len(calls) == 2 else solved

    monkeypatch.setattr(optimal, "_solve_round", solve_round)


def test_a_refinement_that_fails_is_solved_again_with_a_first_solves_barrier(iii_c_optimum, paper_backend, monkeypatch):
    """The first plan is reported colliding and the refinement from its multipliers is made to
    fail (as one that wanders does): the same problem is solved again from the same start with
    a first solve's barrier, and the answer is verified."""
    import rlplan.optimal as optimal
    from rlplan.collision import Contact, clearances

    scenario, strategies, _ = iii_c_optimum
    checked, calls = [], []

    def first_collides(plan, scenario, backend=None):
        c = clearances(plan, scenario, backend)
        checked.append(plan)
        return dataclasses.replace(c, contacts=(Contact("arm1 link 3 / object", 100.0, 101.0, 1e-3),)) if len(checked) == 1 else c

    monkeypatch.setattr(optimal, "clearances", first_collides)
    _second_solve_fails(monkeypatch, calls)
    result = optimize(scenario, paper_backend, EXACT_PATH, warm_start=strategies["C"], warm_label="C")
    assert [(kw["refine"], kw["max_iter"], nlp.dense) for nlp, _, kw in calls[:3]] == [
        (False, 3000, False), (True, optimal.REFINE_ITERATIONS, True), (False, 3000, True)]
    np.testing.assert_array_equal(calls[2][1], calls[1][1])  # from the same start: the first solve's solution
    # what follows the retry (its optimum may be another one) is capped only when it is a refinement
    assert all(kw["max_iter"] == (optimal.REFINE_ITERATIONS if kw["refine"] else 3000) for _, _, kw in calls[3:])
    assert result.success and result.refinements == len(calls) - 1 and result.plan is checked[-1], result.describe()
    assert clearances(result.plan, scenario, paper_backend).collision_free


def test_a_refinement_is_capped_in_time_and_its_retry_is_the_same_re_solve(iii_c_optimum, paper_backend, monkeypatch):
    """Every plan is reported colliding and the first refinement is made to fail: a refinement
    may take a quarter of max_time (one in IPOPT's restoration phase took 2.6 s an iteration),
    its retry the whole, and the retry does not use up one of the REFINEMENTS re-solves."""
    import rlplan.optimal as optimal
    from rlplan.collision import Contact, clearances

    scenario, strategies, _ = iii_c_optimum
    calls = []

    def collides(plan, scenario, backend=None):
        return dataclasses.replace(clearances(plan, scenario, backend), contacts=(Contact("arm1 link 2 / object", 100.0, 101.0, 1e-4),))

    monkeypatch.setattr(optimal, "clearances", collides)
    _second_solve_fails(monkeypatch, calls)
    result = optimize(scenario, paper_backend, EXACT_PATH, warm_start=strategies["C"], warm_label="C")
    capped = 120.0 * optimal.REFINE_TIME
    assert [(kw["refine"], kw["max_time"]) for _, _, kw in calls] == ([(False, 120.0), (True, capped), (False, 120.0)]
                                                                     + [(True, capped)] * (optimal.REFINEMENTS - 1))
    assert not result.success and "collides: arm1 link 2 / object 100.00-101.00 s, 0.1 mm deep" in result.describe()


def test_a_hand_reaching_its_grapple_point_from_inside_the_object_is_solved_again_from_outside(paper_backend):
    """The shipped sweep's case at 180 s and 0.04 rad/s. Its first plan collides, and its hand
    then reached the grapple point from inside the object: it crossed the surface 0.44 s
    before capture and was 4 micrometres deep at 0.3 s (the NLP's last constraint point before
    capture is 3.75 s earlier). Backing off the clearances only shrank that depth by a third a
    re-solve, so before the approach rows it ended colliding after 5 re-solves and 77 s."""
    from rlplan.collision import clearances
    from rlplan.sweep import _plan, case_scenario, strategy_scenario

    scenario = case_scenario("paper:III-C", (("object.spin_rate", 0.04), ("capture_time", 180.0)))
    warm = _plan(strategy_scenario("C", scenario, 180.0), paper_backend)
    # the exact path, whose refinements this is about (a quick solve kept would make none)
    result = optimize(scenario, paper_backend, dataclasses.replace(scenario.optimal, quick_start=False), warm_start=warm,
                      warm_label="C")
    assert result.success and result.refinements >= 1, result.describe()
    assert clearances(result.plan, scenario, paper_backend).collision_free and result.pd_max_omega_base <= 1e-5
    for arm in range(2):  # the end-effectors' distances from the object's centre, convex at capture
        r = np.linalg.norm(result.plan.x_h[-4:, 3 * arm : 3 * arm + 2] - scenario.object.center, axis=1)
        assert 2 * r[-1] - 5 * r[-2] + 4 * r[-3] - r[-4] >= 0


@pytest.mark.parametrize("parts, layout", [(1, {}), (2, {}), (3, {}),
                                           (2, {"dense": True, "path_J": True, "limits": True, "pd_jump": True, "angular": (1,)}),
                                           (2, {"pd": False})])
def test_the_split_derivatives_are_the_nlps_own(parts, layout):
    """The objective gradient, the constraint Jacobian and the Lagrangian Hessian summed from
    parts evaluated on their own threads equal CasADi's derivatives of the whole NLP, at random
    points and multipliers, for every row layout, in every column but those of the fixed
    variables, which are left out."""
    from rlplan.optimal import _nlp, _split_derivatives
    from rlplan.solver import ipopt

    nlp = _nlp((3, 3), 4, 1, **layout)
    nx = nlp.problem["x"].numel()
    fixed = tuple(range(12)) + tuple(range(20, nx, 7))  # the start's state, and others
    free = np.setdiff1d(np.arange(nx), fixed)
    grad_f, jac_g, hess_lag = _split_derivatives(nlp, parts, fixed)
    whole = ipopt("whole", nlp.problem, {"print_time": False, "expand": True})
    rng = np.random.default_rng(parts)
    x = 0.3 * rng.normal(size=nx)
    p = rng.uniform(0.5, 1.5, nlp.problem["p"].numel())
    lam_g = rng.normal(size=nlp.problem["g"].numel())
    (f, gradient), (f_ref, gradient_ref) = grad_f(x, p), whole.get_function("nlp_grad_f")(x, p)
    g, J = (np.asarray(v) for v in jac_g(x, p))
    g_ref, J_ref = (np.asarray(v) for v in whole.get_function("nlp_jac_g")(x, p))
    H, H_ref = np.asarray(hess_lag(x, p, 0.7, lam_g)), np.asarray(whole.get_function("nlp_hess_l")(x, p, 0.7, lam_g))
    np.testing.assert_allclose(float(f), float(f_ref), rtol=1e-13)
    np.testing.assert_allclose(np.asarray(gradient).ravel(), np.asarray(gradient_ref).ravel(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g.ravel(), g_ref.ravel(), rtol=1e-13, atol=1e-12)
    assert not J[:, fixed].any() and not H[fixed, :].any() and not H[:, fixed].any()
    for mine, ref in ((J[:, free], J_ref[:, free]), (H[np.ix_(free, free)], H_ref[np.ix_(free, free)])):
        assert np.count_nonzero(ref) > 0.05 * ref.size
        np.testing.assert_allclose(mine, ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())
    assert np.all(H == np.triu(H))


@pytest.mark.parametrize("layout", [{}, {"dense": True}])
def test_the_quick_solves_hessian_leaves_out_exactly_the_clearance_rows_curvature(layout):
    """The quick solve's Lagrangian Hessian is the exact one with the clearance rows'
    multipliers at zero: the same at multipliers that are zero there, and different where they
    are not (every other row's curvature, the objective's, the PD rows', is kept)."""
    from rlplan.optimal import _curved_rows, _nlp, _split_derivatives

    nlp = _nlp((3, 3), 4, 1, **layout)
    rows = list(range(nlp.problem["g"].numel()))
    a, b = nlp.rows["margins"]
    names = [nlp.node_names[(r - a) % len(nlp.node_names)] if a <= r < b else "" for r in rows]
    left_out = sorted(set(rows) - set(_curved_rows(nlp, rows, False)))
    assert left_out == [r for r in rows if "clearance" in names[r]] and len(left_out) > 0.8 * (b - a)
    assert _curved_rows(nlp, rows, True) == rows
    hess = {curvature: _split_derivatives(nlp, 2, (), clearance_curvature=curvature)[2] for curvature in (True, False)}
    rng = np.random.default_rng(7)
    x = 0.3 * rng.normal(size=nlp.problem["x"].numel())
    p = rng.uniform(0.5, 1.5, nlp.problem["p"].numel())
    lam_g = rng.normal(size=len(rows))
    without = lam_g.copy()
    without[left_out] = 0.0
    exact, quick = (np.asarray(hess[c](x, p, 0.7, without)) for c in (True, False))
    np.testing.assert_allclose(quick, exact, rtol=1e-12, atol=1e-12 * np.abs(exact).max())
    np.testing.assert_array_equal(np.asarray(hess[False](x, p, 0.7, lam_g)), quick)
    # what it leaves out is the clearance rows' curvature and nothing else: not zero
    only = lam_g - without
    left = np.asarray(hess[True](x, p, 0.0, only))
    np.testing.assert_allclose(np.asarray(hess[True](x, p, 0.7, lam_g)) - quick, left, rtol=0, atol=1e-9 * np.abs(exact).max())
    assert np.abs(left).max() > 1.0


def test_the_derivative_parts_are_contiguous_runs_of_about_equal_work():
    """An interval's work is its RK4 steps times the share of its variables that are free."""
    from rlplan.optimal import FINAL_STEPS, _nlp, _shares

    nlp = _nlp((3, 3), 12, 1)
    start = tuple(range(12)) + tuple(range(2 * 6 * 13, 2 * 6 * 13 + 6))  # the start's state and acceleration
    for fixed, first in (((), 1.0), (start, 0.25)):
        work = np.array([first] + [1.0] * 10 + [FINAL_STEPS])
        for parts in (1, 2, 3):
            owner = _shares(nlp, parts, fixed)
            assert owner[0] == 0 and owner[-1] == parts - 1 and np.all(np.diff(owner) >= 0) and np.all(np.diff(owner) <= 1)
            shares = np.array([work[owner == j].sum() for j in range(parts)])
            assert shares.max() - shares.min() <= work.max()
    assert _shares(nlp, 2, start).tolist() == [0] * 8 + [1] * 4 and _shares(nlp, 2).tolist() == [0] * 7 + [1] * 5


def test_a_hand_turns_with_the_object_at_capture_when_asked(iii_c_optimum, paper_backend):
    """``capture_angular_velocity``: the verified plan's second hand ends turning at the object's
    spin rate (the grapple frame's), exactly, while both hands still meet their grapple points at
    their velocity, reactionless, clear and within the PD target. Without it the hand does not
    (so the row is not vacuous): III-C's optimum ends it at 0.016 rad/s against 0.02."""
    scenario, _, base = iii_c_optimum
    spin, hand = scenario.object.spin_rate, 3 * 1 + 2  # ee2.theta
    assert abs(base.plan.xdot_h[-1, hand] - spin) > 1e-3
    result = optimize(scenario, paper_backend, OptimalOptions(capture_angular_velocity=(1,)), warm_start=base,
                      warm_label="optimum")
    assert result.success, result.describe()
    plan = result.plan
    assert plan.xdot_h[-1, hand] == pytest.approx(spin, abs=1e-9)
    # only its rate is corrected: the angle is the path's own, the NLP's final node's (arm 2's
    # joints are independent here, on splines through the nodes: measured 1e-14 apart)
    import reference_model as ref

    q_T = np.concatenate([[0.0, 0.0, scenario.q0[2]], result.phi[-1]])
    assert plan.x_h[-1, hand] == pytest.approx(ref.ee_poses(scenario.robot, q_T)[hand], abs=1e-9)
    obj = scenario.object
    for arm in range(2):
        np.testing.assert_allclose(plan.x_h[-1, 3 * arm : 3 * arm + 2], obj.grapple[arm], atol=1e-8)
        np.testing.assert_allclose(plan.xdot_h[-1, 3 * arm : 3 * arm + 2], obj.grapple_velocity(arm), atol=1e-8)
    assert np.max(plan.residual) < 1e-10 and np.max(np.abs(plan.qdot[:, 2])) < 1e-12
    assert result.pd_max_omega_base <= 1e-5
    assert result.energy < 1.05 * base.energy  # measured 2026-12-17: 0.6 % more


def test_more_turning_hands_than_the_redundancy_allows_are_refused_before_solving(paper_backend):
    """Beside four translations a reactionless plan of six joints prescribes one more task rate:
    one hand's angular rate, not both."""
    scenario = load_scenario("paper:III-C")
    for arms, reason in (((0, 1), "cannot all turn"), ((2,), "arm indices")):
        with pytest.raises(ScenarioError, match=reason) as info:
            optimize(scenario, paper_backend, OptimalOptions(capture_angular_velocity=arms))
        assert info.value.field == "optimal.capture_angular_velocity"


def test_the_capture_rate_row_is_the_hands_angular_rate_less_the_spin():
    """g's capture_rate row is h (θ̇_hand - spin) at the final node, θ̇_hand from the independent
    NumPy model (complex step, the base twist from zero momentum) at the node's joint rates."""
    import casadi as ca
    import reference_model as ref

    from rlplan.optimal import _nlp, _parameters, _transcription

    scenario = load_scenario("paper:III-C")
    robot, N, n, h = scenario.robot, 4, 6, 30.0
    nlp = _nlp((3, 3), N, 1, angular=(0,))
    P = _parameters(scenario, OptimalOptions(capture_angular_velocity=(0,)), 0, h, 1.0, np.ones(6), 1.0)
    rng = np.random.default_rng(3)
    Y = np.hstack([scenario.q0[3:] + 0.2 * rng.normal(size=(N + 1, n)), 0.05 * rng.normal(size=(N + 1, n))])
    A = np.zeros((N + 1, n))
    Y[:, n] = 0.0  # the dependent joint's own rate is not a decision
    g = np.asarray(ca.Function("g", [nlp.problem["x"], nlp.problem["p"]], [nlp.problem["g"]])(
        np.concatenate([Y.ravel(), A.ravel()]), P)).ravel()
    a, b = nlp.rows["capture_rate"]
    phi = Y[N, :n]
    phi_dot = np.asarray(_transcription((3, 3)).rate(phi, Y[N, n:], A[N], P)[0]).ravel()
    q = np.concatenate([[0.0, 0.0, scenario.q0[2]], phi])
    v = np.concatenate([ref.zero_momentum_base_velocity(robot, q, phi_dot), phi_dot])
    assert abs(v[2]) < 1e-12  # eq 17's rates are reactionless
    eps = 1e-30
    hand_rate = np.imag(ref.ee_poses(robot, q + 1j * eps * v))[2] / eps
    assert b - a == 1 and abs(hand_rate - scenario.object.spin_rate) > 1e-3
    assert g[a] == pytest.approx(h * (hand_rate - scenario.object.spin_rate), rel=1e-12, abs=1e-14)


def test_the_objective_options_are_the_quantities_they_name():
    """The kinetic density is φ̇ᵀ H_m φ̇ (twice the NumPy model's kinetic energy with the base at
    rest), and the orientation term is the weighted square of the hand's angle at capture less
    the wanted one, the angle from the NumPy model."""
    import casadi as ca
    import reference_model as ref

    from rlplan.optimal import _nlp, _parameters, _transcription

    scenario = load_scenario("paper:III-C")
    robot, N, n = scenario.robot, 4, 6
    rng = np.random.default_rng(5)
    phi, u, accel = scenario.q0[3:] + 0.3 * rng.normal(size=n), 0.05 * rng.normal(size=n), 1e-3 * rng.normal(size=n)
    q = np.concatenate([[0.0, 0.0, scenario.q0[2]], phi])
    P = _parameters(scenario, OptimalOptions(objective="kinetic"), 0, 30.0, 1.0, np.ones(6), 1.0)
    phi_dot, density = (np.asarray(v).ravel() for v in _transcription((3, 3)).rate(phi, u, accel, P)[:2])
    assert density[0] == pytest.approx(2 * ref.kinetic_energy(robot, q, np.concatenate([np.zeros(3), phi_dot])), rel=1e-12)

    nlp = _nlp((3, 3), N, 1)
    f = ca.Function("f", [nlp.problem["x"], nlp.problem["p"]], [nlp.problem["f"]])
    Y, A = np.tile(np.concatenate([phi, u]), (N + 1, 1)), np.zeros((N + 1, n))
    x = np.concatenate([Y.ravel(), A.ravel()])
    wanted = {0: 0.4, 1: -1.1}
    plain = float(f(x, _parameters(scenario, OptimalOptions(), 0, 30.0, 1.0, np.ones(6), 1.0)))
    turned = float(f(x, _parameters(scenario, OptimalOptions(orientation=wanted, orientation_weight=2.5), 0, 30.0, 1.0,
                                    np.ones(6), 1.0)))
    angles = ref.ee_poses(robot, q)[[2, 5]]
    assert turned - plain == pytest.approx(2.5 * sum((angles[k] - wanted[k]) ** 2 for k in wanted), rel=1e-10)


def test_a_verification_failure_is_described_by_its_status_not_by_binding_rows():
    """IPOPT converged, so no row is violated: the status says what the verified plan did."""
    from rlplan.optimal import OptimalResult

    nodes = np.zeros((2, 6))
    result = OptimalResult(False, "Solve_Succeeded, but the re-planned path is singular", object(), np.zeros(2), nodes, nodes,
                           nodes, "phi1", 1.0, float("nan"), 168, 12.5, 0.1, 0.0, (), 1, "C")
    assert result.describe() == "Solve_Succeeded, but the re-planned path is singular after 168 iterations in 12.50 s"
