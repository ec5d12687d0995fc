"""The optimal reactionless planner: a direct-collocation NLP solved with IPOPT (section V's
future work 1 and 2: a systematic choice of via points, and the minimum-energy path).

The decisions are the paper's own: via points of the joints (eq 16 at joint level, eq 17) at
the knots t_k = k T/N, each with position, velocity and acceleration, joined by quintic
Hermite pieces (a C2 path). The motion starts at rest from the scenario's configuration.

- **Reactionless.** H̃_bm φ̇ = 0 (eq 4) is an equality at three Gauss points in every interval
  and at every knot. With the momentum zero and the base attitude therefore constant, the
  system's centre of mass stays where it was, so the base position is an algebraic function
  of the joints: no base states to integrate.
- **Objective.** The energy ∫ τᵀτ dt, with τ from the free-floating inverse dynamics, by 3-point
  Gauss quadrature on every interval. Alternatives: the kinetic-energy integral
  ∫ φ̇ᵀ H_m φ̇ dt, and a wanted end-effector orientation at capture.
- **Constraints.**
  - the end-effectors at the grapple points at T, with the grapple points' velocity;
  - S(H̃_bm^d) of the dependent joint (eq 14) above a margin;
  - every link clear of the object and of the base;
  - optionally, each arm's det J_gk (the dynamic singularity index) keeping its start sign
    above a margin along the whole path;
  - on the last ``final`` seconds, S(H̃_bh^d) and every S(J_gk) above margins.

  All of these are imposed at the Gauss points and the knots.
- **Verified plan.** The solution is re-planned by the exact planners (``plan_segments``): a
  joint-level segment (eq 17) on the optimised joint paths, then a task-level segment (eq 15)
  that meets the grapple points at their velocity exactly. That plan is integrated with error
  control and reactionless to rounding, and every margin is measured again on its fine grid.
  The dependent joint and the base come from H̃_bm there, so the base never turns.

Only the robot's structure, N and the final window shape the NLP's graph. Everything else is
an NLP parameter: the robot's parameters, the start, the object, the margins, the weights and
the dependent joint. One expanded NLP therefore serves every scenario of that shape in a
process. Generating its functions as C does not pay here: the exact Hessian of eight intervals
is 118 MB of C.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
from dataclasses import dataclass, field, replace
from functools import lru_cache

import casadi as ca
import numpy as np

from . import planar as kin
from .backend import Backend, load_backend
from .calls import map_columns
from .coordinates import coordinate_names, mask_of
from .errors import ScenarioError
from .ik import arm_ik
from .model import base_rates
from .plan import Plan
from .planner import SegmentSpec, plan_segments
from .profiles import Quintic, QuinticSpline, hermite_weights
from .robot import n_parameters
from .scenario import Scenario

#: the independent coordinates of the closing task-level segment: both end-effectors' translations
TRANSLATIONS = ("x", "y")
#: 3-point Gauss-Legendre nodes and weights on [0, 1] (exact for degree-5 integrands)
GAUSS = np.array([0.5 - math.sqrt(15) / 10, 0.5, 0.5 + math.sqrt(15) / 10])
GAUSS_WEIGHTS = np.array([5 / 18, 8 / 18, 5 / 18])
#: where in an interval the path constraints are imposed: the Gauss points and the closing knot
CHECK_POINTS = np.append(GAUSS, 1.0)
#: sample points along every link for the clearance constraints (fractions of its length)
LINK_FRACTIONS = (0.0, 0.25, 0.5, 0.75, 1.0)


@dataclass(frozen=True)
class OptimalOptions:
    """intervals : collocation intervals N (knots every T/N s); final : seconds of the closing
    task-level segment, a whole number of intervals (None: one interval); S_margin : S of the
    dependent joint's H̃_bm entry and of H̃_bh^d on the final segment >= S_margin times their
    start values; J_margin : |det J_gk| >= J_margin (m^2) on the final segment; J_margin_path :
    det J_gk keeps its start sign with |det J_gk| >= J_margin_path along the whole path (None:
    not imposed); clearance : m between links and the object and the base (the last
    ``tip_exclusion`` m of each end-effector link are exempt from the object: it grasps it);
    objective : "energy" (∫ τᵀτ dt) or "kinetic" (∫ φ̇ᵀ H_m φ̇ dt); orientation : {arm index:
    angle (rad)} wanted at capture, weighted by ``orientation_weight``; max_time : IPOPT's
    wall-time limit (s); tolerance : IPOPT's; verbose : IPOPT's iteration log on standard output."""

    intervals: int = 8
    final: float | None = None
    S_margin: float = 0.2
    J_margin: float = 0.05
    J_margin_path: float | None = None
    clearance: float = 0.05
    tip_exclusion: float = 0.1
    objective: str = "energy"
    orientation: dict = field(default_factory=dict)
    orientation_weight: float = 1.0
    max_time: float = 60.0
    tolerance: float = 1e-8
    verbose: bool = False

    def __post_init__(self) -> None:
        if not (isinstance(self.intervals, int) and not isinstance(self.intervals, bool) and 4 <= self.intervals <= 200):
            raise ScenarioError("optimal.intervals", f"must be an integer from 4 to 200, got {self.intervals!r}")
        if self.objective not in ("energy", "kinetic"):
            raise ScenarioError("optimal.objective", f"must be 'energy' or 'kinetic', got {self.objective!r}")
        if self.final is not None and not (_is_number(self.final) and self.final > 0):
            raise ScenarioError("optimal.final", f"must be a positive number of seconds, got {self.final!r}")
        if self.J_margin_path is not None and not (_is_number(self.J_margin_path) and self.J_margin_path >= 0):
            raise ScenarioError("optimal.J_margin_path", f"must be a non-negative number or None, got {self.J_margin_path!r}")
        for name in ("S_margin", "J_margin", "clearance", "tip_exclusion", "orientation_weight", "max_time", "tolerance"):
            value = getattr(self, name)
            if not (_is_number(value) and value >= 0):
                raise ScenarioError(f"optimal.{name}", f"must be a non-negative number, got {value!r}")
        if not isinstance(self.orientation, dict):
            raise ScenarioError("optimal.orientation", "must map arm indices to angles (rad)")
        for arm, angle in self.orientation.items():
            if not (isinstance(arm, int) and _is_number(angle)):
                raise ScenarioError(f"optimal.orientation.{arm}", f"must map an arm index to an angle (rad), got {angle!r}")


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class Violation:
    """A constraint group violated at the solver's last iterate: by how much, and where."""

    name: str
    worst: float
    where: str


