"""Independent checks of parts the end-to-end tests only see through their results: the
integrator's tableau, the PD law of eq 13, inverse against forward dynamics, the simulator's
metrics against the motion it recorded, the null-space motion of eq 15 and the planar
distance functions against brute force."""

from __future__ import annotations

import dataclasses
from fractions import Fraction

import casadi as ca
import numpy as np
import pytest

from rlplan.collision import point_segment_distance, segment_box_clearance, segment_segment_distance
from rlplan.integration import DOPRI5, rk_step
from rlplan.planner import plan_segments
from rlplan.scenario import load_scenario
from rlplan.simulator import SimulationOptions, simulate_plan


# ---------------------------------------------------------------- the integrator

def _exact(values) -> list[Fraction]:
    """The tableau's floats as the fractions they were written from (denominators under 10^6)."""
    out = [Fraction(x).limit_denominator(10**6) for x in values]
    assert [float(f) for f in out] == [float(x) for x in values]  # the floats are those fractions, rounded once
    return out


def _order_conditions(b, A, c) -> dict[str, tuple[Fraction, Fraction]]:
    """Butcher's conditions up to order 5 (the 17 rooted trees): {tree: (sum, required)}."""
    s = len(b)
    dot = lambda u, v: sum(x * y for x, y in zip(u, v))  # noqa: E731
    Av = lambda v: [dot(A[i], v) for i in range(s)]  # noqa: E731
    had = lambda u, v: [x * y for x, y in zip(u, v)]  # noqa: E731
    c2, c3, Ac = had(c, c), had(had(c, c), c), Av(c)
    return {
        "1": (sum(b), Fraction(1)), "c": (dot(b, c), Fraction(1, 2)),
        "c2": (dot(b, c2), Fraction(1, 3)), "Ac": (dot(b, Ac), Fraction(1, 6)),
        "c3": (dot(b, c3), Fraction(1, 4)), "c.Ac": (dot(b, had(c, Ac)), Fraction(1, 8)),
        "Ac2": (dot(b, Av(c2)), Fraction(1, 12)), "AAc": (dot(b, Av(Ac)), Fraction(1, 24)),
        "c4": (dot(b, had(c3, c)), Fraction(1, 5)), "c2.Ac": (dot(b, had(c2, Ac)), Fraction(1, 10)),
        "Ac.Ac": (dot(b, had(Ac, Ac)), Fraction(1, 20)), "c.Ac2": (dot(b, had(c, Av(c2))), Fraction(1, 15)),
        "c.AAc": (dot(b, had(c, Av(Ac))), Fraction(1, 30)), "Ac3": (dot(b, Av(c3)), Fraction(1, 20)),
        "A(c.Ac)": (dot(b, Av(had(c, Ac))), Fraction(1, 40)), "AAc2": (dot(b, Av(Av(c2))), Fraction(1, 60)),
        "AAAc": (dot(b, Av(Av(Ac))), Fraction(1, 120)),
    }


def test_the_dormand_prince_tableau_meets_the_order_conditions_exactly():
    """Order 5 for b (17 conditions), order 4 for the embedded weights b - e (the first 8),
    and not order 5 for them (else the error estimate would be no estimate); the nodes are
    the rows' sums, and the error weights sum to zero."""
    s = DOPRI5.stages
    A = [_exact(list(DOPRI5.a[i]) + [0.0] * (s - len(DOPRI5.a[i]))) for i in range(s)]
    c, b, e = _exact(DOPRI5.c), _exact(DOPRI5.b), _exact(DOPRI5.e)
    assert all(c[i] == sum(A[i]) for i in range(s))
    assert sum(e) == 0
    for tree, (value, required) in _order_conditions(b, A, c).items():
        assert value == required, tree
    b_hat = [x - y for x, y in zip(b, e)]
    conditions = _order_conditions(b_hat, A, c)
    order_4 = list(conditions)[:8]
    assert all(conditions[t][0] == conditions[t][1] for t in order_4)
    assert any(conditions[t][0] != conditions[t][1] for t in list(conditions)[8:])


