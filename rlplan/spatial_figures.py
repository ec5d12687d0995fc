"""Figures of a spatial (3-D) plan and its simulation: a robot with serial arms on a floating
base capturing a tumbling box.

The counterpart of ``rlplan.figures`` (same conventions: every plot function draws into ``ax``
when given, else into a new Agg ``Figure`` without pyplot, and returns the Figure; SI units in
the axis labels). The planar plots that are already right in 3-D are reused as they are
(``plot_torques`` with the structure, ``plot_singularity``); the base rate and the momentum
have 3-D versions here, since the planar ones read the planar columns of v and h.

Layouts (``rlplan.spatial``): q = [r_b (3), quat_b [x, y, z, w] (4), phi (n)], v = [v_b, omega_b,
phi_dot], h = [P (3), L (3)], and x_h holds ``spatial.POSE_DIM`` = 12 entries per arm: the
end-effector position, then its rotation matrix column by column, the layout of
``Tumbling.capture_target``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from . import spatial
from .backend import Backend
from .capture import pose_errors, spatial_velocities
from .figures import (
    ARM_COLORS,
    DPI,
    _arm_columns,
    _chain_points,
    _new_axes,
    _save_atomic,
    plot_singularity,
    plot_torques,
)
from .plan import Plan, norms
from .scenario import SpatialScenario
from .simulator import Simulation
from .tumbling import Tumbling, TumblingObject, rotation, tumble

#: edge lengths (m) of the base box when the robot description gives none: the shipped 2 m cube
DEFAULT_BASE_SIZE = (2.0, 2.0, 2.0)
#: colours of a frame's x, y, z axes (the usual RGB convention)
FRAME_COLORS = ("tab:red", "tab:green", "tab:blue")
POSITION_DIM = spatial.LINEAR_DIM
POSE_DIM = spatial.POSE_DIM
#: corner pairs of a box's 12 edges; corner i has the sign pattern of its bits (x, y, z)
BOX_EDGES = tuple((i, i | bit) for i in range(8) for bit in (1, 2, 4) if not i & bit)


# ---------------------------------------------------------------- pure helpers

def uniform_box_size(mass: float, inertia) -> tuple[np.ndarray, np.ndarray]:
    """The uniform box of ``mass`` (kg) with the ``inertia`` (kg m^2, about its CoM, body frame).

    Returns (edge lengths (3,) in m, axes (3, 3)): column j of ``axes`` is the body-frame
    direction of edge j. For a box I_xx = m/12 (b^2 + c^2) and cyclically, so
    a^2 = 6/m (I_yy + I_zz - I_xx) etc. with the principal moments. A diagonal inertia keeps the
    body axes in their order (an eigen-decomposition would sort them by moment).
    """
    inertia = np.asarray(inertia, dtype=float)
    if not (np.isfinite(mass) and mass > 0):
        raise ValueError(f"mass must be positive, got {mass!r}")
    if np.count_nonzero(inertia - np.diag(np.diag(inertia))) == 0:
        moments, axes = np.diag(inertia).copy(), np.eye(3)
    else:
        moments, axes = np.linalg.eigh(inertia)
    squares = 6.0 / mass * (moments.sum() - 2.0 * moments)
    # a flat plate meets the triangle inequality with equality: allow its rounding
    if np.any(squares < -1e-12 * moments.sum()):
        raise ValueError(f"principal moments {moments.tolist()} violate the triangle inequality: no box has them")
    return np.sqrt(np.clip(squares, 0.0, None)), axes


def box_corners(center, axes, size) -> np.ndarray:
    """The 8 corners (8, 3) of a box centred at ``center`` with edge j of length size[j] along
    column j of ``axes``; corner i has the signs of its bits (bit 0: x, bit 1: y, bit 2: z)."""
    signs = np.array([[1.0 if i & bit else -1.0 for bit in (1, 2, 4)] for i in range(8)])
    return np.asarray(center, dtype=float) + (signs * (np.asarray(size, dtype=float) / 2)) @ np.asarray(axes, dtype=float).T


def box_segments(corners: np.ndarray) -> np.ndarray:
    """The 12 edges (12, 2, 3) of a box from its ``box_corners``."""
    return np.array([[corners[i], corners[j]] for i, j in BOX_EDGES])


def grapple_targets(tumbling: Tumbling, times: np.ndarray) -> np.ndarray:
    """(M, 12 k): every grapple frame's pose at each time, in the x_h layout."""
    return np.array([tumbling.capture_target(float(t))[0] for t in times])


