"""Free-floating forward dynamics (eq 1, no gravity, no force or moment on the base) under
tracking control: the PD law of eq 13, or computed torque (inverse-dynamics feed-forward plus
PD, the paper's future work 3).

The state ``[q; v]`` is integrated with Dormand-Prince 5(4) in generated chunks, on the plan's
time grid subdivided into ``substeps``; the subdivision doubles until every step's embedded
error estimate meets the tolerance. Between plan points the reference is the quintic Hermite
interpolant of the plan's (q, qdot, qddot), so it is smooth inside every step.

Planar and spatial robots share this code: the sizes and the meaning of the base coordinates
come from the structure's kinematics (``rlplan.model.kinematics_of``). In 3-D q holds the base
quaternion and v the base angular velocity, so q and v differ in size and a plan's qdot (the
rate of q) becomes the start velocity through ``velocity_of_rate``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .backend import Backend
from .calls import buffered, map_columns
from .checks import finite_vector, is_finite, is_integer
from .errors import PlanError, ScenarioError
from .functions import CHUNK_STEPS
from .integration import DOPRI5
from .model import arm_links, checked_parameters, kinematics_of
from .plan import Plan, norms
from .profiles import hermite

LAWS = ("pd", "computed_torque", "none")

@dataclass(frozen=True)
class SimulationOptions:
    """law : "pd" (eq 13), "computed_torque" or "none" (zero torque); kp, kd : gains (1/s^2, 1/s
    scaled by the joint inertia for computed torque, N m/rad and N m s/rad for PD);
    substeps : integration steps per plan interval to start with; tolerance : largest accepted
    step error estimate; max_refinements : how often substeps may double."""

    law: str = "pd"
    kp: float = 49.0
    kd: float = 16.0
    substeps: int = 1
    tolerance: float = 1e-10
    max_refinements: int = 5

    def __post_init__(self) -> None:
        if self.law not in LAWS:
            raise ScenarioError("control.law", f"must be one of {', '.join(LAWS)}, got {self.law!r}")
        for name in ("kp", "kd"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ScenarioError(f"control.{name}", f"must be a finite non-negative number, got {value!r}")
        for name, low in (("substeps", 1), ("max_refinements", 0)):
            value = getattr(self, name)
            if not is_integer(value) or value < low:
                raise ScenarioError(f"simulation.{name}", f"must be an integer of at least {low}, got {value!r}")
        if not (math.isfinite(self.tolerance) and self.tolerance > 0):
            raise ScenarioError("simulation.tolerance", f"must be positive, got {self.tolerance!r}")


@dataclass(frozen=True)
class Metrics:
    """Summary of a simulation (SI units).

    max_omega_base : rad/s, largest |omega_b|; attitude_drift : rad, final minus initial base
    attitude in the plane, the angle of the rotation between them in 3-D;
    momentum_change : (linear N s, angular N m s) largest change (norm) from the start;
    energy_change : J, largest change of kinetic energy (meaningful for torque-free runs);
    ee_position_error : m per arm at the end, against the plan; ee_velocity_error : m/s per arm;
    tracking_error : rad, largest |phi - phi_d|; peak_torque : N m per joint
    """

    max_omega_base: float
    attitude_drift: float
    momentum_change: tuple[float, float]
    energy_change: float
    ee_position_error: tuple[float, ...]
    ee_velocity_error: tuple[float, ...]
    tracking_error: float
    peak_torque: tuple[float, ...]
    max_step_error: float

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class Simulation:
    """A simulated run on the plan's grid (rows are time points).

    t : (M,) s; q, v : (M, 3+n) base pose / twist and joint angles / rates (in 3-D q is
    (M, 7+n) with the base quaternion, v (M, 6+n), see ``rlplan.spatial``); tau : (M, n) N m;
    x_h, xdot_h : (M, N) end-effector poses and twists; h : (M, 3) (3-D: (M, 6)) linear
    momentum (N s) and angular momentum about the inertial origin (N m s); T : (M,) kinetic energy (J);
    phi_d : (M, n) the tracked joint reference; substeps : integration steps per plan interval.
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    x_h: np.ndarray
    xdot_h: np.ndarray
    h: np.ndarray
    T: np.ndarray
    phi_d: np.ndarray
    error: np.ndarray
    substeps: int
    law: str
    backend: str
    metrics: Metrics


