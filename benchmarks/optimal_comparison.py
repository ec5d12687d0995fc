"""The optimal planner against the paper's strategies A, B and C on the III-C case.

Plans each strategy and the optimal plan (warm-started from C, 12 intervals), simulates all
four under the PD law of eq 13, prints the README's comparison table, writes it as JSON to
``benchmarks/results/optimal-comparison.json`` and draws the paths into
``docs/optimal-paths.png``.

    python benchmarks/optimal_comparison.py [--warm-start A|B|C|none] [--intervals N]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from rlplan.backend import load_backend  # noqa: E402
from rlplan.collision import clearances  # noqa: E402
from rlplan.figures import plot_paths  # noqa: E402
from rlplan.optimal import OptimalOptions, optimize, plan_energy, strategy_plan  # noqa: E402
from rlplan.results import atomic_write_bytes, json_bytes  # noqa: E402
from rlplan.scenario import load_scenario  # noqa: E402
from rlplan.simulator import SimulationOptions, simulate_plan  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def row(name, plan, scenario, backend, extra=""):
    p = scenario.robot.parameters()
    c = clearances(plan, scenario, backend)
    sim = simulate_plan(backend, p, plan, SimulationOptions(law=scenario.control.law, kp=scenario.control.kp, kd=scenario.control.kd))
    return {"plan": name, "energy": plan_energy(backend, p, plan), "min_S": float(plan.S.min()),
            "min_S_J_g_arms": float(plan.S_J_g_arms.min()), "min_clearance_object": float(c.object.min()),
            "min_clearance": c.minimum, "collision_free": c.collision_free,
            "contacts": [f"{x.what} {x.start:.0f}-{x.end:.0f} s" for x in c.contacts],
            "peak_torque": float(max(sim.metrics.peak_torque)), "max_omega_base": sim.metrics.max_omega_base, "note": extra}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--warm-start", default="C", choices=["A", "B", "C", "none"])
    parser.add_argument("--intervals", type=int, default=12)
    args = parser.parse_args(argv)
    scenario = load_scenario("paper:III-C")
    backend = load_backend(scenario.robot.structure)
    plans = {s: strategy_plan(s, scenario, backend) for s in "ABC"}
    warm = None if args.warm_start == "none" else plans[args.warm_start]
    started = time.perf_counter()
    result = optimize(scenario, backend, OptimalOptions(intervals=args.intervals), warm_start=warm, warm_label=args.warm_start)
    wall = time.perf_counter() - started
    print(result.describe())
    rows = [row(f"strategy {s}", plans[s], scenario, backend) for s in "ABC"]
    if result.plan is not None:
        rows.append(row(f"optimal ({args.intervals} intervals, warm {args.warm_start})", result.plan, scenario, backend,
                        f"{result.iterations} iterations, solve {result.solve_seconds:.1f} s, setup {result.setup_seconds:.1f} s"))
    print("| plan | energy ∫τᵀτ dt (N² m² s) | min S(H̃ᵈ) | min S(J_gk) | min clearance to object (m) | collision-free | peak torque (N m) | max \\|ω_b\\| PD (rad/s) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['plan']} | {r['energy']:.4f} | {r['min_S']:.3g} | {r['min_S_J_g_arms']:.2g} | {r['min_clearance_object']:.3f} | "
              f"{'yes' if r['collision_free'] else 'no: ' + '; '.join(r['contacts'])} | {r['peak_torque']:.3f} | {r['max_omega_base']:.2g} |")
    out = ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "optimal-comparison.json", json_bytes({"rows": rows, "status": result.status, "wall_seconds": wall,
                                                                    "iterations": result.iterations}, indent=2))
    fig, axes = plt.subplots(1, 4, figsize=(20, 5.5))
    for ax, (name, plan) in zip(axes, [*((f"strategy {s}", plans[s]) for s in "ABC"),
                                         ("optimal", result.plan if result.plan is not None else plans["C"])]):
        plot_paths(plan, scenario, backend, ax=ax)
        ax.set_title(f"{name}: energy {plan_energy(backend, scenario.robot.parameters(), plan):.4f}")
    fig.tight_layout()
    (ROOT / "docs").mkdir(exist_ok=True)
    fig.savefig(ROOT / "docs" / "optimal-paths.png", dpi=80)
    return 0 if result.success else 4


if __name__ == "__main__":
    raise SystemExit(main())
