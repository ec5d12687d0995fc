"""The spatial figures: the 3-D capture view, the capture errors, |omega_b|, the momentum, the
reused planar plots, and the set of PNG files, on one short joint-level plan of the shipped
two-arm spatial robot (in-process CasADi spatial_backend: compiling the 7+7 robot takes minutes)."""

from __future__ import annotations

import dataclasses

import matplotlib

matplotlib.use("Agg")

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from test_spatial_planning import joint_segment  # noqa: E402

from rlplan import spatial  # noqa: E402
from rlplan import spatial_figures as sf  # noqa: E402
from rlplan.planner import PlannerOptions, plan_segments  # noqa: E402
from rlplan.rotations import quaternion_rate_world  # noqa: E402
from rlplan.scenario import load_spatial_scenario  # noqa: E402
from rlplan.simulator import SimulationOptions, simulate_plan  # noqa: E402
from rlplan.tumbling import rotation, tumble  # noqa: E402

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
DURATION = 5.0  # s, the plan
CAPTURE = 2.5  # s, a capture time inside the plan (row 50 at dt = 0.05 s)
EXPECTED = ["capture_3d", "base_rate", "momentum", "torques_arm1", "torques_arm2", "singularity", "capture_errors"]


@pytest.fixture(scope="module")
def plan(spatial_backend, shipped):
    plan = plan_segments(spatial_backend, shipped.robot.parameters(), shipped.q0, (joint_segment(spatial_backend, shipped, DURATION),),
                         PlannerOptions(dt=0.05), scenario_hash=shipped.hash)
    assert plan.ok and plan.q.shape == (101, 21)
    return plan


@pytest.fixture(scope="module")
def sim(spatial_backend, shipped, plan):
    return simulate_plan(spatial_backend, shipped.robot.parameters(), plan, SimulationOptions(law="computed_torque"))


@pytest.fixture(scope="module")
def motion(shipped):
    return tumble(shipped.object, DURATION)


def _lines(fig: Figure, gid: str) -> list:
    return [line for ax in fig.axes for line in ax.get_lines() if line.get_gid() == gid]


def _edges(line) -> np.ndarray:
    """(k, 2, 3) segments of a NaN-separated 3-D line."""
    xyz = np.column_stack(line.get_data_3d())
    pieces = np.split(xyz, np.flatnonzero(np.isnan(xyz[:, 0])))
    return np.array([piece[~np.isnan(piece[:, 0])] for piece in pieces])


def _rotation_about(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return rotation(np.concatenate([np.sin(angle / 2) * axis, [np.cos(angle / 2)]]))


# ---------------------------------------------------------------- pure functions

def test_uniform_box_size_recovers_the_shipped_box_from_its_inertia():
    size, axes = sf.uniform_box_size(600.0, np.diag([50.0, 90.0, 104.0]))
    np.testing.assert_allclose(size, [1.2, 0.8, 0.6], rtol=1e-14)
    np.testing.assert_array_equal(axes, np.eye(3))  # a diagonal inertia keeps the body axes' order


def test_uniform_box_size_of_a_rotated_box_reproduces_its_inertia():
    R = _rotation_about([1.0, 2.0, -0.5], 0.7)
    inertia = R @ np.diag([50.0, 90.0, 104.0]) @ R.T
    size, axes = sf.uniform_box_size(600.0, inertia)
    np.testing.assert_allclose(sorted(size), [0.6, 0.8, 1.2], rtol=1e-12)
    a2 = size**2
    moments = 600.0 / 12 * (a2.sum() - a2)  # I_jj = m/12 (sum of the other two squares)
    np.testing.assert_allclose(axes @ np.diag(moments) @ axes.T, inertia, atol=1e-11)
    with pytest.raises(ValueError, match="triangle inequality"):
        sf.uniform_box_size(10.0, np.diag([1.0, 1.0, 5.0]))


def test_box_corners_and_edges_span_the_box():
    R = _rotation_about([0.0, 0.0, 1.0], 0.4)
    corners = sf.box_corners([1.0, -2.0, 0.5], R, [1.2, 0.8, 0.6])
    np.testing.assert_allclose(corners.mean(axis=0), [1.0, -2.0, 0.5], atol=1e-15)
    segments = sf.box_segments(corners)
    lengths = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1)
    assert segments.shape == (12, 2, 3)
    np.testing.assert_allclose(sorted(lengths), [0.6] * 4 + [0.8] * 4 + [1.2] * 4, rtol=1e-14)