def test_the_step_converges_at_fifth_order_and_its_estimate_at_the_embedded_fourth():
    """On y'' = -y over one period: halving the step divides the error by about 2^5 = 32; the
    error estimate of one step scales as h^5 (the embedded method's local error) and bounds the
    local error of the fifth-order solution the step keeps (else the error control would pass
    steps worse than its tolerance)."""
    y, w, C = ca.SX.sym("y", 2), ca.SX.sym("w", 1), ca.SX.sym("C", 1)
    rate = ca.Function("oscillator", [y, w, C], [ca.vertcat(y[1], -y[0]), y[0]])
    step = rk_step(DOPRI5, rate, "oscillator_step")
    W = np.zeros((1, DOPRI5.stages - 1))

    def run(steps: int) -> tuple[float, float]:
        h, state = 2 * np.pi / steps, np.array([1.0, 0.0])
        k = np.array([0.0, -1.0])
        first_estimate = None
        for _ in range(steps):
            state, k, _, err = (np.asarray(v).ravel() for v in step(state, k, W, 0.0, h))
            if first_estimate is None:
                first_estimate = float(err[0])
                assert first_estimate > np.abs(state - [np.cos(h), -np.sin(h)]).max()
        return float(np.abs(state - [1.0, 0.0]).max()), first_estimate

    (e1, est1), (e2, est2), (e3, est3) = run(20), run(40), run(80)
    assert 25 < e1 / e2 < 40 and 25 < e2 / e3 < 40, (e1, e2, e3)
    assert 25 < est1 / est2 < 40 and 25 < est2 / est3 < 40, (est1, est2, est3)


# ---------------------------------------------------------------- the controller and the dynamics