def _integrate(backend, y0, interval, s0, ds, lengths, reference, C, progress=None):
    """DOPRI5 over one smooth stretch of steps; states, rates, torques and errors after each step.

    Step j lies in plan interval ``interval[j]`` from fraction ``s0[j]`` to ``s0[j] + ds[j]``.
    """
    stage = DOPRI5.sample_times()
    W = reference(np.repeat(interval, len(stage)), (s0[:, None] + ds[:, None] * stage[None, :]).ravel())
    W = W.reshape(len(interval), -1).T
    rate, chunk = backend["sim_rate"], buffered(backend, "sim_chunk")
    k1, tau0 = rate(y0, reference(interval[:1], s0[:1])[0], C)
    y, k = np.asarray(y0, float), np.asarray(k1).ravel()
    Ys, Ks, Taus, Es = [y[:, None]], [k[:, None]], [np.asarray(tau0)], [np.zeros(1)]
    for a in range(0, len(interval), CHUNK_STEPS):
        block, hs = W[:, a : a + CHUNK_STEPS], lengths[a : a + CHUNK_STEPS]
        used = block.shape[1]
        if used < CHUNK_STEPS:  # pad with zero-length steps; their outputs are discarded
            block = np.hstack([block, np.repeat(block[:, -1:], CHUNK_STEPS - used, axis=1)])
            hs = np.concatenate([hs, np.zeros(CHUNK_STEPS - used)])
        Y, K, Tau, E = (o[:, :used] for o in chunk(y, k, block, C, hs[None, :]))
        Ys.append(Y), Ks.append(K), Taus.append(Tau), Es.append(E.ravel())
        y, k = Y[:, -1], K[:, -1]
        if progress is not None:
            progress(interval[a + used - 1])
        if not np.all(np.isfinite(Y)):
            break
    return np.hstack(Ys).T, np.hstack(Taus).T, np.concatenate(Es)


def _stretches(t_nodes: np.ndarray) -> list[np.ndarray]:
    """Runs of consecutive positive-length intervals; a repeated time (segment boundary) splits."""
    positive = np.diff(t_nodes) > 0
    runs, current = [], []
    for i, ok in enumerate(positive):
        if ok:
            current.append(i)
        elif current:
            runs.append(np.array(current))
            current = []
    if current:
        runs.append(np.array(current))
    return runs


def _pass(backend: Backend, y0, t_nodes, m, reference, C, progress=None):
    """One integration over the plan grid with ``m[i]`` steps in interval i.

    Returns the states and torques at every plan row (a repeated time keeps the state and
    restarts the FSAL stage) and each row's largest step error over the interval before it.
    When the state turns non-finite, the error is infinite from the start of that stretch on
    and the rows from there are not integrated.
    """
    dt = np.diff(t_nodes)
    Y = np.empty((len(t_nodes), len(y0)))
    Tau = np.zeros((len(t_nodes), backend["sim_rate"].size1_out(1)))
    err = np.zeros(len(t_nodes))
    y, row = np.asarray(y0, float), 0
    Y[0] = y
    last_tau = Tau[0]
    for stretch in _stretches(t_nodes):
        Y[row + 1 : stretch[0] + 1] = y
        counts = m[stretch]
        interval = np.repeat(stretch, counts)
        first = np.repeat(np.cumsum(counts) - counts, counts)
        s0 = (np.arange(len(interval)) - first) / np.repeat(counts, counts)
        ds = 1.0 / np.repeat(counts, counts)
        lengths = np.repeat(dt[stretch] / counts, counts)
        report = None if progress is None else (lambda i: progress((i + 1) / (len(t_nodes) - 1)))
        Ys, Taus, Es = _integrate(backend, y, interval, s0, ds, lengths, reference, C, report)
        if len(Es) != len(interval) + 1 or not np.all(np.isfinite(Ys)):
            # the whole stretch: a step past its stability limit shows in the error estimate
            # only once the fast mode has grown from rounding, several steps later
            err[stretch[0] + 1 :] = np.inf
            return Y, Tau, err
        ends = np.cumsum(counts)  # row of Ys after each interval's last step
        Y[stretch + 1] = Ys[ends]
        Tau[stretch[0]] = Taus[0]  # at a boundary row: the new segment's first command
        Tau[stretch + 1] = Taus[ends]
        err[stretch + 1] = np.maximum.reduceat(Es[1:], ends - counts)
        y, row = Ys[-1], stretch[-1] + 1
        last_tau = Taus[-1]
    # rows after the last positive interval (the plan ends on a repeated time) keep the state
    Y[row + 1 :] = y
    if row + 1 < len(t_nodes):
        Tau[row + 1 :] = last_tau if row > 0 else Tau[0]
    return Y, Tau, err


