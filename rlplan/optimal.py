"""The optimal reactionless planner: a direct-collocation NLP solved with IPOPT (section V's
future work 1 and 2: a systematic choice of via points, and the minimum-energy path).

The plan it finds is a hybrid one in the paper's own terms (strategy C, eq 17 then eq 15): a
joint-level segment whose independent joints pass through optimised via points (position,
velocity and acceleration at every collocation node) with the dependent joint from the
reaction null space, then a short task-level segment that meets the grapple points at their
velocity exactly. The joint level is what lets a minimum-energy path cross a dynamic
singularity: every paper strategy turns arm 1's elbow over (det J_g1 changes sign), which a
task-level transcription, inverting J_g, cannot do with a margin on S(J_g1); eq 17 never
inverts J_g.

The NLP (Hermite-Simpson collocation, IPOPT): states [q; phi_dot] at the nodes, the joint
acceleration constant on each interval; the reactionless equality Htilde_bm phi_dot = 0 at every
node and midpoint; base motion from momentum conservation; objective the energy integral of
tau^T tau with tau from the free-floating inverse dynamics (or the kinetic-energy integral),
plus an optional end-effector orientation at capture. Constraints: S(Htilde_bm^d) of the
dependent joint above a margin, links clear of the object, capture position and velocity,
and on the final task-level window S(Htilde_bh^d) and every S(J_gk) above margins.

The solution is then re-planned by ``plan_segments``: the returned plan is integrated with
error control, exactly reactionless, and checked on its fine grid.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from . import planar as kin
from .backend import Backend, load_backend
from .calls import map_columns
from .coordinates import coordinate_names, mask_of
from .errors import ScenarioError
from .plan import Plan
from .planner import SegmentSpec, plan_segments
from .scenario import Scenario

#: the independent coordinates of the optimal planner: both end-effectors' translations
TRANSLATIONS = ("x", "y")


@dataclass(frozen=True)
class OptimalOptions:
    """intervals : collocation intervals; final : seconds of the closing task-level segment
    (a whole number of intervals; None: one interval); S_margin : S of the dependent block >= S_margin times its
    start value; J_margin : S(J_gk) >= J_margin (m^2) on the final segment; clearance : m from
    the object for links (the last ``tip_exclusion`` m of each end-effector link are exempt, it
    grasps the object); objective : "energy" (int tau^T tau) or "kinetic"
    (int phi_dot^T H_m phi_dot); orientation : optional {arm index: angle (rad)} wanted at
    capture, weighted by ``orientation_weight``; max_time : IPOPT wall-time limit (s);
    verbose : IPOPT's iteration log on standard output."""

    intervals: int = 40
    final: float | None = None
    S_margin: float = 0.2
    J_margin: float = 0.05
    clearance: float = 0.05
    tip_exclusion: float = 0.1
    objective: str = "energy"
    orientation: dict = field(default_factory=dict)
    orientation_weight: float = 1.0
    max_time: float = 60.0
    tolerance: float = 1e-8
    verbose: bool = False

    def __post_init__(self) -> None:
        if not (isinstance(self.intervals, int) and self.intervals >= 4):
            raise ScenarioError("optimal.intervals", f"must be an integer >= 4, got {self.intervals!r}")
        if self.objective not in ("energy", "kinetic"):
            raise ScenarioError("optimal.objective", f"must be 'energy' or 'kinetic', got {self.objective!r}")
        if self.final is not None and not (isinstance(self.final, (int, float)) and math.isfinite(self.final) and self.final > 0):
            raise ScenarioError("optimal.final", f"must be a positive number of seconds, got {self.final!r}")
        for name in ("S_margin", "J_margin", "clearance", "tip_exclusion", "max_time", "tolerance"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ScenarioError(f"optimal.{name}", f"must be a non-negative number, got {value!r}")


@dataclass(frozen=True)
class Violation:
    """A constraint group violated at the solver's last iterate: by how much, and where."""

    name: str
    worst: float
    where: str


@dataclass(frozen=True)
class OptimalResult:
    """What the optimiser found and how: the verified plan (re-planned on the fine grid), the
    NLP's node times and joint accelerations, the energy of the verified plan, IPOPT's status,
    iterations, time and final constraint violation, the binding constraints when it failed,
    and the margins measured on the verified plan."""

    success: bool
    status: str
    plan: Plan | None
    node_times: np.ndarray
    X: np.ndarray
    A: np.ndarray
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
                    f"{self.solve_seconds:.2f} s, min S {self.min_S:.4g}, clearance {self.min_clearance:.3f} m")
        worst = "; ".join(f"{v.name} by {v.worst:.3g} at {v.where}" for v in self.binding[:4]) or "none identified"
        return f"{self.status} after {self.iterations} iterations; binding constraints: {worst}"


