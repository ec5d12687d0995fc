"""rlplan: reactionless motion planning of multi-arm robots on free-floating spacecraft.

The main entry points:

- ``load_scenario("paper:III-C")`` — a validated scenario (robot, object, start, segments);
- ``load_backend(structure)`` — the model functions, compiled C or in-process CasADi;
- ``plan_segments(backend, p, q0, segments)`` — the paper's planners (eq 10-17);
- ``simulate_plan(backend, p, plan)`` — free-floating dynamics under PD or computed torque;
- ``run_scenario(scenario)`` — all of it, with clearances and a summary;
- ``optimize(scenario)`` — the optimal planner (``OptimalOptions``);
- ``load_sweep(file)``, ``run_sweep(sweep, out)`` — trade studies over a scenario's fields;
- ``load_spatial_scenario("spatial")``, ``capture_plan`` — the spatial robot's capture.

The symbols and their equations are tabulated in ``rlplan.model``.
"""

__version__ = "0.1.0"

from .backend import load_backend  # noqa: E402
from .errors import BuildError, PlanError, ResultFileError, RlplanError, ScenarioError  # noqa: E402
from .pipeline import run_scenario  # noqa: E402
from .planner import PlannerOptions, SegmentSpec, ViaPoint, plan_segments  # noqa: E402
from .scenario import load_scenario  # noqa: E402
from .simulator import SimulationOptions, simulate_free, simulate_plan  # noqa: E402

#: imported when first used: they bring IPOPT's problem builders and the sweep machinery
_LAZY = {"optimize": "optimal", "OptimalOptions": "optimal", "OptimalResult": "optimal", "load_sweep": "sweep",
         "run_sweep": "sweep", "load_spatial_scenario": "scenario", "capture_plan": "capture", "CaptureOptions": "capture"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'rlplan' has no attribute {name!r}")


__all__ = [
    "BuildError", "PlanError", "PlannerOptions", "ResultFileError", "RlplanError", "ScenarioError", "SegmentSpec",
    "SimulationOptions", "ViaPoint", "load_backend", "load_scenario", "plan_segments", "run_scenario",
    "simulate_free", "simulate_plan", *_LAZY,
]