@dataclass(frozen=True)
class OptimalResult:
    """What the optimiser found and how.

    plan : the verified plan (re-planned on the fine grid), None on failure; node_times (N+1,);
    knots : (N+1, 3, n) joint positions, velocities and accelerations at the knots; dependent :
    the joint taken from H̃_bm; energy : of the verified plan (N^2 m^2 s); cost : the NLP's
    objective; IPOPT's status, iterations, times and final constraint violation; binding : the
    violated constraint groups when it failed; margins measured on the verified plan.
    """

    success: bool
    status: str
    plan: Plan | None
    node_times: np.ndarray
    knots: np.ndarray
    dependent: str
    cost: float
    energy: float
    iterations: int
    solve_seconds: float
    setup_seconds: float
    constraint_violation: float
    binding: tuple[Violation, ...]
    intervals: int
    warm_start: str
    min_S: float = float("nan")
    min_S_J_g_arms_final: float = float("nan")
    min_S_J_g_arms: float = float("nan")
    min_clearance: float = float("nan")

    def describe(self) -> str:
        if self.success:
            return (f"{self.status}: energy {self.energy:.4g} N^2 m^2 s, {self.iterations} iterations in "
                    f"{self.solve_seconds:.2f} s ({self.intervals} intervals), min S {self.min_S:.4g}, "
                    f"clearance {self.min_clearance:.3f} m")
        worst = "; ".join(f"{v.name} by {v.worst:.3g} at {v.where}" for v in self.binding[:4]) or "none identified"
        return f"{self.status} after {self.iterations} iterations; binding constraints: {worst}"


def plan_energy(backend: Backend, p: np.ndarray, plan: Plan) -> float:
    """∫ τᵀτ dt along a plan, τ from the free-floating inverse dynamics (N^2 m^2 s)."""
    tau = map_columns(backend, "inverse_dynamics", plan.q.T, plan.qdot.T, plan.qddot[:, kin.BASE_DOF:].T, p)[0].T
    return float(np.trapezoid((tau**2).sum(axis=1), plan.t))


# ---------------------------------------------------------------------------------------------
# the transcription


def _layout(structure: tuple[int, ...]) -> tuple[tuple[str, int], ...]:
    """The NLP parameter vector's parts, in order."""
    k, n = len(structure), sum(structure)
    return (("p", n_parameters(structure)), ("theta_b", 1), ("com", 2), ("h", 1), ("select", n), ("center", 2),
            ("keep_out", 1), ("tip", 1), ("half", 2), ("sign_J", k), ("react_scale", 1), ("S_task_scale", 1), ("w_energy", 1), ("w_kinetic", 1),
            ("scale", 1), ("target", 2 * k), ("target_v", 2 * k), ("theta_wanted", k), ("theta_weight", k),
            ("select_task", kin.TASK_DIM * k))


def _unpack(P, structure) -> dict:
    out, i = {}, 0
    for name, size in _layout(structure):
        out[name] = P[i : i + size]
        i += size
    return out


def _configuration(phi, P: dict, structure):
    """q with the base where zero momentum puts it: attitude constant, centre of mass fixed."""
    at_origin = ca.vertcat(0, 0, P["theta_b"], phi)
    bodies = kin.bodies(at_origin, P["p"], structure)
    mass = sum(b.mass for b in bodies)
    com = sum(b.mass * b.position for b in bodies) / mass
    return ca.vertcat(P["com"] - com, P["theta_b"], phi)