def plan_energy(backend: Backend, p: np.ndarray, plan: Plan) -> float:
    """int tau^T tau dt along a plan, tau from the free-floating inverse dynamics (N^2 m^2 s)."""
    tau = map_columns(backend, "inverse_dynamics", plan.q.T, plan.qdot.T, plan.qddot[:, kin.BASE_DOF:].T, p)[0].T
    return float(np.trapezoid((tau**2).sum(axis=1), plan.t))


def _link_samples(q, p, structure, tip_exclusion):
    """Points along every link (joint, quarter points, tip; the last link stops short of its tip)."""
    points = kin.chain_points(q, p, structure)
    out, column = [], 0
    for n in structure:
        for i in range(n):
            a, b = points[:, column + i], points[:, column + i + 1]
            last = i == n - 1
            for f in (0.0, 0.25, 0.5, 0.75, 1.0):
                frac = f * (1 - tip_exclusion / ca.norm_2(b - a)) if last else f
                out.append(a + frac * (b - a))
        column += n + 1
    return ca.horzcat(*out)


def _independent(structure) -> tuple[str, ...]:
    return tuple(f"ee{k + 1}.{c}" for k in range(len(structure)) for c in TRANSLATIONS)


def _functions(structure, p, dependent, options, S_bm_min2, S_bh_min2, obj, base_size):
    """The SX functions of the transcription: state rate, node margins, interval defect and cost."""
    from .model import base_rates, expressions

    ex = expressions(structure)
    nb, n = kin.BASE_DOF, sum(structure)
    q, phi_dot, a = ca.SX.sym("q", nb + n), ca.SX.sym("phi_dot", n), ca.SX.sym("phi_ddot", n)
    sub = lambda e: ca.substitute(e, ca.vertcat(ex.sym.q, ex.sym.p), ca.vertcat(q, ca.DM(p)))  # noqa: E731
    H = sub(ex.H)
    qdot = ca.vertcat(base_rates(H, phi_dot), phi_dot)
    Htilde_bm = sub(ex.Htilde_bm)
    x = ca.vertcat(q, phi_dot)
    f = ca.Function("state_rate", [x, a], [ca.vertcat(qdot, a)], {"cse": True})
    reactionless = ca.Function("reactionless", [x], [Htilde_bm @ phi_dot], {"cse": True})

    # node margins: S(Htilde_bm^d)^2 (the dependent joint's entry), clearances
    samples = _link_samples(q, ca.DM(p), structure, options.tip_exclusion)
    d2 = ca.sum1((samples - ca.DM(obj.center)) ** 2).T - (obj.radius + options.clearance) ** 2
    # the base: sample points outside a superellipse |x/a|^8 + |y/b|^8 >= 1 around the inflated
    # rectangle (smooth, unlike the box distance); each arm's mount point sits on the base
    half = np.asarray(base_size) / 2 + options.clearance
    c, s_ = ca.cos(q[2]), ca.sin(q[2])
    rel = samples - q[0:2]
    bx, by = c * rel[0, :] + s_ * rel[1, :], -s_ * rel[0, :] + c * rel[1, :]
    outside = (bx / half[0]) ** 8 + (by / half[1]) ** 8 - 1
    per_link, keep, column = 5, [], 0
    for count in structure:
        keep += [column + j for j in range(per_link * count) if j != 0]
        column += per_link * count
    outside = outside[keep]
    margins = ca.vertcat(Htilde_bm[dependent] ** 2 - S_bm_min2, d2, outside.T)
    names = ["S(Htilde_bm^d) margin"] + ["object clearance"] * d2.numel() + ["base clearance"] * outside.numel()
    node = ca.Function("node", [x], [margins], {"cse": True})

    # the final task-level window: S(Htilde_bh^d)^2 of the orientations and every S(J_gk)^2
    names_task = coordinate_names("task", structure)
    mask = mask_of("task", structure, _independent(structure), "optimal")
    A_d = sub(ex.Htilde_bh) @ ca.diag(1 - ca.DM(mask))
    J_g = sub(ex.J_g)
    rows, column = [ca.det(A_d @ A_d.T) - S_bh_min2], 0
    for k, count in enumerate(structure):
        rows.append(ca.det(J_g[3 * k : 3 * k + 3, column : column + count]) ** 2 - options.J_margin**2)
        column += count
    window = ca.Function("window", [x], [ca.vertcat(*rows)], {"cse": True})
    window_names = ["S(Htilde_bh^d) margin (final segment)"] + [f"S(J_g{k + 1}) margin (final segment)" for k in range(len(structure))]

    # capture: end-effector translations and their velocities
    x_h = sub(ex.x_h)
    xdot_h = sub(ex.J) @ qdot
    rows_i = [names_task.index(c) for c in _independent(structure)]
    capture = ca.Function("capture", [x], [x_h[rows_i], xdot_h[rows_i]], {"cse": True})

    # interval: Hermite-Simpson defect, reactionless at the midpoint, energy by Simpson's rule
    xa, xb, h = ca.SX.sym("x_a", x.shape[0]), ca.SX.sym("x_b", x.shape[0]), ca.SX.sym("h")
    fa, fb = f(xa, a), f(xb, a)
    xm = (xa + xb) / 2 + h / 8 * (fa - fb)
    fm = f(xm, a)
    defect = xb - xa - h / 6 * (fa + 4 * fm + fb)
    inverse = load_backend(structure, prefer="casadi")["inverse_dynamics"]
    # the midpoint rule (second order, like the acceleration held constant on the interval):
    # one inverse dynamics per interval keeps the Hessian a third of Simpson's
    if options.objective == "energy":
        cost = h * ca.sumsqr(inverse(xm[: nb + n], fm[: nb + n], a, ca.DM(p))[0])
    else:
        H_m = ca.substitute(H, q, xm[: nb + n])[nb:, nb:]
        cost = h * ca.bilin(H_m, xm[nb + n :], xm[nb + n :])
    mid_reactionless = reactionless(xm)
    interval = ca.Function("interval", [xa, xb, a, h], [defect, mid_reactionless, cost], {"cse": True})
    return interval, node, names, window, window_names, reactionless, capture


