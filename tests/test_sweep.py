"""Capture-envelope sweeps: the sweep file's validation, the case grid and its keys, identical
tables from a process pool and from Dask, resuming without recomputing, the figure, the CLI."""

from __future__ import annotations

import csv
import math
import os
import signal
import subprocess
import sys
import tomllib
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from rlplan.cli import main
from rlplan.errors import ResultFileError, RlplanError, ScenarioError
from rlplan import sweep as sweep_module
from rlplan.optimal import strategy_plan
from rlplan.planner import plan_segments
from rlplan.scenario import load_scenario, toml_literal
from rlplan.sweep import (RESULTS_NAME, _plan, case_scenario, dask_executor, envelope_figure, load_sweep, parse_sweep,
                          read_results, run_case, run_sweep, strategy_scenario, strategy_summary, worker_backend)

PNG = b"\x89PNG\r\n\x1a\n"
PAPER_TEXT = resources.files("rlplan.data").joinpath("paper.toml").read_text(encoding="utf-8")
#: 2 spin rates x 2 capture times x baseline and A: 8 cases of about 0.5 s
TINY = """
[sweep]
base = "paper:III-C"
strategies = ["baseline", "A"]
[[sweep.axes]]
field = "object.spin_rate"
values = [0.01, 0.02]
[[sweep.axes]]
field = "capture_time"
values = [90.0, 120.0]
"""


def sweep_of(text: str, **kwargs):
    return parse_sweep(tomllib.loads(text), **kwargs)


def without_runtime(rows):
    return [{k: v for k, v in row.items() if k != "runtime_s"} for row in rows]


