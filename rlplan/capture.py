"""Capturing a tumbling object with a spatial robot: what a robot can prescribe reactionlessly,
the joint angles that put every hand on its grapple frame, how far a plan is from capture, and
how close its links come to the object and the base.

**Degree of redundancy.** With n joints, k arms and zero momentum, a reactionless motion keeps
H̃_bm φ̇ = 0 (3 rows in 3-D), so n - 3 joint rates are free (11 for two 7-DOF arms). Capturing
fixes 6k pose and 6k twist coordinates at T. The final joint rates lie in the (n - 3)-dimensional
null space of H̃_bm, whose image under J_g misses 6k - (n - 3) twist directions (one for two
7-DOF arms): a given grapple twist is reachable only from final configurations that put it in
that image. The final configuration keeps n - 6k degrees of self-motion (two) with the hands
on their grapple frames, enough to do so, but only by choosing where the self-motion ends: no
fixed partition of the task coordinates meets every grapple twist. ``redundancy`` states these
counts for any robot and refuses, with the reason, one that cannot capture reactionlessly.

**Frames.** A grapple frame is where its arm's end-effector frame must be at capture (the
shipped scenario's z axes point into the object's face, along the hands' approach).
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import spatial as kin
from .backend import Backend, load_backend
from .cache import built_once
from .errors import ScenarioError
from .model import base_rates
from .checks import is_finite
from .formatting import formatted
from .optimal import _interrupts_recorded, check_integer, check_non_negative, check_positive, flags_named
from .plan import Plan, norms
from .profiles import Quintic
from .scenario import SpatialScenario
from .solver import ipopt, iterations
from .tumbling import Tumbling, rotation, tumble

#: the hand's last stretch (m) that may approach the object: it grasps it
TIP_EXCLUSION = 0.15
#: m, the largest distance between the NLP's clearance points along a link
SAMPLE_SPACING = 0.1
#: the NLP's points in each hand's grasping stretch (fractions of it from the tip)
HAND_FRACTIONS = (0.0, 0.25, 0.5, 0.75, 1.0)
#: the CaptureOptions fields ``rlplan capture`` sets, by flag: a bad value names the flag
CAPTURE_FLAGS = {"capture.max_time": "--max-time", "capture.objective": "--objective", "capture.intervals": "--intervals"}
#: capture error rows per arm: position, orientation, linear and angular velocity
CAPTURE_ROWS = ("position", "orientation", "velocity", "angular velocity")


@dataclass(frozen=True)
class Redundancy:
    """What a robot can prescribe reactionlessly: joints n, reaction rows 3, free joint rates
    n - 3, capture coordinates 6k (pose) + 6k (twist), final self-motion n - 6k."""

    joints: int
    arms: int
    free_rates: int
    self_motion: int

    @property
    def twist_codimension(self) -> int:
        """How many twist conditions the reactionless final rates cannot meet at a fixed configuration."""
        return max(0, kin.TASK_DIM * self.arms - self.free_rates)


def redundancy(scenario: SpatialScenario) -> Redundancy:
    """The counts of the module docstring; ScenarioError when the robot cannot capture
    reactionlessly: each arm needs 6 joints to reach a pose, and the final self-motion must be
    able to make up the twist conditions the reactionless rates miss."""
    structure = scenario.robot.structure
    n, k = sum(structure.links), len(structure.links)
    r = Redundancy(n, k, n - kin.ANGULAR_DIM, n - kin.TASK_DIM * k)
    short = [a + 1 for a, count in enumerate(structure.links) if count < kin.TASK_DIM]
    if short:
        raise ScenarioError("robot.arms", f"arm(s) {short} have fewer than {kin.TASK_DIM} joints: they cannot reach a grapple pose")
    if r.self_motion < r.twist_codimension:
        raise ScenarioError("robot.arms", (f"{n} joints leave {r.free_rates} reactionless joint rates for {kin.TASK_DIM * k} twist "
                                           f"coordinates and {r.self_motion} degrees of final self-motion to make up the "
                                           f"{r.twist_codimension} missing: no reactionless capture of every grapple twist"))
    return r


# ---------------------------------------------------------------------------------------------
# geometry


def box_signed_distance(points: np.ndarray, center: np.ndarray, R: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Exact signed distance (m) of points (m, 3) from a box (negative inside)."""
    rel = (points - center) @ R  # the box frame's coordinates
    excess = np.abs(rel) - half
    outside = np.linalg.norm(np.maximum(excess, 0.0), axis=1)
    return outside + np.minimum(excess.max(axis=1), 0.0)


def link_points(chain, structure, tip_exclusion: float, fractions, tip_fractions):
    """(body, hand, first): points along every link, at ``fractions[j]`` of link j (arm after
    arm; the last link of an arm stopping ``tip_exclusion`` short of its tip), points at
    ``tip_fractions`` of the hands' last stretch (from the tip back), and a flag per body point
    marking each arm's first link (it starts on the base). ``chain`` is the 3 x (n + arms)
    output of ``chain_points``, numbers or SX; the points come as lists of 3-vectors."""
    norm = ca.norm_2 if isinstance(chain, (ca.SX, ca.MX)) else np.linalg.norm
    body, hand, first, column, link = [], [], [], 0, 0
    for count in structure.links:
        for i in range(count):
            a, b = chain[:, column + i], chain[:, column + i + 1]
            along = fractions[link]
            if i == count - 1:
                tip = tip_exclusion / norm(b - a)
                body += [a + f * (1 - tip) * (b - a) for f in along]
                hand += [b - f * tip * (b - a) for f in tip_fractions]
            else:
                body += [a + f * (b - a) for f in along]
            first += [i == 0] * len(along)
            link += 1
        column += count + 1
    return body, hand, np.array(first)


def _half_sizes(scenario: SpatialScenario) -> tuple[np.ndarray | None, np.ndarray | None]:
    size_of = lambda size: None if size is None else np.asarray(size, dtype=float) / 2
    return size_of(scenario.robot.base.size), size_of(scenario.object.size)


def dependent_joints(backend: Backend, scenario: SpatialScenario, goal: np.ndarray | None = None) -> tuple[int, ...]:
    """The three joints whose 3 x 3 block of H̃_bm has the largest |det| (S of that block, eq
    14) at the start, relative to the best block there; with ``goal`` (the configuration at the
    end), the largest of the smaller relative |det| at the two ends: the dependent rates are a
    solve with that block all along."""
    p = scenario.robot.parameters()
    configurations = [scenario.q0] + ([] if goal is None else [goal])
    blocks = list(itertools.combinations(range(sum(scenario.robot.structure.links)), kin.ANGULAR_DIM))
    scores = []
    for q in configurations:
        Ht = np.asarray(backend["reaction_rows"](q=q, p=p)["Htilde_bm"])
        dets = np.array([abs(np.linalg.det(Ht[:, c])) for c in blocks])
        scores.append(dets / dets.max())
    return blocks[int(np.argmax(np.min(scores, axis=0)))]