def _link_samples(q, p, structure, tip_exclusion):
    """Points along every link at LINK_FRACTIONS; the last link of an arm stops tip_exclusion short."""
    points = kin.chain_points(q, p, structure)
    out, column = [], 0
    for n in structure:
        for i in range(n):
            a, b = points[:, column + i], points[:, column + i + 1]
            last = i == n - 1
            for f in LINK_FRACTIONS:
                frac = f * (1 - tip_exclusion / ca.norm_2(b - a)) if last else f
                out.append(a + frac * (b - a))
        column += n + 1
    return ca.horzcat(*out)


@dataclass(frozen=True)
class _Transcription:
    """The SX building blocks: a point's quantities, an interval's and the capture conditions."""

    interval: ca.Function
    window: ca.Function
    capture: ca.Function
    ee_motion: ca.Function
    path_names: tuple[str, ...]
    window_names: tuple[str, ...]


@lru_cache(maxsize=8)
def _transcription(structure: tuple[int, ...]) -> _Transcription:
    symbolic = load_backend(structure, prefer="casadi")
    nb, n, k = kin.BASE_DOF, sum(structure), len(structure)
    P_sym = ca.SX.sym("P", sum(size for _, size in _layout(structure)))
    P = _unpack(P_sym, structure)
    phi, phi_dot, phi_ddot = (ca.SX.sym(s, n) for s in ("phi", "phi_dot", "phi_ddot"))
    q = _configuration(phi, P, structure)
    H = symbolic["inertia"](q, P["p"])[0]
    qdot = ca.vertcat(base_rates(H, phi_dot), phi_dot)
    Htilde_bm, Htilde_bh = symbolic["reaction_rows"](q, P["p"])
    tau, base_accel = symbolic["inverse_dynamics"](q, qdot, phi_ddot, P["p"])
    density = P["w_energy"] * ca.sumsqr(tau) + P["w_kinetic"] * ca.bilin(H[nb:, nb:], phi_dot, phi_dot)

    # path margins: S(Htilde_bm^d)^2, object and base clearances, signed det J_gk
    samples = _link_samples(q, P["p"], structure, P["tip"])
    # distances (m), not their squares, and a p-norm box below: constraints of order one
    object_clear = (ca.sqrt(ca.sum1((samples - P["center"]) ** 2)) - P["keep_out"]).T
    c, s = ca.cos(q[2]), ca.sin(q[2])
    rel = samples - q[0:2]
    # outside the inflated base: its 8-norm (|x/a|^8 + |y/b|^8)^(1/8) >= 1 is smooth, unlike the
    # box distance; an arm's first sample is its mount, on the base by definition
    bx, by = c * rel[0, :] + s * rel[1, :], -s * rel[0, :] + c * rel[1, :]
    outside = (((bx / P["half"][0]) ** 8 + (by / P["half"][1]) ** 8) ** 0.125 - 1).T
    per_link, keep, column = len(LINK_FRACTIONS), [], 0
    for count in structure:
        keep += [column + j for j in range(per_link * count) if j != 0]
        column += per_link * count
    J_g = symbolic["jacobians"](q, P["p"])[2]
    blocks, column = [], 0
    for a, count in enumerate(structure):
        blocks.append(kin_block_det(J_g, a, column, count))
        column += count
    dets = ca.vertcat(*blocks)
    margins = ca.vertcat(ca.dot(P["select"], Htilde_bm.T) ** 2, object_clear, outside[keep], P["sign_J"] * dets)
    path_names = (("S(Htilde_bm^d) margin",) + ("object clearance",) * object_clear.numel()
                  + ("base clearance",) * len(keep) + tuple(f"S(J_g{a + 1}) margin" for a in range(k)))
    # the reactionless condition and its time derivative: tau depends on phi_ddot, and without
    # d/dt (Htilde_bm phi_dot) = 0 the quadrature would price accelerations that no reactionless
    # path has (8 intervals then "found" a tenth of the true energy). The derivative is the base's
    # angular acceleration, which the inverse dynamics computes anyway (no derivative of Htilde_bm)
    residual = ca.vertcat(P["react_scale"] * Htilde_bm @ phi_dot, P["h"] ** 2 * base_accel[kin.LINEAR_DIM:])
    point = ca.Function("point", [phi, phi_dot, phi_ddot, P_sym], [residual, density, margins], {"cse": True})

    # the closing task-level window: S(Htilde_bh^d)^2 of the dependent task coordinates, det(J_gk)^2
    A_d = Htilde_bh * (1 - P["select_task"].T)
    window_point = ca.Function("window_point", [phi, P_sym], [ca.vertcat(ca.sumsqr(A_d) * P["S_task_scale"], dets**2)], {"cse": True})
    window_names = ("S(Htilde_bh^d) margin (final segment)",) + tuple(f"S(J_g{a + 1}) margin (final segment)" for a in range(k))

    # an interval between knots a and b: knot data [phi; h phi_dot; h^2 phi_ddot]
    xa, xb = ca.SX.sym("x_a", 3 * n), ca.SX.sym("x_b", 3 * n)
    h = P["h"]
    data = [xa[:n], xa[n : 2 * n], xa[2 * n :], xb[:n], xb[n : 2 * n], xb[2 * n :]]
    w, dw, ddw = hermite_weights(CHECK_POINTS)
    equalities, inequalities, window_rows, cost = [], [], [], 0
    for j in range(len(CHECK_POINTS)):
        x = sum(float(w[j, i]) * data[i] for i in range(6))
        v = sum(float(dw[j, i]) * data[i] for i in range(6)) / h
        acc = sum(float(ddw[j, i]) * data[i] for i in range(6)) / h**2
        residual, e, m = point(x, v, acc, P_sym)
        equalities.append(h * residual)
        inequalities.append(m)
        window_rows.append(window_point(x, P_sym))
        if j < len(GAUSS):
            cost += h * float(GAUSS_WEIGHTS[j]) * e
    interval = ca.Function("interval", [xa, xb, P_sym], [ca.vertcat(*equalities), P["scale"] * cost, ca.vertcat(*inequalities)],
                           ["x_a", "x_b", "P"], ["reactionless", "cost", "margins"], {"cse": True})
    window = ca.Function("window", [xa, xb, P_sym], [ca.vertcat(*window_rows)], {"cse": True})

    # capture: translations and their velocities at T; orientation wanted as a cost
    xT = ca.SX.sym("x_T", 3 * n)
    qT = _configuration(xT[:n], P, structure)
    HT = symbolic["inertia"](qT, P["p"])[0]
    phi_dot_T = xT[n : 2 * n] / h
    qdot_T = ca.vertcat(base_rates(HT, phi_dot_T), phi_dot_T)
    J_b, J_m = symbolic["jacobians"](qT, P["p"])[:2]
    pose = symbolic["ee_pose"](qT, P["p"])
    twist = ca.horzcat(J_b, J_m) @ qdot_T
    rows = [kin.TASK_DIM * a + j for a in range(k) for j in range(len(TRANSLATIONS))]
    angles = ca.vertcat(*[pose[kin.TASK_DIM * a + 2] for a in range(k)])
    orientation = ca.sum1(P["theta_weight"] * (angles - P["theta_wanted"]) ** 2)
    capture = ca.Function("capture", [xT, P_sym], [ca.vertcat(pose[rows] - P["target"], h * (twist[rows] - P["target_v"])), orientation],
                          {"cse": True})
    twist_of_path = ca.horzcat(*symbolic["jacobians"](q, P["p"])[:2]) @ qdot
    ee_motion = ca.Function("ee_motion", [phi, phi_dot, P_sym], [symbolic["ee_pose"](q, P["p"])[rows], twist_of_path[rows]], {"cse": True})
    return _Transcription(interval, window, capture, ee_motion, path_names, window_names)