def test_pose_errors_are_zero_on_the_frame_and_exact_for_known_offsets(motion):
    times = np.array([0.0, 1.0, 2.0, 3.0])
    targets = sf.grapple_targets(motion, times)
    assert targets.shape == (4, 24)
    x_h = targets.copy()
    # row 1: arm 1 off by a known vector; row 2: arm 2 turned by 0.3 rad; row 3: by 1e-9 rad
    x_h[1, 0:3] += [0.01, 0.02, -0.02]
    for row, angle in ((2, 0.3), (3, 1e-9)):
        R_g = targets[row, 15:24].reshape(3, 3, order="F")
        x_h[row, 15:24] = (R_g @ _rotation_about([0.3, -1.0, 0.2], angle)).ravel(order="F")
    position, orientation = sf.pose_errors(x_h, targets)
    assert position.shape == orientation.shape == (4, 2)
    assert position[0].tolist() == [0.0, 0.0] and orientation[0].tolist() == [0.0, 0.0]
    np.testing.assert_allclose(position[1], [0.03, 0.0], rtol=1e-12, atol=0)
    np.testing.assert_allclose(orientation[2], [0.0, 0.3], rtol=1e-12, atol=0)
    np.testing.assert_allclose(orientation[3, 1], 1e-9, rtol=1e-6)  # acos of the trace would give 0 or 2e-8
    # the grapple frames are where the tumble puts them
    position_1, R_1 = motion.grapple_pose(1, 2.0)
    np.testing.assert_array_equal(targets[2, 12:15], position_1)
    np.testing.assert_array_equal(targets[2, 15:24], R_1.ravel(order="F"))
    with pytest.raises(ValueError, match="must both be"):
        sf.pose_errors(x_h[:, :12], targets)


