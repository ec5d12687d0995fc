"""The ``rlplan`` command line: plan, simulate, optimise, draw and reproduce from scenario files.

Exit codes: 0 success; 2 bad input (scenario, file, arguments); 3 the plan stopped at a
singularity or could not meet its accuracy; 4 the optimisation (or a capture) did not converge
or its verified plan failed a check (collides, over a joint limit); 5 building the generated
code failed; 130 interrupted. Failures print one line naming the reason. A sweep
exits 0 when every case ran, whatever the cases' outcomes: those are its results.
"""

from __future__ import annotations

import argparse
import csv
import io
import logging
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from . import __version__
from .errors import BuildError, PlanError, ResultFileError, RlplanError, ScenarioError
from .formatting import formatted

EXIT_OK, EXIT_INPUT, EXIT_SINGULAR, EXIT_INFEASIBLE, EXIT_BUILD, EXIT_INTERRUPTED = 0, 2, 3, 4, 5, 130
log = logging.getLogger("rlplan")


class _Failure(Exception):
    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


# ---------------------------------------------------------------- progress

class Progress:
    """tqdm bars on a terminal; silent under --quiet or when stderr is not a terminal."""

    def __init__(self, quiet: bool):
        self.enabled = not quiet and sys.stderr.isatty()
        self._bars = {}

    def __call__(self, stage: str, fraction: float) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm

        bar = self._bars.get(stage)
        if bar is None:
            bar = self._bars[stage] = tqdm(total=1000, desc=stage, leave=False, unit="‰", file=sys.stderr)
        bar.n = int(1000 * min(max(fraction, 0.0), 1.0))
        bar.refresh()

    def close(self) -> None:
        for bar in self._bars.values():
            bar.close()
        self._bars.clear()


# ---------------------------------------------------------------- helpers

def _scenario(args):
    from .scenario import load_scenario

    try:
        return load_scenario(args.scenario, case=getattr(args, "case", None), overrides=tuple(getattr(args, "set", None) or ()))
    except ScenarioError as exc:
        if exc.field == "case" and "case= names" in exc.reason:  # the flag gave it
            raise ScenarioError("--case", exc.reason.replace("case= names", "--case names")) from None
        raise


def _backend(structure, args):
    from .backend import load_backend

    return load_backend(structure, prefer=args.backend)


def parse_structure(text: str) -> tuple[int, ...]:
    try:
        structure = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise ScenarioError("--structure", f"must be links per arm like 3,3, got {text!r}") from None
    if not structure or min(structure) < 1:
        raise ScenarioError("--structure", f"every arm needs at least one link, got {text!r}")
    return structure


def _csv_bytes(columns: dict[str, np.ndarray]) -> bytes:
    """A CSV of ``columns`` (name: values), a zero written without its sign."""
    names = list(columns)
    text = io.StringIO()
    writer = csv.writer(text)
    writer.writerow(names)
    for row in zip(*(columns[n] for n in names)):
        writer.writerow([f"{x + 0.0:.12g}" for x in row])
    return text.getvalue().encode()


def _save_plan_files(out: Path, csv_path: Path, plan, metadata: dict, structure) -> tuple[Path, Path]:
    """The plan file and its CSV, written together: both new, or both as they were."""
    from .results import atomic_write_files, plan_bytes

    atomic_write_files({out: plan_bytes(plan, metadata), csv_path: _csv_bytes(_plan_columns(plan, structure))})
    return out, csv_path


def _plan_columns(plan, structure) -> dict[str, np.ndarray]:
    cols = {"t_s": plan.t, "x_b_m": plan.q[:, 0], "y_b_m": plan.q[:, 1], "theta_b_rad": plan.q[:, 2]}
    for i in range(plan.q.shape[1] - 3):
        cols[f"phi{i + 1}_rad"] = plan.q[:, 3 + i]
    for k in range(len(structure)):
        for j, c in enumerate(("x_m", "y_m", "theta_rad")):
            cols[f"ee{k + 1}_{c}"] = plan.x_h[:, 3 * k + j]
    cols["omega_b_rad_s"] = plan.qdot[:, 2]
    cols["S"] = plan.S
    return cols