def kin_block_det(J_g, arm: int, column: int, count: int):
    """det of arm ``arm``'s own block of J_g (its task rows, its joints): the sign tells the elbow branch."""
    rows = slice(kin.TASK_DIM * arm, kin.TASK_DIM * arm + kin.TASK_DIM)
    return ca.det(J_g[rows, column : column + count])


@dataclass(frozen=True, eq=False)  # hashed by identity: _nlp caches one per shape
class _NLP:
    """An NLP ready to solve: the problem's functions and the row layout of its constraints."""

    problem: dict
    rows: dict
    structure: tuple[int, ...]
    N: int
    final_intervals: int


@lru_cache(maxsize=16)
def _nlp(structure: tuple[int, ...], N: int, final_intervals: int) -> _NLP:
    """The MX problem: knots as variables, interval functions mapped over the grid."""
    t = _transcription(structure)
    n = sum(structure)
    X = ca.MX.sym("X", 3 * n, N + 1)
    P = ca.MX.sym("P", t.interval.size1_in(2))
    equalities, cost, margins = t.interval.map(N, "serial")(X[:, :-1], X[:, 1:], P)
    window = t.window.map(final_intervals, "serial")(X[:, N - final_intervals : -1], X[:, N - final_intervals + 1 :], P)
    capture, orientation = t.capture(X[:, -1], P)
    g = ca.vertcat(ca.vec(equalities), ca.vec(margins), ca.vec(window), capture)
    sizes = {"reactionless": equalities.numel(), "margins": margins.numel(), "window": window.numel(), "capture": capture.numel()}
    rows, start = {}, 0
    for name, size in sizes.items():
        rows[name] = (start, start + size)
        start += size
    problem = {"x": ca.vec(X), "p": P, "f": ca.sum2(cost) + orientation, "g": g}
    return _NLP(problem, rows, structure, N, final_intervals)


