"""The optimal reactionless planner: a multiple-shooting NLP solved with IPOPT. It answers
section V's future work 1 and 2: a systematic choice of via points, and the minimum-energy path.

**Decisions.** They are the paper's joint-level parameterisation (eq 17). At every node
t_k = k T/N: the joint angles φ_k, the independent joints' rates u_k and accelerations a_k,
the accelerations linear in between (a_0 = 0: the arms start from rest without a torque
step). That is a via point of every independent joint at every node, with its position,
velocity and acceleration, and the path between them is the cubic that the verified plan's
quintic splines reproduce exactly. The dependent joint (where
|H̃_bm| is largest at the start) takes the rate of eq 17, φ̇_d = -(H̃_bm^d)^-1 H̃_bm^i u. So
the motion is reactionless by construction at every instant, not only at collocation
points. With the momentum zero the base attitude is constant and the system's centre of mass
stays put, so the base position is an algebraic function of the joints: no base states.

**Dynamics and objective.** Each interval is one RK4 step of (φ, u), FINAL_STEPS in the final
window. The energy ∫ τᵀτ dt is integrated by the same steps, plus ``jerk_weight`` ∫ |φ⃛|² dt of
the independent joints. τ comes from the free-floating inverse dynamics, with the dependent
joint's acceleration chosen so that the base's angular acceleration is zero: it is the time
derivative of the reactionless condition. Alternatives: the kinetic-energy
integral ∫ φ̇ᵀ H_m φ̇ dt, and a wanted end-effector orientation at capture.

**Trackable by PD.** The plan is reactionless; what turns the base in flight is the PD loop's
lag. The joints lag the plan by about τ / k_p, so they move at φ̇ - τ̇ / k_p, and zero
momentum turns the base at about ω_b = H̃_bm τ̇ / (Ĩ_b k_p) (Ĩ_b the base's locked inertia
about its own axis, H̃_bm the reaction row of eq 3b). That estimate is bounded by
half of ``pd_base_rate`` on each half of every interval (τ̇ from the torques RK4 evaluates
there); the verified plan is then simulated under PD and solved again with a lower bound if
its base turns faster than ``pd_base_rate``. The estimate is honest only for a smooth torque
history, which is why the accelerations are continuous and ∫ |φ⃛|² is in the cost: with
piecewise-constant accelerations the spline through the nodes bows in every interval, and on
III-C the simulated base rate was 2.5e-5 rad/s with the estimate swinging at the node rate.

The estimate is the loop's steady lag. At a node the jerk jumps (the accelerations are linear
in between), so τ̇ jumps by H̄ Δφ⃛ (H̄ the free-floating joint-space inertia), and the loop
rings: its heavy modes are lightly damped (on the paper's robot at III-C's start, ζ = k_d /
(2 √(k_p M)) is 0.21 to 0.39 for the four largest eigenvalues M of H̄, periods 3 to 5 s). A
plan whose simulated base turns faster than the target is therefore solved again with the
estimate's jump at each interval's start node bounded too (``PD_JUMP``).

**Constraints.** At every node and at every interval's middle (the cubic Hermite midpoint):
- S(H̃_bm^d) above a margin;
- every link clear of the object and of the base (9 samples per link); the hand's last
  ``tip_exclusion`` m, the end-effector point included, may come within the margin of the
  object, which it grasps, but not into it or the base;
- optionally, each arm's det J_gk keeping its start sign above a margin.

Joint-rate and torque limits, when the scenario's links set them (``max_rate``, ``max_torque``):
the independent joints' rates, quadratic in time and linear in the decisions, at eighths of
every interval; the dependent joint's rate and every torque at the RK4 stage points. The
verified plan is measured on its fine grid, and if it goes over a limit between those points
the NLP is solved again with that joint's bound lowered by the overshoot and LIMIT_MARGIN.

If the verified plan still collides between those points, the NLP is solved again from its
solution with the margins at every interval's quarter points and with each end-effector
arriving from outside the object (``APPROACH``: at capture it moves with its grapple point, so
its distance r from the object's centre has r' = 0, and r'' >= 0 keeps it outside just before;
the clearance rows cannot see that, their last point before capture is a quarter interval
earlier), and then, while it collides, with the violated clearance raised by twice the depth
found and ``BACK_OFF`` (``REFINEMENTS`` re-solves at most, each solved a second time if it
fails: up to 1 + 2 REFINEMENTS solves). A refinement that fails leaves the last verified plan
as the answer. Every re-solve starts from the previous solve's solution. A refinement (margins
at more points, a clearance backed off, a joint's limit lowered: the optimum moves a little)
also starts from its multipliers (``_multipliers``) and a small barrier; one that fails (within
REFINE_ITERATIONS and REFINE_TIME of ``max_time``) is solved again from the same start with a
first solve's barrier (``FIRST_SOLVE``), as the same re-solve, not one more. A re-solve for the
PD target starts with a first solve's barrier: it lowers the estimate's bound by TIGHTEN times
the target over the simulated rate and adds the jump rows, so its start may violate them
widely, and a small barrier there wandered (to the 60 s limit on the shipped sweep at 90 s, 0
rad/s and at 180 s, 0.01 rad/s). Measured 2026-12-23 on the sweep's 25 optimal cases: 18 within
every target and 6 over the PD target, against 14 and 10 with every re-solve at a small barrier
from zero multipliers and three re-solves (docs/optimal-planner-notes.md); on 2026-12-24, with the approach rows, 19
and 6, and none colliding.

**The quick solve** (``quick_start``). From a strategy's plan the solves above (the exact path)
are preceded by one quick solve: IPOPT's barrier from QUICK_MU and a Hessian without the
clearance rows' curvature (``_curved_rows``), which converges to the same first-order
optimality by a different path. It is the answer when IPOPT solved it and its verified plan
meets every target; otherwise it is set aside and the exact path runs from the same start, as
if it had not been tried, its time counted. Measured 2026-12-24: III-C from strategy C in 67
iterations, 1.8 s, against 112 and 3.7 s; on the shipped sweep's 25 optimal cases the same
outcomes either way, kept in 5 (docs/optimal-planner-notes.md).

On the final ``final`` seconds, S(H̃_bh^d) and every |det J_gk| above margins; optionally no
sign change of det J_gk there. At T, the end-effectors are at the grapple points with the
grapple points' velocity, and the hands of ``capture_angular_velocity`` turn at the object's
spin rate (as the grapple frames do).

**Verified plan.** The solution is re-planned by the exact planners (``plan_segments``):
- a joint-level segment (eq 17) with the independent joints on C2 quintic splines through the
  NLP's nodes (the NLP's own path: a quintic reproduces a cubic);
- then a task-level segment (eq 15) over the final window. There the end-effectors follow the
  joint-level path, corrected by quintics that take up the integration error, so the grapple
  points and their velocity are met exactly. The orientations follow the path through the
  null-space term (ξ̇ = the path's twist); the angle of a hand of ``capture_angular_velocity``
  is prescribed too, corrected so that its rate ends at the spin rate exactly. On the paper's
  robot that leaves no null space: the reaction row then fixes the other hand's angle.

That plan is integrated with error control and is reactionless to rounding. Every margin is
measured again on its fine grid.

Only the robot's structure, N, the final window and the rows imposed shape the NLP's graph.
Everything else is an NLP parameter: the robot's parameters, the start, the object, the
margins, the weights and the dependent joint. One expanded NLP (SX, exact Hessian or the quick solve's, MUMPS) therefore serves every
scenario of that shape in a process.
"""

from __future__ import annotations

import contextlib
import logging
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from . import planar as kin
from .backend import Backend, load_backend
from .cache import built_once
from .checks import is_finite, is_integer
from .collision import clearances
from .coordinates import coordinate_names, mask_of, max_independent
from .errors import ScenarioError
from .formatting import formatted
from .ik import arm_ik
from .limits import QUANTITIES, LimitUse, has_limits, joint_shares, plan_limit_uses, plan_torques
from .model import base_rates, partitioned_rates
from .plan import Plan, read_only
from .planner import SegmentSpec, plan_segments
from .profiles import Quintic, QuinticSpline, cubic_hermite_weights
from .robot import n_parameters
from .scenario import Scenario, arm_number, optimal_table
from .solver import derivative_threads, ipopt, iterations

log = logging.getLogger("rlplan")

#: the independent coordinates of the closing task-level segment: both end-effectors' translations
TRANSLATIONS = ("x", "y")
#: sample points along every link for the clearance constraints (fractions of its length): an
#: eighth of a metre apart, a link cannot cut a corner of the base deeper than the margin
LINK_FRACTIONS = tuple(np.linspace(0.0, 1.0, 9))
#: points in the hand's last stretch, which may come within the margin of the object (it grasps
#: it) but not into it
TIP_FRACTIONS = (0.0, 0.25, 0.5, 0.75, 1.0)
#: solves after the first when its plan collides between the constraint points, turns the base
#: too fast under PD or exceeds a limit, or when a re-solve fails and is solved again with a
#: first solve's barrier (see ``optimize``)
REFINEMENTS = 4
#: IPOPT's iterations for a re-solve from the multipliers: they converge in 8 to 35 on III-C
#: and the sweep; one that wanders (386 iterations to the 60 s limit from strategy B before the
#: multipliers) is stopped early and solved again with a first solve's barrier
REFINE_ITERATIONS = 100
#: the share of ``max_time`` a re-solve from the multipliers may take. Its iterations take
#: 30-100 ms, but one that wandered into IPOPT's restoration phase took 2.6 s each (MUMPS
#: reallocating its memory) and ran 24 iterations to the 60 s limit (the shipped sweep at
#: 180 s, 0.04 rad/s; 2026-12-24)
REFINE_TIME = 0.25
#: the quick first solve from a strategy's plan (``OptimalOptions.quick_start``): IPOPT's first
#: barrier parameter, its iteration cap, and its share of ``max_time``
QUICK_MU = 1e-4
QUICK_ITERATIONS = 150
QUICK_TIME = 0.25
#: m added to a violated clearance beyond twice the depth found (``_backed_off``)
BACK_OFF = 1e-3
#: the name of the end-effector point's own clearance row: it touches the grapple point at capture
END_EFFECTOR_CLEARANCE = "object clearance (end-effector)"
#: the name of the rows of the rest of the hand's last stretch
HAND_CLEARANCE = "object clearance (hand)"
#: the name of the rows of the hands' angular rates at capture (``capture_angular_velocity``)
CAPTURE_RATE = "capture angular velocity"
#: the refinements' rows of the end-effectors' approach at capture (``_transcription``'s approach)
APPROACH = "capture approach (from outside the object)"
#: where inside an interval (fractions of it) the margins are imposed: the middle, and all
#: three when a solution with the middles only collides between them
CHECK_FRACTIONS = (0.25, 0.5, 0.75)
#: RK4 steps per interval of the final window: the motion is fastest there, and what RK4 gets
#: wrong the task-level segment must correct on its way to the grapple points (``replan``), a
#: correction the PD loop then lags behind (one step left 1 mm and 1e-5 rad/s on III-C)
FINAL_STEPS = 4
#: the PD estimate's bound in the NLP as a share of the target for the simulated base rate:
#: on III-C plans simulated at 0.6 to 3.8 times the bound, so one that meets it may still miss
#: the target (hence the simulation after each solve)
ESTIMATE_SHARE = 0.5
#: the factor beyond target / simulated by which a re-solve lowers the PD estimate's bound
TIGHTEN = 0.8
#: the row name of the PD estimate's jump at a node (``_binding``), bounded in a re-solve after a
#: plan that turns the base too fast under PD. Measured 2026-12-17 in the trade study
#: (benchmarks/optimal_continuation.py --compare): within the target 12 of its 16 cases from
#: the neighbour's optimum (10 without) and 13 of 16 from strategy C (7 without)
PD_JUMP = "PD base-rate jump at a node"
#: where in an interval (fractions of it) the independent joints' rates are held within their limits
RATE_FRACTIONS = tuple(j / 8 for j in range(1, 9))
#: the PD base-rate estimate's row name (``_binding``)
PD_RATE = "PD base-rate estimate"
#: what a result's status says when its verified plan turns the base faster than the PD target under PD
PD_MISS = "but under PD the base turns at"
#: the share beyond its overshoot by which a re-solve lowers the bound of a joint whose rate or
#: torque the verified plan takes over its limit between the NLP's stage points
LIMIT_MARGIN = 0.01