def test_base_angular_velocity_inverts_the_quaternion_rate():
    rng = np.random.default_rng(5)
    quat = rng.normal(size=(6, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    omega = rng.normal(size=(6, 3))
    q = np.hstack([rng.normal(size=(6, 3)), quat, rng.normal(size=(6, 2))])
    qdot = np.zeros_like(q)
    qdot[:, 3:7] = [np.asarray(quaternion_rate_world(ca.DM(a), ca.DM(w))).ravel() for a, w in zip(quat, omega)]
    np.testing.assert_allclose(sf.base_angular_velocity(q, qdot), omega, rtol=0, atol=1e-14)


# ---------------------------------------------------------------- figures

def _without_sizes(scenario):
    """The scenario with neither the base's nor the object's size described (the fallbacks)."""
    robot = dataclasses.replace(scenario.robot, base=dataclasses.replace(scenario.robot.base, size=None))
    return dataclasses.replace(scenario, robot=robot, object=dataclasses.replace(scenario.object, size=None))


def test_capture_3d_draws_paths_robot_base_object_and_grapple_frames(plan, shipped, spatial_backend, motion):
    fig = sf.plot_capture_3d(plan, _without_sizes(shipped), spatial_backend, snapshots=4, capture_time=CAPTURE, tumbling=motion)
    fig.canvas.draw()
    ax = fig.axes[0]
    assert ax.name == "3d" and len(fig.axes) == 1
    paths = [line for line in ax.get_lines() if str(line.get_gid()).endswith("-path")]
    assert [line.get_gid() for line in paths] == ["ee1-path", "ee2-path"]  # one per arm
    for a, line in enumerate(paths):
        xyz = np.column_stack(line.get_data_3d())
        np.testing.assert_array_equal(xyz, plan.x_h[:, 12 * a : 12 * a + 3])
    for a in range(2):  # snapshots at start and end: the drawn tips are the end-effector there
        snaps = _lines(fig, f"arm{a + 1}-snapshot")
        assert len(snaps) == 4 and all(len(s.get_data_3d()[0]) == 8 for s in snaps)  # 7 joints + tip
        np.testing.assert_allclose(np.column_stack(snaps[0].get_data_3d())[-1], plan.x_h[0, 12 * a : 12 * a + 3], atol=1e-12)
        np.testing.assert_allclose(np.column_stack(snaps[-1].get_data_3d())[-1], plan.x_h[-1, 12 * a : 12 * a + 3], atol=1e-12)
    bases = _lines(fig, "base")
    assert len(bases) == 4
    for line, row in zip(bases, (0, 33, 67, 100)):
        edges = _edges(line)
        assert edges.shape == (12, 2, 3)
        np.testing.assert_allclose(np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1), 2.0, rtol=1e-12)  # the 2 m cube
        np.testing.assert_allclose(edges.reshape(-1, 3).mean(axis=0), plan.q[row, 0:3], atol=1e-12)
    (obj,) = _lines(fig, "object")
    edges = _edges(obj)
    np.testing.assert_allclose(sorted(np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1)),
                               [0.6] * 4 + [0.8] * 4 + [1.2] * 4, rtol=1e-12)  # from the inertia
    np.testing.assert_allclose(edges.reshape(-1, 3).mean(axis=0), motion.center(CAPTURE), atol=1e-12)
    # the box turned with the object: an edge runs along the body x axis at the capture time
    directions = (edges[:, 1] - edges[:, 0]) / np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1)[:, None]
    assert np.abs(directions @ motion.rotation(CAPTURE)[:, 0]).max() == pytest.approx(1.0, abs=1e-12)
    frames = [c for c in ax.collections if str(c.get_gid()).startswith("grapple-")]
    assert sorted(c.get_gid() for c in frames) == ["grapple-g1", "grapple-g2"]
    spans = [np.diff(lim)[0] for lim in (ax.get_xlim(), ax.get_ylim(), ax.get_zlim())]
    np.testing.assert_allclose(spans, spans[0], rtol=1e-9)  # one scale on all axes
    np.testing.assert_allclose(ax.get_box_aspect() / ax.get_box_aspect()[0], 1.0)
    assert [ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()] == ["X (m)", "Y (m)", "Z (m)"]


def test_capture_3d_uses_described_sizes_and_checks_its_arguments(plan, shipped, spatial_backend, motion):
    robot = dataclasses.replace(shipped.robot, base=dataclasses.replace(shipped.robot.base, size=(2.0, 1.5, 1.0)))
    scenario = dataclasses.replace(shipped, robot=robot, object=dataclasses.replace(shipped.object, size=(1.0, 0.5, 0.25)))
    fig = sf.plot_capture_3d(plan, scenario, spatial_backend, snapshots=2, capture_time=CAPTURE, tumbling=motion)
    base = _edges(_lines(fig, "base")[0])
    np.testing.assert_allclose(sorted(np.linalg.norm(base[:, 1] - base[:, 0], axis=1)), [1.0] * 4 + [1.5] * 4 + [2.0] * 4,
                               rtol=1e-12)
    obj = _edges(_lines(fig, "object")[0])
    np.testing.assert_allclose(sorted(np.linalg.norm(obj[:, 1] - obj[:, 0], axis=1)), [0.25] * 4 + [0.5] * 4 + [1.0] * 4,
                               rtol=1e-12)
    assert len(_lines(fig, "arm1-snapshot")) == 2
    with pytest.raises(ValueError, match="snapshots"):
        sf.plot_capture_3d(plan, shipped, spatial_backend, snapshots=1, capture_time=CAPTURE, tumbling=motion)
    flat = Figure().add_subplot()
    with pytest.raises(ValueError, match="3-D axes"):
        sf.plot_capture_3d(plan, shipped, spatial_backend, ax=flat, capture_time=CAPTURE, tumbling=motion)
    with pytest.raises(ValueError, match="tumbling motion ends"):
        sf.plot_capture_3d(plan, shipped, spatial_backend, capture_time=DURATION + 1.0, tumbling=motion)
    ax3d = Figure().add_subplot(projection="3d")
    assert sf.plot_capture_3d(plan, shipped, spatial_backend, ax=ax3d, capture_time=CAPTURE, tumbling=motion) is ax3d.figure


