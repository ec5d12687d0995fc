"""Fixed-size calls cover any number of columns: ``schedule`` and the tails of ``map_columns``
and the planner's chunks."""

from __future__ import annotations

import numpy as np
import pytest

from rlplan.calls import map_columns, schedule, with_tail
from rlplan.functions import OUTPUT_TAIL, OUTPUT_WIDTH


@pytest.mark.parametrize("count", [0, 1, 49, 50, 51, 250, 399, 400, 1200, 1201, 12001])
@pytest.mark.parametrize("widths", [(250,), (250, 50), (1000, 50)])
def test_schedule_covers_every_column_once_with_less_padding_than_the_smallest_width(count, widths):
    calls = schedule(count, widths)
    starts = [start for start, _ in calls]
    assert starts == sorted(starts) and all(w in widths for _, w in calls)
    assert all(a + w == b for (a, w), (b, _) in zip(calls, calls[1:]))  # contiguous, no overlap
    covered = calls[-1][0] + calls[-1][1] if calls else 0
    assert count <= covered < count + widths[-1]
    assert all(start + w <= count for start, w in calls[:-1])  # only the last call is padded


def test_the_planners_functions_come_with_tails(paper_backend):
    for name, width in (("task_output_chunk", OUTPUT_WIDTH), ("joint_output_chunk", OUTPUT_WIDTH)):
        long, short = with_tail(paper_backend, name)
        assert (long.f.size2_in(0), short.f.size2_in(0)) == (width, OUTPUT_TAIL)
    assert len(with_tail(paper_backend, "observe_chunk")) == 1  # no tail: the block is padded


@pytest.mark.parametrize("M", [1, OUTPUT_TAIL - 1, OUTPUT_TAIL + 1, OUTPUT_WIDTH, OUTPUT_WIDTH + OUTPUT_TAIL + 3])
def test_map_columns_with_a_tail_gives_each_columns_own_values(paper, paper_backend, M):
    f = paper_backend["joint_output"]
    rng = np.random.default_rng(M)
    q = paper.q0[:, None] + 0.1 * rng.standard_normal((len(paper.q0), M))
    w = 0.01 * rng.standard_normal((f.size1_in(1), M))
    C = np.concatenate([np.array([0, 1, 1, 1, 1, 1.0]), paper.robot.parameters()])
    got = map_columns(paper_backend, "joint_output", q, w, C)
    for j in sorted({0, M // 2, M - 1}):
        want = f(q[:, j], w[:, j], C)
        for g, x in zip(got, want):
            np.testing.assert_array_equal(g[:, j * (g.shape[1] // M) : (j + 1) * (g.shape[1] // M)], np.asarray(x))


def test_one_backend_shared_by_threads_gives_each_the_serial_result(paper_backend):
    """load_backend hands every caller the same backend; its buffered calls are per thread, so
    plans and simulations run in a thread pool are bitwise those run one after another (with
    shared wrappers they came out wrong, or the process crashed)."""
    from concurrent.futures import ThreadPoolExecutor

    from rlplan import SimulationOptions, load_scenario, plan_segments, simulate_plan

    cases = [load_scenario(f"paper:{case}") for case in ("III-B", "IV-A")]

    def run(i):
        s = cases[i % 2]
        plan = plan_segments(paper_backend, s.robot.parameters(), s.q0, s.segments, s.planner)
        sim = simulate_plan(paper_backend, s.robot.parameters(), plan, SimulationOptions())
        return plan.status, plan.q, sim.q

    serial = [run(i) for i in range(2)]
    with ThreadPoolExecutor(2) as pool:
        threaded = list(pool.map(run, range(6)))
    for i, (status, q, sim_q) in enumerate(threaded):
        assert status == serial[i % 2][0] == "ok"
        np.testing.assert_array_equal(q, serial[i % 2][1])
        np.testing.assert_array_equal(sim_q, serial[i % 2][2])
    # the threads' wrappers went with them: none is kept in the backend's own table
    assert all(isinstance(key, str) for key in paper_backend.calls)
    assert not hasattr(paper_backend.calls["threads"], "calls")  # this, the main thread, never had any there