#: a step error estimate beyond this (rad, rad/s) or non-finite means the step is past the
#: explicit method's stability limit (stiff PD gains on light links: kd / inertia of 1e3 1/s
#: and more), where the h^5 law says nothing; such intervals get this many times more steps
DIVERGED_ERROR, DIVERGED_FACTOR = 1.0, 16
#: the most integration steps one pass may take: about a minute and a few hundred MB here
#: (17 µs a step). Gains stiff past the explicit method's reach would refine without end
#: (III-B at kp 1e9 asked for 49 million steps and 11 GB); at kp 1e6 III-B takes 297,000
MAX_STEPS = 2_000_000


def _run(backend: Backend, y0, t_nodes, reference, options: SimulationOptions, C, progress=None):
    """Integrate, refining only the intervals whose step error estimate exceeds the tolerance.

    A 5th-order step's error scales with h^5, so an interval with error e gets
    ceil((e / tolerance)^(1/5)) times more steps, rounded up to a power of two; an interval
    whose step diverged gets DIVERGED_FACTOR times more.
    """
    dt = np.diff(t_nodes)
    m = np.where(dt > 0, options.substeps, 0).astype(int)
    for attempt in range(options.max_refinements + 1):
        Y, Tau, err = _pass(backend, y0, t_nodes, m, reference, C, progress)
        over = (err[1:] > options.tolerance) & (dt > 0)
        if not over.any() or attempt == options.max_refinements:
            break
        e = err[1:][over]
        diverged = e > DIVERGED_ERROR
        ratio = (np.where(diverged, options.tolerance, e) / options.tolerance) ** (1 / DOPRI5.order)
        m[over] *= np.where(diverged, DIVERGED_FACTOR, 2 ** np.maximum(1, np.ceil(np.log2(1.2 * ratio))).astype(int))
        if m.sum() > MAX_STEPS:
            over = f"the simulation would take {int(m.sum()):,} steps ({int(m.max())} in a plan interval), over its budget of {MAX_STEPS:,}"
            if options.law == "none":
                raise PlanError(f"{over}: the motion is too fast for the explicit integrator on this grid")
            raise ScenarioError("control", f"{over}: the gains (kp {options.kp:g}, kd {options.kd:g}) are too stiff for the "
                                           "explicit integrator; lower them" + (", or use computed_torque" if options.law == "pd" else ""))
    if not np.all(np.isfinite(err)):
        raise PlanError(f"the simulation diverged (non-finite state) at up to {int(m.max())} steps per plan interval; "
                        "check the gains and the plan, or raise simulation.substeps")
    return Y, Tau, err, int(m.max())


def _linear_parts(x: np.ndarray, width: int, linear: int) -> np.ndarray:
    """(M, arms, linear): the first ``linear`` entries of each arm's block of ``width`` columns
    (the end-effector position in x_h, its velocity in xdot_h)."""
    return x.reshape(len(x), -1, width)[:, :, :linear]