def test_capture_errors_are_zero_where_the_hands_are_on_the_grapple_frames(plan, shipped, motion):
    row = int(np.flatnonzero(np.isclose(plan.t, CAPTURE))[0])
    x_h = plan.x_h.copy()
    x_h[row] = motion.capture_target(CAPTURE)[0]  # both hands on their frames at the capture
    placed = dataclasses.replace(plan, x_h=x_h)
    fig = sf.plot_capture_errors(placed, shipped, capture_time=CAPTURE, tumbling=motion)
    fig.canvas.draw()
    top, bottom = fig.axes
    assert top.get_yscale() == bottom.get_yscale() == "log"
    position, orientation = sf.pose_errors(x_h, sf.grapple_targets(motion, plan.t))
    for a in range(2):
        p = _lines(fig, f"ee{a + 1}-position-error")
        o = _lines(fig, f"ee{a + 1}-orientation-error")
        assert len(p) == len(o) == 1
        np.testing.assert_array_equal(p[0].get_ydata(), position[:, a])
        np.testing.assert_array_equal(o[0].get_ydata(), orientation[:, a])
        assert p[0].get_ydata()[row] == 0.0 and o[0].get_ydata()[row] == 0.0
        assert np.delete(p[0].get_ydata(), row).min() > 1e-3  # elsewhere off the frames
    assert len([line for line in top.get_lines() if str(line.get_gid()).endswith("-error")]) == 2  # one per arm
    for panel in (top, bottom):
        (mark,) = [line for line in panel.get_lines() if line.get_gid() == "capture"]
        assert mark.get_xdata()[0] == CAPTURE
    assert top.get_ylabel() == "position error (m)" and bottom.get_ylabel() == "orientation error (rad)"
    assert bottom.get_xlabel() == "time (s)"
    # into a given axes: the orientation on a twin
    fig = Figure()
    ax = fig.add_subplot()
    assert sf.plot_capture_errors(plan, shipped, ax=ax, capture_time=CAPTURE, tumbling=motion) is fig
    assert len(fig.axes) == 2


def test_base_angular_speed_plots_the_simulation_and_the_plan(sim, plan):
    fig = sf.plot_base_angular_speed(sim, plan)
    fig.canvas.draw()
    (simulated,) = _lines(fig, "omega-sim")
    (planned,) = _lines(fig, "omega-plan")
    np.testing.assert_allclose(simulated.get_ydata(), np.linalg.norm(sim.v[:, 3:6], axis=1), rtol=1e-14, atol=0)
    expected = [np.linalg.norm(np.asarray(spatial.velocity_of_rate(q, qd)).ravel()[3:6]) for q, qd in zip(plan.q, plan.qdot)]
    np.testing.assert_allclose(planned.get_ydata(), expected, rtol=0, atol=1e-15)
    assert max(planned.get_ydata()) <= 1e-10 and max(simulated.get_ydata()) <= 1e-10  # reactionless, tracked
    assert fig.axes[0].get_ylabel().endswith("(rad/s)")
    assert _lines(sf.plot_base_angular_speed(sim), "omega-plan") == []