def base_angular_velocity(q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
    """(M, 3) world-frame omega_b of a plan's rows: a plan keeps the quaternion's rate, not v."""
    return spatial_velocities(np.atleast_2d(q), np.atleast_2d(qdot))[:, 3:6]


def base_size(base) -> tuple[float, float, float]:
    """The base's edge lengths (m): its ``size`` when described, else DEFAULT_BASE_SIZE."""
    size = getattr(base, "size", None)
    return DEFAULT_BASE_SIZE if size is None else tuple(float(x) for x in size)


def object_box(obj: TumblingObject) -> tuple[np.ndarray, np.ndarray]:
    """(edge lengths, body-frame axes) of the object: its ``size`` along its body axes when
    described, else the uniform box of its mass and inertia."""
    size = getattr(obj, "size", None)
    if size is not None:
        return np.asarray(size, dtype=float), np.eye(3)
    return uniform_box_size(obj.mass, obj.inertia)


def _n_arms(x_h: np.ndarray) -> int:
    return x_h.shape[1] // POSE_DIM


def _capture_time(scenario: SpatialScenario, capture_time: float | None) -> float:
    return float(scenario.capture_time if capture_time is None else capture_time)


def _tumbling_for(plan: Plan, scenario: SpatialScenario, capture_time: float, tumbling: Tumbling | None) -> Tumbling:
    """``tumbling``, checked to cover the plan and the capture, or the object's motion over both."""
    horizon = max(float(plan.t[-1]), capture_time)
    if tumbling is None:
        return tumble(scenario.object, horizon)
    if tumbling.horizon < horizon * (1 - 1e-15):
        raise ValueError(f"the tumbling motion ends at {tumbling.horizon:g} s, before {horizon:g} s")
    return tumbling


def _two_panels(ax, figsize=(6.4, 5.0)):
    """(figure, top axes, bottom axes): two stacked axes sharing time, or ``ax`` and its twin."""
    if ax is not None:
        return ax.figure, ax, ax.twinx()
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    top, bottom = fig.subplots(2, 1, sharex=True)
    return fig, top, bottom


def _plot_box(ax, corners: np.ndarray, gid: str, **style):
    """A wireframe box as one 3-D line, its 12 edges separated by NaN (breaks in the line)."""
    segments = box_segments(corners)
    gaps = np.full((len(segments), 1, 3), np.nan)
    xyz = np.concatenate([segments, gaps], axis=1).reshape(-1, 3)[:-1]
    return ax.plot(xyz[:, 0], xyz[:, 1], xyz[:, 2], gid=gid, **style)[0]


def _set_equal_3d(ax, points: np.ndarray, margin: float = 0.05) -> None:
    """One length scale on all three axes: a cube of limits around ``points`` (N, 3), a cubic box."""
    lo, hi = np.nanmin(points, axis=0), np.nanmax(points, axis=0)
    center, half = (lo + hi) / 2, (1 + margin) * max(float(np.max(hi - lo)), 1e-9) / 2
    ax.set_xlim(center[0] - half, center[0] + half)
    ax.set_ylim(center[1] - half, center[1] + half)
    ax.set_zlim(center[2] - half, center[2] + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))


def _snapshot_rows(n_rows: int, snapshots: int) -> np.ndarray:
    if snapshots < 2:
        raise ValueError(f"snapshots must be at least 2 (the start and the end), got {snapshots!r}")
    return np.unique(np.linspace(0, n_rows - 1, snapshots).round().astype(int))


# ---------------------------------------------------------------- plot functions