def test_the_controller_is_eq_13_and_computed_torque_is_inverse_dynamics_of_it(paper_backend, paper):
    """tau = K_p (phi_d - phi) + K_d (phi_dot_d - phi_dot) per joint (eq 13), and with the
    feed-forward flag the inverse dynamics at phi_ddot_d + that PD term."""
    rng = np.random.default_rng(13)
    p = paper.robot.parameters()
    n = 6
    for _ in range(5):
        q, v = rng.uniform(-1, 1, 3 + n), rng.uniform(-0.3, 0.3, 3 + n)
        phi_d, phi_dot_d, phi_ddot_d = rng.uniform(-1, 1, n), rng.uniform(-0.3, 0.3, n), rng.uniform(-0.1, 0.1, n)
        Kp, Kd = rng.uniform(1, 60, n), rng.uniform(1, 20, n)
        w = np.concatenate([phi_d, phi_dot_d, phi_ddot_d])
        pd = Kp * (phi_d - q[3:]) + Kd * (phi_dot_d - v[3:])
        tau = np.asarray(paper_backend["controller"](q, v, w, np.concatenate([Kp, Kd, [0.0], p]))).ravel()
        np.testing.assert_allclose(tau, pd, rtol=1e-13, atol=1e-13)
        tau_ct = np.asarray(paper_backend["controller"](q, v, w, np.concatenate([Kp, Kd, [1.0], p]))).ravel()
        tau_id = np.asarray(paper_backend["inverse_dynamics"](q, v, phi_ddot_d + pd, p)[0]).ravel()
        np.testing.assert_allclose(tau_ct, tau_id, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("which", ["planar", "spatial"])
def test_inverse_dynamics_is_undone_by_forward_dynamics(which, request):
    """Forward dynamics (checked against Pinocchio) of the torques inverse dynamics gives for
    joint accelerations a returns a, and the base acceleration inverse dynamics reports, to
    rounding: the forward solve loses the inertia matrix's condition number (about 1e6 for
    the spatial robot's light wrists) times the machine epsilon."""
    if which == "planar":
        backend, robot = request.getfixturevalue("paper_backend"), request.getfixturevalue("paper").robot
    else:
        backend, robot = request.getfixturevalue("spatial_backend"), request.getfixturevalue("shipped").robot
    inverse, forward = backend["inverse_dynamics"], backend["forward_dynamics"]
    rng = np.random.default_rng(7)
    p = robot.parameters()
    for _ in range(5):
        q = rng.uniform(-1, 1, inverse.size1_in(0))
        if which == "spatial":  # the base attitude is a unit quaternion
            q[3:7] /= np.linalg.norm(q[3:7])
        v, a = rng.uniform(-0.5, 0.5, inverse.size1_in(1)), rng.uniform(-0.5, 0.5, inverse.size1_in(2))
        tau, vdot_b = (np.asarray(x).ravel() for x in inverse(q, v, a, p))
        vdot = np.asarray(forward(q, v, tau, np.zeros(forward.size1_in(3)), p)).ravel()
        expected = np.concatenate([vdot_b, a])
        rounding = 10 * np.linalg.cond(np.asarray(backend["inertia"](q, p)[0])) * np.finfo(float).eps
        assert np.abs(vdot - expected).max() <= rounding * np.abs(expected).max(), (np.abs(vdot - expected).max(), rounding)


# ---------------------------------------------------------------- the simulator's metrics

def test_the_simulation_metrics_are_those_of_the_recorded_motion(paper_backend):
    """Each metric recomputed from the simulation's own arrays, the momentum and energy from
    the model (checked against Pinocchio) at each recorded state: a metric that reports
    something else (a constant, a scaled value) fails here."""
    s = load_scenario("paper:III-B", overrides=("segments[0].duration=20.0",))
    p = s.robot.parameters()
    plan = plan_segments(paper_backend, p, s.q0, s.segments, s.planner)
    sim = simulate_plan(paper_backend, p, plan, SimulationOptions(law="pd", kp=49.0, kd=16.0))
    m = sim.metrics
    assert m.max_omega_base == np.abs(sim.v[:, 2]).max() > 0
    momentum = paper_backend["momentum"]
    h, T = zip(*((np.asarray(x).ravel() for x in momentum(q, v, p)) for q, v in zip(sim.q, sim.v)))
    h, T = np.array(h), np.concatenate(T)
    linear, angular = np.linalg.norm(h[:, :2] - h[0, :2], axis=1).max(), np.abs(h[:, 2:] - h[0, 2:]).max()
    assert 0 < linear < 1e-11 and 0 < angular < 1e-11  # conserved, to rounding
    assert m.momentum_change == pytest.approx((linear, angular), rel=1e-6, abs=1e-16)
    assert m.energy_change == pytest.approx(np.abs(T - T[0]).max(), rel=1e-12) and m.energy_change > 1e-4
    assert m.peak_torque == tuple(np.abs(sim.tau).max(axis=0)) and min(m.peak_torque) > 0
    ends = [np.linalg.norm(sim.x_h[-1, 3 * k : 3 * k + 2] - plan.x_h[-1, 3 * k : 3 * k + 2]) for k in range(2)]
    assert m.ee_position_error == pytest.approx(tuple(ends), rel=1e-12)
    assert m.tracking_error == np.abs(sim.q[:, 3:] - sim.phi_d).max() > 0


# ---------------------------------------------------------------- null-space motion (eq 15)

@pytest.mark.parametrize("level", ["joint", "task"])
def test_null_space_motion_moves_only_the_dependent_coordinates_and_stays_reactionless(paper_backend, level):
    """With two dependent coordinates and one reaction row, xi_dot moves the robot in the null
    space (eq 15): the prescribed coordinates follow the same profiles as without it, the
    dependent ones move, and H~_bm phi_dot stays zero."""
    s = load_scenario("paper:IV-A", overrides=("segments[0].duration=30.0",))
    p = s.robot.parameters()
    if level == "joint":
        names, moved = ("phi1", "phi2", "phi4", "phi5"), [2, 5]
        segment = dataclasses.replace(s.segments[0], level="joint", independent=names, end={}, end_velocity={})
    else:  # strategy A: the hands' positions prescribed, both orientations dependent
        segment, moved = s.segments[0], [2, 5]

    def xi_dot(t):
        out = np.zeros((len(t), 6))
        out[:, moved] = 0.01
        return out

    still = plan_segments(paper_backend, p, s.q0, (segment,), s.planner)
    nulled = plan_segments(paper_backend, p, s.q0, (dataclasses.replace(segment, xi_dot=xi_dot),), s.planner)
    assert still.ok and nulled.ok
    coordinates = nulled.q[:, 3:] if level == "joint" else nulled.x_h
    reference = still.q[:, 3:] if level == "joint" else still.x_h
    prescribed = [0, 1, 3, 4]
    np.testing.assert_allclose(coordinates[:, prescribed], reference[:, prescribed], rtol=0, atol=1e-9)
    assert np.abs(coordinates[:, moved] - reference[:, moved]).max() > 1e-2
    assert nulled.residual.max() < 1e-12 and np.abs(nulled.qdot[:, 2]).max() < 1e-12


# ---------------------------------------------------------------- planar distances

def _sampled(a, b, count=4001) -> np.ndarray:
    return a + np.linspace(0.0, 1.0, count)[:, None] * (b - a)


def test_the_planar_distances_agree_with_brute_force():
    """Point-segment, segment-segment (crossings included) and segment-box clearances against
    dense sampling of the segments, on random segments near and across each other."""
    rng = np.random.default_rng(5)
    crossings = 0
    for _ in range(200):
        a, b, c, d, point = (rng.uniform(-1, 1, 2) for _ in range(5))
        A = _sampled(a, b)
        assert point_segment_distance(point, a, b) == pytest.approx(np.linalg.norm(A - point, axis=1).min(), abs=1e-3)
        # every sample of ab against cd (the point-segment distance, itself checked just above)
        brute = point_segment_distance(A, np.broadcast_to(c, A.shape), np.broadcast_to(d, A.shape)).min()
        exact = segment_segment_distance(a, b, c, d)
        assert exact <= brute + 1e-12 and brute - exact < 2e-3, (a, b, c, d, exact, brute)
        crossings += exact == 0.0
        half = np.array([0.4, 0.25])
        inside = (np.abs(A[:, 0]) <= half[0]) & (np.abs(A[:, 1]) <= half[1])
        clearance = segment_box_clearance(a, b, half)
        if inside.any():  # minus the depth of the deepest point
            depth = np.minimum(half[0] - np.abs(A[inside, 0]), half[1] - np.abs(A[inside, 1])).max()
            assert clearance <= 0 and -depth - 2e-3 < clearance <= -depth + 1e-12, (a, b, clearance, depth)
        else:
            box = np.clip(A, -half, half)
            assert clearance == pytest.approx(np.linalg.norm(A - box, axis=1).min(), abs=1e-3)
    assert crossings > 20  # the crossing branch is exercised


# ---------------------------------------------------------------- the spinning object

def test_the_grapple_points_turn_with_the_object_into_their_capture_positions():
    """At the capture time the points are where the scenario puts them; their rate of change
    (central differences) is the grapple velocity omega x (g - c) the planner's targets use;
    half a turn earlier they are opposite, across the centre."""
    obj = load_scenario("paper:III-C").object
    T = 120.0
    np.testing.assert_allclose(obj.grapple_positions([T], T)[0], obj.grapple, rtol=0, atol=1e-15)
    dt = 1e-4
    for t in (0.0, 61.3, T):
        ahead, behind = obj.grapple_positions([t + dt], T)[0], obj.grapple_positions([t - dt], T)[0]
        here = obj.grapple_positions([t], T)[0]
        rotated = dataclasses.replace(obj, grapple=tuple(map(tuple, here)))
        for k in range(len(obj.grapple)):
            np.testing.assert_allclose((ahead[k] - behind[k]) / (2 * dt), rotated.grapple_velocity(k), rtol=1e-7, atol=1e-12)
    half = obj.grapple_positions([T - np.pi / obj.spin_rate], T)[0]
    np.testing.assert_allclose(half, 2 * np.asarray(obj.center) - np.asarray(obj.grapple), atol=1e-12)
