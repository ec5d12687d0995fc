"""The paper's figures: each plot function's figure, its data, the full set of PNGs, the animation."""

from __future__ import annotations

import re

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib import animation  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from rlplan import figures  # noqa: E402
from rlplan.figures import (  # noqa: E402
    PAPER_CASES,
    PAPER_FIGURES,
    paper_figures,
    plot_base_rate,
    plot_ee_velocity,
    plot_momentum,
    plot_paths,
    plot_singularity,
    plot_torques,
    run_case,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
UNIT = re.compile(r"\([^()]+\)\s*$")  # a label ending in "(unit)"


@pytest.fixture(scope="session")
def runs():
    """Case runs shared by every test of this file (each case planned and simulated once)."""
    return {}


@pytest.fixture(scope="session")
def case_run(runs, paper_backend):
    def get(case: str):
        if case not in runs:
            runs[case] = run_case(case, paper_backend)
        return runs[case]

    return get


def _line(fig: Figure, gid: str):
    lines = [line for ax in fig.axes for line in ax.get_lines() if line.get_gid() == gid]
    assert lines, f"no line with gid {gid!r}"
    return lines[0]


def _assert_units(fig: Figure) -> None:
    assert isinstance(fig, Figure)
    assert fig.axes
    for ax in fig.axes:
        assert UNIT.search(ax.get_ylabel()), f"y label without a unit: {ax.get_ylabel()!r}"
    assert any(UNIT.search(ax.get_xlabel()) for ax in fig.axes), "no x label with a unit"


@pytest.mark.parametrize("draw", [
    lambda r, b: plot_paths(r.plan, r.scenario, b),
    lambda r, b: plot_paths(r.plan, r.scenario, b, snapshots=3, arms=(0,)),
    lambda r, b: plot_base_rate(r.sim),
    lambda r, b: plot_base_rate(r.plan),
    lambda r, b: plot_ee_velocity(r.sim),
    lambda r, b: plot_ee_velocity(r.plan),
    lambda r, b: plot_momentum(r.sim),
    lambda r, b: plot_singularity(r.plan),
    lambda r, b: plot_singularity(r.plan, which="J_g"),
    lambda r, b: plot_singularity(r.plan, which="J_g1"),
    lambda r, b: plot_singularity(r.plan, which="J_g2"),
    lambda r, b: plot_torques(r.sim),
    lambda r, b: plot_torques(r.sim, arm=1),
], ids=["paths", "paths-arm1", "base-rate", "base-rate-plan", "ee-velocity", "ee-velocity-plan", "momentum",
        "S", "S-J_g", "S-J_g1", "S-J_g2", "torques-arm1", "torques-arm2"])
def test_each_plot_returns_a_figure_with_units(draw, case_run, paper_backend):
    fig = draw(case_run("IV-C"), paper_backend)
    _assert_units(fig)
    fig.canvas.draw()  # renders without error


def test_plots_draw_into_a_given_axes(case_run, paper_backend):
    run = case_run("III-B")
    for draw in (lambda ax: plot_paths(run.plan, run.scenario, paper_backend, ax=ax),
                 lambda ax: plot_base_rate(run.sim, ax=ax),
                 lambda ax: plot_ee_velocity(run.sim, ax=ax),
                 lambda ax: plot_momentum(run.sim, ax=ax),
                 lambda ax: plot_singularity(run.plan, ax=ax),
                 lambda ax: plot_torques(run.sim, ax=ax)):
        fig = Figure()
        ax = fig.add_subplot()
        assert draw(ax) is fig
        _assert_units(fig)
    assert len(fig.axes) == 1  # plot_torques added nothing but lines
    fig = Figure()
    plot_momentum(run.sim, ax=fig.add_subplot())
    assert len(fig.axes) == 2  # the angular momentum on a twin axis


@pytest.mark.parametrize("case", ["III-B", "III-C", "IV-C"])
def test_paths_end_at_the_final_end_effector_poses(case, case_run, paper_backend):
    run = case_run(case)
    fig = plot_paths(run.plan, run.scenario, paper_backend)
    for k in range(2):
        x, y = _line(fig, f"ee{k + 1}-path").get_data()
        np.testing.assert_allclose([x[-1], y[-1]], run.plan.x_h[-1, 3 * k : 3 * k + 2], rtol=0, atol=1e-12)
        np.testing.assert_allclose([x[0], y[0]], run.plan.x_h[0, 3 * k : 3 * k + 2], rtol=0, atol=1e-12)
    if case == "III-B":  # the object at rest: both end-effectors end on their grapple points
        for k, grapple in enumerate(run.scenario.object.grapple):
            np.testing.assert_allclose(run.plan.x_h[-1, 3 * k : 3 * k + 2], grapple, atol=1e-6)
    assert fig.axes[0].get_aspect() == 1.0


def test_paths_mark_the_via_points_and_the_stage_changes(case_run, paper_backend):
    """Fig 12 marks IV-B's via points where the hands pass them, (1.2, 1.8) and (1.5, -0.3) at
    60 s; fig 19 marks IV-C's stage changes (40 and 80 s) on both paths; a plan of one segment
    without via points has neither."""
    def marks(fig, kind):
        return [line.get_xydata()[0] for line in fig.axes[0].get_lines() if line.get_gid().endswith(kind)]

    iv_b = case_run("IV-B")
    vias = marks(plot_paths(iv_b.plan, iv_b.scenario, paper_backend), "via-point")
    np.testing.assert_allclose(vias, [[1.2, 1.8], [1.5, -0.3]], atol=1e-9)
    iv_c = case_run("IV-C")
    fig = plot_paths(iv_c.plan, iv_c.scenario, paper_backend)
    changes = marks(fig, "stage-change")
    expected = [iv_c.plan.x_h[np.argmin(np.abs(iv_c.plan.t - t)), 3 * a : 3 * a + 2] for t in (40.0, 80.0) for a in range(2)]
    np.testing.assert_allclose(changes, expected, atol=1e-9)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels.count("stage change") == 1 and "start" in labels and "end" in labels
    iii_b = case_run("III-B")
    bare = plot_paths(iii_b.plan, iii_b.scenario, paper_backend)
    assert not marks(bare, "via-point") and not marks(bare, "stage-change")
    # a collision is written on the figure, for the arms drawn (III-B's, not in the paper; IV-A's, fig 11)
    notes = lambda fig: [t.get_text() for t in fig.axes[0].texts if t.get_gid() == "collision-note"]
    assert notes(bare) == ["collides: arm1 link 3 / object 87.0-119.2 s, 13.3 mm deep"]
    assert not notes(plot_paths(iii_b.plan, iii_b.scenario, paper_backend, arms=(1,)))
    iv_a = case_run("IV-A")
    (fig11,) = notes(plot_paths(iv_a.plan, iv_a.scenario, paper_backend, arms=(0,), snapshots=9))
    assert fig11.startswith("collides: arm1 link 3 / object 71.0-100.5 s")
    assert not notes(plot_paths(iv_b.plan, iv_b.scenario, paper_backend))  # IV-B is collision-free
    # and the snapshots say when they are
    (times,) = [t.get_text() for t in bare.axes[0].texts if t.get_gid() == "snapshot-times"]
    assert times == "robot and base at t = 0, 30, 60, 90, 120 s (lighter: earlier)"


def test_paths_draw_only_the_chosen_arms(case_run, paper_backend):
    run = case_run("IV-A")
    fig = plot_paths(run.plan, run.scenario, paper_backend, snapshots=4, arms=(0,))
    gids = [line.get_gid() for line in fig.axes[0].get_lines()]
    assert gids.count("arm1-snapshot") == 4 and "arm2-snapshot" not in gids
    assert "ee1-path" in gids and "ee2-path" not in gids
    # arm 1's drawn tip is the end-effector position of that instant
    tip = _line(fig, "arm1-snapshot").get_data()
    np.testing.assert_allclose([tip[0][-1], tip[1][-1]], run.plan.x_h[0, :2], atol=1e-9)
    with pytest.raises(ValueError, match="arm index"):
        plot_paths(run.plan, run.scenario, paper_backend, arms=(2,))


def test_singularity_marks_the_III_C_stop(case_run):
    plan = case_run("III-C").plan
    assert plan.status == "singular" and plan.stop is not None
    fig = plot_singularity(plan)
    ax = fig.axes[0]
    assert ax.get_yscale() == "log"
    x, _ = _line(fig, "stop").get_data()
    np.testing.assert_allclose(x, plan.stop.time)
    assert 60.0 < plan.stop.time < 64.0  # the paper: singular at t = 62.1 s
    np.testing.assert_allclose(_line(fig, "stop-value").get_data()[1], plan.stop.S)
    assert "62.10" in ax.get_legend().get_texts()[0].get_text()
    # a plan that did not stop has no stop mark
    done = plot_singularity(case_run("III-B").plan)
    assert not [line for line in done.axes[0].get_lines() if line.get_gid() == "stop"]


def test_fig_22_names_the_matrix_of_each_level(case_run):
    """IV-C's S is of H̃_bh^d on its task-level segments and of H̃_bm^d on its joint-level one:
    each segment is labelled with its level, over its own time span; a plan of one level is not."""
    plan = case_run("IV-C").plan
    assert [r.level for r in plan.segments] == ["task", "joint", "task"]
    labels = {t.get_gid(): t for t in plot_singularity(plan).axes[0].texts}
    assert sorted(labels) == ["level-1", "level-2", "level-3"]
    for i, record in enumerate(plan.segments):
        text = labels[f"level-{i + 1}"]
        assert record.t0 < text.get_position()[0] < record.t1
        assert text.get_text().startswith(record.level) and ("bh" if record.level == "task" else "bm") in text.get_text()
    assert not plot_singularity(case_run("III-B").plan).axes[0].texts
    assert not plot_singularity(plan, which="J_g1").axes[0].texts  # S(J_g) is the same matrix on every segment


def test_singularity_series_and_bad_choices(case_run):
    plan = case_run("IV-B").plan
    for which, expected in (("S", plan.S), ("J_g", plan.S_J_g), ("J_g1", plan.S_J_g_arms[:, 0]),
                            ("J_g2", plan.S_J_g_arms[:, 1])):
        np.testing.assert_array_equal(_line(plot_singularity(plan, which=which), f"S-{which}").get_ydata(), expected)
    for bad in ("J_g3", "J_g0", "s", "Jg1"):
        with pytest.raises(ValueError):
            plot_singularity(plan, which=bad)


def test_torques_and_rates_plot_the_simulation(case_run):
    sim = case_run("III-C").sim
    fig = plot_torques(sim, arm=0)
    for j in range(3):
        np.testing.assert_array_equal(_line(fig, f"tau{j + 1}").get_ydata(), sim.tau[:, j])
    assert [line.get_label() for line in fig.axes[0].get_lines()] == [r"$\tau_{1}$", r"$\tau_{2}$", r"$\tau_{3}$"]
    fig = plot_torques(sim, arm=1)
    np.testing.assert_array_equal(_line(fig, "tau4").get_ydata(), sim.tau[:, 3])
    # the second arm's joints by the robot's numbers (the CSV's tau4_Nm) and the arm's own
    assert [line.get_label() for line in fig.axes[0].get_lines()] == [rf"$\tau_{{{j + 4}}}$ (joint {j + 1})" for j in range(3)]
    with pytest.raises(ValueError, match="arm index"):
        plot_torques(sim, arm=2)
    np.testing.assert_array_equal(_line(plot_base_rate(sim), "base-rate").get_ydata(), sim.v[:, 2])
    fig = plot_ee_velocity(sim)
    np.testing.assert_array_equal(_line(fig, "ee2-vy").get_ydata(), sim.xdot_h[:, 4])
    fig = plot_momentum(sim)
    np.testing.assert_array_equal(_line(fig, "dLz").get_ydata(), sim.h[:, 2] - sim.h[0, 2])


def test_the_paper_s_simulation_figures_mark_the_plan_s_stages_and_stop(case_run, paper_backend):
    """Figures drawn from a simulation carry the plan's segment boundaries (fig 20: IV-C's 40 and
    80 s) and its stop (fig 7: III-C's torques rise at the 62.1 s stop), and the end-effector
    velocities say they are the simulation's (they miss the capture velocity by its tracking
    error; the plan's do not)."""
    by_number = {f.number: f for f in PAPER_FIGURES}
    lines = lambda fig, gid: [line.get_xdata()[0] for line in fig.axes[0].get_lines() if line.get_gid() == gid]
    iv_c, iii_c = case_run("IV-C"), case_run("III-C")
    fig20 = by_number[20].draw(iv_c, paper_backend)
    assert lines(fig20, "segment-boundary") == [r.t0 for r in iv_c.plan.segments[1:]] == [40.0, 80.0]
    assert fig20.axes[0].get_legend().get_title().get_text() == "simulation (pd)"
    assert not lines(fig20, "stop")
    fig7 = by_number[7].draw(iii_c, paper_backend)
    assert lines(fig7, "stop") == [iii_c.plan.stop.time]
    assert "62.10 s" in next(t.get_text() for t in fig7.axes[0].texts if t.get_gid() == "stop-label")
    assert plot_ee_velocity(iv_c.plan).axes[0].get_legend().get_title().get_text() == "plan"
    assert not lines(by_number[5].draw(iii_c, paper_backend), "stop")  # momentum: no time marks


def test_paper_figure_table_covers_figures_2_to_22():
    assert [f.number for f in PAPER_FIGURES] == list(range(2, 23))
    assert {f.case for f in PAPER_FIGURES} == set(PAPER_CASES)
    assert all(f.title and callable(f.function) for f in PAPER_FIGURES)
    by_number = {f.number: f for f in PAPER_FIGURES}
    assert by_number[11].kwargs["arms"] == (0,) and by_number[15].kwargs["arms"] == (0,)
    assert by_number[17].kwargs == {"which": "J_g1"}
    assert by_number[6].case == "III-C" and by_number[7].function is plot_torques


def test_paper_figures_writes_every_png(tmp_path, runs, paper_backend):
    messages = []
    out = tmp_path / "figs"
    paths = paper_figures(out, backend=paper_backend, runs=runs, progress=messages.append)
    assert [p.name for p in paths] == [f"fig{n:02d}.png" for n in range(2, 23)]
    assert sorted(p.name for p in out.iterdir()) == [p.name for p in paths]  # no temporary files left
    for path in paths:
        data = path.read_bytes()
        assert data[:8] == PNG_SIGNATURE, path
        assert len(data) > 5000, path
    assert set(runs) == set(PAPER_CASES)
    assert sum(m.startswith("wrote") for m in messages) == 21


def test_animate_plan_writes_the_movie_its_name_asks_for(tmp_path, case_run, paper_backend):
    """A .gif, or an .mp4 through ffmpeg; without ffmpeg an .mp4 is refused by name (it was
    written as a GIF beside it, and any other suffix too)."""
    from rlplan.errors import ScenarioError

    run = case_run("III-B")
    written = figures.animate_plan(run.plan, run.scenario, paper_backend, tmp_path / "motion.gif", fps=5, frames=4)
    assert written == tmp_path / "motion.gif" and written.read_bytes()[:4] == b"GIF8" and written.stat().st_size > 1000
    if animation.writers.is_available("ffmpeg"):
        movie = figures.animate_plan(run.plan, run.scenario, paper_backend, tmp_path / "motion.mp4", fps=5, frames=4)
        assert movie == tmp_path / "motion.mp4" and movie.read_bytes()[4:8] == b"ftyp"
    else:
        with pytest.raises(ScenarioError, match="an .mp4 needs ffmpeg, which is not installed"):
            figures.animate_plan(run.plan, run.scenario, paper_backend, tmp_path / "motion.mp4", fps=5, frames=4)
    with pytest.raises(ScenarioError, match=r"must name a .gif or an .mp4 file, got '.*motion.txt'"):
        figures.animate_plan(run.plan, run.scenario, paper_backend, tmp_path / "motion.txt", fps=5, frames=4)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["motion.gif"] + ["motion.mp4"] * animation.writers.is_available("ffmpeg"))


def test_the_animation_turns_the_grapple_points_to_the_capture_segment_s_end():
    """The capture is at the end of the segment with ``capture`` (IV-C: its third, at 120 s), not
    necessarily the plan's end: a segment after it leaves the object's points as they were."""
    from rlplan.figures import _capture_time
    from rlplan.scenario import build_scenario, load_scenario

    s = load_scenario("paper:IV-C")
    assert _capture_time(s) == 120.0
    document = {**s.resolved, "segments": [*s.resolved["segments"],
                                           {"level": "joint", "duration": 10.0, "independent": ["phi2", "phi3", "phi4", "phi5", "phi6"]}]}
    longer = build_scenario(document)
    assert longer.duration == 130.0 and _capture_time(longer) == 120.0
