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
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from . import spatial as kin
from .backend import Backend, load_backend
from .errors import ScenarioError
from .plan import Plan, norms
from .scenario import SpatialScenario
from .tumbling import Tumbling, rotation, tumble

#: the hand's last stretch (m) that may approach the object: it grasps it
TIP_EXCLUSION = 0.15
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


def link_points(chain: np.ndarray, structure, tip_exclusion: float, fractions, tip_fractions):
    """(body (m, 3), hand (m', 3), first (m,)): points along every link at ``fractions`` (the last
    link of an arm stopping ``tip_exclusion`` short of its tip), points of the hands' last
    stretch, and a flag per body point marking each arm's first link (it starts on the base).
    ``chain`` is the 3 x (n + arms) output of ``chain_points``."""
    body, hand, first, column = [], [], [], 0
    for count in structure.links:
        for i in range(count):
            a, b = chain[:, column + i], chain[:, column + i + 1]
            if i == count - 1:
                along = tip_exclusion / np.linalg.norm(b - a)
                body += [a + f * (1 - along) * (b - a) for f in fractions]
                hand += [b - f * along * (b - a) for f in tip_fractions]
            else:
                body += [a + f * (b - a) for f in fractions]
            first += [i == 0] * len(fractions)
        column += count + 1
    return np.stack(body), np.stack(hand), np.array(first)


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


def plan_clearance(plan: Plan, scenario: SpatialScenario, backend: Backend, motion: Tumbling, link_radius: float,
                   tip_exclusion: float = TIP_EXCLUSION, per_link: int = 31) -> float:
    """Smallest exact distance (m) of the links' surfaces (``link_radius`` about their axes, each
    link sampled at ``per_link`` points) from the object's box at each output time and from the
    base's box (each arm's first link, which starts on it, excepted); the hands' last
    ``tip_exclusion`` m only from the object's own box, and not at the last point (capture).
    Negative: a collision. A box without a size is left out."""
    structure = scenario.robot.structure
    base_half, object_half = _half_sizes(scenario)
    fractions = tuple(np.linspace(0.0, 1.0, per_link))
    columns = sum(structure.links) + len(structure.links)
    flat = np.asarray(backend["chain_points"].map(len(plan.t))(plan.q.T, scenario.robot.parameters()))  # 3 x (columns M)
    R_b = rotation(scenario.q0[3:7])  # a reactionless plan keeps the base attitude
    worst = np.inf
    for j, time_ in enumerate(plan.t):
        body, hand, first = link_points(flat[:, j * columns : (j + 1) * columns], structure, tip_exclusion, fractions, fractions)
        if object_half is not None:
            R_o, c = motion.rotation(time_), motion.center(time_)
            worst = min(worst, box_signed_distance(body, c, R_o, object_half).min() - link_radius)
            if j < len(plan.t) - 1:
                worst = min(worst, box_signed_distance(hand, c, R_o, object_half).min())
        if base_half is not None:
            points = np.vstack([body[~first], hand])
            worst = min(worst, box_signed_distance(points, plan.q[j, 0:3], R_b, base_half).min() - link_radius)
    return float(worst)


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
    nearest = ca.nlpsol("grasp_fit", "ipopt", {"x": phi, "f": ca.sumsqr(pose - goal) + 1e-4 * ca.sumsqr(phi - phi0)}, quiet)
    fit = np.asarray(nearest(x0=phi0)["x"]).ravel()
    fit = phi0 + np.remainder(fit - phi0 + np.pi, 2 * np.pi) - np.pi
    k = len(alignment)
    exact = ca.nlpsol("grasp_pose", "ipopt", {"x": phi, "f": ca.sumsqr(phi - fit), "g": ca.vertcat(*rows, *alignment)}, quiet)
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


@lru_cache(maxsize=1)
def _base_velocity() -> ca.Function:
    qq, qd = ca.SX.sym("q", kin.BASE_CONFIGURATION_DOF), ca.SX.sym("qdot", kin.BASE_CONFIGURATION_DOF)
    return ca.Function("base_velocity", [qq, qd], [kin.velocity_of_rate(qq, qd)])


def spatial_velocities(q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
    """v (M, 6 + n): [v_b, omega_b (world), phi_dot] of configurations q and their rates qdot (M, 7 + n)."""
    nc = kin.BASE_CONFIGURATION_DOF
    base = _base_velocity().map(len(q))(q[:, :nc].T, qdot[:, :nc].T)
    return np.hstack([np.asarray(base, dtype=float).T, qdot[:, nc:]])