@dataclass(frozen=True)
class OptimalOptions:
    """intervals : shooting intervals N (nodes every T/N s); final : seconds of the closing
    task-level segment, a whole number of intervals (None: one interval); S_margin : S of the
    dependent joint's H̃_bm entry and of H̃_bh^d on the final segment >= S_margin times their
    start values; J_margin : |det J_gk| >= J_margin (m^2) on the final segment's nodes and
    middles; keep_J_sign : also no sign change of det J_gk between them (no dynamic singularity
    crossed inside the final segment; on III-C the minimum-energy path crosses one there, and
    IPOPT does not converge within a minute with it); J_margin_path :
    det J_gk keeps its start sign with |det J_gk| >= J_margin_path along the whole path (None:
    not imposed); clearance : m between links and the object and the base (the last
    ``tip_exclusion`` m of each end-effector link are exempt from the object: it grasps it);
    objective : "energy" (∫ τᵀτ dt) or "kinetic" (∫ φ̇ᵀ H_m φ̇ dt, the issue's integral: twice
    the links' kinetic energy were the base held, not the free-floating system's, whose base
    moves; divided like the energy by the warm start's torque energy, so ``orientation_weight``
    weighs against that quotient); jerk_weight : (N m s^3)^2
    per rad^2, the weight of ∫ |φ⃛|² dt beside the objective, which keeps the torque history
    smooth (in the torque energy's units: against the kinetic objective the default is weak, and
    on III-C that optimum met the PD target with 1e5, not with 100); pd_base_rate : rad/s, the
    largest |ω_b| wanted when the plan is simulated under the scenario's PD law (eq 13): the NLP
    bounds its estimate of it (|H̃_bm τ̇| / (Ĩ_b k_p), see
    the module's docstring) at ESTIMATE_SHARE of this, the verified plan is simulated, and a
    plan over it is solved again with the bound lowered and the estimate's jumps at the nodes
    bounded too (``PD_JUMP``); None: not imposed (nor under computed
    torque, which does not lag); orientation : {arm index: angle (rad)} wanted at capture,
    weighted by ``orientation_weight``; capture_angular_velocity : arm indices whose hand turns
    with the object at capture (its angular rate equal to the spin rate, as the grapple frame
    turns), an equality in the NLP and met exactly by the verified plan, whose closing segment
    then prescribes those hands' angles too; a reactionless plan prescribes at most n - 1 task
    rates (one reaction row), so with both hands' translations the paper's robot can match one
    hand's angular rate, not both; mu_strategy : IPOPT's barrier rule, "monotone" or
    "adaptive" (with the probing oracle; measured 2026-12-16, before FIRST_SOLVE: on III-C from
    strategy C 63 iterations instead of 177 to the same optimum, but in the III-C sweep it failed
    at 0.04 rad/s, 90 s, where the monotone rule converges; FIRST_SOLVE's barrier_tol_factor
    governs the monotone rule only); mu_init : IPOPT's first barrier parameter for a solve from a
    strategy's plan or from cold (a solve from a neighbour's optimum, and every re-solve, starts
    at 1e-6; measured 2026-12-16, before FIRST_SOLVE: 0.01 took about half the iterations to the
    same optimum on III-C from C and cold, but from C at 0.035 rad/s 421 against 154 to a worse
    one; on 2026-12-17, with it, 1e-4 took 55 iterations on III-C from C against 112, but 524
    against 141 at 0.035 rad/s, and with exact link distances 1,342 cold at 0.01 rad/s: so 0.1
    stays; since 2026-12-24 a start from a strategy's plan takes it on the exact path only, after
    the quick solve); quick_start : from a strategy's plan, first a quick solve (IPOPT's barrier
    from QUICK_MU with ``mu_strategy``, the clearance rows' curvature left out of the Hessian,
    at most QUICK_ITERATIONS and QUICK_TIME of max_time), kept only when IPOPT solved it and
    its verified plan meets every target, else set aside for the exact path (the solves above)
    from the same start, its time counted; max_time : per solve, IPOPT's
    wall-time limit (s); tolerance : IPOPT's; verbose : IPOPT's iteration log on standard output."""

    intervals: int = 12
    final: float | None = None
    S_margin: float = 0.2
    J_margin: float = 0.05
    J_margin_path: float | None = None
    keep_J_sign: bool = False
    clearance: float = 0.05
    tip_exclusion: float = 0.1
    objective: str = "energy"
    jerk_weight: float = 100.0
    pd_base_rate: float | None = 1e-5
    orientation: dict = field(default_factory=dict)
    orientation_weight: float = 1.0
    capture_angular_velocity: tuple[int, ...] = ()
    mu_strategy: str = "monotone"
    mu_init: float = 0.1
    quick_start: bool = True
    max_time: float = 60.0
    tolerance: float = 1e-8
    verbose: bool = False

    def __post_init__(self) -> None:
        check_integer(self, "optimal", "intervals", 4, 200)
        object.__setattr__(self, "intervals", int(self.intervals))  # numpy's int too, as a plain one (it keys caches)
        for name in ("keep_J_sign", "quick_start", "verbose"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ScenarioError(f"optimal.{name}", f"must be true or false, got {getattr(self, name)!r}")
        if self.mu_strategy not in ("monotone", "adaptive"):
            raise ScenarioError("optimal.mu_strategy", f"must be 'monotone' or 'adaptive', got {self.mu_strategy!r}")
        if self.objective not in ("energy", "kinetic"):
            raise ScenarioError("optimal.objective", f"must be 'energy' or 'kinetic', got {self.objective!r}")
        if self.final is not None and not (is_finite(self.final) and self.final > 0):
            raise ScenarioError("optimal.final", f"must be a positive number of seconds, got {self.final!r}")
        if self.J_margin_path is not None and not (is_finite(self.J_margin_path) and self.J_margin_path >= 0):
            raise ScenarioError("optimal.J_margin_path", f"must be a finite non-negative number or None, got {self.J_margin_path!r}")
        if self.pd_base_rate is not None and not (is_finite(self.pd_base_rate) and self.pd_base_rate > 0):
            raise ScenarioError("optimal.pd_base_rate",
                                f"must be a positive number (rad/s) or None (false in a scenario file), got {self.pd_base_rate!r}")
        # IPOPT refuses a zero tolerance or time limit only once the NLP is built
        check_positive(self, "optimal", ("mu_init", "max_time", "tolerance"))
        check_non_negative(self, "optimal", ("S_margin", "J_margin", "clearance", "tip_exclusion", "jerk_weight", "orientation_weight"))
        if not isinstance(self.orientation, dict):
            raise ScenarioError("optimal.orientation", "must map arm indices to angles (rad)")
        for arm, angle in self.orientation.items():
            if not (_is_arm_index(arm) and is_finite(angle)):
                raise ScenarioError(f"optimal.orientation.{arm}", f"must map an arm index to an angle (rad), got {angle!r}")
        arms = self.capture_angular_velocity
        if not (isinstance(arms, (tuple, list)) and all(_is_arm_index(a) for a in arms)):
            raise ScenarioError("optimal.capture_angular_velocity", f"must be a tuple of arm indices, got {arms!r}")
        if len(set(arms)) != len(arms):
            raise ScenarioError("optimal.capture_angular_velocity", f"lists an arm twice: {arms!r}")
        object.__setattr__(self, "capture_angular_velocity", tuple(sorted(arms)))


def _is_arm_index(value) -> bool:
    return is_integer(value) and value >= 0



def check_integer(options, prefix: str, name: str, low: int, high: int) -> None:
    """ScenarioError naming ``prefix.name`` unless that option is an integer in [low, high]."""
    value = getattr(options, name)
    if not (is_integer(value) and low <= value <= high):
        raise ScenarioError(f"{prefix}.{name}", f"must be an integer from {low} to {high}, got {value!r}")


def check_positive(options, prefix: str, names: tuple[str, ...]) -> None:
    """ScenarioError naming the first of ``names`` that is not a positive finite number."""
    for name in names:
        value = getattr(options, name)
        if not (is_finite(value) and value > 0):
            raise ScenarioError(f"{prefix}.{name}", f"must be a finite positive number, got {value!r}")


def check_non_negative(options, prefix: str, names: tuple[str, ...]) -> None:
    """ScenarioError naming the first of ``names`` that is not a non-negative finite number."""
    for name in names:
        value = getattr(options, name)
        if not (is_finite(value) and value >= 0):
            raise ScenarioError(f"{prefix}.{name}", f"must be a finite non-negative number, got {value!r}")


@dataclass(frozen=True)
class Violation:
    """A constraint group violated at the solver's last iterate: by how much, and where."""

    name: str
    worst: float
    where: str


@dataclass(frozen=True)
class Optimum:
    """An optimum's nodes, all a neighbouring case needs to start from it: (N+1, n) joint
    angles, rates and accelerations, and its energy (N^2 m^2 s, the cost's scale)."""

    phi: np.ndarray
    phi_dot: np.ndarray
    phi_ddot: np.ndarray
    energy: float

    def __post_init__(self) -> None:
        arrays = [np.array(a, dtype=float) for a in (self.phi, self.phi_dot, self.phi_ddot)]  # copies: a caller's edit stays theirs
        if arrays[0].ndim != 2 or arrays[0].shape[0] < 2 or any(a.shape != arrays[0].shape for a in arrays):
            raise ScenarioError("warm_start", "an optimum's nodes are three (N+1, n) arrays of one shape")
        if not all(np.isfinite(a).all() for a in arrays) or not is_finite(self.energy):
            raise ScenarioError("warm_start", "an optimum's nodes and energy must be finite numbers")
        for name, a in zip(("phi", "phi_dot", "phi_ddot"), arrays):
            object.__setattr__(self, name, a)
        read_only(self)

    @property
    def intervals(self) -> int:
        return self.phi.shape[0] - 1

    def as_dict(self) -> dict:
        return {"phi": self.phi.tolist(), "phi_dot": self.phi_dot.tolist(), "phi_ddot": self.phi_ddot.tolist(), "energy": self.energy}

    @classmethod
    def from_dict(cls, data: dict, where: str) -> Optimum:
        """The nodes ``as_dict`` wrote; ScenarioError naming ``where`` when they are not there or malformed."""
        try:
            arrays = [np.asarray(data[name], dtype=float) for name in ("phi", "phi_dot", "phi_ddot")]
            energy = float(data["energy"])
        except (KeyError, TypeError, ValueError):
            raise ScenarioError(where, "holds no optimum's nodes (write it with rlplan optimize)") from None
        try:
            return cls(*arrays, energy)
        except ScenarioError:
            raise ScenarioError(where, "holds malformed nodes: three (N+1, n) arrays of finite numbers expected") from None


@dataclass(frozen=True)
class OptimalResult:
    """What the optimiser found and how.

    plan : the verified plan (re-planned on the fine grid), None on failure; node_times (N+1,);
    phi, phi_dot, phi_ddot : (N+1, n) joint angles, rates and accelerations at the nodes;
    dependent : the joint taken from H̃_bm; energy : of the verified plan (N^2 m^2 s); cost : the
    NLP's objective integral (energy or kinetic) over the warm start's torque energy (its
    objective less the jerk and orientation terms); IPOPT's status, iterations, times and final
    constraint violation; binding : the violated constraint groups when it failed; margins measured on the verified
    plan; pd_max_omega_base : the verified plan simulated under PD; limits : the shares of the
    joints' rate and torque limits it uses (success requires none above 1).
    """

    success: bool
    status: str
    plan: Plan | None
    node_times: np.ndarray
    phi: np.ndarray
    phi_dot: np.ndarray
    phi_ddot: np.ndarray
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
    #: further solves: with the margins at every quarter point, then with backed-off clearances
    #: (the plans before collided between the constraint points), or with a lower PD estimate
    #: bound (the plan before turned the base too fast under PD); a failed refinement's second
    #: try counts as one
    refinements: int = 0
    #: max |ω_b| (rad/s) of the plan simulated under the scenario's PD law; nan when not asked
    pd_max_omega_base: float = float("nan")
    #: the verified plan's largest shares of the joints' rate and torque limits (those the robot sets)
    limits: tuple[LimitUse, ...] = ()
    #: the quick first solve (``OptimalOptions.quick_start``): "kept" (this is it), "set aside: "
    #: and what it found, or "" (not tried: a cold start, a neighbour's optimum, or turned off)
    quick: str = ""

    @property
    def optimum(self) -> Optimum:
        """Its nodes, to start a neighbouring case from (``optimize``'s warm_start)."""
        return Optimum(self.phi, self.phi_dot, self.phi_ddot, self.energy if math.isfinite(self.energy) else self.cost)

    def describe(self) -> str:
        if self.success:
            how = "".join([f", {self.refinements} refinements" if self.refinements else "",
                           ", the quick solve" if self.quick == "kept" else ", after a quick solve set aside" if self.quick else ""])
            return (f"{self.status}: energy {self.energy:.4g} N^2 m^2 s, {self.iterations} iterations in "
                    f"{self.solve_seconds:.2f} s ({self.intervals} intervals{how}), min S {self.min_S:.4g}, "
                    f"clearance {formatted(self.min_clearance, '{:.3f}')} m"
                    + ("" if math.isnan(self.pd_max_omega_base) else f", under PD max |ω_b| {self.pd_max_omega_base:.2g} rad/s")
                    + "".join(f"; {use.describe()}" for use in self.limits))
        if self.plan is not None and not self.binding:  # IPOPT converged; the status says what the verification found
            return f"{self.status} after {self.iterations} iterations in {self.solve_seconds:.2f} s"
        worst = "; ".join(f"{v.name} by {v.worst:.3g} at {v.where}" for v in self.binding[:4]) or "none identified"
        return f"{self.status} after {self.iterations} iterations; binding constraints: {worst}"


def plan_energy(backend: Backend, p: np.ndarray, plan: Plan) -> float:
    """∫ τᵀτ dt along a plan, τ from the free-floating inverse dynamics (N^2 m^2 s)."""
    return float(np.trapezoid((plan_torques(backend, p, plan) ** 2).sum(axis=1), plan.t))


# ---------------------------------------------------------------------------------------------
# the transcription


def _layout(structure: tuple[int, ...]) -> tuple[tuple[str, int], ...]:
    """The NLP parameter vector's parts, in order."""
    k, n = len(structure), sum(structure)
    return (("p", n_parameters(structure)), ("theta_b", 1), ("com", 2), ("h", 1), ("select", n), ("center", 2),
            ("keep_out", 1), ("radius", 1), ("tip", 1), ("half", 2), ("base_back_off", 1), ("sign_J", k), ("S_task_scale", 1), ("w_energy", 1), ("w_kinetic", 1), ("w_jerk", 1), ("kp", 1), ("pd_bound", 1),
            ("rate_scale", n), ("torque_scale", n), ("scale", 1), ("target", 2 * k), ("target_v", 2 * k), ("theta_wanted", k), ("theta_weight", k),
            ("select_task", kin.TASK_DIM * k), ("mask", n), ("spin", 1))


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
    """Points along every link at LINK_FRACTIONS, the last link of an arm stopping
    ``tip_exclusion`` short of its tip; and points inside that tip stretch (TIP_FRACTIONS of it)."""
    points = kin.chain_points(q, p, structure)
    out, tips, column = [], [], 0
    for n in structure:
        for i in range(n):
            a, b = points[:, column + i], points[:, column + i + 1]
            if i == n - 1:
                along = tip_exclusion / ca.norm_2(b - a)
                out += [a + f * (1 - along) * (b - a) for f in LINK_FRACTIONS]
                tips += [b - f * along * (b - a) for f in TIP_FRACTIONS]
            else:
                out += [a + f * (b - a) for f in LINK_FRACTIONS]
        column += n + 1
    return ca.horzcat(*out), ca.horzcat(*tips)


@dataclass(frozen=True)
class _Transcription:
    """The SX building blocks: the path's rates, an interval, node margins, the window, capture."""

    rate: ca.Function
    interval: ca.Function
    final_interval: ca.Function
    node: ca.Function
    node_clear: ca.Function
    window: ca.Function
    capture: ca.Function
    #: (y, a, P) at capture -> each end-effector's r''(T) h^2 / r (``APPROACH``)
    approach: ca.Function
    node_names: tuple[str, ...]
    window_names: tuple[str, ...]
    #: what each row of an interval's and a final interval's limits output is: (quantity, joint
    #: (-1: the dependent one), fraction of the interval)
    interval_limits: tuple[tuple[str, int, float], ...]
    final_limits: tuple[tuple[str, int, float], ...]


@built_once(maxsize=8)
def _transcription(structure: tuple[int, ...]) -> _Transcription:
    symbolic = load_backend(structure, prefer="casadi")
    nb, n, k = kin.BASE_DOF, sum(structure), len(structure)
    P_sym = ca.SX.sym("P", sum(size for _, size in _layout(structure)))
    P = _unpack(P_sym, structure)
    phi, u, a = ca.SX.sym("phi", n), ca.SX.sym("u", n), ca.SX.sym("a", n)
    q = _configuration(phi, P, structure)
    Htilde_bm, Htilde_bh = symbolic["reaction_rows"](q, P["p"])
    mask = P["mask"]
    phi_dot, _ = partitioned_rates(Htilde_bm, mask, u, ca.SX.zeros(n))  # eq 17, xi = 0
    H = symbolic["inertia"](q, P["p"])[0]
    qdot = ca.vertcat(base_rates(H, phi_dot), phi_dot)
    # the dependent joint's acceleration z keeps the base's angular acceleration at zero: the
    # base acceleration is affine in z, so one evaluation and one slope give it exactly
    z = ca.SX.sym("z")
    tau_z, base_accel = symbolic["inverse_dynamics"](q, qdot, mask * a + (1 - mask) * z, P["p"])
    spin = base_accel[kin.LINEAR_DIM]
    z_star = -ca.substitute(spin, z, 0) / ca.jacobian(spin, z)
    phi_ddot = mask * a + (1 - mask) * z_star
    tau = ca.substitute(tau_z, z, z_star)
    density = P["w_energy"] * ca.sumsqr(tau) + P["w_kinetic"] * ca.bilin(H[nb:, nb:], phi_dot, phi_dot)
    # the base rate per unit joint-rate error, H̃_bm / Ĩ_b (Ĩ_b the base's inertia with its
    # translation eliminated): PD's lag τ̇ / k_p times it is the base rate the lag causes
    H_b, lin = H[:nb, :nb], kin.LINEAR_DIM
    I_b = H_b[lin, lin] - ca.dot(H_b[lin, :lin].T, ca.solve(H_b[:lin, :lin], H_b[:lin, lin]))
    rate = ca.Function("rate", [phi, u, a, P_sym], [phi_dot, density, phi_ddot, tau, Htilde_bm.T / I_b], ["phi", "u", "a", "P"],
                       ["phi_dot", "density", "phi_ddot", "tau", "reaction"], {"cse": True})

    # node margins: S(Htilde_bm^d)^2 relative to the start, object and base clearances, signed det J_gk
    samples, tips = _link_samples(q, P["p"], structure, P["tip"])
    # distances (m), not their squares, and a p-norm box below: constraints of order one
    object_clear = ca.vertcat((ca.sqrt(ca.sum1((samples - P["center"]) ** 2)) - P["keep_out"]).T,
                              (ca.sqrt(ca.sum1((tips - P["center"]) ** 2)) - P["radius"]).T)
    c, s = ca.cos(q[2]), ca.sin(q[2])
    rel = ca.horzcat(samples, tips) - q[0:2]  # the hand's last stretch must keep off the base too
    # outside the inflated base: its 8-norm (|x/a|^8 + |y/b|^8)^(1/8) >= 1 is smooth, unlike the
    # box distance; an arm's first sample is its mount, on the base by definition
    bx, by = c * rel[0, :] + s * rel[1, :], -s * rel[0, :] + c * rel[1, :]
    outside = (((bx / P["half"][0]) ** 8 + (by / P["half"][1]) ** 8) ** 0.125 - 1).T
    per_link, keep, column = len(LINK_FRACTIONS), [], 0
    for count in structure:
        keep += [column + j for j in range(per_link * count) if j != 0]
        column += per_link * count
    keep += list(range(column, column + tips.shape[1]))
    # a backed-off base clearance (``_backed_off``) spares each arm's first link, which starts on the base
    first_link = np.zeros(outside.numel())
    column = 0
    for count in structure:
        first_link[column : column + per_link] = 1.0
        column += per_link * count
    base_clear = outside[keep] - P["base_back_off"] * ca.DM(1.0 - first_link[keep])
    J_g = symbolic["jacobians"](q, P["p"])[2]
    dets, column = [], 0
    for arm, count in enumerate(structure):
        dets.append(arm_block_det(J_g, arm, column, count))
        column += count
    dets = ca.vertcat(*dets)
    margins = ca.vertcat(ca.dot(P["select"], Htilde_bm.T) ** 2, object_clear, base_clear, P["sign_J"] * dets)
    hand = (END_EFFECTOR_CLEARANCE,) + (HAND_CLEARANCE,) * (len(TIP_FRACTIONS) - 1)
    node_names = (("S(Htilde_bm^d) margin",) + ("object clearance",) * samples.shape[1] + hand * k
                  + ("base clearance",) * len(keep) + tuple(f"S(J_g{arm + 1}) margin" for arm in range(k)))
    node = ca.Function("node", [phi, P_sym], [margins], {"cse": True})
    # without the path's det J_gk rows, for when they are not imposed: their Hessian cost a
    # quarter of an iteration on III-C
    node_clear = ca.Function("node_clear", [phi, P_sym], [margins[: -k]], {"cse": True})

    # the closing task-level window: S(Htilde_bh^d)^2 of the dependent task coordinates, det(J_gk)^2
    A_d = Htilde_bh * (1 - P["select_task"].T)
    window = ca.Function("window", [phi, P_sym], [ca.vertcat(ca.sumsqr(A_d) * P["S_task_scale"], dets)], {"cse": True})
    window_names = (("S(Htilde_bh^d) margin (final segment)",) + tuple(f"S(J_g{arm + 1}) margin (final segment)" for arm in range(k))
                    + tuple(f"det J_g{arm + 1} keeps its sign (final segment)" for arm in range(k)))

    # an interval: RK4 steps of (phi, u) with the independent accelerations linear from a0 to
    # a1 (exact for them), the cost integrated by the same steps
    y, a0, a1, h = ca.SX.sym("y", 2 * n), ca.SX.sym("a0", n), ca.SX.sym("a1", n), P["h"]
    a_before = ca.SX.sym("a_before", n)  # the previous node's accelerations: the jerk before this interval

    def f(state, s):
        accel = (1 - s) * a0 + s * a1
        phi_dot_, density_, _, tau_, reaction_ = rate(state[:n], state[n:], accel, P_sym)
        return ca.vertcat(phi_dot_, mask * accel), density_, tau_, reaction_

    def interval(name: str, steps: int) -> ca.Function:
        # torques: at the stage points RK4 evaluates anyway, {s: (τ, reaction row, φ̇)}
        hs, state, energy, torques, first_rate = h / steps, y, 0, {}, None
        for m in range(steps):
            s = m / steps
            k1, e1, tau1, reaction1 = f(state, s)
            k2, e2, _, _ = f(state + hs / 2 * k1, s + 0.5 / steps)
            k3, e3, tau3, reaction3 = f(state + hs / 2 * k2, s + 0.5 / steps)
            k4, e4, tau4, _ = f(state + hs * k3, s + 1 / steps)
            if m == 0:
                first_rate = k1
            torques.setdefault(s, (tau1, reaction1, k1[:n]))
            torques.setdefault(s + 0.5 / steps, (tau3, reaction3, k3[:n]))
            torques[1.0] = (tau4, None, k4[:n])
            state = state + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            energy = energy + P["scale"] * hs / 6 * (e1 + 2 * e2 + 2 * e3 + e4)
        cost = energy + P["scale"] * P["w_jerk"] * h * ca.sumsqr((a1 - a0) / h)
        # the PD base-rate estimate on each half of the interval, τ̇ by the difference of the
        # torques RK4 evaluates anyway (start, middle, end), over its bound
        (tau_start, reaction_start, _), (tau_middle, reaction, _), (tau_end, _, _) = torques[0.0], torques[0.5], torques[1.0]
        scale = 2 / (h * P["kp"] * P["pd_bound"])
        lags = scale * ca.vertcat(ca.dot(reaction, tau_middle - tau_start), ca.dot(reaction, tau_end - tau_middle))
        # the estimate's jump at the start node, over the same bound: only the jerk jumps there,
        # and τ is affine in the accelerations, so τ(a0 + Δφ⃛ · 1 s) - τ(a0) is τ̇'s jump exactly
        jerk_jump = ((a1 - a0) - (a0 - a_before)) / h
        tau_jumped = rate(y[:n], y[n:], a0 + jerk_jump, P_sym)[3]
        jump = ca.dot(reaction_start, tau_jumped - tau_start) / (P["kp"] * P["pd_bound"])
        # the joint path inside the interval, a cubic Hermite of both ends' angles and rates
        # (fourth order): the margins are imposed at CHECK_FRACTIONS of it, so a link cannot
        # sweep through the base or the object between nodes unseen
        data = ca.horzcat(y[:n], h * first_rate[:n], state[:n], h * f(state, 1.0)[0][:n])
        checks = data @ ca.DM(cubic_hermite_weights(CHECK_FRACTIONS).T)
        # the joint rates and torques over their limits (rows within ±1), with what each row is
        # (quantity, joint (-1: the dependent one), fraction of the interval): the independent
        # rates, quadratic in s and linear in the decisions, at RATE_FRACTIONS (a quadratic can
        # bulge between three points by an eighth of its curvature: 3 % over the limit on III-C);
        # the dependent rate and the torques at the stage points after the start (the start is
        # the previous interval's end, or rest)
        rows, kinds = [], []
        for s in RATE_FRACTIONS:
            rows.append(mask * P["rate_scale"] * (y[n:] + h * (a0 * s + (a1 - a0) * s**2 / 2)))
            kinds += [("rate", i, s) for i in range(n)]
        for s in sorted(torques):
            if s > 0:
                tau_, _, phi_dot_ = torques[s]
                rows += [ca.dot(1 - mask, P["rate_scale"] * phi_dot_), P["torque_scale"] * tau_]
                kinds += [("rate", -1, s)] + [("torque", i, s) for i in range(n)]
        function = ca.Function(name, [y, a0, a1, P_sym, a_before], [state, cost, checks, lags, energy, ca.vertcat(*rows), jump],
                               ["y", "a0", "a1", "P", "a_before"],
                               ["y_next", "cost", "phi_checks", "pd_rate", "energy", "limits", "pd_jump"], {"cse": True})
        return function, tuple(kinds)

    # capture: translations and their velocities at T; the hands' angular rates less the
    # object's spin (imposed for ``capture_angular_velocity``'s arms); the orientation wanted as a cost
    pose = symbolic["ee_pose"](q, P["p"])
    twist = ca.horzcat(*symbolic["jacobians"](q, P["p"])[:2]) @ qdot
    rows = [kin.TASK_DIM * arm + j for arm in range(k) for j in range(len(TRANSLATIONS))]
    turning = _angle_rows(range(k))
    orientation = ca.sum1(P["theta_weight"] * (pose[turning] - P["theta_wanted"]) ** 2)
    capture = ca.Function("capture", [ca.vertcat(phi, u), P_sym],
                          [ca.vertcat(pose[rows] - P["target"], h * (twist[rows] - P["target_v"])), orientation,
                           h * (twist[turning] - P["spin"])], {"cse": True})
    # the end-effectors' approach: at capture their distance r = |E - c| from the object's centre
    # has r' = 0 (their velocity is the grapple point's, tangential), so just before it r is
    # r(T) + r''(T) (t - T)^2 / 2 with r'' = (|Ė|^2 + (E - c)·Ë) / r. With r'' < 0 the hand
    # reaches its grapple point from inside the object. Ë = J_E φ̈ + (dJ_E/dt) φ̇, the base's
    # motion included (E is a function of φ: the base keeps its attitude and its CoM fixed)
    E = pose[rows]
    J_E, w = ca.jacobian(E, phi), ca.SX.sym("w", n)
    E_dot = J_E @ phi_dot
    E_ddot = J_E @ phi_ddot + ca.substitute(ca.jtimes(J_E @ w, phi, w), w, phi_dot)
    approach = []
    for arm in range(k):
        at = slice(len(TRANSLATIONS) * arm, len(TRANSLATIONS) * (arm + 1))
        r = E[at] - P["center"]
        approach.append(h**2 * (ca.sumsqr(E_dot[at]) + ca.dot(r, E_ddot[at])) / ca.sumsqr(r))  # r'' h^2 / r: of order one
    approach = ca.Function("approach", [ca.vertcat(phi, u), a, P_sym], [ca.vertcat(*approach)], {"cse": True})
    ordinary, ordinary_limits = interval("interval", 1)
    final, final_limits = interval("final_interval", FINAL_STEPS)
    return _Transcription(rate, ordinary, final, node, node_clear, window, capture, approach, node_names, window_names,
                          ordinary_limits, final_limits)


def arm_block_det(J_g, arm: int, column: int, count: int):
    """det of arm ``arm``'s own block of J_g (its task rows, its joints): the sign tells the elbow branch."""
    rows = slice(kin.TASK_DIM * arm, kin.TASK_DIM * arm + kin.TASK_DIM)
    return ca.det(J_g[rows, column : column + count])


@dataclass(frozen=True, eq=False)  # hashed by identity: _nlp caches one per shape
class _NLP:
    """An NLP ready to solve: the problem's functions, the row layout of its constraints, and
    where (in intervals from the start) each margin and window point lies."""

    problem: dict
    rows: dict
    structure: tuple[int, ...]
    N: int
    final_intervals: int
    margin_points: tuple[float, ...]
    window_points: tuple[float, ...]
    dense: bool
    node_names: tuple[str, ...]
    #: the objective's terms (1, N + 1): each interval's cost, then the orientation at capture
    terms: ca.MX
    #: the interval each row of g belongs to (the final one for the window and capture): the
    #: derivatives are split by it (``_split_derivatives``)
    row_intervals: np.ndarray


def _points(Y, checks, n: int, intervals: range, fractions: tuple[float, ...]) -> tuple[list, list[float]]:
    """Columns of joint angles to impose margins at, and their times in intervals: each
    interval's check points at ``fractions`` (of CHECK_FRACTIONS), then its closing node."""
    columns, where = [], []
    for k in intervals:
        for m, s in enumerate(CHECK_FRACTIONS):
            if s in fractions:
                columns.append(checks[:, len(CHECK_FRACTIONS) * k + m])
                where.append(k + s)
        columns.append(Y[:n, k + 1])
        where.append(k + 1.0)
    return columns, where


def _intervals(t: _Transcription, Y, A, P, first: int) -> list:
    """The interval function's outputs over all intervals, side by side (columns): ``first``
    ordinary intervals, then the final window's finer ones; the limits' rows as one column.
    Y (2n, N+1), A (n, N+1), MX or numbers."""
    N = Y.shape[1] - 1
    before = ca.horzcat(A[:, :1], A[:, : N - 1])  # the first interval's is its own start's: no jerk before the start
    ordinary = t.interval.map(first, "serial")(Y[:, :first], A[:, :first], A[:, 1 : first + 1], P, before[:, :first])
    final = t.final_interval.map(N - first, "serial")(Y[:, first:N], A[:, first:N], A[:, first + 1 :], P, before[:, first:])
    # the limits' rows differ in number between the two kinds of interval: one column, interval after interval
    limits = t.interval.index_out("limits")
    return [ca.vertcat(ca.vec(a), ca.vec(b)) if i == limits else ca.horzcat(a, b) for i, (a, b) in enumerate(zip(ordinary, final))]


@built_once(maxsize=16)
def _nlp(structure: tuple[int, ...], N: int, final_intervals: int, dense: bool = False, path_J: bool = False,
         pd: bool = True, limits: bool = False, pd_jump: bool = False, angular: tuple[int, ...] = ()) -> _NLP:
    """The MX problem: node states and accelerations as variables, the interval map.
    ``dense``: the margins at every interval's CHECK_FRACTIONS, not only its middle; ``path_J``:
    with the rows of det J_gk along the path (``J_margin_path``); ``pd``: with the PD base-rate
    estimate's rows, and ``pd_jump`` with its jumps at the nodes (a re-solve's, ``PD_JUMP``);
    ``limits``: with the joint-rate and torque rows; ``angular``: the arms whose hands' angular
    rates at capture are the object's spin (``capture_angular_velocity``). Rows that are not imposed
    are left out, not given infinite bounds: their Hessian would still be paid (26 ms of 85 per
    iteration on III-C for the PD rows)."""
    assert pd or not pd_jump, "the jump rows share the PD estimate's bound"
    t = _transcription(structure)
    n = sum(structure)
    Y = ca.MX.sym("Y", 2 * n, N + 1)
    A = ca.MX.sym("A", n, N + 1)
    P = ca.MX.sym("P", t.interval.size1_in(3))
    first = N - final_intervals
    y_next, cost, checks, pd_rate, _, limit_rows, pd_jump_rows = _intervals(t, Y, A, P, first)
    columns, margin_points = _points(Y, checks, n, range(N), CHECK_FRACTIONS if dense else (0.5,))
    node = t.node if path_J else t.node_clear
    margins = node.map(len(columns), "serial")(ca.horzcat(*columns), P)
    # the final window at its opening node and every middle and node after it: S and |det J_gk|
    # above their margins, and det J_gk without a sign change between neighbours (the
    # task-level segment inverts J_g, so it must not pass through a dynamic singularity)
    middles, window_points = _points(Y, checks, n, range(first, N), (0.5,))
    values = t.window.map(len(middles) + 1, "serial")(ca.horzcat(Y[:n, first], *middles), P)
    dets = values[1:, :]
    window = ca.vertcat(values[0, :], dets**2, ca.horzcat(dets[:, :-1] * dets[:, 1:], ca.MX.zeros(dets.shape[0], 1)))
    capture, orientation, turning = t.capture(Y[:, -1], P)
    parts = {"continuity": ca.vec(y_next - Y[:, 1:]), "margins": ca.vec(margins), "window": ca.vec(window), "capture": capture}
    if angular:
        parts["capture_rate"] = turning[list(angular)]
    if dense:
        parts["approach"] = t.approach(Y[:, -1], A[:, -1], P)
    if pd:
        parts["pd_rate"] = ca.vec(pd_rate)
    if pd_jump:
        parts["pd_jump"] = ca.vec(pd_jump_rows)
    if limits:
        parts["limits"] = ca.vec(limit_rows)
    per_point = margins.shape[0]
    owners = {"continuity": np.repeat(np.arange(N), 2 * n),
              "margins": np.repeat([math.ceil(w) - 1 for w in margin_points], per_point),
              "window": np.full(window.numel(), N - 1), "capture": np.full(capture.numel(), N - 1),
              "capture_rate": np.full(len(angular), N - 1), "approach": np.full(len(structure), N - 1),
              "pd_rate": np.repeat(np.arange(N), 2), "pd_jump": np.arange(N),
              "limits": np.concatenate([np.repeat(np.arange(first), len(t.interval_limits)),
                                        np.repeat(np.arange(first, N), len(t.final_limits))])}
    rows, start = {}, 0
    for name, part in parts.items():
        rows[name] = (start, start + part.numel())
        start += part.numel()
    terms = ca.horzcat(cost, orientation)
    problem = {"x": ca.vertcat(ca.vec(Y), ca.vec(A)), "p": P, "f": ca.sum2(terms), "g": ca.vertcat(*parts.values())}
    names = t.node_names if path_J else t.node_names[: -len(structure)]
    row_intervals = np.concatenate([owners[name] for name in parts])
    # a row without its owner would drop out of every part of the derivatives
    assert len(row_intervals) == start and all(len(owners[name]) == part.numel() for name, part in parts.items())
    return _NLP(problem, rows, structure, N, final_intervals, tuple(margin_points), (float(first), *window_points), dense, names,
                terms, row_intervals)


#: MUMPS without its own row and column scaling (IPOPT scales the problem): on III-C from C at
#: mu_init 0.01 the same 92 iterates to the same optimum, with IPOPT's own time per iteration
#: 15.6-16.8 ms instead of 23.8-25.6 ms, the whole solve 10 % faster (2026-12-16); at mu_init 0.1
#: the rounding changes the path (181 iterations instead of 163, the same optimum, 13.1 s against 13.5 s)
MUMPS = {"mumps_permuting_scaling": 0, "mumps_scaling": 0}
#: a first solve (from a strategy's plan or cold) leaves each barrier subproblem at 100 times
#: the barrier parameter (IPOPT: 10; the monotone rule's, the default mu_strategy) and pushes
#: its start only 1e-4 into the inequalities (IPOPT: 1e-2). At the defaults the start sits
#: deep inside the 3,048 margin rows, and the first barrier phase (0.1) took 93 of III-C's 170
#: cold iterations. Measured 2026-12-17 on
#: III-C and its neighbours (spin 0.01-0.04 rad/s), from C and cold, 12 solves (docs/optimal-planner-notes.md): IPOPT
#: time 312 s in all against 351 s, faster in 10 of 12, a lower optimum in 3 and a higher one in
#: 1 (+4 %); III-C itself cold in 117 iterations against 170 and from C in 112 against 181, to
#: the same optima. Not uniform: cold at 0.01 rad/s took 831 iterations against 172.
FIRST_SOLVE = {"barrier_tol_factor": 100.0, "bound_push": 1e-4, "bound_frac": 1e-4}


def _shares(nlp: _NLP, parts: int, fixed: tuple[int, ...] = ()) -> np.ndarray:
    """Each interval's part: contiguous runs of intervals of about equal work, an interval
    counting its RK4 steps times the share of its variables (its start's state and both
    accelerations) that are free. On III-C the Hessian's parts are then 3.5 and 3.4 million
    instructions, and counting steps alone 3.0 and 3.9 million (the first interval, its start
    fixed, costs little)."""
    n = sum(nlp.structure)
    is_free = np.ones(nlp.problem["x"].numel(), dtype=bool)
    is_free[list(fixed)] = False
    Y_free, A_free = _split(is_free, n, nlp.N)
    first = nlp.N - nlp.final_intervals
    free = np.array([Y_free[k].sum() + A_free[k].sum() + A_free[k + 1].sum() for k in range(nlp.N)]) / (4 * n)
    work = free * np.array([FINAL_STEPS if k >= first else 1 for k in range(nlp.N)])
    if work.sum() == 0:  # nothing free: one part does it all
        return np.zeros(nlp.N, dtype=int)
    done = np.cumsum(work) - work / 2
    return np.minimum((done / work.sum() * parts).astype(int), parts - 1)


def _summed(name: str, pieces: list[ca.Function], inputs: list[ca.MX], names_in, names_out) -> ca.Function:
    """A function that evaluates ``pieces`` (same inputs, outputs of one sparsity each) side by
    side on their own threads and returns the sums of their outputs."""
    if len(pieces) == 1:
        outputs = pieces[0].call(inputs)
    else:
        together = ca.Function.conditional(f"{name}_pieces", pieces, pieces[0]).map(len(pieces), "thread", len(pieces))
        stacked = together.call([ca.DM(np.arange(len(pieces))).T, *[ca.repmat(v, 1, len(pieces)) for v in inputs]])
        outputs = []
        for i, out in enumerate(stacked):
            width = pieces[0].size2_out(i)
            outputs.append(sum(out[:, j * width : (j + 1) * width] for j in range(len(pieces))))
    return ca.Function(name, inputs, outputs, names_in, names_out)


def _curved_rows(nlp: _NLP, rows: list[int], clearance: bool) -> list[int]:
    """``rows`` whose curvature the Hessian takes: all, or (``clearance`` False) all but the
    margins' clearance rows (on III-C 3,024 of the 3,239 rows: 126 of each of the 24 margin
    points' 127, the other its S(H̃_bm^d) margin), most of them far from binding."""
    if clearance:
        return rows
    a, b = nlp.rows["margins"]
    per = len(nlp.node_names)
    return [r for r in rows if not (a <= r < b and "clearance" in nlp.node_names[(r - a) % per])]


def _split_derivatives(nlp: _NLP, parts: int, fixed: tuple[int, ...] = (),
                       clearance_curvature: bool = True) -> tuple[ca.Function, ca.Function, ca.Function]:
    """The objective's gradient (with f), the constraint Jacobian (with g) and the upper triangle
    of the Lagrangian Hessian of the NLP expanded to SX, the last two each the sum of ``parts``
    pieces evaluated side by side on their own threads. A piece is the exact derivative of the
    rows and objective terms of a run of intervals (``_shares``), so the sum is the whole NLP's,
    to rounding. The columns (and
    Hessian rows) of the variables ``fixed`` (by equal bounds, which IPOPT takes out of its
    systems) are left out: the start's state and acceleration, and every node's dependent-joint
    rate and acceleration, 42 of III-C's 234 variables. Without ``clearance_curvature`` the
    Hessian leaves out the clearance rows' (``_curved_rows``): an approximation, which changes
    IPOPT's path but not the optimality it converges to (the quick first solve's,
    ``OptimalOptions.quick_start``)."""
    x, p = nlp.problem["x"], nlp.problem["p"]
    expanded = ca.Function("rlplan_terms", [x, p], [nlp.terms, nlp.problem["g"]]).expand()
    X, Pa = ca.SX.sym("x", x.sparsity()), ca.SX.sym("p", p.sparsity())
    held = set(fixed)
    free = [i for i in range(X.numel()) if i not in held]
    X_free = X[free]
    # the free variables in their places among all of x
    spread = ca.DM(ca.Sparsity.triplet(X.numel(), len(free), free, list(range(len(free)))), 1.0)
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", nlp.problem["g"].sparsity())
    terms, g = expanded(X, Pa)
    owner = _shares(nlp, parts, fixed)
    term_owner = np.append(owner, owner[-1])  # the orientation term goes with the last interval
    row_owner = owner[nlp.row_intervals]
    jacobians, hessians = [], []
    for part in sorted(set(owner.tolist())):  # a part without an interval would only cost a thread
        rows = np.flatnonzero(row_owner == part).tolist()
        # the piece's rows in their places among all of g's
        place = ca.DM(ca.Sparsity.triplet(g.numel(), len(rows), rows, list(range(len(rows)))), 1.0)
        jacobians.append((place @ g[rows], place @ ca.jacobian(g[rows], X_free) @ spread.T))
        cost = ca.sum2(terms[:, np.flatnonzero(term_owner == part).tolist()])
        curved = _curved_rows(nlp, rows, clearance_curvature)
        hessian = ca.hessian(lam_f * cost + ca.dot(lam_g[curved], g[curved]), X_free)[0]
        hessians.append(ca.triu(spread @ hessian @ spread.T))
    # every piece on the union of their sparsities, so that the sum is one addition of nonzeros
    union_J, union_H = jacobians[0][1].sparsity(), hessians[0].sparsity()
    for (_, J), H in zip(jacobians[1:], hessians[1:]):
        union_J, union_H = union_J.unite(J.sparsity()), union_H.unite(H.sparsity())
    jac_pieces = [ca.Function(f"jac_g_{i}", [X, Pa], [ca.densify(g_part), ca.project(J, union_J)])
                  for i, (g_part, J) in enumerate(jacobians)]
    hess_pieces = [ca.Function(f"hess_lag_{i}", [X, Pa, lam_f, lam_g], [ca.project(H, union_H)]) for i, H in enumerate(hessians)]
    mx = [ca.MX.sym(name, v.sparsity()) for name, v in zip(("x", "p", "lam_f", "lam_g"), (X, Pa, lam_f, lam_g))]
    f = ca.sum2(terms)
    grad_f = ca.Function("nlp_grad_f", [X, Pa], [f, ca.gradient(f, X)], ["x", "p"], ["f", "grad_f_x"])
    return (grad_f, _summed("nlp_jac_g", jac_pieces, mx[:2], ["x", "p"], ["g", "jac_g_x"]),
            _summed("nlp_hess_l", hess_pieces, mx, ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]))