def _observe(backend, p, t, Y, Tau, phi_d, law, substeps, step_error, plan: Plan | None) -> Simulation:
    kin = kinematics_of(backend.structure)
    n_q = kin.BASE_CONFIGURATION_DOF + sum(backend.structure)
    q, v = Y[:, :n_q], Y[:, n_q:]
    out = dict(zip(backend["observe"].name_out(), map_columns(backend, "observe", q.T, v.T, p)))
    x_h, xdot_h = out["x_h"].T, out["xdot_h"].T
    h, T = out["h"].T, out["T"].ravel()
    lin = kin.LINEAR_DIM
    if plan is not None:
        pos_err = tuple(float(np.linalg.norm(e)) for e in _linear_parts(x_h[-1:] - plan.x_h[-1:], kin.POSE_DIM, lin)[0])
        vel_err = tuple(float(np.linalg.norm(e)) for e in _linear_parts(xdot_h[-1:] - plan.xdot_h[-1:], kin.TASK_DIM, lin)[0])
    else:
        pos_err = vel_err = ()
    metrics = Metrics(
        max_omega_base=float(norms(v[:, lin : kin.BASE_DOF], axis=1).max()),
        attitude_drift=float(kin.attitude_change(q[0], q[-1])),
        momentum_change=(float(np.linalg.norm(h[:, :lin] - h[0, :lin], axis=1).max()), float(norms(h[:, lin:] - h[0, lin:], axis=1).max())),
        energy_change=float(np.abs(T - T[0]).max()),
        ee_position_error=pos_err,
        ee_velocity_error=vel_err,
        tracking_error=float(np.abs(q[:, kin.BASE_CONFIGURATION_DOF :] - phi_d).max()) if phi_d is not None else 0.0,
        peak_torque=tuple(float(x) for x in np.abs(Tau).max(axis=0)),
        max_step_error=float(step_error.max()),
    )
    return Simulation(t, q, v, Tau, x_h, xdot_h, h, T, phi_d, step_error, substeps, law, backend.kind, metrics)


def _constants(options: SimulationOptions, n: int, p: np.ndarray) -> np.ndarray:
    kp, kd = (0.0, 0.0) if options.law == "none" else (options.kp, options.kd)
    feedforward = 1.0 if options.law == "computed_torque" else 0.0
    return np.concatenate([np.full(n, kp), np.full(n, kd), [feedforward], p])


def simulate_plan(backend: Backend, p: np.ndarray, plan: Plan, options: SimulationOptions = SimulationOptions(),
                  progress=None, times: np.ndarray | None = None) -> Simulation:
    """Track ``plan`` with the chosen law, starting on the plan's first state.

    The output is on the plan's time grid, or at ``times`` (s, increasing, within the plan):
    those are added to the integration grid, the reference there taken from the plan's
    quintic Hermite interpolant; the metrics always cover the whole run. ``progress``, if
    given, is called with the fraction of the current integration pass done.
    """
    kin = kinematics_of(backend.structure)
    nb = kin.BASE_CONFIGURATION_DOF  # the joints follow the base in q and in qdot, its rate
    n = plan.q.shape[1] - nb
    if n != sum(backend.structure) or (plan.arm_links and plan.arm_links != arm_links(backend.structure)):
        made = f"arms of {list(plan.arm_links)} links" if plan.arm_links else f"{plan.q.shape[1]} coordinates"
        raise PlanError(f"the plan was made for {made}; this robot has arms of {list(arm_links(backend.structure))} links")
    if len(plan.t) < 2:
        raise PlanError("the plan has fewer than two points: nothing to simulate")
    p = checked_parameters(backend.structure, p)
    for name in ("t", "q", "qdot", "qddot"):
        if not np.all(np.isfinite(getattr(plan, name))):
            raise PlanError(f"the plan's {name} holds non-finite values: nothing to track")
    t_nodes, phi, phi_dot, phi_ddot = plan.t, plan.q[:, nb:], plan.qdot[:, nb:], plan.qddot[:, nb:]
    if times is not None:
        t_nodes, phi, phi_dot, phi_ddot = _with_times(plan, np.asarray(times, dtype=float), nb)

    def reference(interval, s):
        return np.hstack(hermite(t_nodes, phi, phi_dot, phi_ddot, interval, s))

    y0 = np.concatenate([plan.q[0], np.asarray(kin.velocity_of_rate(plan.q[0], plan.qdot[0]), float).ravel()])
    Y, Tau, step_error, substeps = _run(backend, y0, t_nodes, reference, options, _constants(options, n, p), progress)
    sim = _observe(backend, p, t_nodes, Y, Tau, phi, options.law, substeps, step_error, plan)
    if times is None:
        return sim
    node, gap = _nearest_node(t_nodes, times)
    rows = np.where(gap <= _SNAP * (1 + np.abs(times)), node, np.searchsorted(t_nodes, times, side="left"))
    return replace(sim, **{k: getattr(sim, k)[rows] for k in ("t", "q", "v", "tau", "x_h", "xdot_h", "h", "T", "phi_d", "error")})