def table(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


class CountingExecutor(Executor):
    """Runs each task at once in this process and counts them: what a resumed sweep recomputes."""

    def __init__(self):
        self.submitted = []

    def submit(self, fn, /, *args, **kwargs):
        self.submitted.append(args[0])
        future = Future()
        future.set_result(fn(*args, **kwargs))
        return future


@pytest.fixture(scope="module", autouse=True)
def session_cache(cache_dir, paper_backend):
    """Workers (forked, spawned by Dask, or this process) load the session's compiled model."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("RLPLAN_CACHE_DIR", str(cache_dir))
        patch.setenv("MPLBACKEND", "Agg")
        yield


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """The tiny sweep on a local process pool of 2 workers."""
    out = tmp_path_factory.mktemp("pool")
    with ProcessPoolExecutor(2) as executor:
        run = run_sweep(sweep_of(TINY), out, executor=executor, progress=False)
    return run


# ---------------------------------------------------------------- validation

GOOD_AXIS = '[[sweep.axes]]\nfield = "object.spin_rate"\nvalues = [0.0]\n'


@pytest.mark.parametrize("text, field", [
    ('[sweep]\nbase = "paper:III-C"\n' + GOOD_AXIS + '[other]\n', "other"),
    ('[sweep]\nbase = "paper:III-C"\ncolour = 1\n' + GOOD_AXIS, "sweep.colour"),
    ('[sweep]\n' + GOOD_AXIS, "sweep.base"),
    ('[sweep]\nbase = "paper:IX"\n' + GOOD_AXIS, "sweep.base"),
    ('[sweep]\nbase = "paper:III-C"\naxes = []\n', "sweep.axes"),
    ('[sweep]\nbase = "paper:III-C"\nstrategies = ["baseline", "Z"]\n' + GOOD_AXIS, "sweep.strategies[1]"),
    ('[sweep]\nbase = "paper:III-C"\nstrategies = ["A", "A"]\n' + GOOD_AXIS, "sweep.strategies[1]"),
    ('[sweep]\nbase = "paper:III-C"\nstrategies = []\n' + GOOD_AXIS, "sweep.strategies"),
    ('[sweep]\nbase = "paper:III-C"\nsimulate = "yes"\n' + GOOD_AXIS, "sweep.simulate"),
    ('[sweep]\nbase = "paper:III-C"\nseed = -1\n' + GOOD_AXIS, "sweep.seed"),
    ('[sweep]\nbase = "paper:III-C"\n[[sweep.axes]]\nvalues = [1]\n', "sweep.axes[0].field"),
    ('[sweep]\nbase = "paper:III-C"\n[[sweep.axes]]\nfield = "object.spin_rate"\nstep = 1\n', "sweep.axes[0].step"),
    ('[sweep]\nbase = "paper:III-C"\n[[sweep.axes]]\nfield = "object.spin_rate"\n', "sweep.axes[0]"),
    ('[sweep]\nbase = "paper:III-C"\n[[sweep.axes]]\nfield = "object.spin_rate"\nvalues = [0.0]\n'
     'grid = { start = 0, stop = 1, num = 2 }\n', "sweep.axes[0]"),
    ('[sweep]\nbase = "paper:III-C"\n[[sweep.axes]]\nfield = "object.spin_rate"\nvalues = []\n', "sweep.axes[0].values"),
    ('[sweep]\nbase = "paper:III-C"\n[[sweep.axes]]\nfield = "object.spin_rate"\nvalues = [0.01, 0.01]\n',
     "sweep.axes[0].values[1]"),
    ('[sweep]\nbase = "paper:III-C"\n[[sweep.axes]]\nfield = "object.spin_rate"\ngrid = { start = 0, stop = 1, num = 0 }\n',
     "sweep.axes[0].grid.num"),
    ('[sweep]\nbase = "paper:III-C"\n[[sweep.axes]]\nfield = "object.spin_rate"\ngrid = { start = 1, stop = 1, num = 3 }\n',
     "sweep.axes[0].grid.stop"),
    ('[sweep]\nbase = "paper:III-C"\n[[sweep.axes]]\nfield = "object.spin_rate"\ngrid = { start = 0, num = 3 }\n',
     "sweep.axes[0].grid.stop"),
    ('[sweep]\nbase = "paper:III-C"\n[[sweep.axes]]\nfield = "object.spin_rate"\nrandom = { low = 1, high = 0, count = 3 }\n',
     "sweep.axes[0].random.high"),
    ('[sweep]\nbase = "paper:III-C"\n[[sweep.axes]]\nfield = "object.spin_rate"\nrandom = { low = 0, high = 1, count = 2.5 }\n',
     "sweep.axes[0].random.count"),
    ('[sweep]\nbase = "paper:III-C"\n' + GOOD_AXIS + GOOD_AXIS, "sweep.axes[1].field"),
    ('[sweep]\nbase = "paper:III-C"\n[[sweep.axes]]\nfield = "object.spin_rate"\nvalues = [0.01, "fast"]\n',
     "sweep.axes[0].values[1]"),
    ('[sweep]\nbase = "paper:III-C"\n[[sweep.axes]]\nfield = "object.spin"\nvalues = [0.01]\n', "sweep.axes[0].values[0]"),
    ('[sweep]\nbase = "paper:III-C"\n[[sweep.axes]]\nfield = "robot.base.mass"\ngrid = { start = 100, stop = -100, num = 3 }\n',
     "sweep.axes[0].grid"),
    ('[sweep]\nbase = "paper:III-C"\n[[sweep.axes]]\nfield = "capture_time"\nvalues = [120, 0]\n', "sweep.axes[0].values[1]"),
    ('[sweep]\nbase = "paper:III-C"\n[[sweep.axes]]\nfield = "status"\nvalues = [1]\n', "sweep.axes[0].field"),
])
def test_invalid_sweeps_name_the_field(text, field):
    with pytest.raises(ScenarioError) as info:
        sweep_of(text)
    assert info.value.field == field, str(info.value)


def test_strategies_from_the_command_line_are_checked():
    with pytest.raises(ScenarioError) as info:
        sweep_of(TINY, strategies=["baseline", "D"])
    assert info.value.field == "--strategies[1]"
    assert sweep_of(TINY, strategies=["B"]).strategies == ("B",)


def test_a_strategy_the_scenario_cannot_take_is_refused(tmp_path):
    """Strategy A captures an object: a base scenario without one cannot take it."""
    paper = resources.files("rlplan.data").joinpath("paper.toml").read_text()
    scenario = tmp_path / "no-object.toml"
    scenario.write_text(paper.split("# A 1 m disk")[0] + '[[segments]]\nlevel = "joint"\nduration = 10.0\n'
                        'independent = ["phi2", "phi3", "phi4", "phi5", "phi6"]\n')
    (tmp_path / "s.toml").write_text('[sweep]\nbase = "no-object.toml"\nstrategies = ["baseline", "A"]\n'
                                     '[[sweep.axes]]\nfield = "planner.dt"\nvalues = [0.01, 0.02]\n')
    with pytest.raises(ScenarioError) as info:
        load_sweep(tmp_path / "s.toml")
    assert info.value.field == "sweep.strategies[1]" and "strategy A captures an object: the scenario has none" in info.value.reason
    with pytest.raises(ScenarioError) as info:
        load_sweep(tmp_path / "s.toml", strategies=["baseline", "optimal"])
    assert info.value.field == "--strategies[1]" and "captures an object" in info.value.reason
    # the base, relative to the sweep file, is found next to it whatever the working folder
    assert load_sweep(tmp_path / "s.toml", strategies=["baseline"]).reference == str(scenario)


# ---------------------------------------------------------------- the grid and its keys

def test_the_shipped_sweep():
    sweep = load_sweep("sweep-iii-c")  # by name, as `rlplan sweep sweep-iii-c`
    assert sweep == load_sweep(resources.files("rlplan.data").joinpath("sweep-iii-c.toml"))
    assert sweep.base == "paper:III-C" and sweep.strategies == ("baseline", "A", "B", "optimal")
    assert [a.values for a in sweep.axes] == [(0.0, 0.01, 0.02, 0.03, 0.04), (60.0, 90.0, 120.0, 150.0, 180.0)]
    assert len(sweep.cases()) == 100 and not sweep.simulate


def test_cases_and_keys_are_deterministic():
    cases = sweep_of(TINY).cases()
    assert len(cases) == 8
    assert [c.key for c in cases] == [c.key for c in sweep_of(TINY).cases()]
    assert len({c.key for c in cases}) == 8
    assert cases[0].assignments == (("object.spin_rate", 0.01), ("capture_time", 90.0)) and cases[0].strategy == "baseline"
    # the key is the case, not how the file writes it: axes in another order, 90 for 90.0
    swapped = TINY.replace('"object.spin_rate"\nvalues = [0.01, 0.02]', '"X"').replace(
        '"capture_time"\nvalues = [90.0, 120.0]', '"object.spin_rate"\nvalues = [0.01, 0.02]').replace(
        '"X"', '"capture_time"\nvalues = [90, 120]')
    assert {c.key for c in sweep_of(swapped).cases()} == {c.key for c in cases}
    # ... but another base, strategy or value is another case
    assert sweep_of(TINY.replace("III-C", "III-B")).cases()[0].key != cases[0].key
    assert sweep_of(TINY.replace("0.01", "0.015")).cases()[0].key != cases[0].key
    # ... and a simulated case another row (it has max |omega_b|)
    assert sweep_of(TINY.replace('strategies = ', 'simulate = true\nstrategies = ')).cases()[0].key != cases[0].key


def test_grid_and_random_axes():
    text = ('[sweep]\nbase = "paper:III-C"\nseed = 7\n[[sweep.axes]]\nfield = "object.spin_rate"\n'
            'grid = { start = 0.0, stop = 0.04, num = 5 }\n[[sweep.axes]]\nfield = "capture_time"\n'
            'random = { low = 60.0, high = 180.0, count = 3 }\n')
    sweep = sweep_of(text)
    assert sweep.axes[0].values == (0.0, 0.01, 0.02, 0.03, 0.04)  # rounded: not 0.030000000000000002
    drawn = sweep.axes[1].values
    assert len(drawn) == 3 and all(60 <= v < 180 for v in drawn)
    assert sweep_of(text).axes[1].values == drawn
    assert sweep_of(text.replace("seed = 7", "seed = 8")).axes[1].values != drawn


def test_capture_time_scales_the_scenario_and_the_strategies():
    scenario = case_scenario("paper:III-C", (("capture_time", 90.0),))
    assert scenario.duration == 90.0
    b = strategy_scenario("B", scenario, 90.0)
    assert b.duration == 90.0 and b.segments[0].via[0].time == 45.0
    assert [s.duration for s in strategy_scenario("C", scenario, 90.0).segments] == [30.0, 30.0, 30.0]


def test_strategies_capture_at_the_case_s_object_velocity(paper_backend):
    """On the paper's III-C (the same robot, start and object as IV-A) strategy A is the paper's
    IV-A plan exactly; with another spin rate its end-effectors end at that rate's grapple
    velocity, not at the paper's 0.02 rad/s one."""
    base = case_scenario("paper:III-C", ())
    ours = _plan(strategy_scenario("A", base), paper_backend)
    assert np.array_equal(ours.q, strategy_plan("A", base, paper_backend).q)
    iv_a = load_scenario("paper:IV-A")
    paper = plan_segments(paper_backend, iv_a.robot.parameters(), iv_a.q0, iv_a.segments, iv_a.planner)
    assert np.array_equal(ours.q, paper.q)
    slow = case_scenario("paper:III-C", (("object.spin_rate", 0.01),))
    end = _plan(strategy_scenario("A", slow), paper_backend).xdot_h[-1]
    assert end[0] == pytest.approx(slow.object.grapple_velocity(0)[0], abs=1e-9)  # -0.005 m/s, not -0.01
    assert end[3] == pytest.approx(slow.object.grapple_velocity(1)[0], abs=1e-9)


# ---------------------------------------------------------------- running

def test_the_tiny_sweep_on_a_process_pool(tiny_run):
    rows = table(tiny_run.table)
    assert len(rows) == 8 and tiny_run.computed == 8 and tiny_run.reused == 0
    assert rows == list(tiny_run.rows)
    assert [(r["object.spin_rate"], r["capture_time"], r["strategy"]) for r in rows] == [
        (s, t, k) for s in ("0.01", "0.02") for t in ("90.0", "120.0") for k in ("baseline", "A")]
    # the paper's III-C: the baseline stops singular at t = 62.1 s; strategy A captures
    by = {(r["object.spin_rate"], r["capture_time"], r["strategy"]): r for r in rows}
    baseline, a = by["0.02", "120.0", "baseline"], by["0.02", "120.0", "A"]
    assert baseline["success"] == "false" and baseline["status"] == "singular" and baseline["stop_reason"] == "singular"
    assert float(baseline["stop_time_s"]) == pytest.approx(62.1, abs=0.05)
    assert math.isnan(float(baseline["energy"]))
    assert a["success"] == "true" and a["status"] == "ok" and float(a["energy"]) == pytest.approx(0.0399, abs=1e-4)
    assert a["collision_free"] == "false"  # arm 1 passes through the object, as in the paper's IV-A
    assert all(math.isnan(float(r["max_omega_base"])) for r in rows)  # not simulated
    assert len(read_results(tiny_run.results, sweep_of(TINY).columns)) == 8


def test_dask_gives_the_same_table(tiny_run, tmp_path):
    with dask_executor("local", workers=2) as executor:
        run = run_sweep(sweep_of(TINY), tmp_path, executor=executor, progress=False)
    assert without_runtime(table(run.table)) == without_runtime(table(tiny_run.table))


def test_an_interrupted_sweep_resumes_without_recomputing(tiny_run, tmp_path):
    """A run killed after three rows and in the middle of the fourth: the rerun computes the
    other five, rewrites the broken line, and gives the same table."""
    lines = tiny_run.results.read_bytes().splitlines(keepends=True)
    (tmp_path / RESULTS_NAME).write_bytes(b"".join(lines[:4]) + lines[4][:40])
    executor = CountingExecutor()
    run = run_sweep(sweep_of(TINY), tmp_path, executor=executor, progress=False)
    assert len(executor.submitted) == 5 and (run.computed, run.reused) == (5, 3)
    finished = {line.split(b",")[-1].strip().decode() for line in lines[1:4]}
    assert finished.isdisjoint(c.key for c in executor.submitted)
    assert without_runtime(run.rows) == without_runtime(table(tiny_run.table))
    assert len(read_results(tmp_path / RESULTS_NAME, sweep_of(TINY).columns)) == 8
    assert (tmp_path / RESULTS_NAME).read_bytes().count(b"\n") == 9  # header + 8 whole lines
    again = CountingExecutor()
    assert run_sweep(sweep_of(TINY), tmp_path, executor=again, progress=False).reused == 8 and not again.submitted


def test_a_folder_keeps_its_study_and_the_table_every_strategy_run_into_it(tiny_run, tmp_path):
    """A second run with another strategy adds its rows to the first run's table (not replacing
    it), a folder from before its record takes the strategies of its rows, and a sweep of other
    axes into the same folder is refused, naming both studies."""
    whole = sorted(without_runtime(table(tiny_run.table)), key=str)
    executor = CountingExecutor()
    only_a = run_sweep(sweep_of(TINY, strategies=["A"]), tmp_path / "new", executor=executor, progress=False)
    assert len(executor.submitted) == 4 and only_a.strategies == ("A",)
    executor.submitted.clear()
    baseline = run_sweep(sweep_of(TINY, strategies=["baseline"]), tmp_path / "new", executor=executor, progress=False)
    assert len(executor.submitted) == 4 and baseline.strategies == ("baseline", "A")
    assert sorted(without_runtime(table(baseline.table)), key=str) == whole
    executor.submitted.clear()
    (tmp_path / RESULTS_NAME).write_bytes(tiny_run.results.read_bytes())  # an old folder: rows, no record
    old = run_sweep(sweep_of(TINY, strategies=["A"]), tmp_path, executor=executor, progress=False)
    assert not executor.submitted and old.strategies == ("A", "baseline")
    assert sorted(without_runtime(table(old.table)), key=str) == whole
    other_axes = TINY.replace('field = "capture_time"\nvalues = [90.0, 120.0]', 'field = "planner.dt"\nvalues = [0.01, 0.02]')
    other_base = TINY.replace('base = "paper:III-C"', 'base = "paper:III-B"')
    assert other_axes != TINY != other_base
    with pytest.raises(ResultFileError, match="use another output folder"):  # its columns are not the folder's
        run_sweep(sweep_of(other_axes), tmp_path, executor=executor, progress=False)
    with pytest.raises(ScenarioError) as info:  # the same columns, another study
        run_sweep(sweep_of(other_base), tmp_path, executor=executor, progress=False)
    assert "paper:III-C" in info.value.reason and "paper:III-B" in info.value.reason and "a folder of its own" in info.value.reason
    assert not executor.submitted


def test_an_edited_base_scenario_is_a_new_sweep_and_a_comment_is_not(tmp_path):
    """Resuming reuses a case's row only while the scenario it read is the same: a changed table
    of the base file (here an [optimal] table added) runs the cases again."""
    scenario = tmp_path / "study.toml"
    scenario.write_text(PAPER_TEXT, encoding="utf-8")
    sweep_file = tmp_path / "study-sweep.toml"
    sweep_file.write_text(TINY.replace('"paper:III-C"', '"study.toml:III-C"').replace('["baseline", "A"]', '["baseline"]')
                          .replace("values = [0.01, 0.02]", "values = [0.02]").replace("values = [90.0, 120.0]", "values = [120.0]"),
                          encoding="utf-8")
    out = tmp_path / "out"

    def submitted() -> int:
        executor = CountingExecutor()
        run_sweep(load_sweep(sweep_file), out, executor=executor, progress=False)
        return len(executor.submitted)

    assert submitted() == 1
    scenario.write_text(PAPER_TEXT + "\n# a note on the study\n", encoding="utf-8")
    assert submitted() == 0
    scenario.write_text(PAPER_TEXT + "\n[optimal]\nclearance = 0.08\n", encoding="utf-8")
    assert submitted() == 1
    assert len(table(out / "table.csv")) == 1  # the earlier row is not in the new table
    # a case run after its files changed (a long sweep, a worker's own copy) is refused, not filed
    (case,) = load_sweep(sweep_file).cases()
    scenario.write_text(PAPER_TEXT + "\n[optimal]\nclearance = 0.09\n", encoding="utf-8")
    with pytest.raises(RlplanError, match="changed since the sweep was read"):
        run_case(case)


def test_a_capture_time_axis_scales_the_optimal_final_window_with_the_segments():
    """The closing window stays the same share of the plan: a whole number of intervals."""
    scenario = case_scenario("paper:III-C", [("optimal.final", 20.0), ("capture_time", 90.0)])
    assert scenario.duration == pytest.approx(90.0) and scenario.optimal.final == pytest.approx(15.0)
    assert case_scenario("paper:III-C", [("optimal.final", False), ("capture_time", 90.0)]).optimal.final is None


@pytest.mark.parametrize("value", [True, 'a "quoted" word', 3, 0.1, float("inf"), [2], {"1": 0.25}, {}, {"a b": [1, {"x": 2.5}]}])
def test_values_are_written_as_toml_that_reads_back(value):
    assert tomllib.loads(f"v = {toml_literal(value)}")["v"] == value


HOLDER = """import os, sys, time
from pathlib import Path
from rlplan.sweep import _folder_lock
with _folder_lock(Path(sys.argv[1])):
    child = os.fork()  # as a process pool's worker is: it must not keep the folder locked
    if child == 0:
        time.sleep(600)
        os._exit(0)
    print(child, flush=True)
    time.sleep(600)
"""


def test_a_second_run_into_a_running_sweeps_folder_is_refused_until_the_first_ends(tmp_path):
    """While one run holds a folder, a second is refused before it plans anything (both would
    plan the same cases and append the same rows), in this process or another; a holder that is
    killed releases it, though the worker it forked lives on."""
    executor = CountingExecutor()
    with sweep_module._folder_lock(tmp_path):
        with pytest.raises(RlplanError, match=f"another sweep \\(process {os.getpid()}: this one\\) is running into this folder"):
            run_sweep(sweep_of(TINY), tmp_path, executor=executor, progress=False)
    assert not executor.submitted and not (tmp_path / RESULTS_NAME).exists()
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(tmp_path)], stdout=subprocess.PIPE, text=True,
                              cwd=Path(__file__).resolve().parents[1])
    child = int(holder.stdout.readline())
    try:
        with pytest.raises(RlplanError, match=f"another sweep \\(process {holder.pid}\\)"):
            run_sweep(sweep_of(TINY, strategies=["baseline"]), tmp_path, executor=executor, progress=False)
        holder.kill()
        holder.wait()
        os.kill(child, 0)  # the forked child still runs, with the lock file open
        run = run_sweep(sweep_of(TINY, strategies=["baseline"]), tmp_path, executor=executor, progress=False)
        assert len(executor.submitted) == 4 and len(run.rows) == 4
    finally:
        holder.kill()
        os.kill(child, signal.SIGKILL)