@built_once(maxsize=16)
def _derivatives(nlp: _NLP, fixed: tuple[int, ...] = (), clearance_curvature: bool = True) -> dict[str, ca.Function]:
    """The derivative functions IPOPT calls, made once per NLP, set of fixed variables and
    Hessian (``clearance_curvature``, ``_split_derivatives``): the
    objective's gradient, and the constraint Jacobian and the Lagrangian Hessian split over
    ``derivative_threads()`` (``_split_derivatives``). Generating them is most of the time of
    making a solver (5-7 s on III-C; CasADi's own took 9-14 s); a solver given them is made in
    under a second, so the solvers of one NLP with different options (the first solve, its
    refinements, a start from a neighbour's optimum) share them. Measured 2026-12-17 on III-C
    (12 intervals), each function called alone: the Hessian takes 19.4 ms instead of CasADi's
    own 39.6 ms (6.9 million instructions in two parts of CasADi's virtual machine, against
    8.15 million in one), the Jacobian 5.3 ms instead of 10.1 ms. In a solve the Hessian takes
    20-23 ms an iteration, against 45 ms.
    The values are the same to rounding, which moves IPOPT's path a little: III-C from C takes
    112 iterations as before, and cold 110 instead of 117, to the same optima."""
    grad_f, jac_g, hess_lag = _split_derivatives(nlp, min(derivative_threads(), nlp.N), fixed, clearance_curvature)
    return {"grad_f": grad_f, "jac_g": jac_g, "hess_lag": hess_lag}


