"""The paper's planners: task level (eq 10, 11, 15, 16) and joint level (eq 4, 17), in segments.

A plan is a sequence of segments. In each, the independent coordinates follow quintic
profiles (eq 12) through optional via points, the dependent ones come from the reactionless
rows (Htilde_bh at task level, Htilde_bm at joint level) with an optional null-space velocity
xi_dot, joint rates from J_g, and the base twist from momentum conservation. The state is
integrated with Dormand-Prince 5(4) in generated chunks; the step is refined where its error
estimate exceeds the tolerance, and the segment stops, with a result that says so, where the
singularity index S of the dependent block falls below the threshold. No returned point was
computed through a singular matrix.

The same code plans planar and spatial robots: every dimension comes from the structure's
kinematics (``rlplan.model.kinematics_of``). A plan's ``qdot`` is the rate of ``q``; in 3-D that
holds the base quaternion's rate, and ``v`` (with the base angular velocity) is
``velocity_of_rate(q, qdot)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from .backend import Backend
from .calls import buffered, map_columns, schedule, with_tail
from .checks import finite_vector, is_finite, is_integer
from .coordinates import coordinate_index, coordinate_names, mask_of, xi_size
from .errors import PlanError, ScenarioError
from .integration import DOPRI5
from .model import arm_links, checked_parameters, kinematics_of
from .plan import INACCURATE, OK, SINGULAR, Plan, SegmentRecord, Stop, norms
from .profiles import Knot, PiecewiseQuintic
from .rotations import left_jacobian, log_map
from .spatial_robot import SpatialStructure

MATRIX = {"task": "Htilde_bh^d", "joint": "Htilde_bm^d"}


def matrix_name(level: str, structure) -> str:
    """The matrix whose singularity index S stops a segment of this level (eq 14)."""
    if level == "task" and isinstance(structure, SpatialStructure):
        return "[J_g^i; Htilde_bm]"
    return MATRIX[level]


@dataclass(frozen=True)
class ViaPoint:
    """An intermediate point of a segment (eq 16): time from the segment start (s), positions
    and velocities of some independent coordinates (velocities default to zero)."""

    time: float
    position: Mapping[str, float]
    velocity: Mapping[str, float] = field(default_factory=dict)


XiDot = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class SegmentSpec:
    """One segment of a plan.

    level : "task" or "joint"; duration : s; independent : coordinate names (coordinates.py)
    end : end positions of independent coordinates (m or rad; a coordinate not listed holds its
          start value); end_velocity : their end velocities (default 0)
    start_velocity : start velocities (default: the actual velocity at the segment start)
    via : intermediate points (eq 16); xi_dot : null-space velocity, a function of time from the
          segment start returning one value per coordinate of the level (eq 15, 17), or None;
          at the task level of a spatial robot one value per joint (its self-motion,
          ``rlplan.model.reactionless_task_rates``)
    profiles : optional {coordinate: profile} replacing the quintics of those coordinates; a
          profile has ``evaluate(t) -> (x, xdot, xddot)`` with t from the segment start (the
          optimal planner passes its own joint trajectories this way)

    A spatial hand's orientation coordinates (``ee1.rx`` .. ``ee1.rz``) are those of the rotation
    vector r of R(t) R(0)^T in the world frame: ``end`` and via positions are r, their velocities
    rdot, and the hand turns at omega = J_l(r) rdot (``rlplan.rotations.left_jacobian``), so with
    all three prescribed it follows R(t) = exp([r(t)]x) R(0) exactly; a start velocity is omega
    (J_l(0) = E). ``attitude_knot`` turns a goal attitude and angular velocity into (r, rdot).
    A hand's three are prescribed together or not at all, and a via point gives all three or none.
    """

    level: str
    duration: float
    independent: tuple[str, ...]
    end: Mapping[str, float] = field(default_factory=dict)
    end_velocity: Mapping[str, float] = field(default_factory=dict)
    start_velocity: Mapping[str, float] | None = None
    via: tuple[ViaPoint, ...] = ()
    xi_dot: XiDot | None = None
    profiles: Mapping[str, object] | None = None


@dataclass(frozen=True)
class PlannerOptions:
    """dt : output step (s; a segment uses duration / round(duration / dt), the nearest step that
    divides it); step : integration step (s), rounded to a whole number of output steps, at
    least one (the output between steps is dense output, see ``_dense_output``); S_min : absolute threshold on S of the dependent block (eq 14);
    S_relative : threshold as a fraction of S at the segment start (the larger of the two
    applies: S's units and scale differ between robots and partitions); tolerance : largest accepted step error estimate (rad or m); max_refinements : how many times
    a segment's step may be halved to meet the tolerance."""

    dt: float = 0.01
    step: float = 0.1
    S_min: float = 1e-6
    S_relative: float = 0.01
    tolerance: float = 1e-10
    max_refinements: int = 12

    def __post_init__(self) -> None:
        for name in ("dt", "step", "S_min", "S_relative", "tolerance"):
            value = getattr(self, name)
            if not (is_finite(value) and value > 0):
                raise ScenarioError(f"planner.{name}", f"must be a positive number, got {value!r}")
        if not self.S_relative < 1:  # a fraction of S at the start: 1 or more stops the plan at once
            raise ScenarioError("planner.S_relative", f"must be a fraction of S at the segment start, below 1, got {self.S_relative!r}")
        if not (is_integer(self.max_refinements) and 0 <= self.max_refinements <= 30):
            raise ScenarioError("planner.max_refinements", f"must be an integer in [0, 30], got {self.max_refinements!r}")


def _coordinates(level: str, backend: Backend, q: np.ndarray, qdot: np.ndarray, p: np.ndarray):
    """Positions and velocities of the level's coordinates at (q, qdot), qdot the rate of q."""
    kin = kinematics_of(backend.structure)
    if level == "joint":
        base = kin.BASE_CONFIGURATION_DOF
        return q[base:].copy(), qdot[base:].copy()
    out = dict(zip(backend["observe"].name_out(), buffered(backend, "observe")(q, kin.velocity_of_rate(q, qdot), p)))
    x_h, xdot_h = out["x_h"].ravel(), out["xdot_h"].ravel()
    if kin.POSE_DIM != kin.TASK_DIM:  # a 3-D pose: its position, and r = 0 (the attitude against itself)
        poses = x_h.reshape(-1, kin.POSE_DIM)
        x_h = np.hstack([poses[:, : kin.LINEAR_DIM], np.zeros((len(poses), kin.ANGULAR_DIM))]).ravel()
    return x_h, xdot_h


def attitude_knot(R_start: np.ndarray, R_goal: np.ndarray, omega_goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(r, rdot) of a spatial hand's orientation coordinates that reach attitude ``R_goal``
    turning at ``omega_goal`` (world frame), from ``R_start`` at the segment's start."""
    r = log_map(np.asarray(R_goal, float) @ np.asarray(R_start, float).T)
    return r, np.linalg.solve(left_jacobian(r), np.asarray(omega_goal, float))


def _attitude_columns(level: str, structure) -> tuple[int, ...]:
    """The first orientation column of each hand at a spatial task level (none otherwise)."""
    kin = kinematics_of(structure)
    if level != "task" or kin.POSE_DIM == kin.TASK_DIM:
        return ()
    return tuple(k * kin.TASK_DIM + kin.LINEAR_DIM for k in range(len(structure)))


def _profiles(spec: SegmentSpec, structure, x0, xdot0, field_name: str) -> dict[int, PiecewiseQuintic]:
    """Resolved piecewise quintic of every independent coordinate, keyed by coordinate index."""
    level = spec.level
    names = coordinate_names(level, structure)
    known = set(spec.independent)
    for table_name in ("end", "end_velocity", "start_velocity"):
        for key in (getattr(spec, table_name) or {}):
            if key not in known:
                coordinate_index(level, structure, key, f"{field_name}.{table_name}.{key}")
                raise ScenarioError(f"{field_name}.{table_name}.{key}", "is not an independent coordinate of this segment")
    times = [0.0] + [via.time for via in spec.via] + [spec.duration]
    for a, b in zip(times, times[1:]):
        if not b > a:
            raise ScenarioError(f"{field_name}.via", f"via times must lie strictly inside (0, duration={spec.duration}) "
                                                     f"and increase; got {times[1:-1]}")
    for j, via in enumerate(spec.via):
        for table_name, table in (("position", via.position), ("velocity", via.velocity)):
            for key in table:
                if key not in known:
                    where = f"{field_name}.via[{j}].{table_name}.{key}"
                    coordinate_index(level, structure, key, where)
                    raise ScenarioError(where, "is not an independent coordinate of this segment")
        for key in via.velocity:
            if key not in via.position:
                raise ScenarioError(f"{field_name}.via[{j}].velocity.{key}", "a via velocity needs a via position")
    start_velocity = spec.start_velocity or {}
    profiles = {}
    for name in spec.independent:
        i = names.index(name)
        if spec.profiles and name in spec.profiles:
            profiles[i] = spec.profiles[name]
            continue
        knots = [Knot(0.0, float(x0[i]), float(start_velocity.get(name, xdot0[i])))]
        for via in spec.via:
            if name in via.position:
                knots.append(Knot(via.time, float(via.position[name]), float(via.velocity.get(name, 0.0))))
        knots.append(Knot(spec.duration, float(spec.end.get(name, x0[i])), float(spec.end_velocity.get(name, 0.0))))
        profiles[i] = PiecewiseQuintic(tuple(knots))
    return profiles


def _xi(xi_dot: XiDot, t: np.ndarray, size: int) -> np.ndarray:
    xi = np.asarray(xi_dot(t), dtype=float)
    if xi.shape != (len(t), size) or not np.all(np.isfinite(xi)):
        raise PlanError(f"xi_dot must return finite values of shape (len(t), {size}), got shape {xi.shape}")
    return xi


def _quintic_groups(profiles) -> tuple[list[tuple[list[int], np.ndarray, np.ndarray]], dict[int, object]]:
    """The piecewise quintics among ``profiles`` grouped by their knot times, as
    (coordinate indices, knot times, coefficients (6, coordinates, pieces): t0, T, a, b, c, d),
    and the other profiles, which are evaluated one by one."""
    groups: dict[tuple[float, ...], list[int]] = {}
    others = {}
    for i, profile in profiles.items():
        if type(profile) is PiecewiseQuintic:
            groups.setdefault(tuple(k.t for k in profile.knots), []).append(i)
        else:
            others[i] = profile
    tables = []
    for times, columns in groups.items():
        coefficients = [[(q.t0, q.T, *q.coefficients()) for q in profiles[i].pieces] for i in columns]
        tables.append((columns, np.array(times), np.array(coefficients).transpose(2, 0, 1)))
    return tables, others


def _quintic_rates(edges: np.ndarray, coefficients: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Velocities of quintics sharing knot times, (coordinates, len(t)).

    The arithmetic of ``Quintic.evaluate`` operation for operation, so the values are the same
    to the bit; one pass over all coordinates instead of a call (and its three polynomials) each,
    laid out so that every array operation runs along the times, piece by piece over the
    stretch of (sorted) times each piece covers.
    """
    order = None if np.all(t[1:] >= t[:-1]) else np.argsort(t, kind="stable")
    times = t if order is None else t[order]
    # piece i holds knot[i] <= t < knot[i + 1], the first and last also the times outside
    bounds = [0, *np.searchsorted(times, edges[1:-1], side="left"), len(t)]
    out = np.empty((coefficients.shape[1], len(t)))
    for i in range(coefficients.shape[2]):
        t0, T, a, b, c, d = coefficients[:, :, i : i + 1]
        s = np.clip((times[bounds[i] : bounds[i + 1]] - t0) / T, 0.0, 1.0)
        out[:, bounds[i] : bounds[i + 1]] = a + s * s * (3 * b + s * (4 * c + s * (5 * d)))
    if order is not None:
        out[:, order] = out.copy()
    return out


def _inputs(profiles, xi_dot: XiDot | None, sizes: tuple[int, int], t: np.ndarray, groups=None,
            attitude: tuple[int, ...] = ()) -> np.ndarray:
    """w = [u; xi_dot] at times t from the segment start, (len(t), sum(sizes)), ``sizes`` the
    lengths of u and xi_dot. ``groups``: ``_quintic_groups(profiles)`` when already known;
    ``attitude``: the first orientation columns of spatial hands, whose rdot becomes omega."""
    size, xi_entries = sizes
    w = np.zeros((len(t), size + xi_entries))
    tables, others = groups or _quintic_groups(profiles)
    for columns, edges, coefficients in tables:
        w[:, columns] = _quintic_rates(edges, coefficients, t).T
    for i, profile in others.items():
        w[:, i] = profile.evaluate(t)[1]
    for first in attitude:  # a hand's three orientation coordinates, all prescribed (validate_segment)
        if first in profiles:
            r = np.stack([profiles[i].evaluate(t)[0] for i in range(first, first + 3)], axis=1)
            w[:, first : first + 3] = np.einsum("tij,tj->ti", left_jacobian(r), w[:, first : first + 3])
    if xi_dot is not None:
        w[:, size:] = _xi(xi_dot, t, xi_entries)
    return w


Inputs = Callable[[np.ndarray], np.ndarray]


def _segment_inputs(profiles, xi_dot: XiDot | None, sizes: tuple[int, int], attitude: tuple[int, ...] = ()) -> Inputs:
    """``_inputs`` of one segment as a function of the times alone, its quintics tabulated once
    (a segment evaluates its inputs at its start, at the stage times and on the output grid)."""
    groups = _quintic_groups(profiles)
    return lambda t: _inputs(profiles, xi_dot, sizes, t, groups=groups, attitude=attitude)


@dataclass(frozen=True)
class _Run:
    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    S: np.ndarray
    err: np.ndarray
    bad: int | None  # first index that failed, or None
    reason: str | None
    threshold: float


Progress = Callable[[float], None]


def _integrate(backend: Backend, level: str, q0, inputs: Inputs, constants, p, t0, t1, steps, options,
               threshold: float | None = None, progress: Progress | None = None) -> _Run:
    """DOPRI5 from time t0 to t1 of the segment in ``steps`` equal steps (states after each).

    ``inputs(t)`` is the segment's w at times t (``_segment_inputs``), ``constants`` the rate's
    constants before p (the mask, and in 3-D the rows held). ``threshold`` on S
    defaults to the larger of S_min and S_relative times S at t0. The run ends early at the
    first step whose S falls to the threshold (singular) or whose error estimate exceeds the
    tolerance (inaccurate); ``bad`` indexes that step's end point.
    """
    h = (t1 - t0) / steps
    t = t0 + h * np.arange(steps + 1)
    stage = DOPRI5.sample_times()
    w_stage = inputs((t[:-1, None] + h * stage[None, :]).ravel())
    W = w_stage.reshape(steps, len(stage) * w_stage.shape[1]).T  # column j: step j's stage inputs, stage after stage
    C = np.concatenate([constants, p])
    chunks = {call.f.size2_in(2): call for call in with_tail(backend, f"{level}_chunk")}
    k, S0 = (x.ravel() for x in buffered(backend, f"{level}_rate")(q0, inputs(t[:1])[0], C))
    if threshold is None:
        threshold = max(options.S_min, options.S_relative * float(S0[0])) if np.isfinite(S0[0]) else options.S_min
    y = np.asarray(q0, float)
    qs, qdots, Ss, errs = [y[:, None]], [k[:, None]], [S0], [np.array([0.0])]
    for start, width in schedule(steps, tuple(chunks)):
        block = W[:, start : start + width]
        used = block.shape[1]
        if used < width:  # pad the last chunk by repeating its final inputs; the extra steps are discarded
            block = np.hstack([block, np.repeat(block[:, -1:], width - used, axis=1)])
        Y, K, S, E = (o[:, :used] for o in chunks[width](y, k, block, C, h))
        qs.append(Y), qdots.append(K), Ss.append(S.ravel()), errs.append(E.ravel())
        y, k = Y[:, -1], K[:, -1]
        if progress is not None:
            progress(min(1.0, (start + used) / steps))
        if not (np.all(np.isfinite(Y)) and np.all(S > threshold) and np.all(E <= options.tolerance)):
            break
    q, qdot = np.hstack(qs).T, np.hstack(qdots).T
    S, err = np.concatenate(Ss), np.concatenate(errs)
    n_out = len(S)
    singular = _rows_not_finite(q) | _rows_not_finite(qdot) | ~np.isfinite(S) | ~np.isfinite(err) | (S <= threshold)
    inaccurate = err > options.tolerance
    bad_s = int(np.argmax(singular)) if singular.any() else None
    bad_e = int(np.argmax(inaccurate)) if inaccurate.any() else None
    bad, reason = None, None
    if bad_s is not None and (bad_e is None or bad_s <= bad_e):
        bad, reason = bad_s, SINGULAR
    elif bad_e is not None:
        bad, reason = bad_e, INACCURATE
    return _Run(t[:n_out], q, qdot, S, err, bad, reason, threshold)


def _integrate_adaptive(backend, level, q0, inputs: Inputs, constants, p, duration, steps, options, progress,
                        locate_step: float) -> _Run:
    """The segment in ``steps`` equal steps, halving the step from wherever the error estimate
    exceeds the tolerance, for what remains of the segment (up to ``max_refinements`` times).

    Local refinement: the accepted steps are kept, so a segment that runs into a singularity
    costs little more than one that does not, and the step shrinks as S falls until S crosses
    its threshold. The points are the accepted step ends (unevenly spaced after a halving);
    when the run stops early, the failing point comes last and ``bad`` indexes it.
    """
    arrays = {name: [] for name in ("t", "q", "qdot", "S", "err")}
    t0, q, threshold, h = 0.0, np.asarray(q0, float), None, duration / steps
    for refinement in range(options.max_refinements + 1):
        n = max(1, math.ceil((duration - t0) / h - 1e-9))
        report = None if progress is None else (lambda f, a=t0: progress((a + f * (duration - a)) / duration))
        run = _integrate(backend, level, q, inputs, constants, p, t0, duration, n, options, threshold, report)
        threshold = run.threshold
        first = 1 if arrays["t"] else 0  # a continuation starts on the previous part's last point
        # retry from the last good point with half the step: to meet the tolerance, or to place a
        # singular stop to the output step rather than to the (coarser) integration step
        locate = run.reason == SINGULAR and run.bad is not None and run.bad > 1 and h > locate_step * (1 + 1e-9)
        retry = (run.reason == INACCURATE or locate) and refinement < options.max_refinements
        end = run.bad if retry else (len(run.t) if run.bad is None else run.bad + 1)
        for name in arrays:
            arrays[name].append(getattr(run, name)[first:end])
        if not retry:
            break
        t0, q, h = float(run.t[run.bad - 1]), run.q[run.bad - 1], h / 2
    t, S, err = (np.concatenate(arrays[k]) for k in ("t", "S", "err"))
    q_all, qdot = np.vstack(arrays["q"]), np.vstack(arrays["qdot"])
    bad = None if run.bad is None else len(t) - 1
    return _Run(t, q_all, qdot, S, err, bad, run.reason, threshold)


#: a reactionless row this small against the largest, at a segment's start, vanishes identically
#: (a planar robot's out-of-plane rows are rounding, 1e-17 against 1)
NULL_ROW = 1e-12


def held_rows(backend: Backend, q: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, float] | None:
    """The spatial planners' row mask at q, 1 at the rows of Htilde_bm to hold and 0 at rows that
    vanish (a robot whose arms cannot react about an axis, as a planar one in 3-D), and the
    largest row's norm; None for a planar robot, whose rate functions take no mask."""
    if not isinstance(backend.structure, SpatialStructure):
        return None
    rows = np.asarray(backend["reaction_rows"].call({"q": q, "p": p})["Htilde_bm"], dtype=float)
    if not np.all(np.isfinite(rows)):
        raise PlanError("Htilde_bm is not finite at the segment's start: check the robot's parameters and q")
    size = np.linalg.norm(rows, axis=1)
    return (size > NULL_ROW * size.max()).astype(float), float(size.max())


def _check_dropped_rows(piece, rows: np.ndarray, row_size: float, first_joint: int, field_name: str) -> None:
    """PlanError if a reactionless row dropped at a segment's start (``held_rows``) did not stay
    zero along it: the robot then reacts about that axis after all, and the plan would turn
    the base. The rows are zero identically for the robots they are dropped for. Small is
    against the held rows' momentum: ``row_size`` (their largest norm) times the joint rates
    (``piece``'s rates of q from column ``first_joint`` on)."""
    residual = np.abs(piece[6]["residual"][rows == 0])
    scale = row_size * float(np.abs(piece[2][:, first_joint:]).max())
    if not np.all(residual <= 1e-9 * scale):
        axes = ", ".join("xyz"[i] for i in np.flatnonzero(rows == 0))
        raise PlanError(f"{field_name}: the reactionless row(s) about {axes}, zero at the segment's start and so not "
                        f"held, reached {residual.max():.3g} on the way; this robot reacts about that axis")


#: the most integration steps one segment may take (1e7 steps is about 20 minutes)
MAX_STEPS = 10_000_000


def _check_types(spec: SegmentSpec, field_name: str) -> None:
    """A SegmentSpec made in code has what a scenario file's reader would have given it: names
    in a list, via points in a list, finite numbers (a NaN end would surface as a 'singular'
    plan at t = 0), profiles only of independent coordinates, each with ``evaluate``."""
    if isinstance(spec.independent, str) or not all(isinstance(x, str) for x in spec.independent):
        raise ScenarioError(f"{field_name}.independent", f"must be a list of coordinate names, got {spec.independent!r}")
    if not isinstance(spec.via, (list, tuple)) or not all(isinstance(v, ViaPoint) for v in spec.via):
        raise ScenarioError(f"{field_name}.via", f"must be a list of ViaPoint, got {spec.via!r}")
    if not (is_finite(spec.duration) and spec.duration > 0):
        raise ScenarioError(f"{field_name}.duration", f"must be positive, got {spec.duration!r}")
    tables = [(f"{field_name}.{name}", getattr(spec, name) or {}) for name in ("end", "end_velocity", "start_velocity")]
    for j, via in enumerate(spec.via):
        if not is_finite(via.time):
            raise ScenarioError(f"{field_name}.via[{j}].time", f"must be a number of seconds, got {via.time!r}")
        tables += [(f"{field_name}.via[{j}].position", via.position), (f"{field_name}.via[{j}].velocity", via.velocity)]
    for where, table in tables:
        if not isinstance(table, Mapping):
            raise ScenarioError(where, f"must be a table of coordinate = value, got {table!r}")
        for key, value in table.items():
            if not is_finite(value):
                raise ScenarioError(f"{where}.{key}", f"must be a finite number, got {value!r}")
    for key, profile in (spec.profiles or {}).items():
        if key not in spec.independent:
            raise ScenarioError(f"{field_name}.profiles.{key}", "is not an independent coordinate of this segment")
        if not callable(getattr(profile, "evaluate", None)):
            raise ScenarioError(f"{field_name}.profiles.{key}", f"must have evaluate(t) -> (x, xdot, xddot), got {profile!r}")


def validate_segment(spec: SegmentSpec, structure: tuple[int, ...], options: PlannerOptions, field_name: str,
                     held: int | None = None) -> None:
    """Everything about a segment that can be checked before planning; ScenarioError naming the
    field. ``held``: how many reactionless rows are held at its start (``held_rows``; default all)."""
    if spec.level not in MATRIX:
        raise ScenarioError(f"{field_name}.level", f"must be one of {', '.join(MATRIX)}, got {spec.level!r}")
    _check_types(spec, field_name)
    kin = kinematics_of(structure)
    # in 3-D the task level is planned in joint space (any arms); in the plane through Htilde_bh
    if spec.level == "task" and kin.POSE_DIM == kin.TASK_DIM and any(count != kin.TASK_DIM for count in structure):
        raise ScenarioError(f"{field_name}.level", f"task level needs {kin.TASK_DIM} joints per arm (J_g square); "
                                                   f"this robot has {structure}: use level = \"joint\"")
    steps = spec.duration / options.dt
    if steps > MAX_STEPS:
        raise ScenarioError(f"{field_name}.duration", f"{spec.duration:g} s at planner.dt = {options.dt:g} s is "
                                                      f"{steps:.3g} steps, more than {MAX_STEPS:,}")
    mask = mask_of(spec.level, structure, tuple(spec.independent), f"{field_name}.independent", held)
    for first in _attitude_columns(spec.level, structure):
        names = coordinate_names(spec.level, structure)[first : first + 3]
        whole = f"{', '.join(names)} are a hand's attitude path: give all three or none (a part of a rotation vector is no attitude)"
        if 0 < mask[first : first + 3].sum() < 3:
            raise ScenarioError(f"{field_name}.independent", whole)
        for j, via in enumerate(spec.via):
            if 0 < sum(name in via.position for name in names) < 3:
                raise ScenarioError(f"{field_name}.via[{j}].position", whole)
    size = len(coordinate_names(spec.level, structure))
    _profiles(spec, structure, np.zeros(size), np.zeros(size), field_name)


def plan_segments(
    backend: Backend,
    p: np.ndarray,
    q0: np.ndarray,
    segments: tuple[SegmentSpec, ...],
    options: PlannerOptions = PlannerOptions(),
    qdot0: np.ndarray | None = None,
    scenario_hash: str = "",
    progress: Progress | None = None,
) -> Plan:
    """Plan ``segments`` one after the other from configuration ``q0`` (at rest unless ``qdot0``).

    ``progress``, if given, is called with the fraction of the total duration planned so far.
    """
    structure = backend.structure
    n_q = kinematics_of(structure).BASE_CONFIGURATION_DOF + sum(structure)
    p = checked_parameters(structure, p)
    q0 = finite_vector("q0", q0, n_q, "base pose and joint angles")
    qdot = np.zeros(n_q) if qdot0 is None else finite_vector("qdot0", qdot0, n_q, "the rate of q0")
    if not segments:
        raise ScenarioError("segments", "a plan needs at least one segment")
    q, t_offset = q0, 0.0
    pieces, records, stop = [], [], None
    for s, spec in enumerate(segments):
        field_name = f"segments[{s}]"
        rows, row_size = held_rows(backend, q, p) or (None, 0.0)
        held = None if rows is None else int(rows.sum())
        validate_segment(spec, structure, options, field_name, held)
        mask = mask_of(spec.level, structure, tuple(spec.independent), f"{field_name}.independent", held)
        constants = mask if rows is None else np.concatenate([mask, rows])
        x0, xdot0 = _coordinates(spec.level, backend, q, qdot, p)
        profiles = _profiles(spec, structure, x0, xdot0, field_name)
        base_steps = max(1, round(spec.duration / options.dt))
        per_step = max(1, min(base_steps, round(options.step / options.dt)))
        report = None
        if progress is not None:
            total = sum(seg.duration for seg in segments)
            report = lambda f, t0=t_offset, d=spec.duration: progress((t0 + f * d) / total)  # noqa: E731
        inputs = _segment_inputs(profiles, spec.xi_dot, (len(mask), xi_size(spec.level, structure)),
                                 _attitude_columns(spec.level, structure))
        run = _integrate_adaptive(backend, spec.level, q, inputs, constants, p, spec.duration,
                                  math.ceil(base_steps / per_step), options, report, spec.duration / base_steps)
        last = run.bad - 1 if run.bad is not None else len(run.t) - 1
        piece, stop_here = _dense_output(backend, spec, inputs, constants, p, run, base_steps)
        if stop_here is not None:  # the output grid found S below the threshold between steps
            run = replace(run, bad=stop_here[0], reason=SINGULAR)
        if piece is not None and rows is not None and rows.min() == 0:
            _check_dropped_rows(piece, rows, row_size, kinematics_of(structure).BASE_CONFIGURATION_DOF, field_name)
        if piece is not None:
            pieces.append((s, piece[0] + t_offset, *piece[1:]))
        end_time = pieces[-1][1][-1] - t_offset if pieces and pieces[-1][0] == s else 0.0
        records.append(SegmentRecord(spec.level, tuple(spec.independent), t_offset, t_offset + end_time))
        if run.bad is not None:
            if stop_here is not None:
                stop = Stop(SINGULAR, float(stop_here[1] + t_offset), stop_here[2], stop_here[3], matrix_name(spec.level, structure), s)
            else:
                at = max(last, 0)
                stop = Stop(run.reason, float(run.t[run.bad] + t_offset), run.q[at].copy(),
                            float(run.S[run.bad]) if np.isfinite(run.S[run.bad]) else 0.0, matrix_name(spec.level, structure), s)
            break
        q, qdot = pieces[-1][2][-1], pieces[-1][3][-1]
        t_offset += spec.duration
    return _assemble(backend, p, pieces, tuple(records), stop, scenario_hash)


#: output points interpolated at a time: a block's gathered coefficients stay in cache
_HERMITE_BLOCK = 1024


def _hermite(t_nodes, y, ydot, t):
    """Cubic Hermite interpolation of y (rows at t_nodes) with slopes ydot, at sorted times t.

    Each interval's cubic is turned into power coefficients once and evaluated by Horner's
    rule (a plan interpolates 12,001 points of 9 columns), block by block of times; the work
    is laid out by column, (columns, times), so every array operation runs along the times.
    """
    h = np.diff(t_nodes)
    y, ydot = y.T, ydot.T
    rise = y[:, 1:] - y[:, :-1]
    slope_a, slope_b = h * ydot[:, :-1], h * ydot[:, 1:]
    cubic = np.stack([y[:, :-1], slope_a, 3 * rise - 2 * slope_a - slope_b, slope_a + slope_b - 2 * rise])
    interval = _interval_of(t_nodes, t)
    out = np.empty((len(t), y.shape[0]))
    for start in range(0, len(t), _HERMITE_BLOCK):
        times, k = t[start : start + _HERMITE_BLOCK], interval[start : start + _HERMITE_BLOCK]
        out[start : start + len(k)] = _horner(np.take(cubic, k, axis=2), (times - t_nodes[k]) / h[k]).T
    return out


def _horner(c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """c[0] + s (c[1] + s (c[2] + s c[3])), the same operations in the same order, in place."""
    out = c[3] * s
    for power in (2, 1, 0):
        out += c[power]
        if power:
            out *= s
    return out


def _interval_of(t_nodes: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index of the interval [t_nodes[k], t_nodes[k + 1]) holding each of the sorted times t
    (the first or last interval for times outside them)."""
    return np.clip(_sorted_search(t_nodes, t, "right") - 1, 0, len(t_nodes) - 2)


def _sorted_search(a: np.ndarray, v: np.ndarray, side: str) -> np.ndarray:
    """``np.searchsorted(a, v, side)`` for sorted v: the few entries of a are located among the
    many of v (a plan's output times are ten times its steps), and the counts spread back."""
    starts = np.searchsorted(v, a, side="left" if side == "right" else "right")
    return np.repeat(np.arange(len(a) + 1), np.diff(starts, prepend=0, append=len(v)))


def _rows_not_finite(x: np.ndarray) -> np.ndarray | bool:
    """Which rows of x hold a NaN or infinity (False for all when none does, the usual case,
    without the row-by-row reduction)."""
    return False if np.isfinite(x).all() else ~np.all(np.isfinite(x), axis=1)


def _dense_output(backend, spec, inputs: Inputs, constants, p, run: _Run, base_steps: int):
    """The segment on its output grid, from the integration steps.

    Configurations between steps come from the cubic Hermite interpolant of the steps' states
    and rates (error h^4 |q^(4)| / 384, below 1e-11 rad at the default step on these slow
    plans); the rates there are the planner's own rate function at those configurations, so
    every output point is reactionless to rounding and S is checked on the output grid too;
    accelerations are second-order differences of those rates. Returns (piece, stop) where
    stop, if S fell below the threshold at an output point, is (step index, time, q, S).
    """
    last = run.bad - 1 if run.bad is not None else len(run.t) - 1
    if last < 0:
        return None, None
    grid = spec.duration * np.arange(base_steps + 1) / base_steps
    t_end = run.t[last]
    t_out = grid[grid <= t_end + 1e-12 * spec.duration]
    if t_out[-1] < t_end - 1e-12 * spec.duration:
        t_out = np.append(t_out, t_end)
    if last == 0:
        t_out, q_out = run.t[:1], run.q[:1]
    else:
        q_out = _hermite(run.t[: last + 1], run.q[: last + 1], run.qdot[: last + 1], t_out)
    names = backend[f"{spec.level}_output"].name_out()
    seen = dict(zip(names, map_columns(backend, f"{spec.level}_output", q_out.T,
                                       inputs(t_out).T, np.concatenate([constants, p]))))
    qdot_out, S_out = seen.pop("qdot").T, seen.pop("S").ravel()
    step_of = np.clip(_sorted_search(run.t, t_out, "left"), 0, len(run.t) - 1)
    err_out = run.err[step_of]
    stop = None
    below = np.flatnonzero(~np.isfinite(S_out) | (S_out <= run.threshold) | _rows_not_finite(qdot_out))
    if len(below):
        cut = int(below[0])
        stop = (int(step_of[cut]), float(t_out[cut]), q_out[max(cut - 1, 0)].copy(),
                float(S_out[cut]) if np.isfinite(S_out[cut]) else 0.0)
        if cut == 0:
            return None, stop
        t_out, q_out, qdot_out, S_out, err_out = t_out[:cut], q_out[:cut], qdot_out[:cut], S_out[:cut], err_out[:cut]
        seen = {k: v[:, : cut * (v.shape[1] // len(step_of))] for k, v in seen.items()}
    if len(t_out) > 1:
        qddot_out = _gradient(qdot_out, t_out)
    else:
        qddot_out = np.zeros_like(qdot_out)
    return (t_out, q_out, qdot_out, S_out, err_out, qddot_out, seen), stop


def _gradient(f: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``np.gradient(f, t, axis=0, edge_order=2)`` (edge order 1 for two rows) to the bit.

    On unevenly spaced t, NumPy's own second-order formulas, evaluated into one array rather
    than through five temporaries of f's size (a plan differentiates 12,001 rows); NumPy itself
    for evenly spaced t, which it treats apart, and for fewer than three rows.
    """
    dx = np.diff(t)
    if len(t) < 3 or (dx == dx[0]).all():
        return np.gradient(f, t, axis=0, edge_order=2 if len(t) > 2 else 1)
    out = np.empty_like(f)
    dx1, dx2 = dx[:-1, None], dx[1:, None]
    inner, term = out[1:-1], np.empty_like(f[1:-1])
    np.multiply(-(dx2) / (dx1 * (dx1 + dx2)), f[:-2], out=inner)
    np.multiply((dx2 - dx1) / (dx1 * dx2), f[1:-1], out=term)
    inner += term
    np.multiply(dx1 / (dx2 * (dx1 + dx2)), f[2:], out=term)
    inner += term
    dx1, dx2 = dx[0], dx[1]
    out[0] = (-(2.0 * dx1 + dx2) / (dx1 * (dx1 + dx2))) * f[0] + ((dx1 + dx2) / (dx1 * dx2)) * f[1] \
        + (-dx1 / (dx2 * (dx1 + dx2))) * f[2]
    dx1, dx2 = dx[-2], dx[-1]
    out[-1] = (dx2 / (dx1 * (dx1 + dx2))) * f[-3] + (-(dx2 + dx1) / (dx1 * dx2)) * f[-2] \
        + ((2.0 * dx2 + dx1) / (dx2 * (dx1 + dx2))) * f[-1]
    return out


def _joined(parts: list[np.ndarray]) -> np.ndarray:
    """The parts stacked row after row; a single part as it is (most plans have one segment)."""
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _assemble(backend, p, pieces, records, stop, scenario_hash) -> Plan:
    if not pieces:
        raise PlanError(f"the plan stopped before its first step: {stop.describe() if stop else 'no points'}")
    t, q, qdot, S, err, qddot = (_joined([piece[i] for piece in pieces]) for i in range(1, 7))
    segment = np.concatenate([np.full(len(piece[1]), piece[0]) for piece in pieces])
    # the observations by point, (M, rows): the C-order form of the maps' outputs, joined
    # without a transposing copy
    out = {k: _joined([piece[7][k].T for piece in pieces]) for k in pieces[0][7]}
    return Plan(
        t=t, q=q, qdot=qdot, qddot=qddot,
        x_h=out["x_h"], xdot_h=out["xdot_h"],
        S=S, S_J_g=out["S_J_g"].ravel(), S_J_g_arms=out["S_J_g_arms"],
        segment=segment, residual=norms(out["residual"], axis=1), error=err,
        segments=records, status=stop.reason if stop else OK, stop=stop,
        backend=backend.kind, scenario_hash=scenario_hash, arm_links=arm_links(backend.structure),
        base_dof=kinematics_of(backend.structure).BASE_CONFIGURATION_DOF,
    )
