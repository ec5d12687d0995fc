"""Trade-study speed of the optimal planner: each case warm-started from its neighbour's optimum.

A Monte-Carlo or sweep study solves many neighbouring cases. Starting IPOPT from the optimum of
the case next to it (``optimize(..., warm_start=previous_result)``, a small barrier) instead of
from strategy C puts it a few iterations from the answer. From III-C (0.02 rad/s, 120 s, warm
from C) this steps the spin rate up to 0.04 rad/s and down to 0, and the capture time down to
60 s and up to 180 s, each case from the one before; with ``--compare`` it also solves every
case warm from strategy C. Prints a table and writes ``benchmarks/results/optimal-continuation.json``.

    python benchmarks/optimal_continuation.py [--compare] [--step-spin 0.005] [--step-time 15]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from rlplan.backend import load_backend
from rlplan.optimal import OptimalOptions, optimize, strategy_plan
from rlplan.results import atomic_write_bytes, json_bytes
from rlplan.scenario import load_scenario
from rlplan.sweep import case_scenario

ROOT = Path(__file__).resolve().parent.parent


def _solve(scenario, backend, warm, label):
    started = time.perf_counter()
    result = optimize(scenario, backend, OptimalOptions(), warm_start=warm, warm_label=label)
    return result, time.perf_counter() - started


def _row(case: str, start: str, result, wall: float) -> dict:
    return {"case": case, "warm_start": start, "success": result.success, "iterations": result.iterations,
            "solves": result.refinements + 1, "ipopt_seconds": result.solve_seconds, "wall_seconds": wall,
            "energy": result.energy, "pd_max_omega_base": result.pd_max_omega_base, "status": result.status}


def chains(step_spin: float, step_time: float) -> list[list[tuple[str, object]]]:
    """The cases after III-C, in the order each is started from the one before (per chain)."""
    up = np.arange(0.02 + step_spin, 0.04 + 1e-9, step_spin)
    down = np.arange(0.02 - step_spin, -1e-9, -step_spin)
    shorter = np.arange(120.0 - step_time, 60.0 - 1e-9, -step_time)
    longer = np.arange(120.0 + step_time, 180.0 + 1e-9, step_time)
    return ([("object.spin_rate", round(float(v), 6) + 0.0) for v in up], [("object.spin_rate", round(float(v), 6) + 0.0) for v in down],
            [("capture_time", float(v)) for v in shorter], [("capture_time", float(v)) for v in longer])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--compare", action="store_true", help="also solve every case warm from strategy C")
    parser.add_argument("--step-spin", type=float, default=0.005)
    parser.add_argument("--step-time", type=float, default=15.0)
    args = parser.parse_args(argv)
    base = load_scenario("paper:III-C")
    backend = load_backend(base.robot.structure)
    first, wall = _solve(base, backend, strategy_plan("C", base, backend), "C")
    rows = [_row("III-C (0.02 rad/s, 120 s)", "C", first, wall)]
    print(first.describe())
    for chain in chains(args.step_spin, args.step_time):
        previous = first
        for field, value in chain:
            scenario = case_scenario("paper:III-C", [(field, value)])
            name = f"{field}={value:g}"
            result, wall = _solve(scenario, backend, previous, "neighbour")
            rows.append(_row(name, "neighbour's optimum", result, wall))
            print(f"{name}, from the neighbour's optimum: {result.describe()} [{wall:.1f} s wall]")
            if args.compare:
                other, wall_c = _solve(scenario, backend, strategy_plan("C", scenario, backend), "C")
                rows.append(_row(name, "C", other, wall_c))
                print(f"{name}, from C: {other.describe()} [{wall_c:.1f} s wall]")
            if result.success:
                previous = result
    print()
    print(f"{'case':28s} {'from':20s} {'ok':>3s} {'iter':>5s} {'IPOPT s':>8s} {'wall s':>7s} {'energy':>8s} {'PD |w_b|':>9s}")
    for r in rows:
        print(f"{r['case']:28s} {r['warm_start']:20s} {'yes' if r['success'] else 'no':>3s} {r['iterations']:5d} "
              f"{r['ipopt_seconds']:8.2f} {r['wall_seconds']:7.1f} {r['energy']:8.4f} {r['pd_max_omega_base']:9.2e}")
    neighbour = [r for r in rows if r["warm_start"] == "neighbour's optimum"]
    times = [r["ipopt_seconds"] for r in neighbour if r["success"]]
    print(f"\nfrom the neighbour's optimum: {sum(r['success'] for r in neighbour)} of {len(neighbour)} succeed, "
          f"IPOPT median {np.median(times):.2f} s, max {max(times):.2f} s")
    out = ROOT / "benchmarks" / "results" / "optimal-continuation.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out, json_bytes({"rows": rows}))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