@built_once(maxsize=32)
def _solver(nlp: _NLP, max_time: float, tolerance: float, verbose: bool, refine: bool = False,
            mu_strategy: str = "monotone", mu_init: float = 0.1, fixed: tuple[int, ...] = (), max_iter: int = 3000,
            thread: int = 0, clearance_curvature: bool = True) -> ca.Function:
    """IPOPT on the NLP expanded to SX (its exact Hessian in CasADi's virtual machine, or without
    the clearance rows' curvature: ``clearance_curvature`` False, the quick solve's), kept per
    process and thread so a second solve of the same shape (a warm start after a cold one, a sweep) skips
    making it, and given ``_derivatives`` so that a solver of the same NLP with other options
    is made in under a second. ``thread`` (the caller's ``threading.get_ident()``) gives every
    thread its own solver: one solver called by two threads at once mixed up its memory (NaN
    derivatives, then a segmentation fault; 2026-12-24), while solvers that share the
    derivative functions run side by side. ``mu_strategy`` "adaptive" is IPOPT's adaptive
    barrier rule with the probing oracle (see OptimalOptions). A refinement starts from a solution, so its barrier starts small
    and stays monotone: IPOPT's default of 0.1, or the adaptive rule, would push the iterate off
    the optimum it is to correct."""
    adaptive = {"mu_strategy": "adaptive", "mu_oracle": "probing"} if mu_strategy == "adaptive" else {}
    barrier = {"mu_init": 1e-6, "warm_start_init_point": "yes"} if refine else {"mu_init": mu_init, **adaptive, **FIRST_SOLVE}
    derivatives = _derivatives(nlp, fixed, clearance_curvature)
    return ipopt("rlplan_nlp", nlp.problem, {"print_time": False, "expand": True, **derivatives, "ipopt": {
        "print_level": 5 if verbose else 0, "max_wall_time": float(max_time), "tol": tolerance,
        "max_iter": int(max_iter), "linear_solver": "mumps", "sb": "yes", **MUMPS, **barrier,
        # IPOPT would compute the fixed variables' bound multipliers from the Jacobian's columns,
        # which ``_derivatives`` leaves out: zero them instead (nothing here reads them)
        "fixed_variable_treatment": "make_parameter_nodual"}})


