"""The paper's figures: end-effector paths with robot snapshots, base rate, end-effector
velocities, momenta, singularity indices and joint torques, plus an animation of a plan.

Every plot function draws into ``ax`` when given, else into a new ``matplotlib.figure.Figure``
(never pyplot, so no global state), and returns the Figure. Units are SI and written in the
axis labels. ``PAPER_FIGURES`` lists the paper's figures 2-22 and ``paper_figures`` writes them.
"""

from __future__ import annotations

import io
import logging
import os
import secrets
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from . import planar as kin
from .backend import Backend, load_backend
from .collision import Clearances, clearances
from .errors import ScenarioError
from .pipeline import CaseRun, run_case
from .plan import Plan
from .results import atomic_write_bytes
from .scenario import Scenario
from .simulator import Simulation

log = logging.getLogger(__name__)

#: the paper's five cases, in the order of its sections
PAPER_CASES = ("III-B", "III-C", "IV-A", "IV-B", "IV-C")
#: resolution of the written PNG files (dots per inch)
DPI = 110
ARM_COLORS = ("tab:blue", "tab:red", "tab:green", "tab:purple")


# ---------------------------------------------------------------- helpers

def _new_axes(ax, figsize=(6.4, 4.2), projection: str | None = None):
    """``ax`` and its figure, or a new Figure (Agg canvas, no pyplot) with one axes
    (``projection="3d"``: a 3-D one)."""
    if ax is not None:
        return ax.figure, ax
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(projection=projection)


def _n_arms(x_h: np.ndarray) -> int:
    return x_h.shape[1] // kin.TASK_DIM


def _arm_columns(structure: Sequence[int]) -> list[slice]:
    """Columns of ``chain_points`` per arm: mount, joints and tip (links + 1 points)."""
    out, start = [], 0
    for n in structure:
        out.append(slice(start, start + n + 1))
        start += n + 1
    return out