#: a requested time this close (relative) to a plan point is that point: an interval of 1e-16 s
#: would amplify rounding through the reference's 1/h^2 and refine without end
_SNAP = 1e-9


def _nearest_node(t_nodes: np.ndarray, times: np.ndarray):
    """Index of the plan point nearest to each time, and the distance to it."""
    right = np.clip(np.searchsorted(t_nodes, times), 0, len(t_nodes) - 1)
    left = np.clip(right - 1, 0, len(t_nodes) - 1)
    pick = np.where(np.abs(t_nodes[left] - times) <= np.abs(t_nodes[right] - times), left, right)
    return pick, np.abs(t_nodes[pick] - times)


def _with_times(plan: Plan, times: np.ndarray, nb: int):
    """The plan's grid with ``times`` added, and the joint reference (angles, rates, accelerations)
    there; the joints are the columns of q from ``nb`` on."""
    if (times.ndim != 1 or len(times) == 0 or not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0)
            or times[0] < plan.t[0] or times[-1] > plan.t[-1]):
        raise PlanError(f"times must increase and lie within the plan [{plan.t[0]:g}, {plan.t[-1]:g}] s")
    extra = times[_nearest_node(plan.t, times)[1] > _SNAP * (1 + np.abs(times))]
    interval = np.clip(np.searchsorted(plan.t, extra, side="right") - 1, 0, len(plan.t) - 2)
    while np.any(plan.t[interval + 1] <= plan.t[interval]):  # never a zero-length (boundary) interval
        interval = np.where(plan.t[interval + 1] <= plan.t[interval], interval + 1, interval)
    s = (extra - plan.t[interval]) / (plan.t[interval + 1] - plan.t[interval])
    values = hermite(plan.t, plan.q[:, nb:], plan.qdot[:, nb:], plan.qddot[:, nb:], interval, s)
    t_all = np.concatenate([plan.t, extra])
    order = np.argsort(t_all, kind="stable")
    stacked = [np.vstack([a[:, nb:], b]) for a, b in zip((plan.q, plan.qdot, plan.qddot), values)]
    return (t_all[order], *(x[order] for x in stacked))


def simulate_free(backend: Backend, p: np.ndarray, q0, v0, duration: float, dt: float = 0.01,
                  options: SimulationOptions = SimulationOptions(law="none")) -> Simulation:
    """Torque-free motion from (q0, v0) for ``duration`` s, sampled every ``dt`` s."""
    kin = kinematics_of(backend.structure)
    n = sum(backend.structure)
    q0 = finite_vector("q0", q0, kin.BASE_CONFIGURATION_DOF + n, "the base pose and the joint angles")
    v0 = finite_vector("v0", v0, kin.BASE_DOF + n, "the base twist and the joint rates")
    for name, value in (("duration", duration), ("dt", dt)):
        if not (is_finite(value) and value > 0):
            raise PlanError(f"{name} must be a positive number of seconds, got {value!r}")
    p = checked_parameters(backend.structure, p)
    steps = max(1, round(duration / dt))
    t_nodes = np.linspace(0.0, duration, steps + 1)

    def reference(interval, s):
        return np.zeros((len(interval), 3 * n))

    y0 = np.concatenate([q0, v0])
    Y, Tau, step_error, substeps = _run(backend, y0, t_nodes, reference, options, _constants(options, n, p))
    return _observe(backend, p, t_nodes, Y, Tau, None, options.law, substeps, step_error, None)