# ---------------------------------------------------------------------------------------------
# problem data, starts and the solve


def _parameters(scenario: Scenario, options: OptimalOptions, dependent: int, h: float, reference: float,
                Htilde0: np.ndarray, S_bh0: float) -> np.ndarray:
    """The NLP parameter vector; S(Htilde_bm^d) and S(Htilde_bh^d) are scaled by their start
    values, so those margins are relative and every row is of order one."""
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
    mask_t = _task_mask(structure, options.capture_angular_velocity)
    values = {
        "p": p, "theta_b": [q0[2]], "com": com, "h": [h], "select": np.eye(n)[dependent] / abs(Htilde0[dependent]),
        "center": obj.center, "keep_out": [obj.radius + options.clearance], "radius": [obj.radius], "tip": [options.tip_exclusion],
        "half": np.asarray(scenario.robot.base.size) / 2 + options.clearance, "base_back_off": [0.0], "sign_J": signs,
        "S_task_scale": [1.0 / S_bh0**2],
        "w_energy": [1.0 if options.objective == "energy" else 0.0], "w_kinetic": [1.0 if options.objective == "kinetic" else 0.0],
        "w_jerk": [options.jerk_weight], "kp": [scenario.control.kp], "pd_bound": [ESTIMATE_SHARE * (_pd_bound(scenario, options) or 1.0)],
        "rate_scale": 1.0 / scenario.robot.rate_limits(), "torque_scale": 1.0 / scenario.robot.torque_limits(),
        "scale": [1.0 / max(reference, 1e-12)],
        "target": [obj.grapple[a][j] for a in range(k) for j in range(2)],
        "target_v": [obj.grapple_velocity(a)[j] for a in range(k) for j in range(2)],
        "theta_wanted": wanted, "theta_weight": weight, "select_task": mask_t, "mask": 1.0 - np.eye(n)[dependent],
        "spin": [obj.spin_rate],
    }
    return np.concatenate([np.asarray(values[name], dtype=float).ravel() for name, _ in _layout(structure)])


def pd_base_rate(backend: Backend, scenario: Scenario, plan: Plan) -> float:
    """max |ω_b| (rad/s) of ``plan`` simulated under the PD law of eq 13 with the scenario's gains."""
    from .simulator import SimulationOptions, simulate_plan

    control = scenario.control
    options = SimulationOptions(law="pd", kp=control.kp, kd=control.kd)
    return float(simulate_plan(backend, scenario.robot.parameters(), plan, options).metrics.max_omega_base)


def _tightened(P: np.ndarray, structure, ratio: float) -> np.ndarray:
    """The parameters with the PD estimate's bound scaled by TIGHTEN times ``ratio`` (the target
    over the simulated base rate, < 1): on III-C plans simulated at 2.5 to 3.8 times the bound."""
    P = P.copy()
    _unpack(P, structure)["pd_bound"][:] *= TIGHTEN * ratio
    return P


def _limits_tightened(P: np.ndarray, robot, plan: Plan, tau: np.ndarray) -> np.ndarray:
    """The parameters with the bound of each joint the verified plan takes over its rate or
    torque limit (between the NLP's stage points) lowered by that overshoot and LIMIT_MARGIN."""
    P = P.copy()
    parts = _unpack(P, robot.structure)  # views into P
    for name, limits, values in (("rate_scale", robot.rate_limits(), plan.qdot[:, kin.BASE_DOF:]),
                                 ("torque_scale", robot.torque_limits(), tau)):
        shares = joint_shares(limits, values)
        parts[name] *= np.where(shares > 1.0, shares * (1.0 + LIMIT_MARGIN), 1.0)
    return P


def _pd_bound(scenario: Scenario, options: OptimalOptions) -> float | None:
    """The PD base-rate target (rad/s), None when there is none: not asked, no PD law, or no
    proportional gain to lag behind."""
    if options.pd_base_rate is None or scenario.control.law != "pd" or scenario.control.kp <= 0:
        return None
    return float(options.pd_base_rate)