def orientation_error(R, R_goal):
    """1/2 vee(R_goalᵀ R - Rᵀ R_goal), R_goal's frame (sin(angle) times the axis: zero at R = R_goal
    and also at a half turn, which ``trace(R_goalᵀ R) >= 1`` excludes); SX or numbers."""
    E = R_goal.T @ R
    return 0.5 * ca.vertcat(E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1])


def pose_errors(x_h: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and orientation (rad) error of every end-effector against its target pose.

    ``x_h`` and ``targets`` are (M, 12 k) in the x_h layout (position, rotation column by
    column). Returns two (M, k) arrays: |p_h - p_g| and the angle of R_g^T R_h, from
    |R_h - R_g|_F = |I - R_g^T R_h|_F = 2 sqrt(2) sin(angle / 2): accurate for small angles
    (the trace's acos is not) and exactly zero when the hand is on the frame.
    """
    x_h, targets = np.asarray(x_h, dtype=float), np.asarray(targets, dtype=float)
    if x_h.shape != targets.shape or x_h.ndim != 2 or x_h.shape[1] % kin.POSE_DIM:
        raise ValueError(f"x_h {x_h.shape} and targets {targets.shape} must both be (M, {kin.POSE_DIM} k)")
    difference = (x_h - targets).reshape(len(x_h), -1, kin.POSE_DIM)
    position = norms(difference[:, :, : kin.LINEAR_DIM], axis=2)
    chord = norms(difference[:, :, kin.LINEAR_DIM :], axis=2) / (2.0 * np.sqrt(2.0))
    return position, 2.0 * np.arcsin(np.clip(chord, 0.0, 1.0))


def capture_errors(x_h: np.ndarray, xdot_h: np.ndarray, pose: np.ndarray, twist: np.ndarray, arms: int) -> dict:
    """{row: largest error over the arms} of end-effector poses and twists against grapple
    poses and twists (layouts of x_h and xdot_h): m, rad (``pose_errors``), m/s, rad/s."""
    position, angle = pose_errors(x_h[None, :], pose[None, :])
    difference = (np.asarray(xdot_h) - twist).reshape(arms, kin.TASK_DIM)
    return {"position": float(position.max()), "orientation": float(angle.max()),
            "velocity": float(norms(difference[:, :3], axis=1).max()), "angular velocity": float(norms(difference[:, 3:], axis=1).max())}


@dataclass(frozen=True)
class Clearance:
    """A plan's smallest exact distances (m), negative in a collision: ``links``, the links'
    surfaces from the object's and the base's boxes (the clearance a capture asks for);
    ``hands``, the hands' grasping stretches from them (about zero: they come to the grapple
    points). ``least`` is the smaller."""

    links: float
    hands: float

    @property
    def least(self) -> float:
        return min(self.links, self.hands)


def plan_clearances(plan: Plan, scenario: SpatialScenario, backend: Backend, motion: Tumbling, link_radius: float,
                    tip_exclusion: float = TIP_EXCLUSION, per_link: int = 31) -> Clearance:
    """The exact distances of ``Clearance`` at each output time: the links' surfaces
    (``link_radius`` about their axes, each link sampled at ``per_link`` points, the last one
    short of the hand's last ``tip_exclusion`` m) from the object's box and from the base's
    (each arm's first link, which starts on it, excepted); the hands' last ``tip_exclusion`` m
    from the object's box, but not at the last point (capture), and from the base's. A box
    without a size is left out (inf when both are)."""
    structure = scenario.robot.structure
    base_half, object_half = _half_sizes(scenario)
    fractions = [np.linspace(0.0, 1.0, per_link)] * sum(structure.links)
    columns = sum(structure.links) + len(structure.links)
    flat = np.asarray(backend["chain_points"].map(len(plan.t))(plan.q.T, scenario.robot.parameters()))  # 3 x (columns M)
    R_b = rotation(scenario.q0[3:7])  # a reactionless plan keeps the base attitude
    links = hands = np.inf
    for j, time_ in enumerate(plan.t):
        body, hand, first = link_points(flat[:, j * columns : (j + 1) * columns], structure, tip_exclusion, fractions, fractions[0])
        body, hand = np.stack(body), np.stack(hand)
        if object_half is not None:
            R_o, c = motion.rotation(time_), motion.center(time_)
            links = min(links, box_signed_distance(body, c, R_o, object_half).min() - link_radius)
            if j < len(plan.t) - 1:
                hands = min(hands, box_signed_distance(hand, c, R_o, object_half).min())
        if base_half is not None:
            links = min(links, box_signed_distance(body[~first], plan.q[j, 0:3], R_b, base_half).min() - link_radius)
            hands = min(hands, box_signed_distance(hand, plan.q[j, 0:3], R_b, base_half).min() - link_radius)
    return Clearance(float(links), float(hands))


def plan_clearance(plan: Plan, scenario: SpatialScenario, backend: Backend, motion: Tumbling, link_radius: float,
                   tip_exclusion: float = TIP_EXCLUSION, per_link: int = 31) -> float:
    """The smaller of ``plan_clearances``: negative when anything collides."""
    return plan_clearances(plan, scenario, backend, motion, link_radius, tip_exclusion, per_link).least


def _placement(scenario: SpatialScenario):
    """(phi, q(phi)) as SX: the start's attitude, the base where the start's centre of mass
    stays (zero momentum keeps both)."""
    structure, p = scenario.robot.structure, ca.DM(scenario.robot.parameters())
    ncfg = kin.BASE_CONFIGURATION_DOF
    q0 = ca.DM(scenario.q0)

    def com(q):
        bodies = kin.bodies(q, p, structure)
        return sum(b.mass * b.position for b in bodies) / sum(b.mass for b in bodies)

    phi = ca.SX.sym("phi", sum(structure.links))
    at_origin = ca.vertcat(ca.DM.zeros(3), q0[3:ncfg], phi)
    return phi, ca.vertcat(ca.evalf(com(q0)) - com(at_origin), q0[3:ncfg], phi)


def grasp_configuration(scenario: SpatialScenario, t: float | None = None) -> np.ndarray:
    """q (7 + n) with every hand's frame on its grapple frame at time t (default: the capture
    time), the base where zero momentum puts it, the joints as near the start as IPOPT finds:
    first the nearest fit of the whole frames (so no half-turn solution of the orientation
    rows), each joint then taken to its turn nearest the start, then the exact pose.
    ScenarioError (object.grapple) when no joint angles reach."""
    t = scenario.capture_time if t is None else t
    symbolic = load_backend(scenario.robot.structure, prefer="casadi")
    phi, q = _placement(scenario)
    pose = symbolic["ee_pose"](q, ca.DM(scenario.robot.parameters()))
    goal, _ = tumble(scenario.object, t).capture_target(t)
    rows, alignment = [], []
    for arm in range(len(scenario.robot.structure.links)):
        P = slice(kin.POSE_DIM * arm, kin.POSE_DIM * (arm + 1))
        R, R_goal = ca.reshape(pose[P][3:], 3, 3), ca.DM(goal[P][3:].reshape(3, 3, order="F"))
        rows += [pose[P][:3] - goal[P][:3], orientation_error(R, R_goal)]
        alignment.append(ca.trace(R_goal.T @ R))
    phi0 = scenario.q0[kin.BASE_CONFIGURATION_DOF :]
    quiet = {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-12}}
    nearest = ipopt("grasp_fit", {"x": phi, "f": ca.sumsqr(pose - goal) + 1e-4 * ca.sumsqr(phi - phi0)}, quiet)
    fit = np.asarray(nearest(x0=phi0)["x"]).ravel()
    fit = phi0 + np.remainder(fit - phi0 + np.pi, 2 * np.pi) - np.pi
    k = len(alignment)
    exact = ipopt("grasp_pose", {"x": phi, "f": ca.sumsqr(phi - fit), "g": ca.vertcat(*rows, *alignment)}, quiet)
    solution = exact(x0=fit, lbg=np.concatenate([np.zeros(6 * k), np.ones(k)]), ubg=np.concatenate([np.zeros(6 * k), np.full(k, np.inf)]))
    if not exact.stats()["success"]:
        raise ScenarioError("object.grapple", f"no joint angles put every hand on its grapple frame at t = {t:g} s "
                                              f"({exact.stats()['return_status']}): out of reach")
    return np.asarray(ca.Function("placed", [phi], [q])(solution["x"])).ravel()


# ---------------------------------------------------------------------------------------------
# along a plan


def spatial_energy(backend: Backend, scenario: SpatialScenario, plan: Plan) -> float:
    """∫ τᵀτ dt along a spatial plan, τ from the free-floating inverse dynamics (N^2 m^2 s)."""
    from .calls import map_columns

    nc = kin.BASE_CONFIGURATION_DOF
    v = spatial_velocities(plan.q, plan.qdot)
    tau = map_columns(backend, "inverse_dynamics", plan.q.T, v.T, plan.qddot[:, nc:].T, scenario.robot.parameters())[0].T
    return float(np.trapezoid((tau**2).sum(axis=1), plan.t))


@built_once(maxsize=1)
def _base_velocity() -> ca.Function:
    qq, qd = ca.SX.sym("q", kin.BASE_CONFIGURATION_DOF), ca.SX.sym("qdot", kin.BASE_CONFIGURATION_DOF)
    return ca.Function("base_velocity", [qq, qd], [kin.velocity_of_rate(qq, qd)])


def spatial_velocities(q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
    """v (M, 6 + n): [v_b, omega_b (world), phi_dot] of configurations q and their rates qdot (M, 7 + n)."""
    nc = kin.BASE_CONFIGURATION_DOF
    base = _base_velocity().map(len(q))(q[:, :nc].T, qdot[:, :nc].T)
    return np.hstack([np.asarray(base, dtype=float).T, qdot[:, nc:]])


# ---------------------------------------------------------------------------------------------
# the capture planner


#: the capture NLP's objectives
OBJECTIVES = ("smooth", "energy")


@dataclass(frozen=True)
class CaptureOptions:
    """intervals : collocation intervals N; degree : Gauss-Legendre points per interval (order
    2 degree); S_margin : S(H̃_bm) at least S_margin
    times its start value; clearance : m between the links' surfaces and the object's and
    base's boxes; link_radius : m; tip_exclusion : m of each hand's end that may approach the
    object; dt : s, the verified plan's output step; max_time : IPOPT's wall-time limit (s);
    tolerance : IPOPT's; verbose : IPOPT's iteration log; objective : "energy" (∫ τᵀτ dt, τ
    from the free-floating inverse dynamics at the collocation points, solved from the smooth
    optimum) or "smooth" (∫ |w_dot|² dt alone, that first solve)."""

    intervals: int = 8
    degree: int = 3
    S_margin: float = 0.1
    clearance: float = 0.05
    link_radius: float = 0.06
    tip_exclusion: float = TIP_EXCLUSION
    dt: float = 0.01
    max_time: float = 600.0
    tolerance: float = 1e-8
    verbose: bool = False
    objective: str = "energy"

    def __post_init__(self) -> None:
        if self.objective not in OBJECTIVES:
            raise ScenarioError("capture.objective", f"must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")
        check_integer(self, "capture", "intervals", 2, 200)
        check_integer(self, "capture", "degree", 1, 9)
        check_non_negative(self, "capture", ("S_margin", "clearance", "link_radius", "tip_exclusion"))
        check_positive(self, "capture", ("max_time", "tolerance"))  # IPOPT refuses zero only once the NLP is built
        if not (is_finite(self.dt) and self.dt > 0):
            raise ScenarioError("capture.dt", f"must be a positive number of seconds, got {self.dt!r}")


@dataclass(frozen=True)
class CaptureResult:
    """What the optimiser found and how it was verified.

    plan : the verified plan (None when IPOPT failed); energy : ∫ τᵀτ dt of the verified plan
    (N^2 m^2 s); capture_error : {row: largest over the arms} at T of the verified plan (m, rad,
    m/s, rad/s); min_clearance : m (``plan_clearance``); min_S : S(H̃_bm) along it relative to
    the start; IPOPT's status, iterations and times; binding : the violated constraint groups
    when it failed; redundancy : the counts the capture works with; clearance : the links'
    and the hands' apart (``plan_clearances``), and clearance_asked the options' (m).
    """

    success: bool
    status: str
    plan: Plan | None
    energy: float
    capture_error: dict
    min_clearance: float
    min_S: float
    iterations: int
    solve_seconds: float
    setup_seconds: float
    constraint_violation: float
    binding: tuple
    intervals: int
    redundancy: Redundancy
    #: the NLP's nodes: times (N+1,), and (N+1, n) joint angles, null-space inputs w and their rates
    nodes: tuple = ()
    #: the solves, in order: {objective, status, iterations, seconds, energy (the NLP's quadrature
    #: of ∫ τᵀτ dt at that solve's optimum, with the energy objective)}
    stages: tuple = ()
    clearance: Clearance | None = None
    clearance_asked: float = float("nan")

    def _clearance_text(self) -> str:
        if self.clearance is None:
            return f"clearance {formatted(self.min_clearance, '{:.3f}')} m"
        return (f"clearance of the links {formatted(self.clearance.links, '{:.3f}')} m ({self.clearance_asked:g} m asked), "
                f"of the hands {formatted(self.clearance.hands, '{:.3f}')} m")

    def describe(self) -> str:
        if self.success or self.plan is not None:
            errors = ", ".join(f"{name} {value:.1e}" for name, value in self.capture_error.items())
            return (f"{self.status}: energy {self.energy:.4g} N^2 m^2 s, {self.iterations} iterations in {self.solve_seconds:.1f} s "
                    f"({self.intervals} intervals), min S {self.min_S:.3g} of its start value, {self._clearance_text()}; "
                    f"capture errors {errors}")
        worst = "; ".join(f"{name} by {worst:.3g} at {where}" for name, worst, where in self.binding[:4]) or "none identified"
        return f"{self.status} after {self.iterations} iterations; binding constraints: {worst}"


#: s of max_time the energy solve needs left after the smooth one, or it is skipped
ENERGY_MIN_TIME = 5.0

#: weight of the smooth objective (divided by its value at the first guess, as in the smooth
#: solve) beside the energy (divided by its value at the smooth optimum) in the energy solve
ENERGY_SMOOTHING = 1e-3

#: the p of the hands' box rows (``_box_norm``)
HAND_NORM = 40
#: the p of the links' box rows (``_box_norm``, ``inflated_half``)
LINK_NORM = 20


def _box_norm(rel, half, p: int = LINK_NORM):
    """|rel / half|_p per column (box frame): >= 1 outside the p-norm ball, which sits inside the
    box of those half sizes and falls short of its corners by 1 - 3^(-1/p) of them (5 % for
    p = 20); ``inflated_half`` sizes the ball so that this costs no clearance."""
    return ca.sum1((rel / half) ** p) ** (1.0 / p)


#: directions (unit, first octant) on which ``inflated_half`` checks a grown box's corner
_OCTANT = np.array([[np.sin(a) * np.cos(b), np.sin(a) * np.sin(b), np.cos(a)]
                    for a in np.linspace(0.0, np.pi / 2, 91) for b in np.linspace(0.0, np.pi / 2, 91)])


def inflated_half(half: np.ndarray, clearance: float, spacing: float, p: int = LINK_NORM) -> np.ndarray:
    """Half sizes of the p-norm ball (``_box_norm``) outside which the NLP keeps a link's
    points, so that the whole link, not only its points, stays ``clearance`` m from the box of
    half sizes ``half``:
    - between two points ``spacing`` m apart, each d from a convex set, a segment comes no
      nearer than sqrt(d² - spacing²/4) (|x - y|² is a parabola along it), so the points keep
      d = sqrt(clearance² + spacing²/4);
    - the ball must hold the box grown by d all round. It reaches half + d along the axes but
      falls short at the corners, where |x / H|_p is largest (it grows with each coordinate):
      H = half + d + e, with e found by bisection on the corner's sphere (8,281 directions; the
      0.1 mm added covers the directions between them, a second-order error of about 1e-5 m).
    Measured on the shipped plan before this (d = clearance, e = 0, p = 12): the links came
    0.034 m from the object against the 0.05 m asked, the loss of the samples' spacing and of
    the corners together."""
    half = np.asarray(half, dtype=float)
    d = float(np.hypot(clearance, spacing / 2))
    corner = half + d * _OCTANT
    lo, hi = 0.0, (half.max() + d) * (3 ** (1 / p) - 1)  # enough: |x / H|_p <= 3^(1/p) max_i |x_i| / H_i
    for _ in range(50):
        e = 0.5 * (lo + hi)
        if (np.abs(corner / (half + d + e)) ** p).sum(axis=1).max() <= 1.0:
            hi = e
        else:
            lo = e
    return half + d + hi + 1e-4


def _spaced_fractions(robot, tip_exclusion: float) -> list[np.ndarray]:
    """Per link (arm after arm), fractions of it at most ``SAMPLE_SPACING`` apart: a segment
    between two points outside the inflated boxes cannot reach the box itself. The last link's
    are of its part short of the hand's grasping stretch."""
    out = []
    for arm in robot.arms:
        lengths = [float(np.linalg.norm(link.offset)) for link in arm.links[1:]] + [float(np.linalg.norm(arm.tip))]
        lengths[-1] = max(lengths[-1] - tip_exclusion, 0.0)
        out += [np.linspace(0.0, 1.0, max(2, int(np.ceil(length / SAMPLE_SPACING)) + 1)) for length in lengths]
    return out


def null_space_input(times: np.ndarray, w: np.ndarray, w_dot: np.ndarray):
    """xi_dot(t) of the planner: w on the cubic Hermite of the nodes' (w, w_dot), (len(t), n)."""

    def xi_dot(t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        j = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
        h = (times[j + 1] - times[j])[:, None]
        s = np.clip((t - times[j])[:, None] / h, 0.0, 1.0)
        return ((2 * s**3 - 3 * s**2 + 1) * w[j] + (s**3 - 2 * s**2 + s) * h * w_dot[j]
                + (3 * s**2 - 2 * s**3) * w[j + 1] + (s**3 - s**2) * h * w_dot[j + 1])

    return xi_dot


def _collocation(degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(tau, C, D, B): the points in (0, 1), C[j, r] the derivative at point r of the Lagrange
    basis polynomial j (point 0 is the interval start), D[j] its value at the end, B[r] the
    quadrature weights."""
    tau = np.concatenate([[0.0], ca.collocation_points(degree, "legendre")])
    C, D, B = np.zeros((degree + 1, degree + 1)), np.zeros(degree + 1), np.zeros(degree + 1)
    for j in range(degree + 1):
        basis = np.poly1d([1.0])
        for r in range(degree + 1):
            if r != j:
                basis *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
        D[j] = basis(1.0)
        C[j] = np.polyder(basis)(tau)
        B[j] = np.polyint(basis)(1.0)
    return tau, C, D, B


def _hermite_w(data, s: float, h: float):
    """w and its rate at s in [0, 1] of the cubic Hermite of data = [w_a, h w_dot_a, w_b, h w_dot_b] (n x 4)."""
    c = [2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, 3 * s**2 - 2 * s**3, s**3 - s**2]
    dc = [6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, 6 * s - 6 * s**2, 3 * s**2 - 2 * s]
    return sum(c[i] * data[:, i] for i in range(4)), sum(dc[i] * data[:, i] for i in range(4)) / h


@dataclass(frozen=True)
class _Transcription:
    rate: ca.Function  # (phi, w) -> phi_dot, Htilde_bm
    node: ca.Function  # (phi, object centre, object rotation) -> margins
    capture: ca.Function  # (phi, w) -> capture rows, alignment
    node_names: tuple[str, ...]
    torque: ca.Function | None  # (phi, w, w_dot) -> tau, the inverse dynamics of the path there (energy objective)


def _transcription(scenario: SpatialScenario, options: CaptureOptions, h: float, target) -> _Transcription:
    """SX functions with the robot's parameters as numbers (CasADi folds the constants)."""
    structure = scenario.robot.structure
    symbolic = load_backend(structure, prefer="casadi")
    p = ca.DM(scenario.robot.parameters())
    k = len(structure.links)
    phi, q = _placement(scenario)
    # eq 15/17's null-space form with every joint in it: phi_dot = (I - H̃⁺H̃) w is reactionless
    # for any w, and no partition of the joints turns singular on the way
    w = ca.SX.sym("w", phi.numel())
    Ht = symbolic["reaction_rows"](q=q, p=p)["Htilde_bm"]
    phi_dot = w - Ht.T @ ca.solve(Ht @ Ht.T, Ht @ w)
    rate = ca.Function("capture_rate", [phi, w], [phi_dot, Ht], ["phi", "w"], ["phi_dot", "Htilde_bm"], {"cse": True})

    # margins at a point of the path: S(H̃_bm)^2 relative to the start, the object's and base's boxes
    center, R_o = ca.SX.sym("center", 3), ca.SX.sym("R_object", 3, 3)
    chain = symbolic["chain_points"](q, p)
    body, hand, first = link_points(chain, structure, options.tip_exclusion, _spaced_fractions(scenario.robot, options.tip_exclusion),
                                    HAND_FRACTIONS)
    body, hand = ca.horzcat(*body), ca.horzcat(*hand)
    gram = ca.det(Ht @ Ht.T)
    gram0 = float(ca.Function("gram", [phi], [gram])(scenario.q0[kin.BASE_CONFIGURATION_DOF :]))
    margins, names = [gram / gram0], ["S(Htilde_bm) margin"]
    base_half, object_half = _half_sizes(scenario)
    inflate = options.link_radius + options.clearance
    if object_half is not None:
        # the hand comes to the face itself, near its edges, where a 12-norm is outside the box
        # 5 mm inside it (seen): its rows take a 40-norm, within 3 % of the box at its edges
        margins += [(_box_norm(R_o.T @ (body - center), inflated_half(object_half, inflate, SAMPLE_SPACING)) - 1).T,
                    (_box_norm(R_o.T @ (hand - center), object_half, HAND_NORM) - 1).T]
        names += ["object clearance"] * body.shape[1] + ["object clearance (hand)"] * hand.shape[1]
    if base_half is not None:
        keep = [i for i in range(body.shape[1]) if not first[i]]
        rel = ca.DM(rotation(scenario.q0[3:7])).T @ (ca.horzcat(body[:, keep], hand) - q[0:3])
        margins.append((_box_norm(rel, inflated_half(base_half, inflate, SAMPLE_SPACING)) - 1).T)
        names += ["base clearance"] * rel.shape[1]
    node = ca.Function("capture_node", [phi, center, R_o], [ca.vertcat(*margins)], {"cse": True})

    # capture: each end-effector frame on its grapple frame, with its twist
    H = symbolic["inertia"](q, p)[0]
    v = ca.vertcat(base_rates(H, phi_dot), phi_dot)
    pose = symbolic["ee_pose"](q, p)
    J_b, J_m = symbolic["jacobians"](q, p)[:2]
    twist = ca.horzcat(J_b, J_m) @ v
    pose_goal, twist_goal = target
    rows, alignment = [], []
    for arm in range(k):
        P, V = slice(kin.POSE_DIM * arm, kin.POSE_DIM * (arm + 1)), slice(kin.TASK_DIM * arm, kin.TASK_DIM * (arm + 1))
        R, R_goal = ca.reshape(pose[P][3:], 3, 3), ca.DM(pose_goal[P][3:].reshape(3, 3, order="F"))
        rows += [pose[P][:3] - pose_goal[P][:3], orientation_error(R, R_goal), h * (twist[V] - twist_goal[V])]
        alignment.append(ca.trace(R_goal.T @ R))
    capture_ = ca.Function("capture_capture", [phi, w], [ca.vertcat(*rows), ca.vertcat(*alignment)], {"cse": True})

    torque = None
    if options.objective == "energy":
        # the joint torques along the path: phi_ddot = d/dt (P(phi) w) = (dP w / dphi) phi_dot + P w_dot
        w_dot = ca.SX.sym("w_dot", phi.numel())
        phi_ddot = ca.jtimes(phi_dot, phi, phi_dot) + ca.jtimes(phi_dot, w, w_dot)
        tau = symbolic["inverse_dynamics"](q, v, phi_ddot, p)[0]
        torque = ca.Function("capture_torque", [phi, w, w_dot], [tau], ["phi", "w", "w_dot"], ["tau"], {"cse": True})
    return _Transcription(rate, node, capture_, tuple(names), torque)


def _stage(objective: str, stats: dict, seconds: float) -> dict:
    """One solve's record in ``CaptureResult.stages``."""
    return {"objective": objective, "status": str(stats.get("return_status", "unknown")), "success": bool(stats.get("success", False)),
            "iterations": iterations(stats), "seconds": seconds}


def stages_status(stages: list[dict]) -> str:
    """The result's status: the last successful solve's, saying so when a later one failed."""
    last = stages[-1]
    kept = next((stage for stage in reversed(stages) if stage["success"]), None)
    if kept is None or kept is last:
        return last["status"]
    return f"{kept['status']}; the {last['objective']} stage ended {last['status']}, so this is the {kept['objective']} optimum"


def _solve(solver: ca.Function, arguments: dict) -> tuple[dict, dict, float]:
    """(solution, stats, seconds) of one IPOPT run; Ctrl-C ends it and is raised after it."""
    import time as _time

    started = _time.perf_counter()
    with _interrupts_recorded() as interrupted:
        solution = solver(**arguments)
    if interrupted:
        raise KeyboardInterrupt
    return solution, dict(solver.stats()), _time.perf_counter() - started


def _energy_solver(t: _Transcription, path, x: ca.MX, g: ca.MX, smooth: ca.Function, start,
                   settings: dict) -> tuple[ca.Function, ca.Function, float]:
    """IPOPT on ∫ τᵀτ dt / (its value at ``start``) + ENERGY_SMOOTHING x the smooth solver's
    objective, under the same constraints.

    The energy is the collocation quadrature of |τ|² at the points ``path`` holds; each point's
    z = [phi; w; w_dot] is linear in x (z = L x), so its gradient and Hessian are L^T g and
    L^T H L of the point's own: SX functions of a point (its exact Hessian, 2.5 million
    instructions), mapped over the points, and the Hessian's sum assembled by an SX function of
    the blocks. The Gauss-Newton Hessian 2 J^T J was tried: the torques are the residuals and are
    not small, and IPOPT crept (124 iterations to 2 % above the optimum). Expanding the whole
    NLP with the energy took 130 s and 12 GB. The constraints' derivatives are the smooth
    solver's (its expanded SX), so no second expansion of the NLP is made. Returns the solver,
    the energy quadrature as a function of x (N^2 m^2 s) and its value at ``start``.
    """
    phis, ws, w_dots, weights = path
    Z = ca.vertcat(*[ca.vertcat(a, b, c) for a, b, c in zip(phis, ws, w_dots)])
    L = ca.sparsify(ca.evalf(ca.jacobian(Z, x)))  # constant: the points are linear in x
    size, points = Z.numel() // len(phis), len(phis)
    z = ca.SX.sym("z", size)
    squared = ca.sumsqr(t.torque(z[: size // 3], z[size // 3 : 2 * size // 3], z[2 * size // 3 :]))
    H_point, g_point = ca.hessian(squared, z)
    # three functions: a call computes every output of its function, and the Hessian is 100
    # times the value's work
    Z_x = ca.reshape(L @ x, size, points)
    values = ca.Function("capture_torque_squared", [z], [squared], {"cse": True}).map(points)(Z_x)
    grads = ca.Function("capture_torque_squared_grad", [z], [g_point], {"cse": True}).map(points)(Z_x)
    hessians = ca.Function("capture_torque_squared_hess", [z], [H_point], {"cse": True}).map(points)(Z_x)
    weight = ca.DM(np.repeat(np.asarray(weights, dtype=float), size))
    blocks = ca.SX.sym("blocks", size, size * points)
    L_sx = ca.SX(L)
    assembled = ca.triu(L_sx.T @ ca.diagcat(*[weights[i] * blocks[:, size * i : size * (i + 1)] for i in range(points)]) @ L_sx)
    assemble = ca.Function("capture_energy_hessian", [blocks], [assembled], {"cse": True})
    energy = ca.Function("capture_energy", [x], [ca.dot(ca.DM(weights), values.T)])
    at_start = float(energy(start))
    scale = max(at_start, 1e-12)
    p, lam_f, lam_g = ca.MX.sym("p", 0), ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.numel())
    f_smooth, grad_smooth = smooth.get_function("nlp_grad_f")(x, p)
    f = energy(x) / scale + ENERGY_SMOOTHING * f_smooth
    grad = L.T @ (weight * ca.vec(grads)) / scale + ENERGY_SMOOTHING * grad_smooth
    hess = smooth.get_function("nlp_hess_l")(x, p, ENERGY_SMOOTHING * lam_f, lam_g) + assemble(hessians) * (lam_f / scale)
    derivatives = {
        "grad_f": ca.Function("nlp_grad_f", [x, p], [f, grad], ["x", "p"], ["f", "grad_f_x"]),
        "jac_g": smooth.get_function("nlp_jac_g"),
        "hess_lag": ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [hess], ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]),
    }
    solver = ipopt("rlplan_capture_energy", {"x": x, "f": f, "g": g}, {
        **settings, "expand": False, **derivatives,
        "ipopt": {**settings["ipopt"], "warm_start_init_point": "yes", "mu_init": 1e-4}})
    return solver, energy, at_start


def capture_plan(scenario: SpatialScenario, backend: Backend | None = None, options: CaptureOptions = CaptureOptions()) -> CaptureResult:
    """Smoothest reactionless capture of ``scenario``'s tumbling object at its capture time.

    Direct collocation (Gauss-Legendre, 3 points per interval) of phi_dot = (I - H̃⁺H̃) w, with
    w on the cubic Hermite of its nodes' values and rates; objective ∫ |w_dot|² dt (exact by
    the same quadrature), then with ``objective="energy"`` ∫ τᵀτ dt from that optimum
    (``_energy_solver``; ``CaptureResult.stages`` holds both solves); at every node and collocation point S(H̃_bm) and the clearances above
    their margins; at T every hand on its grapple frame with its twist. Then the exact planner
    (eq 17 with error control, every joint in the null-space term) runs on the same w.
    """
    import time as _time

    started = _time.perf_counter()
    r = redundancy(scenario)
    for part, size, key in (("the robot's base", scenario.robot.base.size, "robot.base_size (a URDF robot) or robot.base.size"),
                            ("the object", scenario.object.size, "object.size")):
        if size is None:  # say what is not checked
            warnings.warn(f"{part} has no size: the links' clearance from it is not constrained or checked (give {key})", stacklevel=2)
    structure = scenario.robot.structure
    backend = backend or load_backend(structure, prefer="casadi")
    n, k = sum(structure.links), len(structure.links)
    T, N = scenario.capture_time, options.intervals
    h = T / N
    times = h * np.arange(N + 1)
    motion = tumble(scenario.object, T)
    target = motion.capture_target(T)
    t = _transcription(scenario, options, h, target)
    goal = grasp_configuration(scenario)[kin.BASE_CONFIGURATION_DOF :]
    DEGREE = options.degree
    tau, C, D, B = _collocation(DEGREE)

    # decisions in rad (w T, w_dot T^2), all of order one: per node [phi; w; w_dot], per interval
    # the joint angles at its collocation points
    unit = np.concatenate([np.ones(n), np.full(n, 1.0 / T), np.full(n, 1.0 / T**2)])
    nodes = ca.MX.sym("nodes", 3 * n, N + 1)
    inner = ca.MX.sym("inner", n, DEGREE * N)
    Y = ca.diag(ca.DM(unit)) @ nodes
    phis, ws, points = [], [], []  # every collocation point and node after the start
    cost, slopes, continuity = 0, [], []
    path = ([], [], [], [])  # at the collocation points: phi, w, w_dot, quadrature weight
    for j in range(N):
        data = ca.horzcat(Y[n : 2 * n, j], h * Y[2 * n :, j], Y[n : 2 * n, j + 1], h * Y[2 * n :, j + 1])
        x = [Y[:n, j]] + [inner[:, DEGREE * j + i] for i in range(DEGREE)]
        for r_ in range(1, DEGREE + 1):
            w_r, w_dot_r = _hermite_w(data, float(tau[r_]), h)
            phis.append(x[r_]), ws.append(w_r), points.append(h * (j + tau[r_]))
            slopes.append(sum(C[i, r_] * x[i] for i in range(DEGREE + 1)))  # h phi_dot there, by the polynomial
            cost += h * B[r_] * ca.sumsqr(w_dot_r)  # exact: |w_dot|^2 has degree 4
            for column, value in zip(path, (x[r_], w_r, w_dot_r, h * B[r_])):
                column.append(value)
        continuity.append(sum(D[i] * x[i] for i in range(DEGREE + 1)) - Y[:n, j + 1])
        phis.append(Y[:n, j + 1]), ws.append(Y[n : 2 * n, j + 1]), points.append(h * (j + 1))
    rates = t.rate.map(len(phis))(ca.horzcat(*phis), ca.horzcat(*ws))[0]
    inside = [(DEGREE + 1) * j + r_ for j in range(N) for r_ in range(DEGREE)]  # the collocation points among phis
    collocation = [slope - h * rates[:, i] for slope, i in zip(slopes, inside)]
    # w and w_dot with no part along H̃_bm's rows at the nodes: that part moves nothing
    unique = []
    node_Ht = t.rate.map(N)(Y[:n, 1:], Y[n : 2 * n, 1:])[1]  # 3 x (n N)
    for j in range(N):
        Ht = node_Ht[:, n * j : n * (j + 1)]
        unique.append(ca.vertcat(Ht @ Y[n : 2 * n, j + 1], Ht @ Y[2 * n :, j + 1]))
    centers = np.stack([motion.center(s) for s in points], axis=1)
    rotations = np.hstack([motion.rotation(s) for s in points])
    margins = t.node.map(len(phis))(ca.horzcat(*phis), centers, rotations)
    rows, alignment = t.capture(Y[:n, N], Y[n : 2 * n, N])
    parts = {"collocation": ca.vertcat(*collocation), "continuity": ca.vertcat(*continuity), "null space": ca.vertcat(*unique),
             "margins": ca.vec(margins), "capture": rows, "alignment": alignment}
    g = ca.vertcat(*parts.values())
    offsets = np.cumsum([0] + [part.numel() for part in parts.values()])
    span = {name: (int(offsets[i]), int(offsets[i + 1])) for i, name in enumerate(parts)}

    # the guess: every joint on one quintic (eq 12's shape) to the grasp configuration
    phi0 = scenario.q0[kin.BASE_CONFIGURATION_DOF :]

    shape = np.stack(Quintic(0.0, T, 0.0, 1.0).evaluate(times))  # eq 12 from 0 to 1: value, rate, acceleration
    guess = np.concatenate([phi0[:, None] + shape[0] * (goal - phi0)[:, None], shape[1] * (goal - phi0)[:, None],
                            shape[2] * (goal - phi0)[:, None]])
    inner_points = np.array([h * (j + tau[i]) for j in range(N) for i in range(1, DEGREE + 1)])
    inner_guess = phi0[:, None] + Quintic(0.0, T, 0.0, 1.0).evaluate(inner_points)[0] * (goal - phi0)[:, None]
    lb, ub = np.full_like(guess, -np.inf), np.full_like(guess, np.inf)
    lb[:, 0] = ub[:, 0] = guess[:, 0] = np.concatenate([phi0, np.zeros(2 * n)])  # from rest
    x = ca.vertcat(ca.vec(nodes), ca.vec(inner))
    x0 = np.concatenate([(guess.T / unit).ravel(), inner_guess.T.ravel()])
    lbx = np.concatenate([(lb.T / unit).ravel(), np.full(inner_guess.size, -np.inf)])
    ubx = np.concatenate([(ub.T / unit).ravel(), np.full(inner_guess.size, np.inf)])
    lbg, ubg = np.zeros(g.numel()), np.zeros(g.numel())
    a, b = span["margins"]
    per_point = np.zeros(len(t.node_names))
    per_point[0] = options.S_margin**2
    lbg[a:b], ubg[a:b] = np.tile(per_point, len(phis)), np.inf
    names = np.array(t.node_names)
    final = lbg[b - len(per_point) : b]  # a view: at capture each hand's tip is on its grapple point, in the face
    final[np.flatnonzero(names == "object clearance (hand)")[:: len(HAND_FRACTIONS)]] = -np.inf
    a, b = span["alignment"]
    lbg[a:b], ubg[a:b] = 1.0, np.inf  # within a quarter turn: the orientation rows also vanish at a half turn

    scale = max(float(ca.Function("cost", [x], [cost])(x0)), 1e-3 * float(np.sum((goal - phi0) ** 2)) / T**3)
    settings = {"print_time": False, "expand": True, "ipopt": {
        "print_level": 5 if options.verbose else 0, "max_wall_time": float(options.max_time), "tol": options.tolerance,
        "max_iter": 3000, "linear_solver": "mumps", "sb": "yes"}}
    bounds = dict(lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    solver = ipopt("rlplan_capture", {"x": x, "f": cost / scale, "g": g}, settings)
    setup_seconds = _time.perf_counter() - started
    solution, stats, solve_seconds = _solve(solver, dict(x0=x0, **bounds))
    stages = [_stage("smooth", stats, solve_seconds)]
    left = options.max_time - solve_seconds
    if options.objective == "energy" and stats.get("success", False) and left < ENERGY_MIN_TIME:
        skipped = {"return_status": f"skipped (less than {ENERGY_MIN_TIME:g} s of max_time left)", "success": False}
        stages.append(_stage("energy", skipped, 0.0))
    elif options.objective == "energy" and stats.get("success", False):
        # ∫ τᵀτ dt by the collocation quadrature, from the smooth optimum (a start that already
        # meets every constraint); a trace of the smooth objective keeps w's rates determined.
        # Its multipliers belong to the smooth objective, of the same order (both are scaled
        # to one at their start). IPOPT's wall-time limit holds for both solves together (the
        # making of the second solver, about 40 s, is not IPOPT's).
        building = _time.perf_counter()
        remaining = {**settings, "ipopt": {**settings["ipopt"], "max_wall_time": left}}
        energy_solver, energy, stages[0]["energy"] = _energy_solver(t, path, x, g, solver, solution["x"], remaining)
        setup_seconds += _time.perf_counter() - building
        warm = dict(x0=solution["x"], lam_g0=solution["lam_g"], lam_x0=solution["lam_x"], **bounds)
        second, second_stats, seconds = _solve(energy_solver, warm)
        solve_seconds += seconds
        stages.append({**_stage("energy", second_stats, seconds), "energy": float(energy(second["x"]))})
        if stages[-1]["success"]:  # else the smooth optimum stands, and the stages say why
            solution, stats = second, second_stats
    stats = {**stats, "iter_count": sum(stage["iterations"] for stage in stages)}
    X = np.asarray(solution["x"]).ravel()[: nodes.numel()].reshape(N + 1, 3 * n) * unit
    g_value = np.asarray(solution["g"]).ravel()
    excess = np.maximum(lbg - g_value, g_value - ubg)
    common = dict(iterations=int(stats.get("iter_count", 0)), solve_seconds=solve_seconds, setup_seconds=setup_seconds,
                  constraint_violation=float(max(excess.max(), 0.0)), intervals=N, redundancy=r,
                  nodes=(times, X[:, :n], X[:, n : 2 * n], X[:, 2 * n :]), stages=tuple(stages))
    status = stages_status(stages)
    if not stats.get("success", False):
        binding = []
        for name, (a, b) in span.items():
            if b > a and excess[a:b].max() > 1e-6:
                worst = int(np.argmax(excess[a:b]))
                if name == "margins":  # which margin, and where
                    per = len(t.node_names)
                    name, where = t.node_names[worst % per], f"t = {points[worst // per]:.2f} s"
                else:
                    where = "t = end" if name in ("capture", "alignment") else "along the path"
                binding.append((name, float(excess[a + worst]), where))
        return CaptureResult(False, status, None, float("nan"), {}, float("nan"), float("nan"),
                             binding=tuple(sorted(binding, key=lambda item: -item[1])), **common)
    plan, w, w_dot, _ = close_capture(scenario, backend, times, X[:, n : 2 * n], X[:, 2 * n :], target, options)
    common["nodes"] = (times, X[:, :n], w, w_dot)
    if not plan.ok:
        return CaptureResult(False, f"{status}, but the verified plan is {plan.status}", plan, float("nan"), {}, float("nan"),
                             float(plan.S.min() / plan.S[0]), binding=(), **common)
    errors = capture_errors(plan.x_h[-1], plan.xdot_h[-1], *target, k)
    clearance = plan_clearances(plan, scenario, backend, motion, options.link_radius, options.tip_exclusion)
    ok = clearance.least >= 0.0
    return CaptureResult(ok, status if ok else f"{status}, but the verified plan collides", plan, spatial_energy(backend, scenario, plan),
                         errors, clearance.least, float(plan.S.min() / plan.S[0]), binding=(), clearance=clearance,
                         clearance_asked=options.clearance, **common)


def _capture_residual(x_h: np.ndarray, xdot_h: np.ndarray, target, h: float, arms: int) -> np.ndarray:
    """The NLP's capture rows from a plan's last point: position, orientation, h x twist error per arm."""
    pose_goal, twist_goal = target
    rows = []
    for arm in range(arms):
        P, V = slice(kin.POSE_DIM * arm, kin.POSE_DIM * (arm + 1)), slice(kin.TASK_DIM * arm, kin.TASK_DIM * (arm + 1))
        R, R_goal = x_h[P][3:].reshape(3, 3, order="F"), pose_goal[P][3:].reshape(3, 3, order="F")
        rows += [x_h[P][:3] - pose_goal[P][:3], np.asarray(orientation_error(ca.DM(R), ca.DM(R_goal))).ravel(),
                 h * (xdot_h[V] - twist_goal[V])]
    return np.concatenate(rows)


def close_capture(scenario: SpatialScenario, backend: Backend, times: np.ndarray, w: np.ndarray, w_dot: np.ndarray, target,
                  options, last: int = 2, iterations: int = 6, tolerance: float = 1e-10):
    """The exact planner's plan on the NLP's w, with the last ``last`` nodes' (w, w_dot) corrected
    by Gauss-Newton (minimum-norm steps, forward differences of re-planned last intervals) until
    the capture rows are below ``tolerance``: the NLP's collocation error, left alone, would
    miss the grapple frames by its size. Returns (plan, w, w_dot, largest capture row)."""
    from .planner import PlannerOptions, SegmentSpec, plan_segments

    p, T = scenario.robot.parameters(), float(times[-1])
    k, N = len(scenario.robot.structure.links), len(times) - 1
    h = float(times[1] - times[0])
    first = N - last
    n = w.shape[1]
    unit = np.concatenate([np.full(n, 1.0 / T), np.full(n, 1.0 / T**2)])  # the NLP's decision units

    def run(q_start, t0, w_, w_dot_, dt):
        spec = SegmentSpec("joint", float(times[-1] - times[t0]), (), xi_dot=null_space_input(times[t0:] - times[t0], w_[t0:], w_dot_[t0:]))
        return plan_segments(backend, p, q_start, (spec,), PlannerOptions(dt=dt), scenario_hash=scenario.hash)

    plan = run(scenario.q0, 0, w, w_dot, options.dt)
    if not plan.ok:
        return plan, w, w_dot, float("inf")
    q_split = plan.q[int(np.argmin(np.abs(plan.t - times[first])))]

    def residual(theta):
        w_, w_dot_ = w.copy(), w_dot.copy()
        values = (theta.reshape(last, 2 * n) * unit)
        w_[first + 1 :], w_dot_[first + 1 :] = values[:, :n], values[:, n:]
        tail = run(q_split, first, w_, w_dot_, h / 4)
        return _capture_residual(tail.x_h[-1], tail.xdot_h[-1], target, h, k) if tail.ok else None, w_, w_dot_

    theta = (np.hstack([w[first + 1 :], w_dot[first + 1 :]]) / unit).ravel()
    r, w_, w_dot_ = residual(theta)
    for _ in range(iterations):
        if r is None or np.abs(r).max() <= tolerance:
            break
        delta = 1e-6
        J = np.empty((len(r), len(theta)))
        for i in range(len(theta)):
            step = theta.copy()
            step[i] += delta
            moved = residual(step)[0]
            if moved is None:
                return plan, w, w_dot, float(np.abs(r).max())
            J[:, i] = (moved - r) / delta
        candidate = theta - np.linalg.lstsq(J, r, rcond=None)[0]
        r_new, w_new, w_dot_new = residual(candidate)
        if r_new is None or np.abs(r_new).max() >= np.abs(r).max():
            break
        theta, r, w_, w_dot_ = candidate, r_new, w_new, w_dot_new
    final = run(scenario.q0, 0, w_, w_dot_, options.dt)
    if not final.ok:
        return plan, w, w_dot, float("inf")
    return final, w_, w_dot_, float(np.abs(_capture_residual(final.x_h[-1], final.xdot_h[-1], target, h, k)).max())


def capture_cli(args, make_backend, failure, exit_infeasible: int, out) -> int:
    """``rlplan capture``: plan the capture, verify it in simulation (eq 13, PD), write the plan,
    the simulation and the figures to the folder ``out``; exit non-zero with the binding constraints on failure."""
    from pathlib import Path

    from .results import file_stem, save_arrays, save_plan
    from .scenario import load_spatial_scenario
    from .simulator import SimulationOptions, simulate_plan
    from .spatial_figures import spatial_figures

    scenario = load_spatial_scenario(args.scenario, overrides=tuple(args.set or ()))
    given = {"max_time": args.max_time, "objective": args.objective, **({} if args.intervals is None else {"intervals": args.intervals})}
    with flags_named(given, CAPTURE_FLAGS):
        options = CaptureOptions(**given)
    backend = make_backend(scenario.robot.structure, args)
    result = capture_plan(scenario, backend, options)
    if not result.success:
        raise failure(exit_infeasible, f"{scenario.name}: capture failed: {result.describe()}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    metadata = {"scenario": scenario.name, "scenario_hash": scenario.hash, "backend": backend.kind}
    save_plan(result.plan, out / f"{file_stem(scenario.name)}-capture.npz", {**metadata, "capture": {
        "energy": result.energy, "capture_error": result.capture_error, "min_clearance": result.min_clearance,
        **({} if result.clearance is None else {"link_clearance": result.clearance.links, "hand_clearance": result.clearance.hands}),
        "iterations": result.iterations, "solve_seconds": result.solve_seconds, "intervals": result.intervals,
        "stages": list(result.stages)}})
    sim = simulate_plan(backend, scenario.robot.parameters(), result.plan, SimulationOptions(law=args.law))
    arrays = {name: getattr(sim, name) for name in ("t", "q", "v", "tau", "x_h", "xdot_h", "h", "T", "phi_d", "error")}
    save_arrays(out / f"{file_stem(scenario.name)}-capture-sim.npz", "simulation", arrays, {**metadata, "law": sim.law, "metrics": sim.metrics.as_dict()})
    figures = {} if args.no_figures else spatial_figures(result.plan, sim, scenario, backend, out)
    if not args.quiet:
        m = sim.metrics
        print(f"{scenario.name}: {result.describe()}")
        print(f"simulated ({sim.law}): max |omega_base| {m.max_omega_base:.3e} rad/s, momentum change "
              f"{m.momentum_change[0]:.1e} N s and {m.momentum_change[1]:.1e} N m s, peak torque {max(m.peak_torque):.3g} N m")
        print(f"wrote {out}: plan, simulation{', ' + str(len(figures)) + ' figures' if figures else ''}")
    return 0