@lru_cache(maxsize=16)
def _solver(nlp: _NLP, max_time: float, tolerance: float, verbose: bool) -> ca.Function:
    """IPOPT on the NLP expanded to SX (its Hessian in the CasADi virtual machine), kept per
    process so a second solve of the same shape (a warm start after a cold one, a sweep) skips
    the expansion."""
    return ca.nlpsol("rlplan_nlp", "ipopt", nlp.problem, {"print_time": False, "expand": True, "ipopt": {
        "print_level": 5 if verbose else 0, "max_wall_time": float(max_time), "tol": tolerance,
        "max_iter": 3000, "linear_solver": "mumps", "sb": "yes"}})


# ---------------------------------------------------------------------------------------------
# problem data, starts and the solve


def _parameters(scenario: Scenario, options: OptimalOptions, dependent: int, h: float, reference: float,
                Htilde0: np.ndarray, S_bh0: float) -> np.ndarray:
    """The NLP parameter vector; S(Htilde_bm^d), S(Htilde_bh^d) and the reactionless rows are
    scaled by their start values, so every margin is relative and every row of order one."""
    structure = scenario.robot.structure
    symbolic = load_backend(structure, prefer="casadi")
    p, q0 = scenario.robot.parameters(), scenario.q0
    n, k = sum(structure), len(structure)
    bodies = kin.bodies(ca.DM(q0), ca.DM(p), structure)
    com = np.asarray(sum(b.mass * b.position for b in bodies) / sum(b.mass for b in bodies)).ravel()
    obj = scenario.object
    J_g = np.asarray(symbolic["jacobians"](q0, p)[2])
    signs, column = [], 0
    for a, count in enumerate(structure):
        signs.append(np.sign(np.linalg.det(J_g[3 * a : 3 * a + 3, column : column + count])) or 1.0)
        column += count
    wanted = np.zeros(k)
    weight = np.zeros(k)
    for arm, angle in options.orientation.items():
        if not 0 <= arm < k:
            raise ScenarioError(f"optimal.orientation.{arm}", f"is not an arm index (0 to {k - 1})")
        wanted[arm], weight[arm] = angle, options.orientation_weight
    mask_t = mask_of("task", structure, _independent(structure), "optimal")
    values = {
        "p": p, "theta_b": [q0[2]], "com": com, "h": [h], "select": np.eye(n)[dependent] / abs(Htilde0[dependent]),
        "center": obj.center, "keep_out": [obj.radius + options.clearance], "tip": [options.tip_exclusion],
        "half": np.asarray(scenario.robot.base.size) / 2 + options.clearance, "sign_J": signs,
        "react_scale": [1.0 / np.linalg.norm(Htilde0)], "S_task_scale": [1.0 / S_bh0**2],
        "w_energy": [1.0 if options.objective == "energy" else 0.0], "w_kinetic": [1.0 if options.objective == "kinetic" else 0.0],
        "scale": [1.0 / max(reference, 1e-12)],
        "target": [obj.grapple[a][j] for a in range(k) for j in range(2)],
        "target_v": [obj.grapple_velocity(a)[j] for a in range(k) for j in range(2)],
        "theta_wanted": wanted, "theta_weight": weight, "select_task": mask_t,
    }
    return np.concatenate([np.asarray(values[name], dtype=float).ravel() for name, _ in _layout(structure)])


def _independent(structure) -> tuple[str, ...]:
    return tuple(f"ee{a + 1}.{c}" for a in range(len(structure)) for c in TRANSLATIONS)


def cold_start(scenario: Scenario, times: np.ndarray) -> np.ndarray:
    """An initial guess without any plan: every joint on one quintic (eq 12) from the start to an
    IK pose at the grapple points (each hand pointing along its mount-to-grapple line, the
    elbow on its start branch; the base held at its start pose), sampled at the knots as
    (N+1, 3, n) positions, velocities and accelerations."""
    q0, nb = scenario.q0, kin.BASE_DOF
    goal, column = [], 0
    for a, arm in enumerate(scenario.robot.arms):
        count = len(arm.links)
        start = q0[nb + column : nb + column + count]
        branch = "negative" if count > 1 and start[1] < 0 else "positive"
        gx, gy = scenario.object.grapple[a]
        c, s = math.cos(q0[2]), math.sin(q0[2])
        mx, my = q0[0] + c * arm.mount[0] - s * arm.mount[1], q0[1] + s * arm.mount[0] + c * arm.mount[1]
        goal.append(_grasp_pose(arm, q0, (gx, gy), (mx, my), scenario.object.center, branch, start))
        column += count
    phi0, phiT = q0[nb:], np.concatenate(goal)
    T = times[-1]
    s = times / T
    shape = np.stack([10 * s**3 - 15 * s**4 + 6 * s**5, (30 * s**2 - 60 * s**3 + 30 * s**4) / T,
                      (60 * s - 180 * s**2 + 120 * s**3) / T**2], axis=1)
    knots = shape[:, :, None] * (phiT - phi0)[None, None, :]
    knots[:, 0, :] += phi0
    return knots