def plot_capture_3d(plan: Plan, scenario: SpatialScenario, backend: Backend, snapshots: int = 4, ax=None, *,
                    capture_time: float | None = None, tumbling: Tumbling | None = None) -> Figure:
    """3-D view of the capture: the end-effector paths, robot snapshots (arms and base box) from
    the start to the end of the plan, the object box and its grapple frames at the capture time
    (``capture_time`` s, default the scenario's), on equally scaled axes.

    ``ax`` must be a 3-D axes (``projection="3d"``); ``tumbling`` (else integrated here) is the
    object's motion covering the plan and the capture.
    """
    if ax is not None and getattr(ax, "name", "") != "3d":
        raise ValueError("ax must be a 3-D axes (add_subplot(projection='3d'))")
    fig, ax = _new_axes(ax, figsize=(7.0, 7.0), projection="3d")
    t_c = _capture_time(scenario, capture_time)
    motion = _tumbling_for(plan, scenario, t_c, tumbling)
    structure = backend.structure
    n_arms = len(structure)
    p = scenario.robot.parameters()
    columns = _arm_columns(structure)
    drawn = [plan.x_h[:, POSE_DIM * a : POSE_DIM * a + POSITION_DIM] for a in range(n_arms)]

    rows = _snapshot_rows(len(plan.t), snapshots)
    size = base_size(scenario.robot.base)
    for j, row in enumerate(rows):
        shade = 0.25 + 0.75 * (j + 1) / len(rows)  # later snapshots darker, as in the planar paths
        q = plan.q[row]
        corners = box_corners(q[0:3], rotation(q[3:7]), size)
        _plot_box(ax, corners, "base", color="0.2", alpha=shade, linewidth=1.0)
        points = _chain_points(backend, p, q)
        for a in range(n_arms):
            xyz = points[:, columns[a]]
            ax.plot(xyz[0], xyz[1], xyz[2], "-o", color=ARM_COLORS[a % len(ARM_COLORS)], alpha=shade, linewidth=1.2,
                    markersize=3, gid=f"arm{a + 1}-snapshot")
        drawn += [corners, points.T]

    edges, axes = object_box(scenario.object)
    R_c = motion.rotation(t_c)
    corners = box_corners(motion.center(t_c), R_c @ axes, edges)
    _plot_box(ax, corners, "object", color="0.45", linewidth=1.2, label=f"object at t = {t_c:g} s")
    drawn.append(corners)
    arrow = 0.25 * float(np.max(edges))
    for k, grapple in enumerate(scenario.object.grapple):
        origin, R_g = motion.grapple_pose(k, t_c)
        tips = origin + arrow * R_g.T  # row i: the tip of axis i
        ax.quiver(*np.repeat(origin[:, None], 3, axis=1), *(arrow * R_g), colors=FRAME_COLORS, arrow_length_ratio=0.3,
                  linewidth=1.5, gid=f"grapple-{grapple.name}")
        ax.text(*origin, f" {grapple.name}", fontsize=8, gid=f"grapple-{grapple.name}-label")
        drawn += [origin[None], tips]

    for a in range(n_arms):
        xyz = plan.x_h[:, POSE_DIM * a : POSE_DIM * a + POSITION_DIM]
        color = ARM_COLORS[a % len(ARM_COLORS)]
        ax.plot(xyz[:, 0], xyz[:, 1], xyz[:, 2], "-", color=color, linewidth=2.0, gid=f"ee{a + 1}-path",
                label=f"end-effector {a + 1}")
        ax.plot(*xyz[:1].T, "o", color=color, markerfacecolor="white", gid=f"ee{a + 1}-start")
        ax.plot(*xyz[-1:].T, "s", color=color, gid=f"ee{a + 1}-end")

    _set_equal_3d(ax, np.vstack(drawn))
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.set_zlabel("Z (m)")
    ax.legend(loc="upper left", fontsize=8)
    if plan.stop is not None:
        ax.text2D(0.02, 0.02, f"stopped: {plan.stop.describe()}", transform=ax.transAxes, fontsize=7)
    return fig


def plot_capture_errors(plan: Plan, scenario: SpatialScenario, ax=None, *, capture_time: float | None = None,
                        tumbling: Tumbling | None = None) -> Figure:
    """Position (m) and orientation (rad) error of each end-effector against its moving grapple
    frame (arm k to frame k) over the plan, log scale, the capture time marked.

    Without ``ax``: two stacked axes; with it, the orientation on a twin axis.
    """
    n_arms = _n_arms(plan.x_h)
    if n_arms != len(scenario.object.grapple):
        raise ValueError(f"the plan has {n_arms} end-effectors, the object {len(scenario.object.grapple)} grapple frames")
    t_c = _capture_time(scenario, capture_time)
    motion = _tumbling_for(plan, scenario, t_c, tumbling)
    position, angle = pose_errors(plan.x_h, grapple_targets(motion, plan.t))
    fig, ax_pos, ax_ang = _two_panels(ax)
    for a in range(n_arms):
        color = ARM_COLORS[a % len(ARM_COLORS)]
        ax_pos.plot(plan.t, position[:, a], "-", color=color, gid=f"ee{a + 1}-position-error",
                    label=f"end-effector {a + 1}")
        ax_ang.plot(plan.t, angle[:, a], "--" if ax is not None else "-", color=color,
                    gid=f"ee{a + 1}-orientation-error", label=f"end-effector {a + 1}")
    for panel in (ax_pos, ax_ang):
        panel.axvline(t_c, color="0.3", linestyle="--", linewidth=1.0, gid="capture", label=f"capture, t = {t_c:g} s")
        panel.set_yscale("log")
        panel.grid(True, which="both", alpha=0.3)
    ax_pos.set_ylabel("position error (m)")
    ax_ang.set_ylabel("orientation error (rad)")
    (ax_pos if ax is not None else ax_ang).set_xlabel("time (s)")
    ax_pos.legend(loc="best", fontsize=8)
    return fig