def _backed_off(P: np.ndarray, structure, contacts) -> np.ndarray:
    """The parameters with the clearances that ``contacts`` violate raised by twice their depth
    and BACK_OFF: the object's for contacts with the object, the base's (but for each arm's
    first link) for contacts with the base."""
    P = P.copy()
    parts = _unpack(P, structure)  # views into P
    added = {}
    for what in ("/ object", "/ base"):
        depths = [c.depth for c in contacts if c.what.endswith(what)]
        added[what] = 2 * max(depths) + BACK_OFF if depths else 0.0
    parts["keep_out"] += added["/ object"]
    parts["radius"] += added["/ object"]
    parts["base_back_off"] += added["/ base"] / parts["half"].min()  # the base rows' unit is the half size
    return P


def final_intervals(options: OptimalOptions, duration: float) -> int:
    """The intervals of the closing task-level window (``final``, else one) over ``duration``
    seconds; ScenarioError unless a whole number of them, fewer than all."""
    N = options.intervals
    h = duration / N
    count = 1 if options.final is None else round(options.final / h)
    if not 1 <= count < N or (options.final is not None and abs(count * h - options.final) > 1e-9 * duration):
        raise ScenarioError("optimal.final", f"must be a whole number of intervals ({h:g} s each) shorter than the duration "
                                             f"({duration:g} s), got {options.final!r}")
    return count


def check_turning(structure: tuple[int, ...], angular: tuple[int, ...]) -> None:
    """ScenarioError unless the hands ``angular`` (``capture_angular_velocity``) are arms of
    ``structure`` that a reactionless plan can all turn at capture: beside every hand's
    translations it prescribes n - 1 - 2k more task rates (one reaction row)."""
    if any(not 0 <= arm < len(structure) for arm in angular):
        raise ScenarioError("optimal.capture_angular_velocity", f"{angular} are not all arm indices (0 to {len(structure) - 1})")
    free = max_independent("task", structure) - len(TRANSLATIONS) * len(structure)
    if angular and len(angular) > free:  # a robot with no task rate to spare may still turn no hand
        raise ScenarioError("optimal.capture_angular_velocity",
                            f"{len(angular)} hands cannot all turn with the object: beside the hands' translations a "
                            f"reactionless plan of {sum(structure)} joints prescribes {free} more task rate(s)")


def _angle_rows(arms) -> list[int]:
    """The rows of the hands' angles among the task coordinates (x, y, θ per arm)."""
    return [kin.TASK_DIM * arm + kin.TASK_NAMES.index("theta") for arm in arms]


def _independent(structure, angular: tuple[int, ...] = ()) -> tuple[str, ...]:
    """The closing task-level segment's independent coordinates: every hand's translations, and
    the angles of the hands in ``angular`` (``capture_angular_velocity``)."""
    translations = tuple(f"ee{a + 1}.{c}" for a in range(len(structure)) for c in TRANSLATIONS)
    return translations + tuple(f"ee{a + 1}.theta" for a in angular)


def _task_mask(structure, angular: tuple[int, ...]) -> np.ndarray:
    """1 at the closing segment's independent task coordinates (``_independent``), 0 elsewhere."""
    return mask_of("task", structure, _independent(structure, angular), "optimal")


def cold_start(scenario: Scenario, times: np.ndarray) -> np.ndarray:
    """An initial guess without any plan: every joint on one quintic (eq 12) from the start to an
    IK pose at the grapple points (each hand pointing along its mount-to-grapple line, the
    elbow on its start branch; the base held at its start pose), sampled at
    ``times`` as (len(times), 3, n) positions, velocities and accelerations."""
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
    """Joint angles with the hand at ``grapple`` pointing along the mount-to-grapple line (the
    arm's natural reach), or as near it as it reaches, turning toward the object's centre."""
    inward = math.atan2(center[1] - grapple[1], center[0] - grapple[0])
    along = math.atan2(grapple[1] - mount[1], grapple[0] - mount[0])
    turn = math.remainder(inward - along, 2 * math.pi)
    for f in np.linspace(0.0, 1.0, 21):
        try:
            return arm_ik(arm, tuple(q0[:3]), (*grapple, along + f * turn), branch, "object.grapple")
        except ScenarioError:
            continue
    return fallback  # out of reach from the start pose: leave that arm's guess still


def warm_knots(plan: Plan, times: np.ndarray) -> np.ndarray:
    """A plan's joint positions, velocities and accelerations at ``times``, (len(times), 3, n)."""
    nb = kin.BASE_DOF
    return np.stack([np.stack([np.interp(times, plan.t, values[:, nb + i]) for i in range(values.shape[1] - nb)], axis=1)
                     for values in (plan.q, plan.qdot, plan.qddot)], axis=1)


def optimize(scenario: Scenario, backend: Backend | None = None, options: OptimalOptions | None = None,
             warm_start: Plan | OptimalResult | Optimum | str | None = None, warm_label: str = "none",
             progress=None) -> OptimalResult:
    """Minimum-energy reactionless capture for ``scenario`` (its start, object and capture time),
    with ``options`` or, when None, the scenario's own (its ``[optimal]`` table).

    ``warm_start``: a plan of the same scenario (e.g. strategy A, B or C; the name "A", "B" or
    "C" plans it, "none" is a cold start) to seed the solver;
    or the OptimalResult (or its ``optimum``) of a neighbouring case (same robot shape and
    intervals, e.g. the previous case of a trade study), whose nodes start IPOPT with a small
    barrier a few iterations from this case's optimum (14 against 153-181 from strategy C, spin
    0.02 to 0.021 rad/s, before FIRST_SOLVE; in the 2026-12-17 trade study a median of 1.25 s
    against 15.3 s); otherwise ``cold_start``. ``progress(iteration)`` is called when
    IPOPT returns.
    """
    setup_started = time.perf_counter()
    if options is None:
        options = scenario.optimal if scenario.optimal is not None else OptimalOptions()
    if scenario.object is None:
        raise ScenarioError("object", "the optimal planner captures an object: the scenario has none")
    structure = scenario.robot.structure
    if any(count != 3 for count in structure):
        raise ScenarioError("robot.arms", "the optimal planner ends at task level with (x, y) prescribed per arm: "
                                          "every arm needs 3 links")
    backend = backend or load_backend(structure)
    if isinstance(warm_start, str):  # a strategy by name, as ``rlplan optimize --warm-start`` takes it
        if warm_start not in WARM_STRATEGIES:
            raise ScenarioError("warm_start", f"names a start as auto, none, A, B or C, got {warm_start!r}")
        from .sweep import auto_start

        warm_label = auto_start(scenario) if warm_start == "auto" else warm_start
        warm_start = None if warm_label == "none" else strategy_plan(warm_label, scenario, backend)
    symbolic = load_backend(structure, prefer="casadi")
    p, q0 = scenario.robot.parameters(), scenario.q0
    n = sum(structure)
    T, N = scenario.duration, options.intervals
    h = T / N
    closing = final_intervals(options, T)
    angular = options.capture_angular_velocity
    check_turning(structure, angular)
    # the dependent joint: where |Htilde_bm| is largest at the start, so its entry stays far from zero
    Htilde0 = np.asarray(symbolic["reaction_rows"](q0, p)[0]).ravel()
    dependent = int(np.argmax(np.abs(Htilde0)))
    S_bh0 = float(symbolic["singularity"](q0, _task_mask(structure, angular), np.zeros(n), p)[1])
    if not S_bh0 > 1e-9:  # the closing segment's margin is relative to it
        raise ScenarioError("optimal.capture_angular_velocity" if angular else "q0",
                            f"the closing task-level segment's dependent coordinates are singular at the start (S = {S_bh0:.3g})")
    if isinstance(warm_start, OptimalResult):
        warm_start = warm_start.optimum
    from_optimum = isinstance(warm_start, Optimum)
    if from_optimum:
        if warm_start.intervals != N or warm_start.phi.shape[1] != n:
            raise ScenarioError("warm_start", f"an optimum of {warm_start.intervals} intervals and {warm_start.phi.shape[1]} joints "
                                              f"cannot start a problem of {N} intervals and {n} joints")
        reference = warm_start.energy
        guess = np.stack([warm_start.phi, warm_start.phi_dot, warm_start.phi_ddot], axis=1)
    else:
        reference = plan_energy(backend, p, warm_start) if warm_start is not None and warm_start.ok else 0.01
    P = _parameters(scenario, options, dependent, h, reference, Htilde0, S_bh0)

    times = h * np.arange(N + 1)
    if not from_optimum:
        guess = warm_knots(warm_start, times) if warm_start is not None else cold_start(scenario, times)
    Y0 = np.vstack([guess[:, 0, :].T, guess[:, 1, :].T])
    A0 = guess[:, 2, :].T.copy()
    lbY, ubY = np.full_like(Y0, -np.inf), np.full_like(Y0, np.inf)
    lbY[:, 0] = ubY[:, 0] = Y0[:, 0] = np.concatenate([q0[kin.BASE_DOF:], np.zeros(n)])  # from rest
    lbA, ubA = np.full_like(A0, -np.inf), np.full_like(A0, np.inf)
    lbA[:, 0] = ubA[:, 0] = A0[:, 0] = 0.0  # and without a torque step: PD starts from zero torque
    # the dependent joint's own u and a do not enter (eq 17 replaces its rate): fix them at zero
    lbY[n + dependent], ubY[n + dependent], Y0[n + dependent] = 0.0, 0.0, 0.0
    lbA[dependent], ubA[dependent], A0[dependent] = 0.0, 0.0, 0.0
    x0 = np.concatenate([Y0.T.ravel(), A0.T.ravel()])
    lbx, ubx = np.concatenate([lbY.T.ravel(), lbA.T.ravel()]), np.concatenate([ubY.T.ravel(), ubA.T.ravel()])
    setup_seconds = time.perf_counter() - setup_started

    # solve with the margins at the intervals' middles. If the verified plan collides between
    # them, solve again from that solution with the margins at every quarter point, and then,
    # while it still does, with the violated clearances backed off (``_backed_off``). If it is
    # clear but turns the base too fast under PD in simulation, solve again with the estimate's
    # bound lowered in proportion (``_tightened``). A plan over a joint's rate or torque limit
    # between the stage points is solved again with that joint's bound lowered by the overshoot
    # (``_limits_tightened``)
    target = _pd_bound(scenario, options)
    limited = has_limits(scenario.robot)
    path_J = options.J_margin_path is not None

    def verified(solved: _Round) -> _Round:
        """The solve with its plan re-planned on the fine grid, its clearances, limits and (when
        it is clear) its PD base rate."""
        if not solved.success:
            return solved
        Y, A = _split(solved.x, n, N)
        plan = replan(scenario, backend, times, Y[:, :n], Y[:, n:], A, dependent, N - closing, angular)
        c = clearances(plan, scenario, backend)
        uses = plan_limit_uses(backend, scenario.robot, plan) if plan.ok else ()
        return replace(solved, plan=plan, clearances=c, limits=uses,
                       pd_omega=pd_base_rate(backend, scenario, plan) if plan.ok and c.collision_free and target else float("nan"))

    # backing off keeps the hand from the grapple point it must reach: at capture it only has to
    # be outside the object itself
    hand_slack = lambda P_: _unpack(P_, structure)["radius"][0] - scenario.object.radius
    rounds: list[_Round] = []
    set_aside: list[_Round] = []
    if options.quick_start and warm_start is not None and not from_optimum:
        nlp = _nlp(structure, N, closing, False, path_J, target is not None, limited, False, angular)
        quick = verified(_solve_round(nlp, options, x0, P, lbx, ubx, hand_slack(P), refine=False, max_iter=QUICK_ITERATIONS,
                                      max_time=options.max_time * QUICK_TIME, quick=True))
        log.info("optimal quick solve: %s", quick.summary())
        # kept only when IPOPT solved it: with the cheaper Hessian an "acceptable" stop is likelier
        (rounds if quick.status == "Solve_Succeeded" and _meets(quick, target) else set_aside).append(quick)
    dense = jumps = restart = False
    attempt = 0
    kept = bool(rounds)  # the quick solve met every target: nothing more to solve
    while not kept and attempt <= REFINEMENTS:
        nlp = _nlp(structure, N, closing, dense, path_J, target is not None, limited, jumps, angular)
        refine = (attempt > 0 or from_optimum) and not restart
        capped = refine and attempt > 0
        solved = verified(_solve_round(nlp, options, x0, P, lbx, ubx, hand_slack(P), refine=refine,
                                       previous=rounds[-1] if rounds else None, max_iter=REFINE_ITERATIONS if capped else 3000,
                                       max_time=options.max_time * (REFINE_TIME if capped else 1.0)))
        restart = False
        rounds.append(solved)
        log.info("optimal solve %d%s: %s", len(rounds), " (margins at quarter points)" if dense else "", solved.summary())
        if not solved.success and capped:
            restart = True  # the same re-solve again, from the same start, with a first solve's barrier
            continue
        if not solved.success or not solved.plan.ok:
            break
        attempt += 1
        x0 = solved.x
        if not solved.clearances.collision_free:
            if dense:
                P = _backed_off(P, structure, solved.clearances.contacts)
            dense = True
        elif not solved.within_limits:
            P = _limits_tightened(P, scenario.robot, solved.plan, plan_torques(backend, p, solved.plan))
        elif target is not None and solved.pd_omega > target:
            P = _tightened(P, structure, target / solved.pd_omega)
            restart = True  # its start may violate the lowered bound widely (see the module's docstring)
            jumps = True  # the loop rings at the nodes: bound the estimate's jumps there too (``PD_JUMP``)
        else:
            break
    spent = rounds + set_aside  # a quick solve set aside still took its time
    iteration_count = sum(r.iterations for r in spent)
    if progress is not None:
        progress(iteration_count)
    # the answer: the last clear plan within the limits that meets the PD target, else the clear
    # one within the limits nearest to it, else the last clear one, else the last verified (if
    # colliding) plan; a refinement that fails leaves it standing
    clear = [r for r in rounds if r.success and r.plan.ok and r.clearances.collision_free]
    within = [r for r in clear if r.within_limits]
    meets = [r for r in within if target is None or r.pd_omega <= target]
    if meets:
        chosen = meets[-1]
    elif within:
        chosen = min(within, key=lambda r: r.pd_omega)
    elif clear:
        chosen = clear[-1]
    else:
        chosen = next((r for r in reversed(rounds) if r.success), rounds[-1])
    if chosen is rounds[-1]:
        status = chosen.status
    elif not rounds[-1].success:
        status = f"{chosen.status} (a refinement then stopped: {rounds[-1].status})"
    else:
        status = f"{chosen.status} (the best of {len(rounds)} solves)"
    Y, A = _split(chosen.x, n, N)
    g, lbg, ubg = chosen.g, chosen.lbg, chosen.ubg
    violation = float(max(np.max(np.maximum(lbg - g, 0), initial=0), np.max(np.maximum(g - ubg, 0), initial=0)))
    t = _transcription(structure)
    rates = [np.asarray(v).T for v in t.rate.map(N + 1)(Y[:, :n].T, Y[:, n:].T, A.T, chosen.P)]
    energy = float(np.asarray(_intervals(t, Y.T, A.T, chosen.P, N - closing)[4]).sum())
    common = dict(node_times=times, phi=Y[:, :n], phi_dot=rates[0], phi_ddot=rates[2], dependent=f"phi{dependent + 1}",
                  cost=energy, iterations=iteration_count, solve_seconds=sum(r.seconds for r in spent),
                  setup_seconds=setup_seconds + sum(r.build_seconds for r in spent), constraint_violation=violation,
                  intervals=N, warm_start=warm_label, quick=("kept" if kept else f"set aside: {set_aside[0].summary()}" if set_aside else ""),
                  refinements=len(rounds) - 1, binding=_binding(chosen.nlp, g, lbg, ubg, times, chosen.P))
    if not chosen.success:
        return OptimalResult(False, status, None, energy=float("nan"), **common)
    plan, c = chosen.plan, chosen.clearances
    ok = plan.ok and c.collision_free and chosen.within_limits
    why = ("" if ok else f", but the re-planned path is {plan.status}" if not plan.ok
           else f", but the re-planned path {c.describe()}" if not c.collision_free
           else ", but the re-planned path exceeds a limit: " + "; ".join(u.describe() for u in chosen.limits if u.exceeded))
    if ok and target is not None and not chosen.pd_omega <= target:
        why = f", {PD_MISS} {chosen.pd_omega:.3g} rad/s (target {target:g})"
    final_rows = plan.segment == plan.segment.max()
    return OptimalResult(ok, status + why, plan, energy=plan_energy(backend, p, plan) if plan.ok else float("nan"),
                         min_S=float(plan.S.min()), min_S_J_g_arms_final=float(plan.S_J_g_arms[final_rows].min()),
                         min_S_J_g_arms=float(plan.S_J_g_arms.min()), min_clearance=float(c.minimum),
                         pd_max_omega_base=chosen.pd_omega, limits=chosen.limits, **common)


