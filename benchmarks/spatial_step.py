#!/usr/bin/env python3
"""One step of the shipped spatial robot (two 7-DOF arms, ``rlplan/data/spatial.toml``).

    python benchmarks/spatial_step.py [--quick] [--cache DIR] [--out DIR]

Times the generated C of the spatial structure (7, 7) called from a C loop (the harness of
``bench.py``, checked against the in-process functions first) and through
``Function.buffer()`` from Python:

- ``joint_rate``: one evaluation of the joint-level planner's rate (eq 17) with 11 independent
  joints and 3 dependent ones (``DEPENDENT``): Htilde_bm (3 x 14) by composite bodies
  (``rlplan.spatial.reaction_blocks``), the partitioned rates, the base twist from zero
  momentum and the quaternion's rate;
- ``task_rate``: one evaluation of the task-level planner's rate with hand 1's pose and hand
  2's position prescribed (``TASK_INDEPENDENT``): Htilde_bm, J_r (12 x 14, J_g on reactionless
  motion), the modified Gram-Schmidt factorisation of [Htilde_bm; J_r^i]
  (``rlplan.model.reactionless_task_rates``), the base twist and the quaternion's rate;
- ``joint_chunk``: a Dormand-Prince 5(4) step of that rate (six rate evaluations), per step;
- ``constraint_matrices``: ``reaction_rows`` + ``jacobians`` (Htilde_bm, J_b, J_m, J_g and J_r 12 x 14);
- ``sim_rate`` and ``forward_dynamics``: the free-floating dynamics (H 20 x 20 solved).

The issue's target is a planner step within 5 us, held against both rates.
The first run builds the library (minutes: the (7, 7) functions are large); later runs reuse it.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import bench
from rlplan.backend import load_backend
from rlplan.calls import Buffered
from rlplan.coordinates import coordinate_names, mask_of
from rlplan.functions import CHUNK_STEPS
from rlplan.results import atomic_write_bytes, json_bytes
from rlplan.scenario import load_spatial_scenario

#: the dependent joints of the measured step (phi2, phi9, phi10): the shoulder pitch of both arms
#: and arm 2's third joint, the best-conditioned 3 x 3 block of Htilde_bm at the start (the two
#: first joints turn about one world axis there, so a partition holding both is singular)
DEPENDENT = (1, 8, 9)
#: the task-level step's prescribed coordinates: 9 of the 11 the redundancy allows
TASK_INDEPENDENT = ("ee1.x", "ee1.y", "ee1.z", "ee1.rx", "ee1.ry", "ee1.rz", "ee2.x", "ee2.y", "ee2.z")


def step_inputs(scenario) -> dict[str, np.ndarray]:
    p, q = scenario.robot.parameters(), np.asarray(scenario.q0, float)
    structure = scenario.robot.structure
    independent = tuple(name for i, name in enumerate(coordinate_names("joint", structure)) if i not in DEPENDENT)
    mask = mask_of("joint", structure, independent, "benchmark")
    w = np.concatenate([0.01 * mask, np.zeros(len(mask))])
    mask_t = mask_of("task", structure, TASK_INDEPENDENT, "benchmark")
    w_t = np.concatenate([0.01 * mask_t, np.zeros(len(mask))])
    # every reactionless row held
    return {"p": p, "q": q, "mask": mask, "w": w, "C": np.concatenate([mask, np.ones(3), p]),
            "w_task": w_t, "C_task": np.concatenate([mask_t, np.ones(3), p])}


def cases(functions: dict, x: dict) -> list[bench.CCase]:
    p, q, w, C = x["p"], x["q"], x["w"], x["C"]
    n = len(x["mask"])
    qdot = np.asarray(functions["joint_rate"](q, w, C)[0]).ravel()
    v = np.concatenate([qdot[:3], np.zeros(3), qdot[7:]])
    sim_C = np.concatenate([np.full(n, 49.0), np.full(n, 16.0), [0.0], p])
    sim_w = np.concatenate([q[7:] + 0.01, qdot[7:], np.zeros(n)])
    call = {
        "joint_rate": bench.c_call(functions, "joint_rate", q, w, C),
        "task_rate": bench.c_call(functions, "task_rate", q, x["w_task"], x["C_task"]),
        "reaction_rows": bench.c_call(functions, "reaction_rows", q, p),
        "jacobians": bench.c_call(functions, "jacobians", q, p),
        "sim_rate": bench.c_call(functions, "sim_rate", np.concatenate([q, v]), sim_w, sim_C),
        "forward_dynamics": bench.c_call(functions, "forward_dynamics", q, v, 0.1 * np.ones(n), np.zeros(12), p),
        "joint_chunk": bench.c_chunk_call(functions, "joint_chunk", "joint_rate", q, w, C, 0.01),
    }
    return [bench.CCase("joint_rate", [call["joint_rate"]]),
            bench.CCase("task_rate", [call["task_rate"]]),
            bench.CCase("constraint_matrices", [call["reaction_rows"], call["jacobians"]]),
            bench.CCase("sim_rate", [call["sim_rate"]]),
            bench.CCase("forward_dynamics", [call["forward_dynamics"]]),
            bench.CCase("joint_chunk", [call["joint_chunk"]], CHUNK_STEPS)]


#: the planner steps held to the 5 us target, with the names of their inputs in ``step_inputs``
STEPS = {"joint_rate": ("w", "C"), "task_rate": ("w_task", "C_task")}


def run(quick: bool, cache: Path | None, out_dir: Path) -> dict:
    cfg = bench.Config.make(quick)
    scenario = load_spatial_scenario("spatial")
    started = time.perf_counter()
    compiled = load_backend(scenario.robot.structure, prefer="compiled", cache_dir=cache)
    build_s = time.perf_counter() - started
    reference = load_backend(scenario.robot.structure, prefer="casadi")
    x = step_inputs(scenario)
    S = np.asarray(reference["joint_rate"](x["q"], x["w"], x["C"])[1]).item()
    S_task = np.asarray(reference["task_rate"](x["q"], x["w_task"], x["C_task"])[1]).item()
    if not min(S, S_task) > 1e-6:
        raise RuntimeError(f"a measured partition is singular at the start (S = {S:.3g}, task level {S_task:.3g})")
    work = Path(tempfile.mkdtemp(prefix="rlplan-spatial-bench-"))
    try:
        c_cases = cases(reference.functions, x)
        exe, inputs, calls, info = bench.build_harness(bench.find_compiler(), compiled, c_cases, work, print)
        times, outputs = bench.run_harness(exe, inputs, cfg)
        info["outputs_scaled_error_vs_in_process"] = bench.check_harness_outputs(calls, outputs, reference)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if not info["outputs_scaled_error_vs_in_process"] <= 1e-9:
        raise RuntimeError(f"the C harness differs from the in-process functions by {info['outputs_scaled_error_vs_in_process']:.3g}")
    rows = [bench.row("C loop", c.name, compiled.kind, [t / c.steps for t in times[c.name]], limit=5e-6 if c.name in STEPS else None,
                      # a chunk is an MX loop: its own instruction count says nothing about the work
                      instructions=int(sum(reference[call.role].n_instructions() for call in c.calls)) if c.steps == 1 else None)
            for c in c_cases]
    for name, (w, C) in STEPS.items():
        buffered = Buffered(compiled[name])
        buffered(x["q"], x[w], x[C])
        samples, _ = bench.time_calls(buffered.run, cfg)
        rows.append(bench.row("buffer", name, compiled.kind, samples, limit=5e-6))
    result = {"machine": bench.machine_info(), "structure": list(scenario.robot.structure), "library": str(compiled.library),
              "build_or_load_s": build_s, "S_start": S, "S_task_start": S_task, "info": info, "rows": rows}
    out_dir.mkdir(parents=True, exist_ok=True)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    path = out_dir / f"spatial-step-{stamp}.json"
    atomic_write_bytes(path, json_bytes(result))
    print(f"{'how':8} {'function':20} {'instructions':>12} {'median':>10} {'min':>10}  target")
    for r in rows:
        target = f"5 us: {'met' if r['median'] <= r['limit_s'] else 'NOT met'}" if r["limit_s"] else ""
        print(f"{r['section']:8} {r['name']:20} {r.get('instructions') or '':>12} {r['median'] * 1e6:8.2f} us {r['min'] * 1e6:8.2f} us  {target}")
    print(f"wrote {path}")
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="few repeats")
    parser.add_argument("--cache", help="the build cache (default: rlplan's)")
    parser.add_argument("--out", default=str(bench.ROOT / "benchmarks" / "results"), help="folder for the JSON")
    args = parser.parse_args(argv)
    run(args.quick, Path(args.cache) if args.cache else None, Path(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