def _sim_columns(sim) -> dict[str, np.ndarray]:
    cols = {"t_s": sim.t, "omega_b_rad_s": sim.v[:, 2], "P_x_Ns": sim.h[:, 0], "P_y_Ns": sim.h[:, 1], "L_z_Nms": sim.h[:, 2]}
    for i in range(sim.tau.shape[1]):
        cols[f"tau{i + 1}_Nm"] = sim.tau[:, i]
    for k in range(sim.x_h.shape[1] // 3):
        cols[f"ee{k + 1}_x_m"], cols[f"ee{k + 1}_y_m"] = sim.x_h[:, 3 * k], sim.x_h[:, 3 * k + 1]
    return cols


def _metadata(scenario, backend) -> dict:
    import casadi

    return {
        "scenario": scenario.resolved,
        "scenario_label": scenario.label,
        "scenario_hash": scenario.hash,
        "backend": backend.kind,
        "library": str(backend.library) if backend.library else None,
        "versions": {"rlplan": __version__, "casadi": casadi.__version__, "numpy": np.__version__, "python": platform.python_version()},
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def writable(path: Path, flag: str = "--out", folder: bool = False) -> Path:
    """``path``, once it is clear that a file (``folder``: a folder) can be written there:
    checked before any work, so that a long solve is not lost to a bad name. ScenarioError
    naming ``flag`` otherwise. Nothing is created."""
    path = Path(path)
    if folder and path.exists() and not path.is_dir():
        raise ScenarioError(flag, f"{path} is a file, not a folder")
    if not folder and path.is_dir():
        raise ScenarioError(flag, f"{path} is a folder: name a file in it")
    existing = next(p for p in (path if folder else path.parent, *(path if folder else path.parent).parents) if p.exists())
    if not existing.is_dir():
        raise ScenarioError(flag, f"cannot make {path}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ScenarioError(flag, f"cannot write in {existing} (permission denied)")
    return path


def _out_paths(args, scenario, suffix: str, source: Path | None = None, reads: tuple[Path, ...] = ()) -> tuple[Path, Path]:
    """The result file and its CSV beside it, checked writable and not among the files the
    command ``reads`` (a result written over its own input would lose it). The default name
    carries the scenario's hash unless the scenario is a shipped one as shipped (a file of the
    user's, or ``--set``), so a variant's result does not replace the case's own, whatever its
    ``name``; made from the result file ``source``, it is that file's name with ``suffix``."""
    from .results import file_stem
    from .scenario import BUILTIN, split_reference

    if args.out:
        out = writable(args.out)
        if out.suffix != ".npz":
            raise ScenarioError("--out", f"must name a .npz file (its CSV is written beside it, as NAME.csv), got {args.out!r}")
    elif source is not None:  # a result made from a file is named after it, a variant's hash and all
        stem = source.stem.removesuffix("-plan").removesuffix("-optimal")
        out = Path("results") / f"{stem}-{suffix}.npz"
    else:
        shipped = split_reference(args.scenario)[0] in BUILTIN and not getattr(args, "set", None)
        variant = "" if shipped else f"-{scenario.hash[:8]}"
        out = Path("results") / f"{file_stem(scenario.label)}{variant}-{suffix}.npz"
    csv_path = out.with_suffix(".csv")
    if getattr(args, "scenario", None):  # the scenario file is read too
        reads = (*reads, Path(split_reference(args.scenario)[0]))
    for written in (out, csv_path):
        read = next((r for r in reads if r.exists() and written.exists() and r.samefile(written)), None)
        if read is not None:
            raise ScenarioError("--out" if args.out else "", f"{written} is {read}, which this command reads: "
                                                             + ("name another file" if args.out else "give --out another file"))
    return writable(out), writable(csv_path)


def _print(args, text: str) -> None:
    if not args.quiet:
        print(text)


# ---------------------------------------------------------------- commands

def cmd_check(args) -> int:
    from .optimal import OptimalOptions, final_intervals
    from .scenario import (BUILTIN, SPATIAL_BUILTIN, _robot_kind, load_spatial_scenario, optimal_table, read_document,
                           split_reference, toml_literal)

    source = split_reference(args.scenario)[0]
    if source in SPATIAL_BUILTIN or (source not in BUILTIN and Path(source).is_file()
                                     and _robot_kind(read_document(source)[0].get("robot")) == "spatial"):
        if args.case:
            raise ScenarioError("--case", "a spatial scenario has no cases")
        spatial = load_spatial_scenario(args.scenario, overrides=tuple(args.set or ()))
        _print(args, f"{spatial.name}: valid (spatial). {len(spatial.robot.arms)} arms, {spatial.robot.n_joints} joints, "
                     f"capture at {spatial.capture_time:g} s; hash {spatial.hash[:12]}")
        return EXIT_OK
    s = _scenario(args)
    final_intervals(s.optimal, s.duration)  # as ``optimize`` would refuse it without flags
    # the [optimal] table's values that are not the defaults, as the table writes them
    table, defaults = optimal_table(s.optimal), optimal_table(OptimalOptions())
    changed = ", ".join(f"{key} = {toml_literal(value)}" for key, value in table.items() if value != defaults[key])
    _print(args, f"{s.label}: valid. {len(s.robot.arms)} arms {s.robot.structure}, {len(s.segments)} segment(s), "
          f"{s.duration:g} s; start phi = {np.round(s.q0[3:], 4).tolist()}; hash {s.hash[:12]}"
          + (f"; optimal planner: {changed}" if changed else ""))
    return EXIT_OK


def cmd_plan(args) -> int:
    from .collision import clearances
    from .limits import plan_limit_uses
    from .planner import plan_segments

    s = _scenario(args)
    out, csv_path = _out_paths(args, s, "plan")
    backend = _backend(s.robot.structure, args)
    progress = Progress(args.quiet)
    try:
        plan = plan_segments(backend, s.robot.parameters(), s.q0, s.segments, s.planner, scenario_hash=s.hash,
                             progress=lambda f: progress("plan", f))
    except PlanError as exc:  # as the plan's other stops are, under the scenario's label
        raise _Failure(EXIT_SINGULAR, f"{s.label}: {exc}") from None
    finally:
        progress.close()
    _save_plan_files(out, csv_path, plan, _metadata(s, backend), s.robot.structure)
    contact = clearances(plan, s, backend).describe().replace("collides", "COLLIDES", 1)
    _print(args, f"{s.label}: {plan.status}, {len(plan.t)} points to t = {plan.t[-1]:.2f} s, min S {plan.min_S:.4g}, "
                 f"{contact}, backend {plan.backend}; wrote {out} and {csv_path}")
    _print_limits(args, s.label, plan_limit_uses(backend, s.robot, plan))
    if not plan.ok:
        raise _Failure(EXIT_SINGULAR, f"{s.label}: the plan stopped: {plan.stop.describe()}{_collapse_text(plan)} "
                                      f"(the plan up to there is in {out})")
    return EXIT_OK


def _collapse_text(plan) -> str:
    """Where an arm's own Jacobian went singular before the stop: what the stop's S does not show."""
    collapsed = plan.collapsed_arm()
    if collapsed is None:
        return ""
    arm, ratio = collapsed
    rate = np.abs(plan.qdot[-1, plan.base_dof :]).max()
    return (f"; by then arm {arm + 1}'s S(J_g) had fallen to {ratio:.2%} of its start value (a dynamic singularity "
            f"of that arm), with joint rates up to {rate:.3g} rad/s")


def _scenario_of_plan(path: Path):
    from .results import plan_metadata
    from .scenario import build_scenario

    meta = plan_metadata(path)
    if "scenario" not in meta:
        raise ResultFileError(f"{path}: the plan does not record its scenario")
    if isinstance(meta["scenario"], str):  # capture's files name their spatial scenario
        raise ResultFileError(f"{path}: a spatial capture's plan (rlplan capture, scenario {meta['scenario']!r}); simulate "
                              "and animate read planar plans: its simulation is the -sim.npz beside it, and capture "
                              "draws its figures")
    return build_scenario(meta["scenario"])


def cmd_simulate(args) -> int:
    from .limits import limit_uses
    from .planar import BASE_DOF
    from .pipeline import simulation_options
    from .planner import plan_segments
    from .results import arrays_bytes, atomic_write_files, load_plan
    from .simulator import SimulationOptions, simulate_plan

    source = Path(args.source)
    if source.suffix == ".npz":
        for flag, value in (("--set", args.set), ("--case", args.case)):
            if value:
                raise ScenarioError(flag, f"applies to a scenario, not to a plan file ({source} records its own); "
                                          "set the tracking law and gains with --law, --kp and --kd")
        plan, s = load_plan(source), _scenario_of_plan(source)
    else:
        args.scenario = args.source
        s = _scenario(args)
        plan = None
    out, csv_path = _out_paths(args, s, "sim", source if plan is not None else None,
                               reads=(source, source.with_suffix(".csv")) if plan is not None else ())
    base = simulation_options(s)
    if (args.law or base.law) == "none" and (args.kp is not None or args.kd is not None):
        raise ScenarioError("--kp" if args.kp is not None else "--kd", "the law none applies no torque, so it has no gains: "
                                                                        "give --law pd or computed_torque with them")
    try:
        options = SimulationOptions(law=args.law or base.law, kp=base.kp if args.kp is None else args.kp,
                                    kd=base.kd if args.kd is None else args.kd)
    except ScenarioError as exc:  # a flag's value is the flag's fault, not the scenario's
        flag = {"control.kp": "--kp", "control.kd": "--kd"}.get(exc.field)
        if flag is None or getattr(args, flag[2:]) is None:
            raise
        raise ScenarioError(flag, exc.reason) from None
    backend = _backend(s.robot.structure, args)
    progress = Progress(args.quiet)
    try:
        if plan is None:
            plan = plan_segments(backend, s.robot.parameters(), s.q0, s.segments, s.planner, scenario_hash=s.hash,
                                 progress=lambda f: progress("plan", f))
        sim = simulate_plan(backend, s.robot.parameters(), plan, options, progress=lambda f: progress("simulate", f))
    finally:
        progress.close()
    arrays = {k: getattr(sim, k) for k in ("t", "q", "v", "tau", "x_h", "xdot_h", "h", "T", "phi_d", "error")}
    header = {**_metadata(s, backend), "law": sim.law, "metrics": sim.metrics.as_dict()}
    atomic_write_files({out: arrays_bytes("simulation", arrays, header), csv_path: _csv_bytes(_sim_columns(sim))})
    m = sim.metrics
    _print(args, f"{s.label} ({sim.law}): max |omega_base| {m.max_omega_base:.3e} rad/s, momentum change "
                 f"{m.momentum_change[0]:.1e} N s and {m.momentum_change[1]:.1e} N m s, end-effector error "
                 f"{max(m.ee_position_error):.3e} m, peak torque {max(m.peak_torque):.4g} N m; wrote {out} and {csv_path}")
    _print_limits(args, f"{s.label} ({sim.law})", limit_uses(s.robot, sim.t, sim.v[:, BASE_DOF:], sim.tau))
    if not plan.ok:  # as ``rlplan plan`` says of the same plan
        raise _Failure(EXIT_SINGULAR, f"{s.label}: the plan stopped: {plan.stop.describe()} (the simulation of the plan "
                                      f"up to there is in {out})")
    return EXIT_OK


def _print_limits(args, label: str, uses) -> None:
    """One line per limit the robot sets: how much of it the motion uses, flagged when exceeded."""
    for use in uses:
        _print(args, f"{label}: {'EXCEEDS ITS LIMIT: ' if use.exceeded else ''}{use.describe()}")


def _cell(value, fmt: str) -> str:
    """``value`` formatted (``formatted``: a rounding to zero without its sign); "-" for none
    (NaN included: a singular plan's target error, which summary.json writes as null)."""
    if value is None or value == "" or (isinstance(value, (float, np.floating)) and np.isnan(value)):
        return "-"
    return formatted(value, fmt)


def _table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """Rows of dicts as an aligned text table; columns: (key, heading, format)."""
    cells = [[heading for _, heading, _ in columns]]
    for row in rows:
        cells.append([_cell(row.get(key), fmt) for key, _, fmt in columns])
    widths = [max(len(r[i]) for r in cells) for i in range(len(columns))]
    lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


SUMMARY_COLUMNS = [
    ("case", "case", "{}"), ("status", "plan", "{}"), ("duration_s", "until (s)", "{:.1f}"),
    ("target_position_error_m", "target err (m)", "{:.1e}"), ("plan_max_omega_base", "plan |w_b|", "{:.0e}"),
    ("sim_max_omega_base", "sim |w_b| (rad/s)", "{:.2e}"), ("sim_momentum_change", "momentum chg", "{:.0e}"),
    ("min_S", "min S", "{:.3g}"), ("min_clearance_m", "clearance (m)", "{:.3f}"), ("sim_peak_torque_Nm", "peak tau (N m)", "{:.3g}"),
]


def cmd_reproduce(args) -> int:
    """Plan, simulate and plot the paper's five cases; print the summary table."""
    from .backend import load_backend
    from .figures import paper_figures
    from .pipeline import run_scenario, summary
    from .results import atomic_write_bytes, json_bytes
    from .scenario import load_scenario

    out = writable(args.out, folder=True)
    cases = ("III-B", "III-C", "IV-A", "IV-B", "IV-C")
    first = load_scenario("paper:III-B")
    started = time.perf_counter()
    backend = load_backend(first.robot.structure, prefer=args.backend)
    build_seconds = time.perf_counter() - started
    _print(args, f"model functions: {backend.kind} ({backend.library or 'in process'}), ready in {build_seconds:.1f} s")
    progress = Progress(args.quiet)
    runs, rows = {}, []
    try:
        for case in cases:
            s = load_scenario(f"paper:{case}")
            run = run_scenario(s, backend, progress=lambda stage, f, c=case: progress(f"{c} {stage}", f))
            runs[case] = run
            rows.append(summary(run))
            _save_plan_files(out / f"{case}-plan.npz", out / f"{case}-plan.csv", run.plan, _metadata(s, backend),
                             s.robot.structure)
        if not args.no_figures:
            paper_figures(out / "figures", backend=backend, runs=runs, progress=lambda msg: progress("figures", 1.0))
    finally:
        progress.close()
    atomic_write_bytes(out / "summary.json", json_bytes(rows, indent=2))
    _print(args, _table(rows, SUMMARY_COLUMNS))
    paper = {"III-B": "reached; |w_b| O(1e-6)", "III-C": "singular at 62.1 s", "IV-A": "reached; arm 1 hits object",
             "IV-B": "reached, no collision; O(1e-5)", "IV-C": "Table III; O(1e-5)"}
    notes = []
    for row, case in zip(rows, cases):
        contact = "collision-free" if row["collision_free"] else f"contact: {row['contacts'][0]}"
        notes.append(f"  {case}: {row['stop'] or 'targets reached'}; {contact}   [paper: {paper[case]}]")
    _print(args, "\n".join(notes))
    _print(args, f"wrote plans, CSVs, summary.json{'' if args.no_figures else ' and figures/'} to {out}/ "
                 f"in {time.perf_counter() - started:.1f} s")
    return EXIT_OK


def cmd_figures(args) -> int:
    from .figures import paper_figures

    writable(args.out, folder=True)
    progress = Progress(args.quiet)
    try:
        paths = paper_figures(Path(args.out), backend_prefer=args.backend, progress=lambda msg: progress("figures", 1.0))
    finally:
        progress.close()
    _print(args, f"wrote {len(paths)} figures to {args.out}/ ({paths[0].name} .. {paths[-1].name})")
    return EXIT_OK


def cmd_animate(args) -> int:
    from .figures import animate_plan, movie_writer
    from .results import load_plan

    if args.frames < 2:
        raise ScenarioError("--frames", f"must be at least 2, got {args.frames}")
    movie_writer(Path(args.out), field="--out")  # the format the name asks for, before any work
    source = Path(args.plan)
    plan, s = load_plan(source), _scenario_of_plan(source)
    writable(args.out)
    path = animate_plan(plan, s, _backend(s.robot.structure, args), Path(args.out), frames=args.frames)
    _print(args, f"wrote {path}")
    return EXIT_OK


def cmd_codegen(args) -> int:
    from .backend import generate
    from .scenario import load_robot

    structures = [parse_structure(args.structure)] if args.structure is not None else [load_robot(args.scenario).structure]
    out = writable(args.out, folder=True) if args.out else None
    if args.sources_only:
        from .backend import write_sources

        if out is None:
            raise ScenarioError("--sources-only", "needs --out, the folder to write the C source and header into")
        for structure in structures:
            source, header = write_sources(structure, out)
            _print(args, f"{structure}: wrote {source} and {header} (not compiled)")
        return EXIT_OK
    for structure in structures:
        result = generate(structure, out, force=args.force)
        _print(args, f"{structure}: {'reused' if result.reused else 'built'} {result.folder} in {result.seconds:.2f} s")
    return EXIT_OK


def cmd_info(args) -> int:
    import casadi

    from .backend import compiler_identity, default_cache_dir, find_compiler, no_compiler_reason

    cc = find_compiler()
    print(f"rlplan {__version__}; Python {platform.python_version()}; casadi {casadi.__version__}; numpy {np.__version__}")
    print(f"C compiler: {compiler_identity(cc) if cc else no_compiler_reason() + ' (in-process CasADi will be used)'}")
    print(f"cache folder: {default_cache_dir()}")
    if args.backend == "auto":
        print(f"backend: {'compiled' if cc else 'casadi'} (override with --backend)")
    elif args.backend == "compiled" and not cc:
        print("backend: compiled, as --backend asks, but it cannot be built without a C compiler (commands will fail)")
    else:
        print(f"backend: {args.backend}, as --backend asks")
    return EXIT_OK


def cmd_bench(args) -> int:
    from .benchmark import run_benchmarks

    if args.backend != "auto":
        raise ScenarioError("--backend", "the benchmarks measure the compiled and the in-process functions side by side: "
                                         "they take no --backend")

    run_benchmarks(quick=args.quick, out_dir=Path(args.out), quiet=args.quiet)
    return EXIT_OK


def cmd_optimize(args) -> int:
    from .optimal import WARM_STRATEGIES, optimize_cli

    s = _scenario(args)
    warm = () if args.warm_start in WARM_STRATEGIES else (Path(args.warm_start), Path(args.warm_start).with_suffix(".csv"))
    out, csv_path = _out_paths(args, s, "optimal", reads=warm)
    return optimize_cli(args, s, _backend, _metadata, _Failure, EXIT_INFEASIBLE,
                        lambda plan, metadata: _save_plan_files(out, csv_path, plan, metadata, s.robot.structure))


def cmd_capture(args) -> int:
    from .capture import capture_cli

    return capture_cli(args, _backend, _Failure, EXIT_INFEASIBLE, writable(args.out, folder=True))


def cmd_sweep(args) -> int:
    """Run a capture-envelope sweep (resuming a previous run in --out); print a line per strategy."""
    from .sweep import dask_executor, envelope_figure, figure_axes, load_sweep, run_sweep, strategy_summary

    sweep = load_sweep(args.sweep, strategies=args.strategies, backend=args.backend, chain=args.chain)
    out = writable(Path(args.out) if args.out else Path("results") / sweep.label, folder=True)
    if args.workers < 1:
        raise ScenarioError("--workers", f"must be at least 1, got {args.workers}")
    progress = not args.quiet and sys.stderr.isatty()
    if args.dask and not args.verbose:
        # Dask sets its loggers to INFO when imported (through rlplan's handler, a line for each
        # worker's coming and going); its configuration, read from the environment, says otherwise
        os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "warning")
    try:
        if args.dask:
            with dask_executor(args.dask, workers=args.workers) as executor:
                run = run_sweep(sweep, out, executor=executor, progress=progress)
        else:
            run = run_sweep(sweep, out, workers=args.workers, progress=progress)
    except KeyboardInterrupt:
        raise _Failure(EXIT_INTERRUPTED, f"interrupted; the finished cases are kept in {out / 'results.csv'}: "
                                         "run the same command again to resume") from None
    axes = figure_axes(sweep)
    figure = envelope_figure(run.rows, out / "envelope.png", *axes) if axes else None
    shared = f", {run.shared} the same plan as another case's (their strategy does not read the swept option)" if run.shared else ""
    _print(args, f"{len(run.rows)} cases: {run.computed} computed, {run.reused} already in {run.results}{shared}")
    _print(args, "\n".join(strategy_summary(run.rows, run.strategies)))
    _print(args, f"table: {run.table}\nfigure: {figure or 'none (the figure shows one or two axes)'}")
    return EXIT_OK


# ---------------------------------------------------------------- parser

def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="rlplan", description=__doc__.split("\n\n")[0])
    top.add_argument("--version", action="version", version=f"rlplan {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--quiet", "-q", action="store_true", help="no progress bars or summaries")
    common.add_argument("--backend", choices=("auto", "compiled", "casadi"), default="auto",
                        help="compiled C (default when a compiler works) or in-process CasADi")
    common.add_argument("--verbose", "-v", action="store_true", help="log what rlplan does")
    scen = argparse.ArgumentParser(add_help=False)
    scen.add_argument("scenario", help="a scenario file or builtin name, optionally NAME:CASE (e.g. paper:III-C)")
    scen.add_argument("--case", help="the case to use from a file with several")
    scen.add_argument("--set", action="append", metavar="PATH=VALUE", help="override a field, e.g. object.spin_rate=0.03")
    sub = top.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("reproduce", parents=[common], help="plan, simulate and plot the paper's cases; print a summary")
    p.add_argument("--out", default="results", help="output folder (default: results)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.set_defaults(run=cmd_reproduce)
    p = sub.add_parser("check", parents=[common, scen], help="validate a scenario file without running it")
    p.set_defaults(run=cmd_check)
    p = sub.add_parser("plan", parents=[common, scen], help="plan a scenario; write the plan (npz + csv)")
    p.add_argument("--out", help="plan file (.npz); default results/<name>_<case>[-<hash>]-plan.npz (the hash for a file "
                                 "of your own or --set)")
    p.set_defaults(run=cmd_plan)
    p = sub.add_parser("simulate", parents=[common], help="simulate a plan file or a scenario under tracking control")
    p.add_argument("source", help="a plan file (.npz; its scenario is recorded in it) or a scenario (planned first)")
    p.add_argument("--case", help="the case to use from a scenario file with several (not with a plan file)")
    p.add_argument("--set", action="append", metavar="PATH=VALUE",
                   help="override a scenario field, e.g. object.spin_rate=0.03 (not with a plan file)")
    p.add_argument("--law", choices=("pd", "computed_torque", "none"),
                   help="tracking law (default: the scenario's control.law): pd, eq 13; computed_torque, inverse dynamics with "
                        "eq 13 on the error; none, zero joint torque (the arms coast)")
    p.add_argument("--kp", type=float, help="proportional gain (default: the scenario's control.kp; N m/rad for pd, 1/s² for "
                                            "computed_torque)")
    p.add_argument("--kd", type=float, help="derivative gain (default: the scenario's control.kd; N m s/rad for pd, 1/s for "
                                            "computed_torque)")
    p.add_argument("--out", help="simulation file (.npz); default results/<name>_<case>[-<hash>]-sim.npz, or beside a "
                                 "plan file's name")
    p.set_defaults(run=cmd_simulate)
    p = sub.add_parser("optimize", parents=[common, scen], help="minimum-energy reactionless plan (IPOPT)")
    p.add_argument("--out", help="plan file (.npz); default results/<name>_<case>[-<hash>]-optimal.npz (the hash for a "
                                 "file of your own or --set)")
    # every option's default is the scenario's [optimal] table's, and that table's OptimalOptions'
    p.add_argument("--intervals", type=int, default=None, help="shooting intervals (default: the scenario's, or 12)")
    p.add_argument("--warm-start", default="auto", metavar="{auto,none,A,B,C,FILE}",
                   help="initial guess: a paper strategy (A, B, C: for the paper's robot), none (cold), or a neighbouring "
                        "case's optimal plan file (its nodes: a few iterations); default auto: C where the paper's "
                        "strategies apply, else none")
    p.add_argument("--max-time", type=float, default=None, help="IPOPT wall-time limit (s; default: the scenario's, or 60)")
    p.add_argument("--mu-init", type=float, default=None,
                   help="IPOPT's first barrier parameter cold and on the exact path from a strategy (default: the scenario's, "
                        "or 0.1; the quick solve from a strategy takes 1e-4)")
    p.add_argument("--quick-start", action=argparse.BooleanOptionalAction, default=None,
                   help="from a strategy's plan, a quick first solve (IPOPT's barrier from 1e-4, the clearance rows' "
                        "curvature left out of the Hessian), kept when its plan meets every target, else the exact path "
                        "from the same start; --no-quick-start: the exact path alone (default: the scenario's, or on)")
    p.add_argument("--objective", choices=("energy", "kinetic"), default=None,
                   help="what to minimise: ∫ τᵀτ dt (energy, the default unless the scenario says otherwise) or ∫ φ̇ᵀ H_m φ̇ dt")
    p.add_argument("--jerk-weight", type=float, default=None,
                   help="weight of ∫ |φ⃛|² dt beside the objective (default: the scenario's, or 100; in the torque energy's units)")
    p.add_argument("--orientation", action="append", default=[], metavar="ARM=ANGLE",
                   help="a hand's angle (rad) wanted at capture, as a cost (ARM: 1 for ee1); repeatable; "
                        "replaces the scenario's [optimal] orientation")
    p.add_argument("--orientation-weight", type=float, default=None,
                   help="weight of --orientation per rad² against the objective scaled to the warm start's (default: the scenario's, or 1; "
                        "on III-C the capture pose has little freedom, and 1 moves it hardly at all)")
    p.add_argument("--capture-angular-velocity", action="append", default=[], metavar="ARM",
                   help="this hand (1 for ee1) ends turning at the object's spin rate, exactly; repeatable, "
                        "as far as the robot's redundancy allows (one hand on the paper's robot); replaces the "
                        "scenario's [optimal] capture_angular_velocity")
    p.set_defaults(run=cmd_optimize)
    p = sub.add_parser("capture", parents=[common], help="capture a tumbling object with a spatial robot: plan, simulate, plot")
    p.add_argument("scenario", nargs="?", default="spatial", help="a spatial scenario file or builtin name (default: spatial)")
    p.add_argument("--set", action="append", metavar="PATH=VALUE", help="override a field, e.g. capture_time=70")
    p.add_argument("--out", default="results/capture", help="output folder (default: results/capture)")
    p.add_argument("--intervals", type=int, help="collocation intervals (default 8)")
    p.add_argument("--max-time", type=float, default=600.0, help="IPOPT's wall-time limit, s (default 600)")
    p.add_argument("--objective", choices=("energy", "smooth"), default="energy",
                   help="energy: minimum ∫ τᵀτ dt, solved from the smooth optimum (default); smooth: minimum ∫ |w_dot|² dt alone, "
                        "about half the time")
    p.add_argument("--law", choices=("pd", "computed_torque"), default="computed_torque",
                   help="tracking law of the simulation (default: computed_torque, inverse dynamics with eq 13 on the error; pd: eq 13 alone, stiff for light wrists)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.set_defaults(run=cmd_capture)
    p = sub.add_parser("sweep", parents=[common], help="plan a grid of scenario variants with several strategies (resumable)")
    p.add_argument("sweep", help="a sweep file, or a shipped sweep's name: sweep-iii-c")
    p.add_argument("--dask", metavar="ADDRESS", help="run on the Dask scheduler at ADDRESS, or 'local' for a local cluster")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default: 2)")
    p.add_argument("--out", help="output folder (default: results/<sweep name>); a rerun resumes there")
    p.add_argument("--strategies", nargs="+", metavar="NAME", help="instead of the file's: baseline, A, B, C, optimal")
    p.add_argument("--chain", metavar="FIELD", help="instead of the file's: the axis along which optimal cases start from "
                                                    "their neighbour's optimum, or none")
    p.set_defaults(run=cmd_sweep)
    p = sub.add_parser("figures", parents=[common], help="write all of the paper's figures")
    p.add_argument("--out", default="figures", help="output folder (default: figures)")
    p.set_defaults(run=cmd_figures)
    p = sub.add_parser("animate", parents=[common], help="animate a plan file (GIF, or MP4 with ffmpeg)")
    p.add_argument("plan", help="a plan file (.npz) written by plan, optimize or reproduce")
    p.add_argument("--out", default="plan.gif", help="the movie: a .gif, or an .mp4 (needs ffmpeg); default plan.gif")
    p.add_argument("--frames", type=int, default=120, help="frames, spread evenly over the plan (default 120)")
    p.set_defaults(run=cmd_animate)
    p = sub.add_parser("codegen", parents=[common], help="generate and compile the model's C functions")
    p.add_argument("--scenario", default="paper", help="build for this scenario's robot structure (default: paper)")
    p.add_argument("--structure", help="links per arm, e.g. 3,3 (instead of --scenario)")
    p.add_argument("--out", help="cache folder (default: see rlplan info)")
    p.add_argument("--force", action="store_true", help="rebuild even when the cache is current")
    p.add_argument("--sources-only", action="store_true",
                   help="write the C99 source and header into --out without compiling them (no compiler needed)")
    p.set_defaults(run=cmd_codegen)
    p = sub.add_parser("bench", parents=[common], help="run the benchmarks; print a table and write JSON")
    p.add_argument("--quick", action="store_true", help="few repetitions, to prove the benchmarks work")
    p.add_argument("--out", default="benchmarks/results", help="folder for the JSON")
    p.set_defaults(run=cmd_bench)
    p = sub.add_parser("info", parents=[common], help="versions, backend, cache folder, compiler")
    p.set_defaults(run=cmd_info)
    return top


def _warning_line(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning as one line naming rlplan, not Python's two with a source line."""
    print(f"rlplan: warning: {message}", file=sys.stderr if file is None else file)


def main(argv: list[str] | None = None) -> int:
    import warnings

    args = parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    shown = warnings.showwarning
    warnings.showwarning = _warning_line
    try:
        return args.run(args)
    except _Failure as exc:
        print(f"rlplan: {exc}", file=sys.stderr)
        return exc.code
    except (ScenarioError, ResultFileError) as exc:
        print(f"rlplan: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except BuildError as exc:
        print(f"rlplan: {str(exc).splitlines()[0]}", file=sys.stderr)
        return EXIT_BUILD
    except PlanError as exc:
        print(f"rlplan: {exc}", file=sys.stderr)
        return EXIT_SINGULAR
    except RlplanError as exc:
        print(f"rlplan: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("rlplan: interrupted; no partial result was written", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"rlplan: cannot read or write{where}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_INPUT
    finally:
        warnings.showwarning = shown


if __name__ == "__main__":
    sys.exit(main())