def _meets(solved: _Round, target: float | None) -> bool:
    """The solve's verified plan is clear, within the limits and (with a target) within the PD target."""
    return (solved.success and solved.plan.ok and solved.clearances.collision_free and solved.within_limits
            and (target is None or solved.pd_omega <= target))


@dataclass(frozen=True)
class _Round:
    """One IPOPT solve and what came of it: its problem and parameters, the solution, the
    constraint values and bounds, and (when it succeeded) the verified plan and its clearances."""

    nlp: _NLP
    P: np.ndarray
    x: np.ndarray
    g: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    cost: float
    status: str
    success: bool
    iterations: int
    seconds: float
    plan: Plan | None = None
    clearances: object = None
    #: max |ω_b| of the plan simulated under PD (rad/s); nan when not simulated
    pd_omega: float = float("nan")
    #: the shares of the joints' limits the verified plan uses
    limits: tuple[LimitUse, ...] = ()
    #: the time making this solve's solver took (its NLP's functions, the first time)
    build_seconds: float = 0.0
    #: the solution's multipliers of the constraints and of the variables' bounds
    lam_g: np.ndarray | None = None
    lam_x: np.ndarray | None = None

    @property
    def within_limits(self) -> bool:
        return not any(use.exceeded for use in self.limits)

    def summary(self) -> str:
        """One line for the log: the solve, then what the verification found."""
        out = f"{self.status}, {self.iterations} iterations in {self.seconds:.1f} s, cost {self.cost:.4g}"
        if self.plan is not None:
            out += f"; plan {self.plan.status}, {'collision-free' if self.clearances.collision_free else 'colliding'}"
            out += "".join(f", {use.describe()}" for use in self.limits)
            out += "" if math.isnan(self.pd_omega) else f", PD max |ω_b| {self.pd_omega:.3g} rad/s"
        return out


def _multipliers(previous: _Round, nlp: _NLP) -> dict[str, np.ndarray]:
    """A solve's multipliers (``lam_g0``, ``lam_x0``) as the start of a refinement on ``nlp``:
    a group of rows both problems have keeps its values, and so do the margin rows at a point
    both impose them at; a row the refinement adds (the margins at the quarter points) starts
    at zero. IPOPT's warm start otherwise begins every multiplier at zero.
    Measured 2026-12-23 on III-C: from strategy B the first refinement (margins at the quarter
    points) took 19 iterations instead of 386 (stopped by the 60 s limit, so the start from B
    failed), and the start from B then succeeded in 118 iterations, 7.7-9.5 s. From A, with the
    multipliers alone, 152 iterations instead of 184 to the same optimum (with the PD re-solve's
    first-solve barrier, ``optimize``, 229 iterations to another)."""
    old, lam = previous.nlp, np.zeros(max(b for _, b in nlp.rows.values()))
    for name, (a, b) in nlp.rows.items():
        if name not in old.rows:
            continue
        start, end = old.rows[name]
        if name == "margins":  # a point's rows are contiguous (the map's columns, stacked)
            per_point = (b - a) // len(nlp.margin_points)
            at = {w: i for i, w in enumerate(nlp.margin_points)}
            for i, w in enumerate(old.margin_points):
                if w in at:
                    j = at[w]
                    lam[a + j * per_point : a + (j + 1) * per_point] = previous.lam_g[start + i * per_point : start + (i + 1) * per_point]
        else:
            lam[a:b] = previous.lam_g[start:end]
    return {"lam_g0": lam, "lam_x0": previous.lam_x}


def _solve_round(nlp: _NLP, options: OptimalOptions, x0, P, lbx, ubx, hand_slack: float, refine: bool,
                 previous: _Round | None = None, max_iter: int = 3000, max_time: float | None = None,
                 quick: bool = False) -> _Round:
    """One IPOPT solve (within ``max_time`` s, default the options'); a refinement (``refine``)
    after the solve ``previous`` starts from its multipliers too; ``quick``, the quick first
    solve (``OptimalOptions.quick_start``)."""
    max_time = options.max_time if max_time is None else max_time
    building = time.perf_counter()  # the first solver of an NLP's shape makes its functions (5-7 s on III-C)
    solver = _solver(nlp, float(max_time), float(options.tolerance), bool(options.verbose), refine, options.mu_strategy,
                     QUICK_MU if quick else float(options.mu_init), tuple(int(i) for i in np.flatnonzero(lbx == ubx)), max_iter,
                     threading.get_ident(), clearance_curvature=not quick)
    building = time.perf_counter() - building
    lbg, ubg = _bounds(nlp, options, hand_slack)
    started = time.perf_counter()
    with _interrupts_recorded() as interrupted:
        start = _multipliers(previous, nlp) if refine and previous is not None else {}
        solution = solver(x0=x0, p=P, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, **start)
    if interrupted:  # CasADi turns Ctrl-C inside IPOPT into a failed solve: hand it back to the caller
        raise KeyboardInterrupt
    seconds = time.perf_counter() - started
    stats = solver.stats()
    return _Round(nlp, P, np.asarray(solution["x"]).ravel(), np.asarray(solution["g"]).ravel(), lbg, ubg,
                  float(solution["f"]), str(stats.get("return_status", "unknown")), bool(stats.get("success", False)),
                  iterations(stats), seconds, lam_g=np.asarray(solution["lam_g"]).ravel(),
                  lam_x=np.asarray(solution["lam_x"]).ravel(), build_seconds=building)


def _split(x: np.ndarray, n: int, N: int) -> tuple[np.ndarray, np.ndarray]:
    """The node states (N+1, 2n) and the node accelerations (N+1, n) of a solution vector."""
    return x[: 2 * n * (N + 1)].reshape(N + 1, 2 * n), x[2 * n * (N + 1) :].reshape(N + 1, n)


