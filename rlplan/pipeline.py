"""The main job for one scenario: plan, check clearances, simulate, summarise."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .backend import Backend, load_backend
from .collision import Clearances, clearances
from .limits import limit_uses
from .planar import BASE_DOF
from .plan import Plan
from .planner import plan_segments
from .scenario import Scenario, load_scenario
from .simulator import Simulation, SimulationOptions, simulate_plan

log = logging.getLogger("rlplan")


@dataclass(frozen=True)
class CaseRun:
    """A scenario planned and simulated: its plan, clearances, tracking simulation and timings (s)."""

    scenario: Scenario
    plan: Plan
    sim: Simulation | None
    clearances: Clearances
    plan_seconds: float
    sim_seconds: float


def simulation_options(scenario: Scenario) -> SimulationOptions:
    """The scenario's ``[control]`` table (tracking law and PD gains of eq 13) as the
    simulator's options."""
    c = scenario.control
    return SimulationOptions(law=c.law, kp=c.kp, kd=c.kd)


def run_scenario(scenario: Scenario, backend: Backend | None = None, simulate: bool = True,
                 progress: Callable[[str, float], None] | None = None) -> CaseRun:
    """Plan ``scenario``, compute its clearances and (unless ``simulate`` is False) track it in
    simulation; a singular plan is simulated up to where it stopped. ``progress(stage, fraction)``."""
    backend = backend or load_backend(scenario.robot.structure)
    p = scenario.robot.parameters()
    started = time.perf_counter()
    plan = plan_segments(backend, p, scenario.q0, scenario.segments, scenario.planner, scenario_hash=scenario.hash,
                         progress=(lambda f: progress("plan", f)) if progress else None)
    plan_seconds = time.perf_counter() - started
    if plan.stop is not None:
        log.info("%s: %s", scenario.label, plan.stop.describe())
    sim, sim_seconds = None, 0.0
    if simulate and len(plan.t) > 1:
        started = time.perf_counter()
        sim = simulate_plan(backend, p, plan, simulation_options(scenario),
                            progress=(lambda f: progress("simulate", f)) if progress else None)
        sim_seconds = time.perf_counter() - started
    return CaseRun(scenario, plan, sim, clearances(plan, scenario, backend), plan_seconds, sim_seconds)


def run_case(case: str, backend: Backend | None = None, backend_prefer: str = "auto") -> CaseRun:
    """One of the paper's cases (III-B, III-C, IV-A, IV-B, IV-C), planned and simulated."""
    scenario = load_scenario(f"paper:{case}")
    return run_scenario(scenario, backend or load_backend(scenario.robot.structure, prefer=backend_prefer))


def target_errors(run: CaseRun) -> dict[str, float]:
    """Largest distance (m) and velocity error (m/s) of the plan's end from the capture targets."""
    scenario, plan = run.scenario, run.plan
    final = scenario.segments[-1]
    names = [f"ee{k + 1}.{c}" for k in range(len(scenario.robot.arms)) for c in ("x", "y", "theta")]
    position = velocity = 0.0
    if final.level == "task" and plan.ok:
        for name in final.independent:
            i = names.index(name)
            if name in final.end:
                position = max(position, abs(plan.x_h[-1, i] - final.end[name]))
            velocity = max(velocity, abs(plan.xdot_h[-1, i] - final.end_velocity.get(name, 0.0)))
    return {"position": float(position), "velocity": float(velocity)}


def summary(run: CaseRun) -> dict:
    """The numbers a user checks first, as plain data."""
    plan, sim, c = run.plan, run.sim, run.clearances
    errors = target_errors(run)
    out = {
        "case": run.scenario.label,
        "status": plan.status,
        "stop": plan.stop.describe() if plan.stop else "",
        "duration_s": float(plan.t[-1]),
        "target_position_error_m": errors["position"] if plan.ok else float("nan"),
        "target_velocity_error_m_s": errors["velocity"] if plan.ok else float("nan"),
        "plan_max_omega_base": float(np.abs(plan.qdot[:, 2]).max()),
        "plan_max_residual": float(plan.residual.max()),
        "min_S": plan.min_S,
        "min_S_J_g": float(plan.S_J_g.min()),
        "min_clearance_m": float(c.minimum),
        "collision_free": bool(c.collision_free),
        "contacts": [f"{x.what} {x.start:.1f}-{x.end:.1f} s" for x in c.contacts[:3]],
        **{f"plan_{use.key}_limit_share": use.share
           for use in limit_uses(run.scenario.robot, plan.t, plan.qdot[:, BASE_DOF:], None)},
        "plan_seconds": run.plan_seconds,
        "backend": plan.backend,
        "scenario_hash": run.scenario.hash,
    }
    if sim is not None:
        m = sim.metrics
        out.update({
            "law": sim.law,
            "sim_max_omega_base": m.max_omega_base,
            "sim_momentum_change": max(m.momentum_change),
            "sim_ee_position_error_m": max(m.ee_position_error),
            "sim_peak_torque_Nm": max(m.peak_torque),
            **{f"sim_{use.key}_limit_share": use.share
               for use in limit_uses(run.scenario.robot, sim.t, sim.v[:, BASE_DOF:], sim.tau)},
            "sim_seconds": run.sim_seconds,
        })
    return out