def test_results_of_another_sweep_are_refused(tiny_run, tmp_path):
    (tmp_path / RESULTS_NAME).write_bytes(tiny_run.results.read_bytes())
    one_axis = '[sweep]\nbase = "paper:III-C"\n' + GOOD_AXIS
    with pytest.raises(ResultFileError, match="columns"):
        run_sweep(sweep_of(one_axis), tmp_path, executor=CountingExecutor(), progress=False)


def test_a_failing_case_is_a_row():
    """A case whose scenario cannot be built (the field was valid for the checked values only)."""
    case = sweep_of(TINY).cases()[0]
    broken = type(case)(case.base, case.reference, (("object.radius", -1.0),), "baseline")
    row = run_case(broken)
    assert row["success"] is False and row["status"].startswith("error: object.radius: must be positive")
    assert row["key"] == broken.key and row["runtime_s"] >= 0


def test_simulate_records_the_base_rate():
    sweep = sweep_of(TINY.replace('strategies = ["baseline", "A"]', 'strategies = ["A"]\nsimulate = true'))
    row = run_case(sweep.cases()[0])  # strategy A at 0.01 rad/s, 90 s, under the scenario's PD law
    assert row["success"] and 0 < row["max_omega_base"] < 1e-3


def _backend_builds(cases) -> tuple[int, int]:
    """In a worker: run ``cases`` from an empty backend cache; (builds, reuses)."""
    worker_backend.cache_clear()
    for case in cases:
        run_case(case)
    info = worker_backend.cache_info()
    return info.misses, info.hits