def _bounds(nlp: _NLP, options: OptimalOptions, hand_slack: float = 0.0):
    """lbg, ubg: equalities at zero, margins from the options (a disabled one at -inf);
    ``hand_slack``: m by which the hand's rows at capture may fall short (its back-off); the PD
    base-rate rows and the limits' rows within ±1 (they are scaled by their bounds)."""
    size = max(b for _, b in nlp.rows.values())
    lbg, ubg = np.zeros(size), np.zeros(size)
    a, b = nlp.rows["margins"]
    names = np.array(nlp.node_names)
    per_node = np.zeros(len(names))
    per_node[0] = options.S_margin**2
    if options.J_margin_path is not None:  # else the NLP has no such rows (``_nlp``'s path_J)
        per_node[np.char.startswith(names, "S(J_g")] = options.J_margin_path
    lbg[a:b], ubg[a:b] = np.tile(per_node, (b - a) // len(per_node)), np.inf
    # at capture the end-effector is at the grapple point (the capture equalities): its
    # clearance row there would repeat them, a degenerate constraint for IPOPT
    last = lbg[a + len(per_node) * (len(nlp.margin_points) - 1) : b]  # a view: the final node's rows
    last[names == END_EFFECTOR_CLEARANCE] = -np.inf
    last[names == HAND_CLEARANCE] = -hand_slack
    a, b = nlp.rows["window"]
    lbg[a:b], ubg[a:b] = _window_lower(nlp, options), np.inf
    for part in ("pd_rate", "pd_jump", "limits"):
        if part in nlp.rows:
            a, b = nlp.rows[part]
            lbg[a:b], ubg[a:b] = -1.0, 1.0
    if "approach" in nlp.rows:
        a, b = nlp.rows["approach"]
        lbg[a:b], ubg[a:b] = 0.0, np.inf
    return lbg, ubg


def _window_rows(nlp: _NLP) -> list[tuple[int, int]]:
    """(kind, point) of each window row in g's order: kind 0 is S(Htilde_bh^d), 1..k |det J_gk|,
    k+1..2k the sign products; the rows are the window matrix's columns in turn (CasADi's vec)."""
    k, points = len(nlp.structure), len(nlp.window_points)
    rows = []
    for column in range(points):
        rows += [(0, column)] + [(1 + arm, column) for arm in range(k)]
        if column < points - 1:
            rows += [(1 + k + arm, column) for arm in range(k)]
        else:
            rows += [(-1, column) for arm in range(k)]  # padding: the products have one column fewer
    return rows


def _window_lower(nlp: _NLP, options: OptimalOptions) -> np.ndarray:
    k = len(nlp.structure)
    sign = options.J_margin**2 if options.keep_J_sign else -np.inf
    return np.array([options.S_margin**2 if kind == 0 else -np.inf if kind < 0 else sign if kind > k else options.J_margin**2
                     for kind, _ in _window_rows(nlp)])


def _binding(nlp: _NLP, g, lbg, ubg, times, P: np.ndarray) -> tuple[Violation, ...]:
    """The constraint groups violated at the last iterate, worst first (for an infeasible result)."""
    t = _transcription(nlp.structure)
    n = sum(nlp.structure)
    named = []  # (name, time) per row, in the order of g
    named += [("shooting continuity", times[1 + i // (2 * n)]) for i in range(2 * n * nlp.N)]
    m, h = len(nlp.node_names), times[1] - times[0]
    named += [(nlp.node_names[i % m], h * nlp.margin_points[i // m]) for i in range(m * len(nlp.margin_points))]
    named += [(t.window_names[max(kind, 0)], h * nlp.window_points[point]) for kind, point in _window_rows(nlp)]
    half = (nlp.rows["capture"][1] - nlp.rows["capture"][0]) // 2
    named += [("capture position" if i < half else "capture velocity", times[-1]) for i in range(2 * half)]
    if "capture_rate" in nlp.rows:
        named += [(CAPTURE_RATE, times[-1])] * (nlp.rows["capture_rate"][1] - nlp.rows["capture_rate"][0])
    if "approach" in nlp.rows:
        named += [(APPROACH, times[-1])] * (nlp.rows["approach"][1] - nlp.rows["approach"][0])
    if "pd_rate" in nlp.rows:
        named += [(PD_RATE, times[i // 2] + (i % 2 + 0.5) * h / 2) for i in range(2 * nlp.N)]  # each half interval
    if "pd_jump" in nlp.rows:
        named += [(PD_JUMP, times[k]) for k in range(nlp.N)]  # each interval's start node
    unit = np.ones(nlp.rows["limits"][1] if "limits" in nlp.rows else len(named))
    if "limits" in nlp.rows:
        first = nlp.N - nlp.final_intervals
        rows = [(k, kind) for k in range(nlp.N) for kind in (t.interval_limits if k < first else t.final_limits)]
        named += [(f"joint-{quantity} limit ({f'phi{joint + 1}' if joint >= 0 else 'the dependent joint'}, {QUANTITIES['joint ' + quantity]})",
                   h * (k + s)) for k, (quantity, joint, s) in rows]
        # the limits' rows are shares of the limit: their excess in rad/s or N m
        scales = _unpack(P, nlp.structure)
        dependent = int(np.argmin(scales["mask"]))
        scale = np.array([scales[f"{quantity}_scale"][joint if joint >= 0 else dependent] for _, (quantity, joint, _) in rows])
        unit[nlp.rows["limits"][0] :] = 1.0 / np.where(scale > 0, scale, 1.0)  # a joint without a limit has rows of zeros
    merged: dict[str, Violation] = {}
    for row, (name, when) in enumerate(named):
        worst = max(lbg[row] - g[row], g[row] - ubg[row]) * unit[row]
        if worst > 1e-6 and (name not in merged or worst > merged[name].worst):
            merged[name] = Violation(name, float(worst), "t = end" if name.startswith("capture") else f"t = {when:.1f} s")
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
    stderr = sys.stderr
    sys.stderr = filtered = _WithoutInterruptWarning(stderr)
    try:
        yield seen
    finally:
        filtered.release()
        sys.stderr = stderr
        signal.signal(signal.SIGINT, previous)


class _WithoutInterruptWarning:
    """``stream`` without CasADi's warning line on a Ctrl-C inside IPOPT, which it writes to
    Python's sys.stderr in pieces: the interrupt itself is handed back to the caller (and the
    command line says "interrupted"). Whole lines pass on; ``release`` passes on the rest."""

    def __init__(self, stream):
        self._stream, self._line = stream, ""

    def write(self, text: str) -> int:
        self._line += text
        while "\n" in self._line:
            line, self._line = self._line.split("\n", 1)
            if 'WARNING("KeyboardInterruptException")' not in line:
                self._stream.write(line + "\n")
        return len(text)

    def release(self) -> None:
        if self._line and 'WARNING("KeyboardInterruptException")' not in self._line:
            self._stream.write(self._line)
        self._line = ""

    def __getattr__(self, name):
        return getattr(self._stream, name)


def replan(scenario: Scenario, backend: Backend, times, phi, u, a, dependent: int, split: int,
           angular: tuple[int, ...] = ()) -> Plan:
    """The exact planners run on the optimised path: joint level (eq 17) with the independent
    joints on C2 quintic splines through the NLP's nodes, and over the final window task level
    (eq 15). There the end-effectors follow that joint-level path and the orientations follow
    it through xi_dot. Quintics added to the translations take up the RK4 error, so the grapple
    points and their velocity are met exactly; the hands of ``angular`` keep the path's final
    angle and end turning at the object's spin rate."""
    structure = scenario.robot.structure
    n, p = sum(structure), scenario.robot.parameters()
    joints = coordinate_names("joint", structure)
    independent = tuple(j for i, j in enumerate(joints) if i != dependent)
    T, t_split = scenario.duration, float(times[split])
    # the NLP's accelerations are linear between the nodes, so its path is cubic there and the
    # quintic pieces reproduce it
    profiles = {joints[i]: QuinticSpline(times, phi[:, i], u[:, i], a[:, i]) for i in range(n) if i != dependent}
    path = plan_segments(backend, p, scenario.q0, (SegmentSpec("joint", T, independent, profiles=profiles),),
                         scenario.planner, scenario_hash=scenario.hash)
    if not path.ok:
        return path
    window = path.t >= t_split - 1e-9
    t_w = path.t[window] - t_split
    pose, twist = path.x_h[window], path.xdot_h[window]
    rate = np.gradient(twist, t_w, axis=0, edge_order=2)
    obj = scenario.object
    arms = range(len(structure))
    turning = _angle_rows(angular)
    rows = [kin.TASK_DIM * arm + j for arm in arms for j in range(len(TRANSLATIONS))] + turning
    target = np.array([obj.grapple[arm][j] for arm in arms for j in range(len(TRANSLATIONS))] + [pose[-1, r] for r in turning])
    target_v = np.array([obj.grapple_velocity(arm)[j] for arm in arms for j in range(len(TRANSLATIONS))]
                        + [obj.spin_rate] * len(turning))
    names = _independent(structure, angular)
    task = {}
    for r, row in enumerate(rows):
        fix = Quintic(0.0, T - t_split, 0.0, target[r] - pose[-1, row], 0.0, target_v[r] - twist[-1, row]).evaluate(t_w)
        task[names[r]] = QuinticSpline(t_w, pose[:, row] + fix[0], twist[:, row] + fix[1], rate[:, row] + fix[2])
    # xi_dot = the joint-level path's twist: the planner's rates are the reactionless ones nearest to it
    follow = [QuinticSpline(t_w, twist[:, c], rate[:, c], np.gradient(rate[:, c], t_w, edge_order=2)) for c in range(twist.shape[1])]

    def xi_dot(t):
        return np.stack([spline.evaluate(t)[0] for spline in follow], axis=1)

    first = SegmentSpec("joint", t_split, independent, profiles=profiles)
    last = SegmentSpec("task", T - t_split, names, profiles=task, xi_dot=xi_dot)
    return plan_segments(backend, p, scenario.q0, (first, last), scenario.planner, scenario_hash=scenario.hash)


def strategy_plan(name: str, scenario: Scenario, backend: Backend) -> Plan:
    """The paper's strategy A, B or C (IV-A/B/C) on this scenario's robot, start and object, its
    capture targets those of this scenario's object (``sweep.strategy_scenario``)."""
    from .sweep import strategy_scenario

    strategy = strategy_scenario(name, scenario)
    return plan_segments(backend, strategy.robot.parameters(), strategy.q0, strategy.segments, strategy.planner,
                         scenario_hash=strategy.hash)


#: the OptimalOptions fields ``rlplan optimize`` sets, by flag: a bad value names the flag
FLAGS = {"optimal.max_time": "--max-time", "optimal.objective": "--objective", "optimal.jerk_weight": "--jerk-weight",
         "optimal.orientation": "--orientation", "optimal.orientation_weight": "--orientation-weight",
         "optimal.capture_angular_velocity": "--capture-angular-velocity", "optimal.intervals": "--intervals",
         "optimal.mu_init": "--mu-init"}


#: the starts ``--warm-start`` names (anything else is an optimal plan file); auto is C where
#: it can be planned on the scenario (``sweep.auto_start``), else none
WARM_STRATEGIES = ("auto", "none", "A", "B", "C")


@contextlib.contextmanager
def flags_named(given, flags: dict[str, str] = FLAGS):
    """Re-raise an options field's ScenarioError under the command-line flag that set it (a
    field in ``given``, by its name after the table's prefix, of ``flags``: {field: flag}); one
    from the scenario's table keeps its own name."""
    try:
        yield
    except ScenarioError as exc:
        flag = next((flags[f] for f in flags if f.split(".", 1)[1] in given
                     and (exc.field == f or exc.field.startswith(f + "."))), None)
        if flag is None:
            raise
        raise ScenarioError(flag, exc.reason) from None


def _arm_angles(values: list[str], arms: int, flag: str) -> dict[int, float]:
    """{arm index: angle (rad)} from ARM=ANGLE strings."""
    out = {}
    for value in values:
        arm, _, angle = value.partition("=")
        index = arm_number(arm, arms, flag)
        try:
            radians = float(angle)
        except ValueError:
            raise ScenarioError(flag, f"must be ARM=ANGLE with the angle in rad, got {value!r}") from None
        if index in out or not math.isfinite(radians):
            raise ScenarioError(flag, f"gives arm {index + 1} twice" if index in out else f"needs a finite angle, got {value!r}")
        out[index] = radians
    return out


def optimize_cli(args, scenario, make_backend, metadata, failure, exit_infeasible, save) -> int:
    """``rlplan optimize``: solve, verify, ``save(plan, metadata)`` (the plan file and its CSV,
    whose paths it returns); exit non-zero with the binding constraints on failure."""
    from pathlib import Path

    from .results import plan_metadata
    from .sweep import auto_start, strategy_problem

    # every option is checked before a backend is loaded or a strategy planned; a flag given
    # replaces the scenario's [optimal] value
    arms = len(scenario.robot.structure)
    given = {name: getattr(args, name) for name in ("max_time", "mu_init", "objective", "orientation_weight", "intervals", "jerk_weight")
             if getattr(args, name) is not None}
    if getattr(args, "quick_start", None) is not None:
        given["quick_start"] = bool(args.quick_start)
    if args.capture_angular_velocity:
        turning = [arm_number(a, arms, "--capture-angular-velocity") for a in args.capture_angular_velocity]
        if len(set(turning)) != len(turning):
            raise ScenarioError("--capture-angular-velocity", f"gives an arm twice: {', '.join(args.capture_angular_velocity)}")
        given["capture_angular_velocity"] = tuple(turning)
    if args.orientation:
        given["orientation"] = _arm_angles(args.orientation, arms, "--orientation")
    with flags_named(given):
        options = replace(scenario.optimal, **given)
        check_turning(scenario.robot.structure, options.capture_angular_velocity)
        final_intervals(options, scenario.duration)  # with --intervals' count, before any work
    strategy = args.warm_start in WARM_STRATEGIES
    if not strategy:  # a neighbouring case's optimal plan file: start from its nodes, with its number of intervals
        source = Path(args.warm_start)
        if not source.is_file():
            raise ScenarioError("--warm-start", f"must be auto, none, A, B, C or an optimal plan file; {source} is not a file")
        warm = Optimum.from_dict(plan_metadata(source).get("optimal", {}).get("nodes", {}), f"--warm-start {source}")
        if args.intervals is not None and args.intervals != warm.intervals:
            raise ScenarioError("--intervals", f"{source} has {warm.intervals} intervals, not {args.intervals}")
        options = replace(options, intervals=warm.intervals)
    label = args.warm_start
    if label == "auto":
        label = auto_start(scenario)
    elif strategy and label != "none":  # before the backend is made
        problem = strategy_problem(label, scenario)
        if problem is not None:
            raise ScenarioError("--warm-start" if problem.field == "strategy" else problem.field, problem.reason)
    backend = make_backend(scenario.robot.structure, args)
    if strategy:
        warm = None if label == "none" else strategy_plan(label, scenario, backend)
    with flags_named(given):
        result = optimize(scenario, backend, options, warm_start=warm, warm_label=label)
    if not result.success:
        raise failure(exit_infeasible, f"{scenario.label}: optimisation failed: {result.describe()}")
    out, csv_path = save(result.plan, {**metadata(scenario, backend), "optimal": {
        "energy": result.energy, "iterations": result.iterations, "solve_seconds": result.solve_seconds,
        "dependent_joint": result.dependent, "pd_max_omega_base": result.pd_max_omega_base,
        "warm_start": result.warm_start, "quick": result.quick, "intervals": result.intervals, "nodes": result.optimum.as_dict(),
        "options": optimal_table(options)}})
    if not args.quiet:
        print(f"{scenario.label}: {result.describe()}; wrote {out} and {csv_path}")
    return 0