def _joint_slices(n_joints: int, n_arms: int, structure: Sequence[int] | None) -> list[slice]:
    if structure is None:
        if n_joints % n_arms:
            raise ValueError(f"cannot split {n_joints} joints evenly over {n_arms} arms; pass structure")
        structure = (n_joints // n_arms,) * n_arms
    out, start = [], 0
    for n in structure:
        out.append(slice(start, start + n))
        start += n
    return out


def _base_corners(q: np.ndarray, size: Sequence[float]) -> np.ndarray:
    """4 x 2 corners of the base rectangle centred at (q[0], q[1]), rotated by q[2]."""
    w, h = size[0] / 2, size[1] / 2
    c, s = np.cos(q[2]), np.sin(q[2])
    local = np.array([(w, h), (-w, h), (-w, -h), (w, -h)])
    return q[:2] + local @ np.array([[c, s], [-s, c]])


def _chain_points(backend: Backend, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """2 x (links + arms) points of the arms at configuration ``q``."""
    return np.asarray(backend["chain_points"](q=q, p=p)["points"], dtype=float)


def _mark_segments(ax, plan: Plan) -> None:
    """Dotted vertical lines at the boundaries between a plan's segments."""
    for record in plan.segments[1:]:
        ax.axvline(record.t0, color="0.6", linestyle=":", linewidth=1.0, gid="segment-boundary")


def _draw_object(ax, scenario: Scenario) -> None:
    obj = scenario.object
    if obj is None:
        return
    ax.add_patch(Circle(obj.center, obj.radius, facecolor="0.85", edgecolor="0.3", zorder=0, gid="object",
                        label="object"))
    g = np.asarray(obj.grapple, dtype=float)
    ax.plot(g[:, 0], g[:, 1], "kx", markersize=8, mew=2, zorder=5, gid="grapple", label="grapple points (at capture)")


# ---------------------------------------------------------------- plot functions

def _mark_stages(ax, plan: Plan, scenario: Scenario, arms: Sequence[int]) -> None:
    """The hands where the plan passes its via points (eq 16: fig 12's at 60 s) and where it
    changes segment (fig 19's Table III stages at 40 and 80 s), on its own path."""
    marks = [("via point", "D", record.t0 + via.time) for record, segment in zip(plan.segments, scenario.segments)
             for via in segment.via]
    marks += [("stage change", "^", record.t0) for record in plan.segments[1:]]
    labelled = set()
    for label, marker, time in marks:
        if time > plan.t[-1]:  # a plan that stopped before it
            continue
        for a in arms:
            x = np.interp(time, plan.t, plan.x_h[:, kin.TASK_DIM * a])
            y = np.interp(time, plan.t, plan.x_h[:, kin.TASK_DIM * a + 1])
            ax.plot([x], [y], marker, color="k", markerfacecolor="none", markersize=7, zorder=7,
                    gid=f"ee{a + 1}-{label.replace(' ', '-')}", label=None if label in labelled else label)
            labelled.add(label)


def plot_paths(plan: Plan, scenario: Scenario, backend: Backend, ax=None, snapshots: int = 5,
               arms: Sequence[int] | None = None, checked: Clearances | None = None) -> Figure:
    """Figures 2, 8, 11, 12, 15, 19: end-effector paths in X-Y with robot snapshots and the
    object; ``checked``: the plan's clearances when the caller has them (a CaseRun's), else
    they are computed here."""
    fig, ax = _new_axes(ax, figsize=(6.0, 6.0))
    structure = backend.structure
    n_arms = len(structure)
    chosen = tuple(range(n_arms)) if arms is None else tuple(int(a) for a in arms)
    for a in chosen:
        if not 0 <= a < n_arms:
            raise ValueError(f"arm index {a} out of range: the robot has {n_arms} arms (0-based)")
    p = scenario.robot.parameters()
    _draw_object(ax, scenario)
    columns = _arm_columns(structure)
    rows = np.unique(np.linspace(0, len(plan.t) - 1, snapshots).round().astype(int)) if snapshots > 0 else []
    for j, row in enumerate(rows):
        shade = 0.25 + 0.75 * (j + 1) / len(rows)  # later snapshots darker
        q = plan.q[row]
        ax.add_patch(Polygon(_base_corners(q, scenario.robot.base.size), closed=True, facecolor="none",
                             edgecolor="0.2", alpha=shade, linewidth=1.0, gid="base"))
        points = _chain_points(backend, p, q)
        for a in chosen:
            xy = points[:, columns[a]]
            ax.plot(xy[0], xy[1], "-o", color=ARM_COLORS[a % len(ARM_COLORS)], alpha=shade, linewidth=1.2,
                    markersize=3, gid=f"arm{a + 1}-snapshot")
    if len(rows):  # when the snapshots are, since the figure has no time axis
        times = ", ".join(f"{plan.t[row]:.4g}" for row in rows)
        ax.text(0.02, 0.98, f"robot and base at t = {times} s (lighter: earlier)", transform=ax.transAxes, fontsize=7,
                va="top", gid="snapshot-times")
    for a in chosen:
        x, y = plan.x_h[:, kin.TASK_DIM * a], plan.x_h[:, kin.TASK_DIM * a + 1]
        color = ARM_COLORS[a % len(ARM_COLORS)]
        ax.plot(x, y, "-", color=color, linewidth=2.0, gid=f"ee{a + 1}-path", label=f"end-effector {a + 1}")
        ax.plot(x[:1], y[:1], "o", color=color, markerfacecolor="white", zorder=6, gid=f"ee{a + 1}-start",
                label="start" if a == chosen[0] else None)
        ax.plot(x[-1:], y[-1:], "s", color=color, zorder=6, gid=f"ee{a + 1}-end", label="end" if a == chosen[0] else None)
    _mark_stages(ax, plan, scenario, chosen)
    notes = [] if plan.stop is None else [(f"stopped: {plan.stop.describe()}", "k")]
    # a link through the object is the point of fig 11 (IV-A), and easy to miss in a snapshot
    checked = clearances(plan, scenario, backend) if checked is None else checked
    contacts = [x for x in checked.contacts if any(f"arm{a + 1} " in x.what for a in chosen)]
    if contacts:
        notes.append(("collides: " + "; ".join(f"{x.what} {x.start:.1f}-{x.end:.1f} s, {x.depth * 1e3:.3g} mm deep"
                                               for x in contacts[:2]), "tab:red"))
    for i, (text, color) in enumerate(notes):
        ax.text(0.02, 0.02 + 0.04 * i, text, transform=ax.transAxes, fontsize=7, va="bottom", color=color,
                gid="stop-note" if text.startswith("stopped") else "collision-note")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return fig


def plot_base_rate(sim: Simulation | Plan, ax=None) -> Figure:
    """Figures 3, 10, 14, 21: base angular velocity against time."""
    fig, ax = _new_axes(ax)
    simulated = isinstance(sim, Simulation)
    rates = sim.v if simulated else sim.qdot
    # the plan's own rate is zero to rounding: what a simulation shows is its tracking law's error
    label = f"simulation ({sim.law})" if simulated else "plan"
    ax.plot(sim.t, rates[:, 2], color="k", linewidth=1.2, gid="base-rate", label=label)
    ax.legend(loc="best", fontsize=8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(r"base angular velocity $\omega_b$ (rad/s)")
    ax.grid(True, alpha=0.3)
    return fig


def plot_ee_velocity(sim_or_plan: Simulation | Plan, ax=None) -> Figure:
    """Figures 4, 9, 13, 20: linear velocities v_x, v_y of every end-effector against time."""
    fig, ax = _new_axes(ax)
    data = sim_or_plan
    for a in range(_n_arms(data.xdot_h)):
        color = ARM_COLORS[a % len(ARM_COLORS)]
        ax.plot(data.t, data.xdot_h[:, kin.TASK_DIM * a], "-", color=color, gid=f"ee{a + 1}-vx",
                label=f"$v_{{x{a + 1}}}$")
        ax.plot(data.t, data.xdot_h[:, kin.TASK_DIM * a + 1], "--", color=color, gid=f"ee{a + 1}-vy",
                label=f"$v_{{y{a + 1}}}$")
    if isinstance(data, Plan):
        _mark_segments(ax, data)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("end-effector velocity (m/s)")
    ax.grid(True, alpha=0.3)
    # a simulation's velocities miss the plan's at capture by its tracking error: say which it is
    ax.legend(loc="best", fontsize=8, ncol=2, title="plan" if isinstance(data, Plan) else f"simulation ({data.law})",
              title_fontsize=8)
    return fig


def plot_momentum(sim: Simulation, ax=None) -> Figure:
    """Figure 5: change of the linear and angular momentum from t = 0."""
    dh = sim.h - sim.h[0]
    if ax is None:
        fig = Figure(figsize=(6.4, 5.0), layout="constrained")
        FigureCanvasAgg(fig)
        ax_lin, ax_ang = fig.subplots(2, 1, sharex=True)
    else:
        fig, ax_lin = ax.figure, ax
        ax_ang = ax.twinx()
    ax_lin.plot(sim.t, dh[:, 0], color="tab:blue", gid="dPx", label=r"$\Delta P_x$")
    ax_lin.plot(sim.t, dh[:, 1], color="tab:orange", gid="dPy", label=r"$\Delta P_y$")
    ax_ang.plot(sim.t, dh[:, 2], color="tab:green", gid="dLz", label=r"$\Delta L_z$")
    ax_lin.set_ylabel(r"$\Delta P_x$, $\Delta P_y$ (N s)")
    ax_ang.set_ylabel(r"$\Delta L_z$ (N m s)")
    (ax_ang if ax is None else ax_lin).set_xlabel("time (s)")
    for a in (ax_lin, ax_ang):
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    return fig


#: the matrix whose S (eq 14) a segment of each level watches
LEVEL_MATRIX = {"task": r"\tilde{H}_{bh}^d", "joint": r"\tilde{H}_{bm}^d"}


def _label_levels(ax, plan: Plan) -> None:
    """Each segment's level and the matrix its S is of, at the top of the axes, when the plan
    changes level (fig 22: IV-C's S is of H̃_bh^d on its task-level segments and of H̃_bm^d on
    its joint-level one, and the curve jumps where the matrix changes)."""
    if len({record.level for record in plan.segments}) < 2:
        return
    for i, record in enumerate(plan.segments):
        end = min(record.t1, plan.t[-1])
        if end <= record.t0:
            continue
        ax.text(0.5 * (record.t0 + end), 0.98, f"{record.level}: ${LEVEL_MATRIX[record.level]}$", transform=ax.get_xaxis_transform(),
                ha="center", va="top", fontsize=8, color="0.3", gid=f"level-{i + 1}")


def _singularity_series(plan: Plan, which: str) -> tuple[np.ndarray, str]:
    if which == "S":
        levels = {record.level for record in plan.segments}
        names = ", ".join(f"${LEVEL_MATRIX[level]}$" for level in ("task", "joint") if level in levels) or "active partition"
        return plan.S, f"S({names}) (eq 14)"
    if which == "J_g":
        return plan.S_J_g, f"$S(J_g)$ (m$^{{{2 * plan.S_J_g_arms.shape[1]}}}$)"
    if which.startswith("J_g") and which[3:].isdigit():
        k = int(which[3:])
        if not 1 <= k <= plan.S_J_g_arms.shape[1]:
            raise ValueError(f"{which!r}: the plan has {plan.S_J_g_arms.shape[1]} arms (J_g1 ... J_g{plan.S_J_g_arms.shape[1]})")
        return plan.S_J_g_arms[:, k - 1], f"$S(J_{{g{k}}})$ (m$^2$)"
    raise ValueError(f"which must be 'S', 'J_g' or 'J_g<arm>' (e.g. 'J_g1'), got {which!r}")


def plot_singularity(plan: Plan, ax=None, which: str = "S") -> Figure:
    """Figures 6, 16, 17, 22: a singularity index (eq 14) against time, log scale, the stop marked."""
    values, label = _singularity_series(plan, which)
    fig, ax = _new_axes(ax)
    ax.plot(plan.t, values, color="k", linewidth=1.2, gid=f"S-{which}")
    _mark_segments(ax, plan)
    if which == "S":
        _label_levels(ax, plan)
    if plan.stop is not None:
        stop = plan.stop
        ax.axvline(stop.time, color="tab:red", linestyle="--", linewidth=1.2, gid="stop",
                   label=f"stop: {stop.reason} at t = {stop.time:.2f} s")
        if which == "S" and stop.S > 0:
            ax.plot([stop.time], [stop.S], "o", color="tab:red", gid="stop-value")
        ax.legend(loc="best", fontsize=8)
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(label)
    ax.grid(True, which="both", alpha=0.3)
    return fig


def plot_torques(sim: Simulation, ax=None, arm: int = 0, structure: Sequence[int] | None = None) -> Figure:
    """Figures 7, 18: the joint torques of one arm (0-based ``arm``) against time."""
    slices = _joint_slices(sim.tau.shape[1], _n_arms(sim.x_h), structure)
    if not 0 <= arm < len(slices):
        raise ValueError(f"arm index {arm} out of range: the robot has {len(slices)} arms (0-based)")
    fig, ax = _new_axes(ax)
    joints = slices[arm]
    for j in range(joints.start, joints.stop):
        # the robot's joint number, as in the simulation's CSV (tau8_Nm); beyond the first arm
        # also the arm's own, which a reader of "arm 2" looks for
        own = f" (joint {j - joints.start + 1})" if joints.start else ""
        # a line style each, so that a torque under another (fig 7's τ1 under τ3) still shows
        style = ("-", "--", ":", "-.")[(j - joints.start) % 4]
        ax.plot(sim.t, sim.tau[:, j], style, gid=f"tau{j + 1}", label=rf"$\tau_{{{j + 1}}}${own}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"arm {arm + 1} joint torque (N m)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return fig


# ---------------------------------------------------------------- the paper's figures

@dataclass(frozen=True)
class PaperFigure:
    """One figure of the paper: number, case, plot function, its keyword arguments, title."""

    number: int
    case: str
    function: Callable[..., Figure]
    kwargs: Mapping = field(default_factory=dict)
    title: str = ""

    @property
    def filename(self) -> str:
        return f"fig{self.number:02d}.png"

    def draw(self, run: CaseRun, backend: Backend, ax=None) -> Figure:
        """The figure drawn from ``run`` (paths and singularity from the plan, the rest from the simulation)."""
        kwargs = dict(self.kwargs)
        if self.function is plot_paths:
            fig = plot_paths(run.plan, run.scenario, backend, ax=ax, checked=run.clearances, **kwargs)
        elif self.function is plot_singularity:
            fig = plot_singularity(run.plan, ax=ax, **kwargs)
        else:
            fig = self.function(run.sim, ax=ax, **kwargs)
            if self.function is not plot_momentum:  # its change is of the whole motion
                _mark_plan(fig.axes[0] if ax is None else ax, run.plan)
        fig.suptitle(f"Fig. {self.number}: {self.title}", fontsize=10)
        return fig


def _mark_plan(ax, plan: Plan) -> None:
    """On a simulation's time axis: the plan's segment boundaries (IV-C's stages) and where it
    stopped (III-C at 62.1 s, where fig 7's torques rise)."""
    _mark_segments(ax, plan)
    if plan.stop is not None:
        ax.axvline(plan.stop.time, color="tab:red", linestyle="--", linewidth=1.0, gid="stop")
        # a text, not a legend entry: the plot's own legend (and its title) stays as it is
        ax.text(plan.stop.time, 0.5, f"plan stops: {plan.stop.reason} at {plan.stop.time:.2f} s ", transform=ax.get_xaxis_transform(),
                rotation=90, ha="right", va="center", fontsize=7, color="tab:red", gid="stop-label")


PAPER_FIGURES: tuple[PaperFigure, ...] = (
    PaperFigure(2, "III-B", plot_paths, {}, "III-B end-effector paths"),
    PaperFigure(3, "III-B", plot_base_rate, {}, "III-B base angular velocity"),
    PaperFigure(4, "III-B", plot_ee_velocity, {}, "III-B end-effector velocities"),
    PaperFigure(5, "III-B", plot_momentum, {}, "III-B momentum change"),
    PaperFigure(6, "III-C", plot_singularity, {"which": "S"}, "III-C singularity index S"),
    PaperFigure(7, "III-C", plot_torques, {"arm": 0}, "III-C arm-1 joint torques"),
    PaperFigure(8, "IV-A", plot_paths, {}, "IV-A end-effector paths"),
    PaperFigure(9, "IV-A", plot_ee_velocity, {}, "IV-A end-effector velocities"),
    PaperFigure(10, "IV-A", plot_base_rate, {}, "IV-A base angular velocity"),
    PaperFigure(11, "IV-A", plot_paths, {"arms": (0,), "snapshots": 9}, "IV-A snapshots of arm 1"),
    PaperFigure(12, "IV-B", plot_paths, {}, "IV-B end-effector paths"),
    PaperFigure(13, "IV-B", plot_ee_velocity, {}, "IV-B end-effector velocities"),
    PaperFigure(14, "IV-B", plot_base_rate, {}, "IV-B base angular velocity"),
    PaperFigure(15, "IV-B", plot_paths, {"arms": (0,), "snapshots": 9}, "IV-B snapshots of arm 1"),
    PaperFigure(16, "IV-B", plot_singularity, {"which": "S"}, "IV-B singularity index S"),
    PaperFigure(17, "IV-B", plot_singularity, {"which": "J_g1"}, r"IV-B singularity index $S(J_{g1})$"),
    PaperFigure(18, "IV-B", plot_torques, {"arm": 0}, "IV-B arm-1 joint torques"),
    PaperFigure(19, "IV-C", plot_paths, {}, "IV-C end-effector paths"),
    PaperFigure(20, "IV-C", plot_ee_velocity, {}, "IV-C end-effector velocities"),
    PaperFigure(21, "IV-C", plot_base_rate, {}, "IV-C base angular velocity"),
    PaperFigure(22, "IV-C", plot_singularity, {"which": "S"}, "IV-C singularity index S"),
)


def _temporary_name(path: Path) -> Path:
    """A fresh hidden name next to ``path`` with the same suffix (writers pick the format by it)."""
    return path.with_name(f".{path.stem}.{os.getpid()}.{secrets.token_hex(4)}.tmp{path.suffix}")


def _save_atomic(fig: Figure, path: Path, dpi: int) -> None:
    """Write ``fig`` to ``path`` atomically (rendered in memory, then a temporary file and a rename)."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format=path.suffix.lstrip(".") or "png", dpi=dpi)
    atomic_write_bytes(path, buffer.getvalue())


def paper_figures(out_dir: str | Path, backend_prefer: str = "auto", progress: Callable[[str], None] | None = None,
                  *, backend: Backend | None = None, runs: dict[str, CaseRun] | None = None,
                  figures: Sequence[PaperFigure] = PAPER_FIGURES, dpi: int = DPI) -> list[Path]:
    """Figures 2-22 of the paper as ``figNN.png`` in ``out_dir``; the written paths in order.

    Each case is planned and simulated once. ``backend`` (else ``load_backend(...,
    prefer=backend_prefer)``) evaluates the model; ``runs`` is a cache of CaseRun per case,
    read and filled; ``progress`` is called with a message after each case and file.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs = {} if runs is None else runs
    written = []
    for figure in figures:
        if figure.case not in runs:
            runs[figure.case] = run_case(figure.case, backend, backend_prefer)
            if progress:
                progress(f"planned and simulated case {figure.case}")
        run = runs[figure.case]
        figure_backend = backend or load_backend(run.scenario.robot.structure, prefer=backend_prefer)
        fig = figure.draw(run, figure_backend)
        path = out / figure.filename
        _save_atomic(fig, path, dpi)
        log.info("wrote %s (%s)", path, figure.title)
        if progress:
            progress(f"wrote {path}")
        written.append(path)
    return written


# ---------------------------------------------------------------- animation

def movie_writer(path: Path, fps: int = 20, field: str = "path"):
    """The matplotlib writer of the movie ``path`` names: a .gif (Pillow), or an .mp4 through
    ffmpeg; ScenarioError naming ``field`` for another suffix, or an .mp4 without ffmpeg."""
    from matplotlib import animation  # local: only animations need it

    suffix = Path(path).suffix.lower()
    if suffix == ".gif":
        return animation.PillowWriter(fps=fps)
    if suffix != ".mp4":
        raise ScenarioError(field, f"must name a .gif or an .mp4 file, got {str(path)!r}")
    if not animation.writers.is_available("ffmpeg"):
        raise ScenarioError(field, f"an .mp4 needs ffmpeg, which is not installed: name a .gif instead of {str(path)!r}")
    return animation.FFMpegWriter(fps=fps)


def _capture_time(scenario: Scenario) -> float:
    """When the hands reach the grapple points: the end of the last segment with ``capture``
    (where the object's grapple points are as the scenario gives them), else the plan's end."""
    ends = np.cumsum([segment.duration for segment in scenario.segments])
    tables = scenario.resolved.get("segments", [])
    captures = [end for end, table in zip(ends, tables) if isinstance(table, dict) and table.get("capture")]
    return float(captures[-1] if captures else scenario.duration)


def animate_plan(plan: Plan, scenario: Scenario, backend: Backend, path: str | Path, fps: int = 20,
                 frames: int = 120, dpi: int = 80) -> Path:
    """An animation of the robot following ``plan`` (the motion behind the paper's snapshot figures).

    A GIF or, through ffmpeg, an MP4, as the suffix of ``path`` says (``movie_writer``); the file
    is written through a temporary file and a rename. Returns the written path.
    """
    from matplotlib import animation  # local: only animations need it

    out = Path(path)
    writer = movie_writer(out, fps)
    out.parent.mkdir(parents=True, exist_ok=True)

    structure = backend.structure
    columns = _arm_columns(structure)
    p = scenario.robot.parameters()
    rows = np.unique(np.linspace(0, len(plan.t) - 1, max(int(frames), 1)).round().astype(int))

    fig, ax = _new_axes(None, figsize=(5.5, 5.5))
    _draw_object(ax, scenario)
    # the extent of the whole motion, so the view stays still
    corners = np.vstack([_base_corners(plan.q[r], scenario.robot.base.size) for r in rows])
    points = [_chain_points(backend, p, plan.q[r]) for r in rows]
    allxy = np.vstack([corners] + [pts.T for pts in points])
    if scenario.object is not None:
        c, r = np.asarray(scenario.object.center), scenario.object.radius
        allxy = np.vstack([allxy, c - r, c + r])
    lo, hi = allxy.min(axis=0) - 0.3, allxy.max(axis=0) + 0.3
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.grid(True, alpha=0.3)

    n_arms = len(structure)
    for a in range(n_arms):  # the full paths, faint
        ax.plot(plan.x_h[:, 3 * a], plan.x_h[:, 3 * a + 1], color=ARM_COLORS[a % len(ARM_COLORS)], alpha=0.25)
    base = Polygon(corners[:4], closed=True, facecolor="0.9", edgecolor="0.2")
    ax.add_patch(base)
    arm_lines = [ax.plot([], [], "-o", color=ARM_COLORS[a % len(ARM_COLORS)], linewidth=2, markersize=4)[0]
                 for a in range(n_arms)]
    trails = [ax.plot([], [], color=ARM_COLORS[a % len(ARM_COLORS)], linewidth=1.5)[0] for a in range(n_arms)]
    clock = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top")
    # the grapple points move with the spinning object, to where the x marks them at capture
    moving = (scenario.object.grapple_positions(plan.t[rows], _capture_time(scenario)) if scenario.object is not None
              else np.zeros((len(rows), 0, 2)))
    grapples = ax.plot([], [], "o", color="k", markersize=5, zorder=6, gid="grapple-now")[0]

    def update(frame: int):
        row = rows[frame]
        base.set_xy(corners[4 * frame : 4 * frame + 4])
        for a in range(n_arms):
            xy = points[frame][:, columns[a]]
            arm_lines[a].set_data(xy[0], xy[1])
            trails[a].set_data(plan.x_h[: row + 1, 3 * a], plan.x_h[: row + 1, 3 * a + 1])
        clock.set_text(f"t = {plan.t[row]:6.1f} s")
        grapples.set_data(moving[frame, :, 0], moving[frame, :, 1])
        return [base, clock, grapples, *arm_lines, *trails]

    movie = animation.FuncAnimation(fig, update, frames=len(rows), interval=1000 / fps, blit=False, repeat=False)
    temp = _temporary_name(out)
    try:
        movie.save(str(temp), writer=writer, dpi=dpi)
        os.replace(temp, out)
    except BaseException:
        temp.unlink(missing_ok=True)
        raise
    log.info("wrote %s (%d frames)", out, len(rows))
    return out