def optimize(scenario: Scenario, backend: Backend | None = None, options: OptimalOptions = OptimalOptions(),
             warm_start: Plan | None = None, warm_label: str = "none", progress=None) -> OptimalResult:
    """Minimum-energy reactionless capture for ``scenario`` (its start, object and capture time).

    ``warm_start``: a plan of the same scenario (e.g. strategy A, B or C) to seed the solver;
    otherwise the robot is held at its start. ``progress(iteration)`` is called by IPOPT.
    """
    setup_started = time.perf_counter()
    if scenario.object is None:
        raise ScenarioError("object", "the optimal planner captures an object: the scenario has none")
    structure = scenario.robot.structure
    if any(count != 3 for count in structure):
        raise ScenarioError("robot.arms", "the optimal planner ends at task level: every arm needs 3 links")
    backend = backend or load_backend(structure)
    symbolic = load_backend(structure, prefer="casadi")
    p = scenario.robot.parameters()
    nb, n = kin.BASE_DOF, sum(structure)
    T = scenario.duration
    N = options.intervals
    h = T / N
    final_intervals = 1 if options.final is None else int(round(options.final / h))
    if not 1 <= final_intervals < N:
        raise ScenarioError("optimal.final", f"must be between one interval ({h:g} s) and the duration ({T:g} s)")
    obj = scenario.object
    # the dependent joint: where |Htilde_bm| is largest at the start, so its entry stays far from zero
    Htilde0 = np.asarray(symbolic["reaction_rows"](scenario.q0, p)[0]).ravel()
    dependent = int(np.argmax(np.abs(Htilde0)))
    mask_t = mask_of("task", structure, _independent(structure), "optimal")
    S_bh0 = float(symbolic["singularity"](scenario.q0, mask_t, np.zeros(n), p)[1])
    interval_fn, node_fn, node_names, window_fn, window_names, reactionless, capture = _functions(
        structure, p, dependent, options, (options.S_margin * Htilde0[dependent]) ** 2, (options.S_margin * S_bh0) ** 2, obj,
        scenario.robot.base.size)

    opti = ca.Opti()
    X = opti.variable(nb + 2 * n, N + 1)
    A = opti.variable(n, N)
    defects, mids, costs = interval_fn.map(N, "thread", 2)(X[:, :-1], X[:, 1:], A, h)
    margins = node_fn.map(N, "thread", 2)(X[:, 1:])
    window = window_fn.map(final_intervals + 1)(X[:, N - final_intervals :])
    opti.subject_to(X[:, 0] == np.concatenate([scenario.q0, np.zeros(n)]))
    opti.subject_to(ca.vec(defects) == 0)
    # the midpoints are left free: the re-planned path is reactionless exactly, and the extra
    # equalities with the node ones and the defects made the constraint Jacobian near-degenerate
    opti.subject_to(ca.vec(reactionless.map(N)(X[:, 1:])) == 0)
    opti.subject_to(ca.vec(margins) >= 0)
    opti.subject_to(ca.vec(window) >= 0)
    end_position, end_velocity = capture(X[:, -1])
    k_arms = len(structure)
    target = np.array([obj.grapple[k][j] for k in range(k_arms) for j in range(2)])
    target_v = np.array([obj.grapple_velocity(k)[j] for k in range(k_arms) for j in range(2)])
    opti.subject_to(end_position == target)
    opti.subject_to(end_velocity == target_v)
    reference = plan_energy(backend, p, warm_start) if warm_start is not None and warm_start.ok else 0.05
    scale = 1.0 / max(reference, 1e-9)
    cost = scale * ca.sum2(costs)
    for arm, angle in (options.orientation or {}).items():
        theta = symbolic["ee_pose"](X[:nb + n, -1], p)[3 * int(arm) + 2]
        cost += options.orientation_weight * (theta - float(angle)) ** 2
    opti.minimize(cost)

    times = h * np.arange(N + 1)
    if warm_start is not None:
        guess_q = np.array([np.interp(times, warm_start.t, warm_start.q[:, r]) for r in range(nb + n)])
        guess_v = np.array([np.interp(times, warm_start.t, warm_start.qdot[:, nb + r]) for r in range(n)])
        opti.set_initial(X, np.vstack([guess_q, guess_v]))
        opti.set_initial(A, np.diff(guess_v, axis=1) / h)
    else:
        opti.set_initial(X, np.tile(np.concatenate([scenario.q0, np.zeros(n)])[:, None], (1, N + 1)))
        opti.set_initial(A, 0.0)
    iterations = [0]

    def callback(i):
        iterations[0] = i
        if progress is not None:
            progress(i)

    opti.callback(callback)
    opti.solver("ipopt", {"expand": False, "print_time": False},
                {"print_level": 5 if options.verbose else 0, "max_wall_time": options.max_time,
                 "tol": options.tolerance, "max_iter": 1000, "linear_solver": "mumps", "sb": "yes"})
    setup_seconds = time.perf_counter() - setup_started
    started = time.perf_counter()
    with _interrupts_recorded() as interrupted:
        try:
            value, success = opti.solve().value, True
        except RuntimeError:
            value, success = opti.debug.value, False
    if interrupted:  # CasADi turns Ctrl-C inside IPOPT into a failed solve: hand it back to the caller
        raise KeyboardInterrupt
    solve_seconds = time.perf_counter() - started
    stats = opti.stats()
    status = stats.get("return_status", "unknown")
    history = stats.get("iterations") or {}
    violation = float(history["inf_pr"][-1]) if history.get("inf_pr") else float("nan")
    binding = _binding(value, margins, node_names, window, window_names, defects, mids, end_position, target,
                       end_velocity, target_v, N - final_intervals, h)
    Xv, Av = np.asarray(value(X)), np.asarray(value(A)).reshape(n, N)
    n_iter = int(stats.get("iter_count", iterations[0]))
    cost_value = float(value(cost)) / scale
    if not success:
        return OptimalResult(False, status, None, times, Xv, Av, f"phi{dependent + 1}", cost_value, float("nan"), n_iter,
                             solve_seconds, setup_seconds, violation, binding, N, warm_label)
    plan = replan(scenario, backend, times, Xv, Av, dependent, N - final_intervals)
    from .collision import clearances

    c = clearances(plan, scenario, backend)
    final_rows = plan.segment == plan.segment.max()
    ok = plan.ok and c.collision_free
    why = "" if ok else (f", but the re-planned path is {plan.status}" if not plan.ok else ", but the re-planned path collides")
    return OptimalResult(ok, status + why, plan, times, Xv, Av, f"phi{dependent + 1}", cost_value,
                         plan_energy(backend, p, plan) if plan.ok else float("nan"), n_iter, solve_seconds, setup_seconds,
                         violation, binding, N, warm_label, float(plan.S.min()),
                         float(plan.S_J_g_arms[final_rows].min()), float(plan.S_J_g_arms.min()), float(c.object.min()))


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