def _grasp_pose(arm, q0, grapple, mount, center, branch, fallback) -> np.ndarray:
    """Joint angles with the hand at ``grapple`` pointing as near the object's centre as it can
    reach (so the hand approaches from outside), turning toward the mount-to-grapple line."""
    inward = math.atan2(center[1] - grapple[1], center[0] - grapple[0])
    along = math.atan2(grapple[1] - mount[1], grapple[0] - mount[0])
    turn = math.remainder(along - inward, 2 * math.pi)
    for f in np.linspace(0.0, 1.0, 21):
        try:
            return arm_ik(arm, tuple(q0[:3]), (*grapple, inward + f * turn), branch, "object.grapple")
        except ScenarioError:
            continue
    return fallback  # out of reach from the start pose: leave that arm's guess still


def warm_knots(plan: Plan, times: np.ndarray) -> np.ndarray:
    """A plan's joint positions, velocities and accelerations at the knot times, (N+1, 3, n)."""
    nb = kin.BASE_DOF
    return np.stack([np.stack([np.interp(times, plan.t, values[:, nb + i]) for i in range(values.shape[1] - nb)], axis=1)
                     for values in (plan.q, plan.qdot, plan.qddot)], axis=1)


def optimize(scenario: Scenario, backend: Backend | None = None, options: OptimalOptions = OptimalOptions(),
             warm_start: Plan | None = None, warm_label: str = "none", progress=None) -> OptimalResult:
    """Minimum-energy reactionless capture for ``scenario`` (its start, object and capture time).

    ``warm_start``: a plan of the same scenario (e.g. strategy A, B or C) to seed the solver;
    otherwise ``cold_start``. ``progress(iteration)`` is called by IPOPT.
    """
    setup_started = time.perf_counter()
    if scenario.object is None:
        raise ScenarioError("object", "the optimal planner captures an object: the scenario has none")
    structure = scenario.robot.structure
    if any(count != 3 for count in structure):
        raise ScenarioError("robot.arms", "the optimal planner ends at task level with (x, y) prescribed per arm: "
                                          "every arm needs 3 links")
    backend = backend or load_backend(structure)
    symbolic = load_backend(structure, prefer="casadi")
    p, q0 = scenario.robot.parameters(), scenario.q0
    n = sum(structure)
    T, N = scenario.duration, options.intervals
    h = T / N
    final_intervals = 1 if options.final is None else round(options.final / h)
    if not 1 <= final_intervals < N or (options.final is not None and abs(final_intervals * h - options.final) > 1e-9 * T):
        raise ScenarioError("optimal.final", f"must be a whole number of intervals ({h:g} s each) shorter than the duration "
                                             f"({T:g} s), got {options.final!r}")
    # the dependent joint: where |Htilde_bm| is largest at the start, so its entry stays far from zero
    Htilde0 = np.asarray(symbolic["reaction_rows"](q0, p)[0]).ravel()
    dependent = int(np.argmax(np.abs(Htilde0)))
    mask_t = mask_of("task", structure, _independent(structure), "optimal")
    S_bh0 = float(symbolic["singularity"](q0, mask_t, np.zeros(n), p)[1])
    reference = plan_energy(backend, p, warm_start) if warm_start is not None and warm_start.ok else 0.01
    P = _parameters(scenario, options, dependent, h, reference, Htilde0, S_bh0)

    nlp = _nlp(structure, N, final_intervals)
    solver = _solver(nlp, float(options.max_time), float(options.tolerance), bool(options.verbose))
    times = h * np.arange(N + 1)
    knots = warm_knots(warm_start, times) if warm_start is not None else cold_start(scenario, times)
    knots = knots * np.array([1.0, h, h * h])[None, :, None]  # to the scaled knot data
    x0 = knots.reshape(N + 1, 3 * n).T  # columns are knots: [phi; h phi_dot; h^2 phi_ddot]
    lbx, ubx = np.full_like(x0, -np.inf), np.full_like(x0, np.inf)
    lbx[:, 0] = ubx[:, 0] = np.concatenate([q0[kin.BASE_DOF:], np.zeros(2 * n)])  # from rest
    lbx[2 * n :, -1] = ubx[2 * n :, -1] = 0.0  # and arriving without acceleration, as eq 12
    x0[:, 0], x0[2 * n :, -1] = lbx[:, 0], 0.0
    lbg, ubg = _bounds(nlp, scenario, options)

    iterations = [0]
    setup_seconds = time.perf_counter() - setup_started
    started = time.perf_counter()
    with _interrupts_recorded() as interrupted:
        solution = solver(x0=x0.T.ravel(), p=P, lbx=lbx.T.ravel(), ubx=ubx.T.ravel(), lbg=lbg, ubg=ubg)
    if interrupted:  # CasADi turns Ctrl-C inside IPOPT into a failed solve: hand it back to the caller
        raise KeyboardInterrupt
    solve_seconds = time.perf_counter() - started
    stats = solver.stats()
    status = str(stats.get("return_status", "unknown"))
    iterations[0] = int(stats.get("iter_count", 0))
    if progress is not None:
        progress(iterations[0])
    x = np.asarray(solution["x"]).reshape(N + 1, 3 * n)
    g = np.asarray(solution["g"]).ravel()
    violation = float(max(np.max(np.maximum(lbg - g, 0), initial=0), np.max(np.maximum(g - ubg, 0), initial=0)))
    result_knots = (x.reshape(N + 1, 3, n) / np.array([1.0, h, h * h])[None, :, None])
    common = dict(node_times=times, knots=result_knots, dependent=f"phi{dependent + 1}", cost=float(solution["f"]),
                  iterations=iterations[0], solve_seconds=solve_seconds, setup_seconds=setup_seconds,
                  constraint_violation=violation, intervals=N, warm_start=warm_label)
    binding = _binding(nlp, g, lbg, ubg, times)
    if not stats.get("success", False):
        return OptimalResult(False, status, None, energy=float("nan"), binding=binding, **common)
    plan = replan(scenario, backend, times, result_knots, dependent, N - final_intervals, P)
    from .collision import clearances

    c = clearances(plan, scenario, backend)
    ok = plan.ok and c.collision_free
    why = "" if ok else (f", but the re-planned path is {plan.status}" if not plan.ok else ", but the re-planned path collides")
    final_rows = plan.segment == plan.segment.max()
    return OptimalResult(ok, status + why, plan, energy=plan_energy(backend, p, plan) if plan.ok else float("nan"),
                         binding=binding, min_S=float(plan.S.min()),
                         min_S_J_g_arms_final=float(plan.S_J_g_arms[final_rows].min()),
                         min_S_J_g_arms=float(plan.S_J_g_arms.min()), min_clearance=float(c.minimum), **common)