def test_a_worker_builds_the_model_once():
    with ProcessPoolExecutor(1) as executor:
        assert executor.submit(_backend_builds, sweep_of(TINY).cases()[:3]).result() == (1, 2)


def test_envelope_figure_and_summary(tiny_run, tmp_path):
    path = envelope_figure(tiny_run.rows, tmp_path / "envelope.png")
    assert path.read_bytes().startswith(PNG) and path.stat().st_size > 10_000
    assert [p.name for p in tmp_path.iterdir()] == ["envelope.png"]  # no temporary file left
    one_axis = envelope_figure([r for r in tiny_run.rows if r["capture_time"] == "120.0"], tmp_path / "strip.png",
                               x="object.spin_rate", y=None)
    assert one_axis.read_bytes().startswith(PNG)
    lines = strategy_summary(tiny_run.rows, ("baseline", "A"))
    assert lines[0].startswith("baseline: 4 cases, 3 succeeded") and lines[1].startswith("A: 4 cases, 4 succeeded")
    # a case over its PD target (the optimal planner's status says so) is marked in its cell
    from rlplan.optimal import PD_MISS

    reached = next(i for i, r in enumerate(tiny_run.rows) if r["success"] == "true")
    marked = [dict(r, status=f"{r['status']}, {PD_MISS} 2e-05 rad/s") if i == reached else r for i, r in enumerate(tiny_run.rows)]
    again = envelope_figure(tiny_run.rows, tmp_path / "again.png").read_bytes()
    assert again == path.read_bytes()  # the figure is a function of its rows
    assert envelope_figure(marked, tmp_path / "marked.png").read_bytes() != again