def plot_base_angular_speed(sim: Simulation, plan: Plan | None = None, ax=None) -> Figure:
    """|omega_b| (rad/s) of the simulation against time, and the plan's when given."""
    fig, ax = _new_axes(ax)
    lin = spatial.LINEAR_DIM
    ax.plot(sim.t, norms(sim.v[:, lin : spatial.BASE_DOF], axis=1), color="k", linewidth=1.2, gid="omega-sim",
            label=f"simulation ({sim.law})")
    if plan is not None:
        ax.plot(plan.t, norms(base_angular_velocity(plan.q, plan.qdot), axis=1), color="tab:orange", linestyle="--",
                linewidth=1.2, gid="omega-plan", label="plan")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(r"base angular speed $|\omega_b|$ (rad/s)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return fig


def plot_spatial_momentum(sim: Simulation, ax=None) -> Figure:
    """Change from t = 0 of the linear momentum (N s) and of the angular momentum about the
    inertial origin (N m s), per world axis. With ``ax``, the angular part on a twin axis."""
    dh = sim.h - sim.h[0]
    fig, ax_lin, ax_ang = _two_panels(ax)
    lin = spatial.LINEAR_DIM
    for i, axis in enumerate("xyz"):
        color = FRAME_COLORS[i]
        ax_lin.plot(sim.t, dh[:, i], "-", color=color, gid=f"dP{axis}", label=rf"$\Delta P_{axis}$")
        ax_ang.plot(sim.t, dh[:, lin + i], "--" if ax is not None else "-", color=color, gid=f"dL{axis}",
                    label=rf"$\Delta L_{axis}$")
    ax_lin.set_ylabel(r"$\Delta P$ (N s)")
    ax_ang.set_ylabel(r"$\Delta L$ (N m s)")
    (ax_lin if ax is not None else ax_ang).set_xlabel("time (s)")
    for panel in (ax_lin, ax_ang):
        panel.grid(True, alpha=0.3)
        panel.legend(loc="upper right", fontsize=8)
    return fig


# ---------------------------------------------------------------- the set of files

def spatial_drawers(plan: Plan, simulation: Simulation, scenario: SpatialScenario, backend: Backend, *,
                    capture_time: float | None = None) -> dict[str, Callable[[], Figure]]:
    """Name -> a function drawing that figure, in the order of ``spatial_figures``; the
    object's motion is integrated once for the figures that need it."""
    t_c = _capture_time(scenario, capture_time)
    motion = _tumbling_for(plan, scenario, t_c, None)
    structure = backend.structure
    drawers: dict[str, Callable[[], Figure]] = {
        "capture_3d": lambda: plot_capture_3d(plan, scenario, backend, capture_time=t_c, tumbling=motion),
        "base_rate": lambda: plot_base_angular_speed(simulation, plan),
        "momentum": lambda: plot_spatial_momentum(simulation),
    }
    for a in range(len(structure)):
        drawers[f"torques_arm{a + 1}"] = lambda a=a: plot_torques(simulation, arm=a, structure=structure)
    drawers["singularity"] = lambda: plot_singularity(plan)
    drawers["capture_errors"] = lambda: plot_capture_errors(plan, scenario, capture_time=t_c, tumbling=motion)
    return drawers


def spatial_figures(plan: Plan, simulation: Simulation, scenario: SpatialScenario, backend: Backend,
                    out_dir: str | Path, *, capture_time: float | None = None, dpi: int = DPI,
                    names: Sequence[str] | None = None) -> dict[str, Path]:
    """Write the figures of a spatial plan and its simulation as ``<name>.png`` in ``out_dir``.

    The names: capture_3d, base_rate, momentum, torques_arm1, torques_arm2 (one per arm),
    singularity, capture_errors (``names`` picks some). Every figure is drawn before any file is
    written, so a failing plot writes nothing; each file is written atomically (a temporary file
    and a rename), so none is ever half-written. Returns name -> written path, in order.
    """
    drawers = spatial_drawers(plan, simulation, scenario, backend, capture_time=capture_time)
    chosen = list(drawers) if names is None else list(names)
    unknown = [name for name in chosen if name not in drawers]
    if unknown:
        raise ValueError(f"unknown figure names {unknown}; choose from {list(drawers)}")
    drawn = {name: drawers[name]() for name in chosen}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = {}
    for name, fig in drawn.items():
        path = out / f"{name}.png"
        _save_atomic(fig, path, dpi)
        written[name] = path
    return written