def _binding(value, margins, node_names, window, window_names, defects, mids, end_position, target, end_velocity,
             target_v, window_start, h) -> tuple[Violation, ...]:
    """The constraint groups violated at the last iterate, worst first (for an infeasible result)."""
    out = []
    for values, names, first in ((margins, node_names, 1), (window, window_names, window_start)):
        v = np.asarray(value(values))
        for row, name in enumerate(names):
            worst = float(v[row].min())
            if worst < -1e-6:
                out.append(Violation(name, -worst, f"t = {(first + int(v[row].argmin())) * h:.1f} s"))
    for name, g in (("collocation defect (dynamics)", defects),):
        worst = float(np.abs(np.asarray(value(g))).max())
        if worst > 1e-6:
            out.append(Violation(name, worst, "the worst interval"))
    for name, g, goal in (("capture position", end_position, target), ("capture velocity", end_velocity, target_v)):
        worst = float(np.abs(np.asarray(value(g)).ravel() - goal).max())
        if worst > 1e-6:
            out.append(Violation(name, worst, "t = end"))
    # merge duplicates of the same group (e.g. every clearance sample): keep the worst
    merged: dict[str, Violation] = {}
    for v in out:
        if v.name not in merged or v.worst > merged[v.name].worst:
            merged[v.name] = v
    return tuple(sorted(merged.values(), key=lambda v: -v.worst))