def test_spatial_momentum_plots_all_six_components(sim):
    fig = sf.plot_spatial_momentum(sim)
    assert len(fig.axes) == 2
    for i, name in enumerate(["dPx", "dPy", "dPz", "dLx", "dLy", "dLz"]):
        (line,) = _lines(fig, name)
        np.testing.assert_array_equal(line.get_ydata(), sim.h[:, i] - sim.h[0, i])
    assert [ax.get_ylabel() for ax in fig.axes] == [r"$\Delta P$ (N s)", r"$\Delta L$ (N m s)"]


def test_the_reused_planar_plots_show_the_spatial_torques_and_S(sim, plan, spatial_backend):
    drawers = sf.spatial_drawers(plan, sim, load_spatial_scenario("spatial"), spatial_backend, capture_time=CAPTURE)
    assert list(drawers) == EXPECTED
    for a in range(2):
        fig = drawers[f"torques_arm{a + 1}"]()
        taus = [line for line in fig.axes[0].get_lines() if str(line.get_gid()).startswith("tau")]
        assert [line.get_gid() for line in taus] == [f"tau{j + 1}" for j in range(7 * a, 7 * a + 7)]
        for line in taus:
            np.testing.assert_array_equal(line.get_ydata(), sim.tau[:, int(line.get_gid()[3:]) - 1])
    (S,) = _lines(drawers["singularity"](), "S-S")
    np.testing.assert_array_equal(S.get_ydata(), plan.S)


# ---------------------------------------------------------------- files

def test_spatial_figures_writes_every_png(tmp_path, plan, sim, shipped, spatial_backend):
    out = tmp_path / "figs"
    written = sf.spatial_figures(plan, sim, shipped, spatial_backend, out, capture_time=CAPTURE)
    assert list(written) == EXPECTED
    assert sorted(p.name for p in out.iterdir()) == sorted(f"{name}.png" for name in EXPECTED)  # nothing else
    for name, path in written.items():
        assert path == out / f"{name}.png"
        data = path.read_bytes()
        assert data[:8] == PNG_SIGNATURE and len(data) > 5000, path
    assert list(sf.spatial_figures(plan, sim, shipped, spatial_backend, out, capture_time=CAPTURE, names=["momentum"])) == ["momentum"]
    with pytest.raises(ValueError, match="unknown figure names"):
        sf.spatial_figures(plan, sim, shipped, spatial_backend, out, capture_time=CAPTURE, names=["fig02"])


def test_a_failing_plot_writes_nothing(tmp_path, plan, sim, shipped, spatial_backend, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("plot failed")

    monkeypatch.setattr(sf, "plot_capture_errors", broken)  # the last figure
    out = tmp_path / "figs"
    with pytest.raises(RuntimeError, match="plot failed"):
        sf.spatial_figures(plan, sim, shipped, spatial_backend, out, capture_time=CAPTURE)
    assert not out.exists() or list(out.iterdir()) == []


def test_a_failure_while_writing_leaves_whole_files_only(tmp_path, plan, sim, shipped, spatial_backend, monkeypatch):
    original = sf.plot_spatial_momentum

    def unrenderable(*args, **kwargs):
        fig = original(*args, **kwargs)
        fig.axes[0].set_title(r"$\frac{$")  # drawn fine, fails when rendered (mathtext)
        return fig

    monkeypatch.setattr(sf, "plot_spatial_momentum", unrenderable)
    out = tmp_path / "figs"
    out.mkdir()
    old = b"an earlier run's momentum figure"
    (out / "momentum.png").write_bytes(old)
    with pytest.raises(ValueError):
        sf.spatial_figures(plan, sim, shipped, spatial_backend, out, capture_time=CAPTURE)
    # the figures before it are complete, the earlier file untouched, no temporary left
    assert sorted(p.name for p in out.iterdir()) == ["base_rate.png", "capture_3d.png", "momentum.png"]
    assert (out / "momentum.png").read_bytes() == old
    for name in ("base_rate.png", "capture_3d.png"):
        assert (out / name).read_bytes()[:8] == PNG_SIGNATURE