def _bounds(nlp: _NLP, scenario: Scenario, options: OptimalOptions):
    """lbg, ubg: equalities at zero, margins from the options (a disabled one at -inf)."""
    t = _transcription(scenario.robot.structure)
    k = len(scenario.robot.structure)
    size = nlp.rows["capture"][1]
    lbg, ubg = np.zeros(size), np.zeros(size)
    a, b = nlp.rows["margins"]
    per_point = np.zeros(len(t.path_names))
    per_point[0] = options.S_margin**2
    J_path = -np.inf if options.J_margin_path is None else options.J_margin_path
    per_point[-k:] = J_path
    lbg[a:b], ubg[a:b] = np.tile(per_point, (b - a) // len(per_point)), np.inf
    a, b = nlp.rows["window"]
    per_point = np.array([options.S_margin**2] + [options.J_margin**2] * k)
    lbg[a:b], ubg[a:b] = np.tile(per_point, (b - a) // len(per_point)), np.inf
    return lbg, ubg


def _binding(nlp: _NLP, g, lbg, ubg, times) -> tuple[Violation, ...]:
    """The constraint groups violated at the last iterate, worst first (for an infeasible result)."""
    t = _transcription(nlp.structure)
    points = len(CHECK_POINTS)
    h = times[1] - times[0]
    groups = []
    a, b = nlp.rows["reactionless"]
    groups += [(("reactionless (Htilde_bm phi_dot = 0)", "reactionless rate (d/dt Htilde_bm phi_dot = 0)")[i % 2], i,
                h * (i // (2 * points) + CHECK_POINTS[(i // 2) % points])) for i in range(b - a)]
    a, b = nlp.rows["margins"]
    m = len(t.path_names)
    groups += [(t.path_names[i % m], i, h * (i // (m * points) + CHECK_POINTS[(i // m) % points])) for i in range(b - a)]
    a, b = nlp.rows["window"]
    w = len(t.window_names)
    start = times[nlp.N - nlp.final_intervals]
    groups += [(t.window_names[i % w], i, start + h * (i // (w * points) + CHECK_POINTS[(i // w) % points])) for i in range(b - a)]
    a, b = nlp.rows["capture"]
    half = (b - a) // 2
    groups += [("capture position" if i < half else "capture velocity", i, times[-1]) for i in range(b - a)]
    offsets = [nlp.rows[name][0] for name in ("reactionless", "margins", "window", "capture")]
    counts = [nlp.rows[name][1] - nlp.rows[name][0] for name in ("reactionless", "margins", "window", "capture")]
    merged: dict[str, Violation] = {}
    index = 0
    for offset, count in zip(offsets, counts):
        for name, i, when in groups[index : index + count]:
            row = offset + i
            worst = max(lbg[row] - g[row], g[row] - ubg[row])
            if worst > 1e-6 and (name not in merged or worst > merged[name].worst):
                merged[name] = Violation(name, float(worst), "t = end" if name.startswith("capture") else f"t = {when:.1f} s")
        index += count
    return tuple(sorted(merged.values(), key=lambda v: -v.worst))


@contextlib.contextmanager
def _interrupts_recorded():
    """Record SIGINT during the block (and still interrupt it): yields a list that is non-empty
    after an interrupt. Only the main thread can install signal handlers; elsewhere it records nothing."""
    seen: list[bool] = []
    if threading.current_thread() is not threading.main_thread():
        yield seen
        return
    previous = signal.getsignal(signal.SIGINT)

    def handler(signum, frame):
        seen.append(True)
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, handler)
    try:
        yield seen
    finally:
        signal.signal(signal.SIGINT, previous)


def replan(scenario: Scenario, backend: Backend, times, knots, dependent: int, split: int, P: np.ndarray) -> Plan:
    """The exact planners run on the optimised path: joint level (eq 17) to knot ``split`` with
    the independent joints on the NLP's quintic splines, then task level (eq 15) to capture with
    the end-effectors on the NLP's own paths (sampled every 0.1 s), corrected by a quintic that
    takes up the small offset the exact dependent joint makes at the split and fades to zero,
    so the grapple points and their velocity are met exactly."""
    structure = scenario.robot.structure
    n, p = sum(structure), scenario.robot.parameters()
    joints = coordinate_names("joint", structure)
    independent = tuple(j for i, j in enumerate(joints) if i != dependent)
    t_split, T = float(times[split]), scenario.duration
    splines = [QuinticSpline(times, knots[:, 0, i], knots[:, 1, i], knots[:, 2, i]) for i in range(n)]
    first = SegmentSpec("joint", t_split, independent, profiles={joints[i]: splines[i] for i in range(n) if i != dependent})
    head = plan_segments(backend, p, scenario.q0, (first,), scenario.planner, scenario_hash=scenario.hash)
    if not head.ok:
        return head
    samples = np.linspace(t_split, T, max(2, math.ceil((T - t_split) / 0.1)) + 1)
    phi, phi_dot = (np.stack([spline.evaluate(samples)[j] for spline in splines], axis=1) for j in (0, 1))
    position, velocity = (np.asarray(v).T for v in _transcription(structure).ee_motion.map(len(samples))(phi.T, phi_dot.T, P))
    acceleration = np.gradient(velocity, samples, axis=0, edge_order=2)
    rows = [kin.TASK_DIM * a + j for a in range(len(structure)) for j in range(len(TRANSLATIONS))]
    offset = head.x_h[-1, rows] - position[0], head.xdot_h[-1, rows] - velocity[0]
    fade = [Quintic(0.0, T - t_split, offset[0][r], 0.0, offset[1][r], 0.0).evaluate(samples - t_split) for r in range(len(rows))]
    names = _independent(structure)
    profiles = {names[r]: QuinticSpline(samples - t_split, position[:, r] + fade[r][0], velocity[:, r] + fade[r][1],
                                        acceleration[:, r] + fade[r][2]) for r in range(len(rows))}
    last = SegmentSpec("task", T - t_split, names, profiles=profiles)
    return plan_segments(backend, p, scenario.q0, (first, last), scenario.planner, scenario_hash=scenario.hash)


def strategy_plan(name: str, scenario: Scenario, backend: Backend) -> Plan:
    """The paper's strategy A, B or C on this scenario's robot, start and object (IV-A/B/C)."""
    from .scenario import load_scenario

    case = {"A": "IV-A", "B": "IV-B", "C": "IV-C"}[name]
    base = load_scenario(f"paper:{case}")
    strategy = replace(base, robot=scenario.robot, object=scenario.object, q0=scenario.q0)
    return plan_segments(backend, strategy.robot.parameters(), strategy.q0, strategy.segments, strategy.planner)


def optimize_cli(args, scenario, make_backend, metadata, failure, exit_infeasible) -> int:
    """``rlplan optimize``: solve, verify, save; exit non-zero with the binding constraints on failure."""
    from pathlib import Path

    from .results import save_plan

    backend = make_backend(scenario.robot.structure, args)
    options = OptimalOptions(max_time=args.max_time, **({"intervals": args.intervals} if args.intervals else {}))
    warm = None if args.warm_start == "none" else strategy_plan(args.warm_start, scenario, backend)
    result = optimize(scenario, backend, options, warm_start=warm, warm_label=args.warm_start)
    if not result.success:
        raise failure(exit_infeasible, f"{scenario.label}: optimisation failed: {result.describe()}")
    out = Path(args.out) if args.out else Path("results") / f"{scenario.label.replace(':', '_')}-optimal.npz"
    save_plan(result.plan, out, {**metadata(scenario, backend), "optimal": {
        "energy": result.energy, "iterations": result.iterations, "solve_seconds": result.solve_seconds,
        "dependent_joint": result.dependent,
        "warm_start": result.warm_start, "intervals": result.intervals}})
    if not args.quiet:
        print(f"{scenario.label}: {result.describe()}; wrote {out}")
    return 0
