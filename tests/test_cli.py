"""The ``rlplan`` command line, run as a user runs it (``python -m rlplan.cli``): every
subcommand, its exit code, its one-line failure messages, and where it writes."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import re
import signal
import subprocess
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from rlplan import __version__
from rlplan.cli import main
from rlplan.errors import ScenarioError
from rlplan.results import load_arrays, load_plan, plan_metadata
from rlplan.scenario import load_scenario, optimal_options

PAPER_TEXT = resources.files("rlplan.data").joinpath("paper.toml").read_text(encoding="utf-8")
COMMANDS = ("reproduce", "check", "plan", "simulate", "optimize", "figures", "animate", "codegen", "bench", "info")
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def env(paper_backend, cache_dir):
    """The environment of every run: the session's cache (the paper robot already compiled)."""
    assert paper_backend.kind == "compiled"
    return {**os.environ, "RLPLAN_CACHE_DIR": str(cache_dir), "MPLBACKEND": "Agg"}


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("cli")


def rlplan(env, *args, cwd=None, timeout=600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rlplan.cli", *map(str, args)], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=timeout)


def run_main(capsys, *args) -> subprocess.CompletedProcess:
    """``rlplan.cli.main`` in this process (for the quick commands): its exit code and output."""
    capsys.readouterr()
    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:  # argparse: --help, usage errors
        code = exc.code
    out = capsys.readouterr()
    return subprocess.CompletedProcess(list(args), code, out.out, out.err)


def assert_ok(result) -> None:
    assert result.returncode == 0, f"exit {result.returncode}\nstdout: {result.stdout}\nstderr: {result.stderr}"


def failure_line(result, code: int) -> str:
    """The single line a failed command prints (no traceback), checked for its exit code."""
    assert result.returncode == code, f"exit {result.returncode}, expected {code}\nstderr: {result.stderr}"
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected a one-line message, got:\n{result.stderr}"
    assert lines[0].startswith("rlplan: "), lines[0]
    assert "Traceback" not in result.stderr
    return lines[0]


BACKGROUND = {
    "reproduce": lambda work: ("reproduce", "--no-figures", "--out", work / "reproduce", "--quiet"),
    "figures": lambda work: ("figures", "--out", work / "figures"),
    "bench": lambda work: ("bench", "--quick", "--out", work / "bench", "--quiet"),
}


@pytest.fixture(scope="module", autouse=True)
def long_runs(env, work):
    """The long commands, started together before the first test of this file and collected by
    their own tests: they run on the second core while the short tests run on the first."""
    running = {}
    for name, args in BACKGROUND.items():
        if name == "bench" and importlib.util.find_spec("rlplan.benchmark") is None:
            continue
        command = [sys.executable, "-m", "rlplan.cli", *map(str, args(work))]
        # output to files, not pipes: a full pipe would stall a run nobody is reading yet
        out, err = open(work / f"{name}.stdout", "w+"), open(work / f"{name}.stderr", "w+")
        running[name] = (command, out, err, subprocess.Popen(command, stdout=out, stderr=err, text=True, env=env,
                                                             cwd=work, start_new_session=True))
    finished = {}

    def result(name: str) -> subprocess.CompletedProcess:
        if name not in finished:
            command, out, err, process = running[name]
            process.wait(timeout=900)
            out.seek(0), err.seek(0)
            finished[name] = subprocess.CompletedProcess(command, process.returncode, out.read(), err.read())
        return finished[name]

    yield result
    for _, out, err, process in running.values():  # a run whose test was deselected: stop it and its compilers
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
        out.close(), err.close()


@pytest.fixture(scope="module")
def invalid_scenario(work) -> Path:
    """paper.toml with the base mass made negative."""
    text = PAPER_TEXT.replace("mass = 500.0", "mass = -500.0", 1)
    assert text != PAPER_TEXT
    path = work / "negative-mass.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def plan_file(env, work) -> Path:
    out = work / "plans" / "deeper" / "III-B.npz"
    result = rlplan(env, "plan", "paper:III-B", "--out", out, cwd=work)
    assert_ok(result)
    return out


# ---------------------------------------------------------------- help, version, info

@pytest.mark.parametrize("command", (None,) + COMMANDS)
def test_help(command, capsys):
    argv = ([command] if command else []) + ["--help"]
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: rlplan{' ' + command if command else ''}"), out[:200]
    if command is None:
        for name in COMMANDS:
            assert name in out


def test_help_through_the_interpreter(env):
    result = rlplan(env, "plan", "--help")
    assert_ok(result)
    assert "--set" in result.stdout and "--out" in result.stdout


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"rlplan {__version__}"


def test_no_command_and_an_unknown_command_exit_2(capsys):
    for args in ((), ("frobnicate",), ("plan",), ("plan", "paper:III-B", "--bogus")):
        result = run_main(capsys, *args)
        assert result.returncode == 2, (args, result.stderr)
        assert "usage: rlplan" in result.stderr and "Traceback" not in result.stderr


def test_info(env, cache_dir):
    result = rlplan(env, "info")
    assert_ok(result)
    assert f"rlplan {__version__}" in result.stdout and "casadi" in result.stdout
    assert f"cache folder: {cache_dir}" in result.stdout
    assert "C compiler:" in result.stdout and "backend: compiled" in result.stdout
    assert "backend: casadi, as --backend asks" in rlplan(env, "info", "--backend", "casadi").stdout
    named = rlplan({**env, "CC": "/nonexistent"}, "info").stdout
    assert "$CC='/nonexistent' does not run" in named and "backend: casadi" in named


# ---------------------------------------------------------------- check and bad input

@pytest.mark.parametrize("case", ["III-B", "III-C", "IV-A", "IV-B", "IV-C"])
def test_check_accepts_every_paper_case(capsys, case):
    result = run_main(capsys, "check", f"paper:{case}")
    assert_ok(result)
    assert result.stdout.startswith(f"paper:{case}: valid.")
    assert load_scenario(f"paper:{case}").hash[:12] in result.stdout
    assert "optimal planner" not in result.stdout  # no [optimal] table: nothing to say


def test_check_shows_the_optimal_options_the_scenario_changes(capsys):
    result = run_main(capsys, "check", "paper:III-C", "--set", "optimal.clearance=0.08", "--set", "optimal.pd_base_rate=false",
                      "--set", "optimal.capture_angular_velocity=[2]")
    assert_ok(result)
    assert result.stdout.rstrip().endswith(
        "; optimal planner: capture_angular_velocity = [2], clearance = 0.08, pd_base_rate = false")
    line = failure_line(run_main(capsys, "check", "paper:III-C", "--set", "optimal.capture_angular_velocity=[1, 2]"), 2)
    assert "optimal.capture_angular_velocity" in line and "cannot all turn" in line


def test_check_an_invalid_scenario_names_the_field(env, capsys, invalid_scenario):
    for result in (rlplan(env, "check", f"{invalid_scenario}:III-B"),
                   run_main(capsys, "check", invalid_scenario, "--case", "III-B")):
        line = failure_line(result, 2)
        assert "robot.base.mass" in line and "-500" in line


def test_check_a_file_with_several_cases_asks_for_one(capsys):
    line = failure_line(run_main(capsys, "check", "paper"), 2)
    assert "cases" in line and "III-B" in line
    line = failure_line(run_main(capsys, "check", "paper:V-Z"), 2)
    assert "cases" in line and "V-Z" in line


@pytest.mark.parametrize("content", [
    "[robot.base\nmass = 500.0\n",
    "robot = { base = { mass = 500.0 }\n",
    PAPER_TEXT[: len(PAPER_TEXT) // 2] + "\n[[[",
    b"\xff\xfe\x00garbage\x80",
], ids=["unclosed-table", "unclosed-inline-table", "cut-in-half", "not-utf8"])
def test_a_corrupted_toml_file_exits_2_with_one_line(env, capsys, work, content):
    path = work / "corrupted.toml"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    line = failure_line(run_main(capsys, "check", path), 2)
    assert str(path) in line
    line = failure_line(rlplan(env, "plan", path, "--out", work / "never.npz"), 2)
    assert str(path) in line


def test_a_nonexistent_scenario_file_exits_2_with_one_line(env, capsys, work):
    missing = work / "no" / "such" / "scenario.toml"
    line = failure_line(rlplan(env, "check", missing, cwd=work), 2)
    assert str(missing) in line
    for command in ("plan", "simulate"):
        line = failure_line(run_main(capsys, command, missing, "--out", work / "never.npz"), 2)
        assert str(missing) in line


def test_set_overrides_are_validated(capsys):
    line = failure_line(run_main(capsys, "check", "paper:III-B", "--set", "robot.base.mass=-1"), 2)
    assert "robot.base.mass" in line
    line = failure_line(run_main(capsys, "check", "paper:III-B", "--set", "object.spin_rate"), 2)
    assert "path=value" in line
    line = failure_line(run_main(capsys, "check", "paper:III-B", "--set", "robot..mass=1"), 2)
    assert "robot..mass" in line
    result = run_main(capsys, "check", "paper:III-B", "--set", "object.spin_rate=0.03", "--set", "planner.dt=0.02")
    assert_ok(result)


def test_a_failing_command_does_not_touch_an_existing_result(env, work, invalid_scenario, plan_file):
    """An invalid scenario, a corrupted plan: nothing is written, the sentinel stays as it was."""
    folder = work / "sentinel"
    folder.mkdir()
    sentinel = folder / "result.npz"
    sentinel.write_bytes(b"an earlier result")
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    for command in ("plan", "simulate"):
        line = failure_line(rlplan(env, command, f"{invalid_scenario}:III-B", "--out", sentinel, cwd=work), 2)
        assert "robot.base.mass" in line
    corrupted = work / "corrupted-plan.npz"
    corrupted.write_bytes(plan_file.read_bytes()[:5000])
    line = failure_line(rlplan(env, "simulate", corrupted, "--out", sentinel, cwd=work), 2)
    assert str(corrupted) in line
    line = failure_line(rlplan(env, "animate", corrupted, "--out", folder / "movie.gif", cwd=work), 2)
    assert str(corrupted) in line
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before


def test_an_absurd_duration_is_refused_not_a_traceback(env, work):
    """1e12 s at dt = 0.01 s is 1e14 steps: refused as bad input naming the field, not an
    out-of-memory traceback from inside the planner."""
    out = work / "absurd.npz"
    line = failure_line(rlplan(env, "plan", "paper:III-B", "--set", "segments[0].duration=1e12", "--out", out), 2)
    assert "segments[0].duration" in line or "planner.dt" in line
    assert not out.exists()


# ---------------------------------------------------------------- plan

def test_plan_writes_where_out_says(plan_file):
    assert plan_file.is_file() and plan_file.with_suffix(".csv").is_file()
    plan = load_plan(plan_file)
    assert plan.ok and plan.t[-1] == pytest.approx(120.0) and plan.backend == "compiled"
    meta = plan_metadata(plan_file)
    scenario = load_scenario("paper:III-B")
    assert meta["scenario_label"] == "paper:III-B" and meta["scenario_hash"] == scenario.hash == plan.scenario_hash
    header = plan_file.with_suffix(".csv").read_text().splitlines()[0].split(",")
    assert header[:4] == ["t_s", "x_b_m", "y_b_m", "theta_b_rad"] and "omega_b_rad_s" in header and "S" in header
    rows = plan_file.with_suffix(".csv").read_text().splitlines()
    assert len(rows) == 1 + len(plan.t)
    assert [p.name for p in plan_file.parent.iterdir() if p.name.startswith(".")] == []


def test_plan_at_the_singularity_exits_3_naming_the_time(env, work):
    """III-C stops at t = 62.1 +- 0.2 s (the paper, issue 4); the CLI names the time and writes the
    plan up to there (here at the default path)."""
    result = rlplan(env, "plan", "paper:III-C", cwd=work)
    line = failure_line(result, 3)
    named = re.search(r"t = (\d+\.\d+) s", line)
    assert named and float(named.group(1)) == pytest.approx(62.1, abs=0.2), line
    assert "singular" in line
    out = work / "results" / "paper_III-C-plan.npz"
    assert str(out.relative_to(work)) in line or str(out) in line
    plan = load_plan(out)
    assert plan.status == "singular" and plan.t[-1] == pytest.approx(62.1, abs=0.2)
    assert plan.t[-1] < plan.stop.time == pytest.approx(62.1, abs=0.2)


def test_plan_says_where_its_links_collide(capsys, tmp_path, monkeypatch, cache_dir):
    """The paper's IV-A: arm 1 passes through the object (its fig 9), and ``plan`` says so, with
    the link and the span; IV-B's via points keep it clear (the paper's fig 12)."""
    monkeypatch.setenv("RLPLAN_CACHE_DIR", str(cache_dir))
    result = run_main(capsys, "plan", "paper:IV-A", "--out", str(tmp_path / "a.npz"))
    assert_ok(result)
    span = re.search(r"COLLIDES: arm1 link 3 / object (\d+\.\d+)-(\d+\.\d+) s, (\d+\.?\d*) mm deep", result.stdout)
    assert span, result.stdout
    # the link is inside the disk from about 71 s to the capture at 100 s (README), by 68 mm
    assert float(span[1]) == pytest.approx(71.0, abs=0.5) and float(span[2]) == pytest.approx(100.5, abs=0.5)
    assert 50 < float(span[3]) < 90
    result = run_main(capsys, "plan", "paper:IV-B", "--out", str(tmp_path / "b.npz"))
    assert_ok(result)
    assert "collision-free (min clearance" in result.stdout and "COLLIDES" not in result.stdout


#: a three-arm servicer (a user's file): the paper's strategies do not apply to it
LONG_ARM = """links = [
  { length = 0.8, mass = 8.0, inertia = 0.5, com = 0.4 },
  { length = 0.8, mass = 8.0, inertia = 0.5, com = 0.4 },
  { length = 0.6, mass = 5.0, inertia = 0.2, com = 0.3 },
]"""
THREE_ARMS = """\
name = "tri"
description = "three-arm planar servicer"

[robot.base]
mass = 300.0
inertia = 50.0
size = [1.0, 1.0]

[[robot.arms]]
name = "a1"
mount = [0.0, 0.5]
mount_angle_deg = 90.0
{LONG_ARM}

[[robot.arms]]
name = "a2"
mount = [0.0, -0.5]
mount_angle_deg = -90.0
{LONG_ARM}

[[robot.arms]]
name = "a3"
mount = [0.5, 0.0]
mount_angle_deg = 0.0
links = [
  { length = 0.6, mass = 8.0, inertia = 0.5, com = 0.3 },
  { length = 0.6, mass = 8.0, inertia = 0.5, com = 0.3 },
  { length = 0.3, mass = 3.0, inertia = 0.1, com = 0.15 },
]

[start]
base = [0.0, 0.0, 0.0]
ee = [
  { x = 0.9, y = 1.2, theta = 0.0, branch = "negative" },
  { x = 0.9, y = -1.2, theta = 0.0, branch = "positive" },
  { x = 1.1, y = 0.0, theta = 0.0, branch = "positive" },
]

[object]
center = [2.0, 0.0]
radius = 0.4
spin_rate = 0.01
grapple = [[2.0, 0.4], [2.0, -0.4], [1.6, 0.0]]

[planner]
dt = 0.01

[control]
law = "pd"
kp = 49.0
kd = 16.0

[[segments]]
level = "task"
duration = 100.0
independent = ["ee1.x", "ee1.y", "ee2.x", "ee2.y", "ee3.x", "ee3.y"]
capture = true
""".replace("{LONG_ARM}", LONG_ARM)


def test_the_paper_s_strategies_are_refused_on_another_robot_by_name(capsys, tmp_path, no_work):
    """Strategies A, B, C are the paper's segments for its two 3-link arms: on three arms the
    default start is cold (auto), and asking for C names the flag and the robot's arms, before
    any model is built."""
    from rlplan.optimal import strategy_plan
    from rlplan.sweep import auto_start, strategy_refusal

    path = tmp_path / "tri.toml"
    path.write_text(THREE_ARMS, encoding="utf-8")
    tri, paper = load_scenario(path), load_scenario("paper:III-C")
    assert auto_start(tri) == "none" and auto_start(paper) == "C"
    assert strategy_refusal("C", paper) is None
    line = failure_line(run_main(capsys, "optimize", str(path), "--warm-start", "C"), 2)
    assert line.startswith("rlplan: --warm-start: ") and "(3, 3, 3)" in line and "cold" in line, line
    with pytest.raises(ScenarioError) as info:
        strategy_plan("D", paper, None)
    assert info.value.field == "strategy" and "A, B or C" in info.value.reason
    with pytest.raises(ScenarioError) as info:
        strategy_plan("B", tri, None)
    assert info.value.field == "strategy" and "IV-B" in info.value.reason
    at_rest = load_scenario("paper:III-C")
    assert strategy_refusal("A", dataclasses.replace(at_rest, object=None)).field == "object"
    # the paper's robot moved 6 m along x: C's absolute ends are out of its reach, so auto is cold
    shift = ("start.base=[6.0, 0.0, 0.0]", "start.ee[0].x=6.3", "start.ee[1].x=6.7", "object.center=[8.0, 1.0]",
             "object.grapple=[[8.0, 1.5], [8.0, 0.5]]")
    assert auto_start(load_scenario("paper:III-C", overrides=shift)) == "none"
    line = failure_line(run_main(capsys, "optimize", "paper:III-C", *(f"--set={a}" for a in shift), "--warm-start", "C"), 2)
    assert line.startswith("rlplan: --warm-start: C (the paper's IV-C) cannot be planned on this scenario: ") and "reach" in line, line


def test_set_makes_the_singular_case_plannable(env, work):
    out = work / "III-C-at-rest.npz"
    result = rlplan(env, "plan", "paper:III-C", "--set", "object.spin_rate=0.0", "--out", out)
    assert_ok(result)
    assert "ok" in result.stdout
    plan = load_plan(out)
    assert plan.ok and plan.t[-1] == pytest.approx(120.0)
    meta = plan_metadata(out)
    assert meta["scenario"]["object"]["spin_rate"] == 0.0
    # the override changes the scenario's hash: the result records what was actually planned
    assert meta["scenario_hash"] != load_scenario("paper:III-C").hash
    assert meta["scenario_hash"] == load_scenario("paper:III-C", overrides=("object.spin_rate=0.0",)).hash


# ---------------------------------------------------------------- simulate

def test_simulate_a_plan_file_and_the_same_scenario_agree(env, work, plan_file):
    from_file, from_scenario = work / "sim" / "from-file.npz", work / "sim" / "from-scenario.npz"
    a = rlplan(env, "simulate", plan_file, "--out", from_file)
    assert_ok(a)
    b = rlplan(env, "simulate", "paper:III-B", "--out", from_scenario)
    assert_ok(b)
    for out in (from_file, from_scenario):
        assert out.is_file() and out.with_suffix(".csv").is_file()
        assert "max |omega_base|" in (a.stdout if out == from_file else b.stdout)
    arrays_a, header_a = load_arrays(from_file, "simulation")
    arrays_b, header_b = load_arrays(from_scenario, "simulation")
    assert header_a["law"] == header_b["law"] == "pd"
    assert header_a["scenario_hash"] == header_b["scenario_hash"] == load_scenario("paper:III-B").hash
    for key in ("t", "q", "v", "tau", "h"):
        assert np.array_equal(arrays_a[key], arrays_b[key]), key
    assert header_a["metrics"]["max_omega_base"] < 1e-4


def test_simulate_with_another_law(env, work, plan_file):
    out = work / "sim" / "computed-torque.npz"
    result = rlplan(env, "simulate", plan_file, "--law", "computed_torque", "--out", out)
    assert_ok(result)
    _, header = load_arrays(out, "simulation")
    assert header["law"] == "computed_torque"
    assert header["metrics"]["max_omega_base"] < 1e-9


# ---------------------------------------------------------------- reproduce, figures, animate

def test_reproduce_without_figures(long_runs, work):
    out = work / "reproduce"
    result = long_runs("reproduce")
    assert_ok(result)
    names = sorted(p.name for p in out.iterdir())
    cases = ("III-B", "III-C", "IV-A", "IV-B", "IV-C")
    assert names == sorted([f"{c}-plan.{ext}" for c in cases for ext in ("npz", "csv")] + ["summary.json"])
    def refuse(constant):
        raise ValueError(f"{constant} is not JSON")

    rows = json.loads((out / "summary.json").read_text(), parse_constant=refuse)  # strict JSON: jq reads it
    assert [r["case"] for r in rows] == [f"paper:{c}" for c in cases]
    status = {r["case"]: r["status"] for r in rows}
    assert status == {"paper:III-B": "ok", "paper:III-C": "singular", "paper:IV-A": "ok", "paper:IV-B": "ok", "paper:IV-C": "ok"}
    iii_c = rows[1]
    assert iii_c["duration_s"] == pytest.approx(62.1, abs=0.2)
    assert iii_c["target_position_error_m"] is None  # it never reached the targets: NaN, written as null
    for case in cases:
        assert load_plan(out / f"{case}-plan.npz").status == status[f"paper:{case}"]


def test_figures(long_runs, work):
    out = work / "figures"
    result = long_runs("figures")
    assert_ok(result)
    names = sorted(p.name for p in out.iterdir())
    assert names == [f"fig{n:02d}.png" for n in range(2, 23)]
    for name in names:
        assert (out / name).read_bytes()[:8] == PNG, name
    assert "wrote 21 figures" in result.stdout


def test_animate(env, work, plan_file):
    out = work / "movies" / "III-B.gif"
    result = rlplan(env, "animate", plan_file, "--out", out, "--frames", "6")
    assert_ok(result)
    written = Path(result.stdout.strip().split("wrote ", 1)[1])
    assert written.parent == out.parent and written.is_file()
    magic = written.read_bytes()[:12]
    assert magic[:6] in (b"GIF87a", b"GIF89a") or magic[4:8] == b"ftyp"  # GIF, or MP4 with ffmpeg
    assert [p.name for p in out.parent.iterdir()] == [written.name]  # no temporary file left


# ---------------------------------------------------------------- codegen, bench, optimize

def test_codegen_builds_then_reuses(env, work):
    out = work / "generated"
    first = rlplan(env, "codegen", "--structure", "1", "--out", out)
    assert_ok(first)
    assert "(1,): built" in first.stdout
    folders = [p for p in out.iterdir() if not p.name.startswith(".")]
    assert len(folders) == 1 and (folders[0] / "manifest.json").is_file()
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []
    again = rlplan(env, "codegen", "--structure", "1", "--out", out)
    assert_ok(again)
    assert "(1,): reused" in again.stdout and str(folders[0]) in again.stdout


def test_codegen_of_the_paper_robot_reuses_the_session_cache(env, cache_dir):
    result = rlplan(env, "codegen")
    assert_ok(result)
    assert "(3, 3): reused" in result.stdout and str(cache_dir) in result.stdout


@pytest.mark.parametrize("structure", ["0", "1,,2", "x", "3,-1"])
def test_codegen_refuses_a_bad_structure(capsys, structure):
    line = failure_line(run_main(capsys, "codegen", "--structure", structure), 2)
    assert "--structure" in line


def test_bench_quick(long_runs, work):
    assert importlib.util.find_spec("rlplan.benchmark") is not None, "rlplan.benchmark has not landed yet"
    out = work / "bench"
    result = long_runs("bench")
    assert_ok(result)
    written = list(out.glob("*.json"))
    assert written, f"bench --quick wrote no JSON into {out}"
    for path in written:
        json.loads(path.read_text())


def test_optimize_help(env):
    result = rlplan(env, "optimize", "--help")
    assert_ok(result)
    for option in ("--intervals", "--warm-start", "--max-time", "--mu-init", "--no-quick-start", "--out", "--objective",
                   "--jerk-weight", "--orientation", "--capture-angular-velocity"):
        assert option in result.stdout


def test_optimize_passes_the_objective_and_capture_options_on_and_records_them(capsys, monkeypatch, work, paper_backend):
    """Arms are numbered from 1 on the command line (ee1) and from 0 in OptimalOptions. The
    solve itself is stubbed (it returns strategy C's plan as its "optimum"): what is checked is
    what reaches it, and that the written file records the options."""
    from rlplan import optimal

    seen = []

    def stub(scenario, backend, options, warm_start=None, warm_label="none", progress=None):
        seen.append(options)
        nodes = np.zeros((options.intervals + 1, 6))
        return optimal.OptimalResult(True, "stubbed", warm_start, np.zeros(options.intervals + 1), nodes, nodes, nodes, "phi1",
                                     1.0, 0.5, 3, 0.1, 0.1, 0.0, (), options.intervals, warm_label)

    monkeypatch.setattr(optimal, "optimize", stub)
    out = work / "stub.npz"
    result = run_main(capsys, "optimize", "paper:III-C", "--warm-start", "C", "--objective", "kinetic", "--jerk-weight", "1e5",
                      "--orientation", "2=1.5", "--orientation-weight", "10", "--capture-angular-velocity", "2", "--out", out)
    assert_ok(result)
    (options,) = seen
    assert (options.objective, options.jerk_weight, options.orientation, options.orientation_weight,
            options.capture_angular_velocity) == ("kinetic", 1e5, {1: 1.5}, 10.0, (1,))
    recorded = plan_metadata(out)["optimal"]["options"]
    assert {key: recorded[key] for key in ("objective", "jerk_weight", "orientation", "orientation_weight", "capture_angular_velocity")} \
        == {"objective": "kinetic", "jerk_weight": 1e5, "orientation": {"2": 1.5}, "orientation_weight": 10.0,
            "capture_angular_velocity": [2]}
    # the record is an [optimal] table: read back, it is every option the solve was given
    assert optimal_options(recorded, (3, 3)) == options and recorded["intervals"] == 12 and recorded["pd_base_rate"] == 1e-5
    # that file starts a neighbouring case: its nodes and interval count, the options given again
    warm, plan = [], load_plan(out)
    monkeypatch.setattr(optimal, "optimize", lambda s, b, options, warm_start=None, **k: warm.append((options, warm_start)) or
                        stub(s, b, options, warm_start=plan, **k))
    assert_ok(run_main(capsys, "optimize", "paper:III-C", "--warm-start", out, "--capture-angular-velocity", "2",
                       "--out", work / "next.npz"))
    ((options, start),) = warm
    assert isinstance(start, optimal.Optimum) and start.intervals == options.intervals == 12 and start.energy == 0.5
    assert options.capture_angular_velocity == (1,) and options.objective == "energy"


def test_optimize_takes_the_scenario_s_optimal_table_and_a_flag_replaces_one_value(capsys, monkeypatch, work):
    """A study's options in its scenario file: the [optimal] table, with --intervals given too."""
    from rlplan import optimal

    seen = []

    def stub(scenario, backend, options, **kwargs):
        seen.append(options)
        raise optimal.ScenarioError("stub", "solved no further")

    monkeypatch.setattr(optimal, "optimize", stub)
    path = work / "study.toml"
    path.write_text(PAPER_TEXT + "\n[optimal]\nintervals = 10\nclearance = 0.08\npd_base_rate = false\n"
                    "capture_angular_velocity = [2]\nmu_init = 0.01\nobjective = \"kinetic\"\n", encoding="utf-8")
    result = run_main(capsys, "optimize", f"{path}:III-C", "--intervals", "14", "--warm-start", "none", "--out", work / "study.npz")
    assert result.returncode != 0 and "solved no further" in result.stderr
    (options,) = seen
    assert (options.intervals, options.clearance, options.pd_base_rate, options.capture_angular_velocity) == (14, 0.08, None, (1,))
    # the table's values that have flags, the flags not given; and neither: the default
    assert (options.mu_init, options.objective, options.max_time) == (0.01, "kinetic", 60.0)
    assert options.quick_start
    run_main(capsys, "optimize", f"{path}:III-C", "--no-quick-start", "--warm-start", "none", "--out", work / "study.npz")
    assert not seen[-1].quick_start and seen[-1].intervals == 10
    path.write_text(path.read_text() + "quick_start = false\n", encoding="utf-8")
    run_main(capsys, "optimize", f"{path}:III-C", "--warm-start", "none", "--out", work / "study.npz")
    assert not seen[-1].quick_start  # the table's
    run_main(capsys, "optimize", f"{path}:III-C", "--quick-start", "--warm-start", "none", "--out", work / "study.npz")
    assert seen[-1].quick_start  # the flag's, over the table's


def test_only_an_option_a_flag_gave_is_named_by_the_flag():
    """An [optimal] table's value that fails (e.g. on the case's start) keeps its own name."""
    from rlplan.errors import ScenarioError
    from rlplan.optimal import flags_named

    for given, field in (({"capture_angular_velocity": (1,)}, "--capture-angular-velocity"), ({}, "optimal.capture_angular_velocity")):
        with pytest.raises(ScenarioError) as info, flags_named(given):
            raise ScenarioError("optimal.capture_angular_velocity", "singular at the start")
        assert info.value.field == field


TWICE = ("--capture-angular-velocity", "2", "--capture-angular-velocity", "2")
BOTH = ("--capture-angular-velocity", "1", "--capture-angular-velocity", "2")


@pytest.mark.parametrize("flags, reason", [
    (("--orientation", "3=0.1"), "numbered 1 to 2"), (("--orientation", "1=up"), "in rad"),
    (("--orientation", "0=0.1"), "numbered 1 to 2"), (("--orientation", "1=0.1", "--orientation", "1=0.2"), "arm 1 twice"),
    (("--capture-angular-velocity", "ee1"), "numbered 1 to 2"), (("--capture-angular-velocity", "\u00b2"), "numbered 1 to 2"),
    (TWICE, "an arm twice"), (BOTH, "cannot all turn"),
    (("--jerk-weight", "-1"), "non-negative"), (("--objective", "kinetic", "--max-time", "-1"), "positive number"),
    (("--max-time", "0"), "positive number")])
def test_optimize_refuses_a_bad_option_naming_the_flag(capsys, monkeypatch, flags, reason):
    """Before any plan is made: the strategy planner is not reached."""
    from rlplan import optimal

    monkeypatch.setattr(optimal, "strategy_plan", lambda *a: pytest.fail("a strategy was planned before the checks"))
    result = run_main(capsys, "optimize", "paper:III-C", *flags)
    flag = flags[-2]
    assert result.returncode == 2 and f"rlplan: {flag}: " in result.stderr and reason in result.stderr, result.stderr


def test_optimize_runs_and_a_failed_solve_exits_4_naming_the_binding_constraints(env, work):
    """A real run: IPOPT within a 3 s limit on 10 intervals does not converge on III-C yet, and
    the command says why in one line, writing no result file."""
    out = work / "optimal.npz"
    result = rlplan(env, "optimize", "paper:III-C", "--intervals", "10", "--max-time", "3", "--warm-start", "B",
                    "--out", out)
    if result.returncode == 0:  # converged: then the verified plan is written
        assert out.is_file() and load_plan(out).ok
        return
    line = failure_line(result, 4)
    assert "optimisation failed" in line and "binding constraints" in line
    assert not out.exists()


def test_optimize_refuses_a_warm_start_file_without_an_optimum(env, work):
    """--warm-start takes a neighbouring case's optimal plan file; a plain plan has no nodes."""
    plain = work / "III-B-plan.npz"
    assert_ok(rlplan(env, "plan", "paper:III-B", "--out", plain))
    line = failure_line(rlplan(env, "optimize", "paper:III-C", "--warm-start", plain, "--out", work / "o.npz"), 2)
    assert "--warm-start" in line and "no optimum's nodes" in line
    line = failure_line(rlplan(env, "optimize", "paper:III-C", "--warm-start", work / "missing.npz"), 2)
    assert "--warm-start" in line and "not a file" in line
    assert not (work / "o.npz").exists()


@pytest.fixture
def blocker(work):
    """A regular file where an output folder would have to be."""
    path = work / "a-regular-file"
    path.write_text("not a folder")
    yield path
    assert path.read_text() == "not a folder"


def test_plan_to_an_unwritable_out_path_is_a_one_line_failure(env, blocker):
    """--out under a regular file cannot be written: exit 2 with one line naming the path, not
    an OSError traceback."""
    result = rlplan(env, "plan", "paper:III-B", "--set", "segments[0].duration=2.0", "--out", blocker / "plan.npz")
    assert str(blocker) in failure_line(result, 2)


def test_codegen_to_an_unwritable_out_path_is_a_one_line_failure(env, blocker):
    """The same for the cache folder of codegen (exit 2, or 5 as a build failure)."""
    result = rlplan(env, "codegen", "--structure", "1", "--out", blocker)
    line = failure_line(result, result.returncode if result.returncode in (2, 5) else 2)
    assert str(blocker) in line


# ---------------------------------------------------------------- outputs checked before any work

@pytest.fixture
def no_work(monkeypatch):
    """Any model load fails the test: a refused output path must be refused before it."""
    import rlplan.backend

    def refuse(*args, **kwargs):
        raise AssertionError("work started before the output path was checked")

    monkeypatch.setattr(rlplan.backend, "load_backend", refuse)


@pytest.mark.parametrize("command, why", [
    (("plan", "paper:III-B", "--out", "{folder}"), "is a folder"),
    (("plan", "paper:III-B", "--out", "{folder}/same.csv"), "must name a .npz file"),
    (("plan", "paper:III-B", "--out", "{folder}/no-suffix"), "must name a .npz file"),
    (("plan", "paper:III-B", "--out", "{file}/plan.npz"), "is a file, not a folder"),
    (("simulate", "paper:III-B", "--out", "{folder}"), "is a folder"),
    (("optimize", "paper:III-C", "--out", "{folder}"), "is a folder"),
    (("capture", "--out", "{file}"), "is a file, not a folder"),
    (("reproduce", "--out", "{file}"), "is a file, not a folder"),
    (("figures", "--out", "{file}/figures"), "is a file, not a folder"),
    (("sweep", "sweep-iii-c", "--out", "{file}"), "is a file, not a folder"),
])
def test_an_output_that_cannot_be_written_is_refused_before_any_work(capsys, tmp_path, no_work, command, why):
    """A solve of minutes is not lost to a bad --out, and the message names the user's path."""
    folder, file = tmp_path / "existing-folder", tmp_path / "existing-file"
    folder.mkdir()
    file.write_text("kept")
    args = [a.format(folder=folder, file=file) for a in command]
    line = failure_line(run_main(capsys, *args), 2)
    assert line.startswith("rlplan: --out: ") and why in line and args[-1].split("/")[-1] in line, line
    assert file.read_text() == "kept" and list(folder.iterdir()) == []


def test_a_variant_s_default_name_carries_its_hash_so_the_case_s_own_result_stays(capsys, tmp_path, monkeypatch, cache_dir):
    """``rlplan plan CASE --set ...`` and then ``rlplan plan CASE``: two files, not one replaced."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("RLPLAN_CACHE_DIR", str(cache_dir))
    assert_ok(run_main(capsys, "plan", "paper:III-B", "--set", "segments[0].duration=2.0", "--quiet"))
    assert_ok(run_main(capsys, "plan", "paper:III-B", "--quiet"))
    variant = load_scenario("paper:III-B", overrides=("segments[0].duration=2.0",))
    names = sorted(p.name for p in (tmp_path / "results").iterdir())
    assert names == sorted([f"paper_III-B-{variant.hash[:8]}-plan.npz", f"paper_III-B-{variant.hash[:8]}-plan.csv",
                            "paper_III-B-plan.npz", "paper_III-B-plan.csv"])
    assert load_plan(tmp_path / "results" / f"paper_III-B-{variant.hash[:8]}-plan.npz").t[-1] == pytest.approx(2.0)
    # simulating the variant's plan file: named after it, not after the case
    assert_ok(run_main(capsys, "simulate", f"results/paper_III-B-{variant.hash[:8]}-plan.npz", "--quiet"))
    assert (tmp_path / "results" / f"paper_III-B-{variant.hash[:8]}-sim.npz").exists()
    assert not (tmp_path / "results" / "paper_III-B-sim.npz").exists()


def test_a_name_with_path_parts_stays_a_file_name_in_results(capsys, tmp_path, monkeypatch, cache_dir):
    """A scenario's ``name`` and ``case`` make the default file name; "/" and ".." in them stay in
    the name: nothing is written outside results/."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("RLPLAN_CACHE_DIR", str(cache_dir))
    (tmp_path / "inner").mkdir()
    monkeypatch.chdir(tmp_path / "inner")
    assert_ok(run_main(capsys, "plan", "paper:III-B", "--set", "name=../../evil", "--set", "case=../x",
                       "--set", "segments[0].duration=1.0", "--quiet"))
    written = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*") if p.is_file())
    assert len(written) == 2 and all(name.startswith("inner/results/_.._.._evil_.._x-") for name in written), written


def test_a_copy_of_a_shipped_file_does_not_replace_the_shipped_case_s_result(capsys, tmp_path, monkeypatch, cache_dir):
    """A user's edited copy of the paper's file keeps its ``name`` (paper), so its cases have the
    shipped cases' labels: its default name carries its hash, and the shipped case's file stays."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("RLPLAN_CACHE_DIR", str(cache_dir))
    (tmp_path / "mine.toml").write_text(PAPER_TEXT.replace("mass = 500.0", "mass = 800.0", 1))
    mine = load_scenario("mine.toml:III-B")
    assert mine.label == "paper:III-B" and mine.hash != load_scenario("paper:III-B").hash
    assert_ok(run_main(capsys, "plan", "paper:III-B", "--quiet"))
    shipped = (tmp_path / "results" / "paper_III-B-plan.npz").read_bytes()
    assert_ok(run_main(capsys, "plan", "mine.toml:III-B", "--quiet"))
    assert (tmp_path / "results" / "paper_III-B-plan.npz").read_bytes() == shipped
    assert (tmp_path / "results" / f"paper_III-B-{mine.hash[:8]}-plan.npz").exists()


def test_a_result_is_not_written_over_the_file_it_is_made_from(capsys, plan_file, no_work):
    """``simulate PLAN --out PLAN`` would replace the plan by its simulation (and its CSV by the
    simulation's); ``optimize --warm-start FILE --out FILE`` the optimum it starts from."""
    before = plan_file.read_bytes(), plan_file.with_suffix(".csv").read_bytes()
    for command in (("simulate", plan_file, "--out", plan_file),
                    ("optimize", "paper:III-C", "--warm-start", plan_file, "--out", plan_file)):
        line = failure_line(run_main(capsys, *command), 2)
        assert line.startswith(f"rlplan: --out: {plan_file} is {plan_file}, which this command reads"), line
    assert (plan_file.read_bytes(), plan_file.with_suffix(".csv").read_bytes()) == before
    scenario = plan_file.parent / "scenario.csv"  # a scenario named .csv: the plan's CSV would replace it
    scenario.write_text(PAPER_TEXT)
    line = failure_line(run_main(capsys, "plan", f"{scenario}:III-B", "--out", scenario.with_suffix(".npz")), 2)
    assert line.startswith(f"rlplan: --out: {scenario} is {scenario}, which this command reads") and scenario.read_text() == PAPER_TEXT


def test_a_capture_s_plan_file_is_named_as_such_by_simulate_and_animate(capsys, tmp_path, plan_file, no_work):
    """``rlplan capture`` records its spatial scenario by name: simulate and animate say what
    the file is instead of failing on the name as a table."""
    from rlplan.results import save_plan

    captured = save_plan(load_plan(plan_file), tmp_path / "spatial-capture.npz", {"scenario": "spatial"})
    for command in (("simulate", captured), ("animate", captured, "--out", tmp_path / "a.gif")):
        line = failure_line(run_main(capsys, *command), 2)
        assert "a spatial capture's plan" in line and "'spatial'" in line and str(captured) in line, line


def test_simulate_refuses_scenario_flags_with_a_plan_file(capsys, plan_file, no_work):
    for flag, value in (("--set", "control.kp=100"), ("--case", "III-C")):
        line = failure_line(run_main(capsys, "simulate", plan_file, flag, value, "--out", plan_file.parent / "x.npz"), 2)
        assert line.startswith(f"rlplan: {flag}: applies to a scenario, not to a plan file") and "--kp" in line


def test_simulating_a_scenario_whose_plan_stops_says_so_as_plan_does(capsys, tmp_path, monkeypatch, cache_dir):
    monkeypatch.setenv("RLPLAN_CACHE_DIR", str(cache_dir))
    out = tmp_path / "iii-c-sim.npz"
    line = failure_line(run_main(capsys, "simulate", "paper:III-C", "--out", out, "--quiet"), 3)
    assert "the plan stopped: singular at t = 62.0" in line and str(out) in line
    assert load_arrays(out, "simulation")[0]["t"][-1] == pytest.approx(62.1, abs=0.05)


def test_small_flags_are_checked(capsys, no_work, plan_file):
    assert run_main(capsys, "check", "paper:III-B", "--quiet").stdout == ""
    assert "valid" in run_main(capsys, "check", "paper:III-B").stdout
    line = failure_line(run_main(capsys, "bench", "--quick", "--backend", "casadi"), 2)
    assert line.startswith("rlplan: --backend: ")
    line = failure_line(run_main(capsys, "animate", plan_file, "--frames", "1", "--out", plan_file.parent / "a.gif"), 2)
    assert line == "rlplan: --frames: must be at least 2, got 1"
    line = failure_line(run_main(capsys, "animate", plan_file, "--out", plan_file.parent / "a.txt"), 2)
    assert line.startswith("rlplan: --out: must name a .gif or an .mp4 file")
    line = failure_line(run_main(capsys, "capture", "--intervals", "0", "--out", plan_file.parent / "capture"), 2)
    assert line == "rlplan: --intervals: must be an integer from 2 to 200, got 0"  # the flag, not capture.intervals
    line = failure_line(run_main(capsys, "simulate", plan_file, "--kp", "-1", "--out", plan_file.parent / "k.npz"), 2)
    assert line == "rlplan: --kp: must be a finite non-negative number, got -1.0"
    line = failure_line(run_main(capsys, "simulate", plan_file, "--law", "none", "--kd", "3", "--out", plan_file.parent / "k.npz"), 2)
    assert line.startswith("rlplan: --kd: the law none applies no torque, so it has no gains")
    line = failure_line(run_main(capsys, "codegen", "--structure", ""), 2)
    assert line.startswith("rlplan: --structure: must be links per arm like 3,3")


def test_a_warning_is_one_line_naming_rlplan(capsys, monkeypatch):
    import warnings

    import rlplan.cli as cli
    from rlplan.backend import BackendWarning

    def warn(args):
        warnings.warn("no C compiler found: the model is evaluated in process", BackendWarning, stacklevel=2)
        return 0

    monkeypatch.setattr(cli, "cmd_info", warn)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        result = run_main(capsys, "info")
    assert result.returncode == 0
    assert result.stderr == "rlplan: warning: no C compiler found: the model is evaluated in process\n"


def test_capture_refuses_a_zero_time_limit_by_its_flag_before_any_work(capsys, tmp_path, no_work):
    """Before, --max-time 0 passed (IPOPT refused it only after the minute-long build)."""
    line = failure_line(run_main(capsys, "capture", "spatial", "--max-time", "0", "--out", tmp_path / "c"), 2)
    assert line == "rlplan: --max-time: must be a finite positive number, got 0.0"


def test_a_file_of_another_kind_is_named_as_such(capsys, tmp_path, plan_file):
    """A figure given to check, a plan's CSV given to simulate, a file as codegen's folder."""
    figure = tmp_path / "figure.png"
    figure.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    line = failure_line(run_main(capsys, "check", figure), 2)
    assert line == f"rlplan: {figure} is not a UTF-8 text file (a scenario is a .toml file; figure.png is a .png file)"
    csv_file = plan_file.with_suffix(".csv")
    line = failure_line(run_main(capsys, "simulate", csv_file, "--out", tmp_path / "s.npz"), 2)
    assert line.startswith(f"rlplan: {csv_file} is not valid TOML: ") and line.endswith(f"{csv_file.name} is a .csv file)")
    line = failure_line(run_main(capsys, "codegen", "--out", figure), 2)
    assert line == f"rlplan: --out: {figure} is a file, not a folder"


def test_check_refuses_what_optimize_refuses_without_flags(capsys):
    """A closing window of part of an interval: before, check said "valid" and optimize refused it."""
    line = failure_line(run_main(capsys, "check", "paper:III-C", "--set", "optimal.final=7"), 2)
    assert line.startswith("rlplan: optimal.final: must be a whole number of intervals (10 s each)"), line
    assert_ok(run_main(capsys, "check", "paper:III-C", "--set", "optimal.final=20"))


def test_check_reads_a_spatial_scenario_and_names_a_shipped_file_of_another_kind(capsys, tmp_path):
    result = run_main(capsys, "check", "spatial", "--set", "capture_time=70")
    assert_ok(result)
    assert result.stdout.startswith("spatial: valid (spatial). 2 arms, 14 joints, capture at 70 s")
    copy = tmp_path / "mine.toml"
    copy.write_text(resources.files("rlplan.data").joinpath("spatial.toml").read_text(encoding="utf-8"))
    assert run_main(capsys, "check", copy).stdout.startswith("spatial: valid (spatial).")
    assert failure_line(run_main(capsys, "check", "spatial", "--set", "capture_time=-1"), 2) == (
        "rlplan: capture_time: must be positive, got -1.0")
    line = failure_line(run_main(capsys, "sweep", "paper", "--out", tmp_path / "s"), 2)
    assert line == ("rlplan: cannot read paper: No such file or directory; 'paper' is the shipped file of the paper's "
                    "planar cases, for rlplan plan, simulate, optimize, check and reproduce")
    # a shipped file's name given to a command of another kind says which command reads it
    for command, name, reader in (("plan", "spatial", "rlplan capture"), ("capture", "paper:III-B", "rlplan plan"),
                                  ("plan", "sweep-iii-c", "rlplan sweep")):
        line = failure_line(run_main(capsys, command, name, "--out", tmp_path / "x.npz" if command == "plan" else tmp_path / "c"), 2)
        assert line.startswith(f"rlplan: cannot read {name}: ") and reader in line, line


def test_a_value_rounded_to_zero_loses_its_sign_in_the_summary_table():
    from rlplan.cli import _cell

    assert [_cell(v, "{:.3f}") for v in (-1e-14, -0.013, 0.0, None, -np.inf, np.nan)] == ["0.000", "-0.013", "0.000", "-", "-inf",
                                                                                         "-"]
    assert _cell(-2e-5, "{:.1e}") == "-2.0e-05" and _cell("ok", "{}") == "ok"


def test_the_final_window_is_checked_with_the_intervals_a_flag_sets(capsys, tmp_path, no_work):
    """15 s is one of 8 intervals of 120 s but not whole intervals of 7: refused before any work
    in the second case only (the first reaches the model's load, which ``no_work`` stops)."""
    line = failure_line(run_main(capsys, "optimize", "paper:III-C", "--set", "optimal.final=15", "--intervals", "7",
                                 "--out", tmp_path / "o.npz"), 2)
    assert line.startswith("rlplan: optimal.final: must be a whole number of intervals (17.1429 s each)")
    with pytest.raises(AssertionError, match="work started"):
        main(["optimize", "paper:III-C", "--set", "optimal.final=15", "--intervals", "8", "--out", str(tmp_path / "o.npz")])


def test_a_case_given_by_name_and_by_flag_must_agree(capsys):
    line = failure_line(run_main(capsys, "check", "paper:III-B", "--case", "III-C"), 2)
    assert line == "rlplan: --case: paper:III-B names case 'III-B', and --case names 'III-C': give one"


def test_a_csv_writes_zero_without_its_sign():
    from rlplan.cli import _csv_bytes

    assert _csv_bytes({"a": np.array([-0.0, -1e-300 * 0, 2.5])}).decode().split() == ["a", "0", "0", "2.5"]


def test_codegen_writes_the_c_alone_without_a_compiler(capsys, tmp_path, monkeypatch):
    """For a flight computer's own compiler: --sources-only writes the source and header (the
    same functions the library has) with no host compiler at all; without the flag the
    missing compiler is named, with the flag to use."""
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    result = run_main(capsys, "codegen", "--sources-only", "--out", tmp_path / "c")
    assert_ok(result)
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == ["p2_a3_3.c", "p2_a3_3.h"]
    header = (tmp_path / "c" / "p2_a3_3.h").read_text()
    assert "int p2_a3_3_inertia(const casadi_real** arg, casadi_real** res" in header and "p2_a3_3_task_rate" in header
    line = failure_line(run_main(capsys, "codegen", "--out", tmp_path / "cache"), 5)
    assert "does not run" in line and "--sources-only" in line
    line = failure_line(run_main(capsys, "codegen", "--sources-only"), 2)
    assert line.startswith("rlplan: --sources-only: needs --out")