def replan(scenario: Scenario, backend: Backend, times, X, A, dependent: int, split: int) -> Plan:
    """The exact planners run on the optimised path: joint level (eq 17) to node ``split`` with
    the independent joints on the NLP's trajectories, then task level (eq 15) to capture."""
    from .profiles import PiecewiseQuadratic

    structure = scenario.robot.structure
    nb, n = kin.BASE_DOF, sum(structure)
    joints = coordinate_names("joint", structure)
    independent = tuple(j for i, j in enumerate(joints) if i != dependent)
    t_split = float(times[split])
    profiles = {joints[i]: PiecewiseQuadratic(times[: split + 1], X[nb + i, : split + 1], X[nb + n + i, : split + 1], A[i, :split])
                for i in range(n) if i != dependent}
    first = SegmentSpec("joint", t_split, independent, profiles=profiles)
    obj = scenario.object
    end = {f"ee{k + 1}.{c}": obj.grapple[k][j] for k in range(len(structure)) for j, c in enumerate(TRANSLATIONS)}
    end_velocity = {f"ee{k + 1}.{c}": obj.grapple_velocity(k)[j] for k in range(len(structure)) for j, c in enumerate(TRANSLATIONS)}
    last = SegmentSpec("task", scenario.duration - t_split, _independent(structure), end, end_velocity)
    return plan_segments(backend, scenario.robot.parameters(), scenario.q0, (first, last), scenario.planner,
                         scenario_hash=scenario.hash)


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
