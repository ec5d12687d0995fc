#!/usr/bin/env python3
"""A 60 s joint-level plan of the shipped spatial robot at 10 ms output (the issue's target: 100 ms).

    python benchmarks/spatial_plan.py [--quick] [--simulate] [--cache DIR] [--out DIR]

The plan (eq 17) moves the eleven independent joints of the two 7-DOF arms by seeded offsets
of up to 0.3 rad along quintics (eq 12), from rest to rest, with the three dependent joints
of ``spatial_step.DEPENDENT`` from Htilde_bm (3 x 14): 6,001 output points, integrated in
0.1 s steps. ``--simulate`` also tracks the plan once under computed torque and under PD
(eq 13, the paper's gains) and records max |omega_base|. The compiled library is built on
the first run (minutes) and reused after; the backend used is recorded in every row.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import sys
import time
from pathlib import Path

import numpy as np

import bench
from rlplan.backend import load_backend
from rlplan.coordinates import coordinate_names
from rlplan.planner import PlannerOptions, SegmentSpec, plan_segments
from rlplan.results import atomic_write_bytes, json_bytes
from rlplan.scenario import load_spatial_scenario
from rlplan.simulator import SimulationOptions, simulate_plan
from spatial_step import DEPENDENT

DURATION, DT, AMPLITUDE = 60.0, 0.01, 0.3  # s, s, rad
LIMIT = 0.1  # s, the target for the whole plan


def segment(scenario) -> SegmentSpec:
    names = coordinate_names("joint", scenario.robot.structure)
    independent = tuple(name for i, name in enumerate(names) if i not in DEPENDENT)
    offsets = np.random.default_rng(9).uniform(-AMPLITUDE, AMPLITUDE, len(independent))
    start = np.asarray(scenario.q0, float)[7:]
    end = {name: float(start[names.index(name)] + d) for name, d in zip(independent, offsets)}
    return SegmentSpec("joint", DURATION, independent, end)


def run(quick: bool, simulate: bool, cache: Path | None, out_dir: Path) -> dict:
    cfg = bench.Config.make(quick)
    scenario = load_spatial_scenario("spatial")
    p, q0, spec = scenario.robot.parameters(), scenario.q0, segment(scenario)
    started = time.perf_counter()
    backend = load_backend(scenario.robot.structure, prefer="compiled", cache_dir=cache)
    build_s = time.perf_counter() - started
    samples, plan = bench.time_runs(lambda: plan_segments(backend, p, q0, (spec,), PlannerOptions(dt=DT)), cfg)
    if not plan.ok:
        raise RuntimeError(f"the benchmark plan did not complete: {plan.stop.describe()}")
    rows = [bench.row("plan", "joint 60 s / 10 ms", backend.kind, samples, limit=LIMIT, points=len(plan.t),
                      max_residual=float(plan.residual.max()), S_min_over_S0=float(plan.S.min() / plan.S[0]))]
    if simulate:
        for law in ("computed_torque", "pd"):
            t0 = time.perf_counter()
            sim = simulate_plan(backend, p, plan, SimulationOptions(law=law))
            rows.append(bench.row("simulate", law, backend.kind, [time.perf_counter() - t0], substeps=sim.substeps,
                                  max_omega_base=sim.metrics.max_omega_base, tracking_error=sim.metrics.tracking_error,
                                  momentum_change=list(sim.metrics.momentum_change)))
    result = {"machine": bench.machine_info(), "structure": list(scenario.robot.structure), "dependent": list(DEPENDENT),
              "build_or_load_s": build_s, "rows": rows}
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"spatial-plan-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}.json"
    atomic_write_bytes(path, json_bytes(result))
    for r in rows:
        target = f"  100 ms: {'met' if r['median'] <= r['limit_s'] else 'NOT met'}" if r["limit_s"] else ""
        extra = f"  max |omega_b| {r['max_omega_base']:.3g} rad/s" if "max_omega_base" in r else ""
        print(f"{r['section']:9} {r['name']:20} {r['backend']:9} median {r['median'] * 1e3:9.1f} ms (n={r['n']}){target}{extra}")
    print(f"wrote {path}")
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="few repeats")
    parser.add_argument("--simulate", action="store_true", help="also simulate the plan under computed torque and PD")
    parser.add_argument("--cache", help="the build cache (default: rlplan's)")
    parser.add_argument("--out", default=str(bench.ROOT / "benchmarks" / "results"), help="folder for the JSON")
    args = parser.parse_args(argv)
    run(args.quick, args.simulate, Path(args.cache) if args.cache else None, Path(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