def test_the_sweep_command(tmp_path, capsys):
    (tmp_path / "tiny.toml").write_text(TINY)
    code = main(["sweep", str(tmp_path / "tiny.toml"), "--strategies", "baseline", "--workers", "1",
                 "--out", str(tmp_path / "out")])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "baseline: 4 cases, 3 succeeded" in out and f"table: {tmp_path / 'out' / 'table.csv'}" in out
    assert (tmp_path / "out" / "envelope.png").read_bytes().startswith(PNG)
    assert main(["sweep", str(tmp_path / "tiny.toml"), "--strategies", "D"]) == 2
    assert "--strategies[0]: must be one of" in capsys.readouterr().err


def test_dask_missing_says_what_to_install(monkeypatch, tmp_path, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    (tmp_path / "tiny.toml").write_text(TINY)
    assert main(["sweep", str(tmp_path / "tiny.toml"), "--dask", "local", "--out", str(tmp_path / "out")]) == 2
    assert 'pip install "rlplan[sweep]"' in capsys.readouterr().err


# ---------------------------------------------------------------- chains of optimal cases

CHAINED = TINY.replace('strategies = ["baseline", "A"]', 'strategies = ["A", "optimal"]\nchain = "object.spin_rate"')


def test_a_chain_links_each_optimal_case_to_the_one_before_along_its_axis():
    chained, plain = sweep_of(CHAINED).cases(), sweep_of(CHAINED.replace('chain = "object.spin_rate"', "")).cases()
    by = {(c.assignments, c.strategy): c for c in chained}
    for case in plain:
        mine = by[case.assignments, case.strategy]
        spin, capture = dict(case.assignments)["object.spin_rate"], dict(case.assignments)["capture_time"]
        if case.strategy == "A" or spin == 0.01:  # not chained, or a chain's first: the same case as without a chain
            assert mine.after is None and mine.key == case.key
        else:
            before = by[(("object.spin_rate", 0.01), ("capture_time", capture)), "optimal"]
            assert mine.after == before.key and mine.key != case.key
    # the chain follows the axis' values, not the order they are listed in
    reversed_order = sweep_of(CHAINED.replace("values = [0.01, 0.02]", "values = [0.02, 0.01]")).cases()
    assert {c.key for c in reversed_order} == {c.key for c in chained}
    # five values: from the middle one outward both ways
    five = sweep_of(CHAINED.replace("values = [0.01, 0.02]", "values = [0.04, 0.0, 0.03, 0.01, 0.02]")).cases()
    optimal = {dict(c.assignments)["object.spin_rate"]: c for c in five
               if c.strategy == "optimal" and dict(c.assignments)["capture_time"] == 90.0}
    after = {spin: next((s for s, o in optimal.items() if o.key == c.after), None) for spin, c in optimal.items()}
    assert after == {0.02: None, 0.01: 0.02, 0.0: 0.01, 0.03: 0.02, 0.04: 0.03}


@pytest.mark.parametrize("line, message", [('chain = "object.radius"', "must be one of the swept fields"),
                                           ("chain = 1", "must be a string")])
def test_a_chain_must_name_a_swept_field(line, message):
    with pytest.raises(ScenarioError, match=rf"sweep\.chain: {message}"):
        sweep_of(CHAINED.replace('chain = "object.spin_rate"', line))


def test_the_command_line_chain_replaces_the_file_s():
    assert parse_sweep(tomllib.loads(TINY), chain="capture_time").chain == "capture_time"
    assert parse_sweep(tomllib.loads(CHAINED), chain="none").chain is None
    assert parse_sweep(tomllib.loads(CHAINED)).chain == "object.spin_rate"
    with pytest.raises(ScenarioError, match=r"--chain: must be one of the swept fields"):
        parse_sweep(tomllib.loads(TINY), chain="object.radius")


def test_a_chained_case_runs_after_the_one_before_from_its_optimum(tmp_path, monkeypatch):
    """The scheduling alone (the cases are stand-ins): each chained case is submitted once the
    case before it has finished, with that case's optimum; its optimum is kept on disk, so a
    resumed sweep starts the rest of the chain from it; a case without one starts from nothing."""
    import rlplan.sweep as sweep_module

    calls = []

    def fake(case, previous=None):
        calls.append((case.key, previous))
        row = {**case.inputs(), "success": True, "status": "ok", "stop_reason": "", "stop_time_s": 0.0, "energy": 1.0,
               "min_S": 1.0, "min_clearance_m": 1.0, "collision_free": True, "max_omega_base": 0.0, "runtime_s": 0.0,
               "key": case.key}
        if case.strategy == "optimal" and dict(case.assignments)["capture_time"] == 120.0:  # the 90 s chain has no optima
            row["optimum"] = {"from": case.key}
        return row

    monkeypatch.setattr(sweep_module, "run_case", fake)
    sweep = sweep_of(CHAINED)
    cases = {c.key: c for c in sweep.cases()}
    run_sweep(sweep, tmp_path, executor=CountingExecutor(), progress=False)
    order = [key for key, _ in calls]
    assert sorted(order) == sorted(cases) and len(order) == 8
    for key, previous in calls:
        after = cases[key].after
        if after is None:
            assert previous is None
        else:
            assert order.index(after) < order.index(key)
            assert previous == ({"from": after} if dict(cases[key].assignments)["capture_time"] == 120.0 else None)
    kept = sorted(p.stem for p in (tmp_path / "optima").iterdir())
    assert kept == sorted(k for k, c in cases.items() if c.strategy == "optimal" and dict(c.assignments)["capture_time"] == 120.0)
    # resumed without the second cases of the chains: they start from the optima left on disk
    lines = (tmp_path / RESULTS_NAME).read_text().splitlines(keepends=True)
    seconds = {k for k, c in cases.items() if c.after is not None}
    (tmp_path / RESULTS_NAME).write_text("".join(line for line in lines if line.strip().split(",")[-1] not in seconds))
    calls.clear()
    run_sweep(sweep, tmp_path, executor=CountingExecutor(), progress=False)
    assert sorted(key for key, _ in calls) == sorted(seconds)
    assert {key: previous for key, previous in calls} == {
        k: ({"from": cases[k].after} if dict(cases[k].assignments)["capture_time"] == 120.0 else None) for k in seconds}


def test_a_chained_optimal_case_starts_from_the_optimum_before_it(tmp_path):
    """Two III-C cases, 0.02 and then 0.021 rad/s: the second from the first's optimum, which
    captures at the second's grapple velocity, clear of the object."""
    text = CHAINED.replace('strategies = ["A", "optimal"]', 'strategies = ["optimal"]').replace(
        "values = [0.01, 0.02]", "values = [0.02, 0.021]").replace("values = [90.0, 120.0]", "values = [120.0]")
    run = run_sweep(sweep_of(text), tmp_path, executor=CountingExecutor(), progress=False)
    first, second = run.rows
    assert first["success"] == second["success"] == "true" and first["collision_free"] == second["collision_free"] == "true"
    assert "from" not in first["status"] and second["status"].endswith("(from the previous case's optimum)")
    assert len(list((tmp_path / "optima").iterdir())) == 2
    assert float(second["energy"]) == pytest.approx(float(first["energy"]), rel=0.1)


def test_an_optimum_of_another_shape_starts_the_case_from_c():
    """A kept optimum of 5 intervals cannot start a 12-interval case: it is solved from C."""
    text = CHAINED.replace('strategies = ["A", "optimal"]', 'strategies = ["optimal"]').replace(
        "values = [0.01, 0.02]", "values = [0.02, 0.021]").replace("values = [90.0, 120.0]", "values = [120.0]")
    second = [c for c in sweep_of(text).cases() if c.after is not None][0]
    small = {"phi": np.zeros((6, 6)).tolist(), "phi_dot": np.zeros((6, 6)).tolist(), "phi_ddot": np.zeros((6, 6)).tolist(),
             "energy": 1.0}
    row = run_case(second, small)
    assert row["success"] is True and row["collision_free"] is True
    assert row["status"].endswith("(from C: the start from the previous case's optimum failed)")
    assert len(row["optimum"]["phi"]) == 13


def test_an_axis_can_set_an_optimal_option(monkeypatch):
    """An "optimal" case solves with its scenario's [optimal] options, which an axis may set:
    a trade study over the clearance margin (the solve stubbed: what reaches it is checked)."""
    import rlplan.optimal as optimal_module

    seen = []

    def stub(scenario, backend, options, **kwargs):
        seen.append(options)
        raise ScenarioError("stub", "not solved")

    monkeypatch.setattr(optimal_module, "optimize", stub)
    text = TINY.replace('strategies = ["baseline", "A"]', 'strategies = ["optimal"]').replace(
        'field = "object.spin_rate"\nvalues = [0.01, 0.02]', 'field = "optimal.clearance"\nvalues = [0.05, 0.08]').replace(
        "values = [90.0, 120.0]", "values = [120.0]")
    rows = [run_case(case) for case in sweep_of(text).cases()]
    assert all(row["status"] == "error: stub: not solved" for row in rows)
    assert sorted(o.clearance for o in seen) == [0.05, 0.08] and {o.intervals for o in seen} == {12}


def test_strategies_that_do_not_read_a_swept_option_plan_once(tmp_path, monkeypatch):
    """Along an ``optimal.*`` axis only the "optimal" cases differ: the baseline's and A's cases
    share one key each and are planned once; each table row shows its own axis value."""
    import rlplan.optimal as optimal_module

    def stub(*args, **kwargs):
        raise ScenarioError("stub", "not solved")

    monkeypatch.setattr(optimal_module, "optimize", stub)
    text = TINY.replace('strategies = ["baseline", "A"]', 'strategies = ["baseline", "A", "optimal"]').replace(
        'field = "object.spin_rate"\nvalues = [0.01, 0.02]', 'field = "optimal.clearance"\nvalues = [0.05, 0.08]').replace(
        "values = [90.0, 120.0]", "values = [120.0]")
    sweep = sweep_of(text)
    keys = {(c.strategy, c.assignments[0][1]): c.key for c in sweep.cases()}
    assert keys["baseline", 0.05] == keys["baseline", 0.08] and keys["A", 0.05] == keys["A", 0.08]
    assert keys["optimal", 0.05] != keys["optimal", 0.08]
    executor = CountingExecutor()
    run = run_sweep(sweep, tmp_path, executor=executor, progress=False)
    assert sorted(c.strategy for c in executor.submitted) == ["A", "baseline", "optimal", "optimal"]
    assert (run.computed, run.reused, run.shared) == (4, 0, 2)
    rows = table(run.table)
    assert [(r["optimal.clearance"], r["strategy"]) for r in rows] == [
        (c, k) for c in ("0.05", "0.08") for k in ("baseline", "A", "optimal")]
    by = {(r["optimal.clearance"], r["strategy"]): r for r in rows}
    for strategy in ("baseline", "A"):
        same = [{k: v for k, v in by[c, strategy].items() if k != "optimal.clearance"} for c in ("0.05", "0.08")]
        assert same[0] == same[1] and same[0]["status"] in ("ok", "singular")
    assert by["0.05", "optimal"]["key"] != by["0.08", "optimal"]["key"]
    assert len(read_results(run.results, sweep.columns)) == 4  # one line a key
    again = CountingExecutor()
    assert run_sweep(sweep, tmp_path, executor=again, progress=False).reused == 4 and not again.submitted


def test_a_sweep_made_in_code_holds_its_files_contents():
    """Without ``contents`` given, the sweep hashes its files itself: the stale-row guard holds."""
    from rlplan.sweep import Axis, Sweep, documents_hash

    sweep = Sweep("code", "paper:III-C", "paper:III-C", (Axis("object.spin_rate", (0.02,), "values"),), ("baseline",))
    assert sweep.contents == documents_hash("paper:III-C") == sweep_of(TINY).contents
    assert {case.contents for case in sweep.cases()} == {sweep.contents}


@pytest.mark.parametrize("axes, chain, field", [
    ((), None, "sweep.axes"),
    ((("object.spin_rate", (0.02,)), ("object.spin_rate", (0.03,))), None, "sweep.axes[1].field"),
    ((("energy", (1.0,)),), None, "sweep.axes[0].field"),
    ((("", (1.0,)),), None, "sweep.axes[0].field"),
    ((("object.spin_rate", ()),), None, "sweep.axes[0].values"),
    ((("object.spin_rate", (0.02,)),), "capture_time", "sweep.chain"),
    ((("object.no_such_field", (0.02,)),), None, "sweep.axes[0].values[0]"),
    ((("object.spin_rate", (0.02, "fast")),), None, "sweep.axes[0].values[1]"),
    ((("object.spin_rate", (0.02, 0.03, 0.02)),), None, "sweep.axes[0].values[2]"),
    ((("object.spin_rate", (0.02, None)),), None, "sweep.axes[0].values[1]"),
    ((("capture_time", (100.0, -5.0)),), None, "sweep.axes[0].values[1]"),
])
def test_a_sweep_made_in_code_is_checked_like_a_sweep_file(axes, chain, field):
    """What a sweep file is refused for, a Sweep made in code is refused for too, at the TOML
    path the file would have: before, a duplicated axis gave contradictory cases, an unknown
    field failed in every case and a chain off the axes raised ValueError from list.index."""
    from rlplan.sweep import Axis, Sweep

    with pytest.raises(ScenarioError) as info:
        Sweep("code", "paper:III-C", "paper:III-C", tuple(Axis(f, v, "values") for f, v in axes), ("baseline",), chain=chain)
    assert info.value.field == field


def test_an_axis_made_in_code_takes_a_list_of_values():
    from rlplan.sweep import Axis, Sweep

    axis = Axis("object.spin_rate", [0.02, 0.03], "values")
    assert axis.values == (0.02, 0.03)
    assert len(Sweep("code", "paper:III-C", "paper:III-C", (axis,), ("baseline",)).cases()) == 2


def test_a_broken_pool_ends_a_chained_sweep_with_the_lost_cases_named(tmp_path, monkeypatch):
    """A pool whose worker died refuses new work: the sweep keeps the finished row and says
    which cases were lost and how many chained ones wait for them, instead of a raw traceback."""
    from concurrent.futures.process import BrokenProcessPool

    import rlplan.sweep as sweep_module
    from rlplan.errors import RlplanError

    class BreakingExecutor(CountingExecutor):
        def submit(self, fn, /, *args, **kwargs):
            if self.submitted:
                raise BrokenProcessPool("a child process terminated abruptly")
            return super().submit(fn, *args, **kwargs)

    def fake(case, previous=None):
        return {**case.inputs(), "success": True, "status": "ok", "stop_reason": "", "stop_time_s": 0.0, "energy": 1.0,
                "min_S": 1.0, "min_clearance_m": 1.0, "collision_free": True, "max_omega_base": 0.0, "runtime_s": 0.0,
                "key": case.key, "optimum": {"from": case.key}}

    monkeypatch.setattr(sweep_module, "run_case", fake)
    sweep = sweep_of(CHAINED.replace('strategies = ["A", "optimal"]', 'strategies = ["optimal"]'))
    with pytest.raises(RlplanError, match=r"^2 case\(s\) were lost with their worker, and 1 chained case\(s\) wait for them"):
        run_sweep(sweep, tmp_path, executor=BreakingExecutor(), progress=False)
    assert len(read_results(tmp_path / RESULTS_NAME, sweep.columns)) == 1


def test_an_axis_is_labelled_with_its_field_s_units():
    from rlplan.sweep import axis_label

    assert axis_label("capture_time") == "capture time (s)"
    assert axis_label("robot.arms[0].links[2].mass") == "robot.arms[0].links[2].mass (kg)"
    assert axis_label("optimal.clearance") == "optimal.clearance (m)"
    assert axis_label("object.grapple[1]") == "object.grapple[1]"  # no units known: the path alone
