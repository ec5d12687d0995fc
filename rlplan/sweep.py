"""Capture-envelope sweeps: plan one scenario over a grid of its fields with several strategies.

A sweep is a TOML file with one ``[sweep]`` table::

    [sweep]
    base = "paper:III-C"                        # the scenario every case starts from
    strategies = ["baseline", "A", "B", "optimal"]
    simulate = false                            # true: track each plan under the scenario's control
    seed = 0                                    # for random axes
    chain = "object.spin_rate"                  # optional: "optimal" cases start from their neighbour's optimum
    [[sweep.axes]]
    field = "object.spin_rate"                  # any path --set accepts ...
    grid = { start = 0.0, stop = 0.04, num = 5 }
    [[sweep.axes]]
    field = "capture_time"                      # ... or the derived capture time (s)
    values = [60.0, 120.0, 180.0]               # or random = { low = 60.0, high = 180.0, count = 8 }

The cases are the cartesian product of the axes times the strategies:

- "baseline": the base scenario's own segments;
- "A", "B", "C": the paper's strategies on the case's robot, start and object, with the
  capture targets of the case's spin rate (``strategy_scenario``, which
  ``optimal.strategy_plan`` plans);
- "optimal": ``optimal.optimize`` with the case's ``[optimal]`` options (12 intervals by
  default; an axis may set one, e.g. ``optimal.clearance``), warm-started from strategy C.

With ``chain = "<axis field>"`` the "optimal" cases are solved along that axis in order of its
values, the other axes held. Each chain's middle case (the lower of two) starts warm from
strategy C; from it the chain runs outward both ways, each case from the optimum of its inner
neighbour (``optimize(..., warm_start=previous)``), or from C again if that solve fails (the
result with a plan wins; from C when both have one). The optima are kept in
``optima/<key>.json`` beside the results, so a resumed chain goes on from where it stopped; a
chained case's key holds its predecessor's, since its result depends on it. (A chain's middle
case has an unchained case's key: reused from a run without chains, it has no optimum kept,
and its neighbours start from C, as their status says.) On the shipped
III-C grid (steps of 0.01 rad/s) chaining lowered the median case from 20.8 to 14.8 s and the
energy in 11 of 25 cases, but raised it in 7 and took as long in all: it is not the default.

``capture_time`` scales every segment's duration and via-point times proportionally, the
base scenario's and the strategies' alike, so every plan captures at that instant, and the
optimal planner's final window (``[optimal] final``) by the same factor. Velocities (via
points, segment ends, the object's) are left as they are.

Each case has a stable key (``case_key``), which changes with the scenario files it reads.
``run_sweep`` appends a row per finished case to ``results.csv`` and never recomputes a key
found there. At the end it writes the sorted
``table.csv``. Cases run on any ``concurrent.futures.Executor``: a local process pool by
default, or Dask through ``dask_executor``.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import errno
import hashlib
import io
import itertools
import json
import logging
import os
import re
import signal
import statistics
import sys
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None

import numpy as np

from .backend import Backend, load_backend
from .errors import ResultFileError, RlplanError, ScenarioError
from .plan import Plan
from .results import _interrupts_deferred, atomic_write_bytes
from .scenario import (BUILTIN, Scenario, _check_keys, _number, _string, build_scenario, load_robot, load_scenario,
                       read_document, resolve_document, scenario_hash, split_reference, toml_literal)
from .solver import DERIVATIVE_THREADS, derivative_threads

#: part of every case key: a change in what a case computes must change this, so that old
#: results.csv rows are not taken for new ones
#: (/2: the key holds the scenario documents' contents, ``documents_hash``, and ``simulate``;
#: /3: an optimal case from a strategy's plan takes the quick solve first, ``OptimalOptions.quick_start``)
SWEEP_FORMAT = "rlplan-sweep/3"
STRATEGIES = ("baseline", "A", "B", "C", "optimal")
#: the sweeps shipped in rlplan/data, loadable by name (``rlplan sweep sweep-iii-c``)
BUILTIN_SWEEPS = ("sweep-iii-c",)
#: the paper's case that holds each strategy's segments (as in ``optimal.strategy_plan``)
STRATEGY_CASES = {"A": "IV-A", "B": "IV-B", "C": "IV-C"}
#: tables a strategy takes from the case's scenario instead of its paper case
SHARED_TABLES = ("robot", "start", "object", "planner", "control")
CAPTURE_TIME = "capture_time"
RESULT_COLUMNS = ("strategy", "success", "status", "stop_reason", "stop_time_s", "energy", "min_S", "min_clearance_m",
                  "collision_free", "max_omega_base", "runtime_s", "key")
RESULTS_NAME, TABLE_NAME, OPTIMA_NAME = "results.csv", "table.csv", "optima"
#: what study a sweep folder holds (its base scenario and axes) and every strategy run into it
MANIFEST_NAME = "sweep.json"
#: the file a running sweep holds locked in its folder (``_folder_lock``)
LOCK_NAME = ".sweep.lock"
SWEEP_KEYS = {"base", "strategies", "simulate", "seed", "axes", "chain"}
SOURCES = ("values", "grid", "random")
#: grid values are rounded to this many significant digits, so that linspace's rounding
#: (0.030000000000000002) does not reach the keys, the table and the figure
GRID_DIGITS = 12


# ---------------------------------------------------------------- the sweep

@dataclass(frozen=True)
class Axis:
    """One swept field and its values; ``source`` ("values", "grid" or "random") says where in
    the TOML they came from, so errors can name it."""

    field: str
    values: tuple
    source: str

    def __post_init__(self) -> None:
        if isinstance(self.values, list):  # a list from code: a tuple, as the file's are
            object.__setattr__(self, "values", tuple(self.values))


@dataclass(frozen=True)
class Case:
    """One cell of the sweep: the base scenario with ``assignments`` applied, planned by ``strategy``.

    base : the reference as the sweep file writes it (it goes into the key); reference : the
    same, resolved against the sweep file's folder (what is loaded); backend : load_backend's
    ``prefer``; after : the key of the case whose optimum starts this one (a chained
    "optimal" case), None for a start from strategy C; contents : ``documents_hash`` of the
    scenarios the case reads (it goes into the key).
    """

    base: str
    reference: str
    assignments: tuple[tuple[str, object], ...]
    strategy: str
    simulate: bool = False
    backend: str = "auto"
    after: str | None = None
    contents: str = ""

    @property
    def key(self) -> str:
        return case_key(self.base, read_assignments(self.strategy, self.assignments), self.strategy, self.after, self.contents,
                        self.simulate)

    def inputs(self) -> dict:
        return {**dict(self.assignments), "strategy": self.strategy}

    def describe(self) -> str:
        return f"{self.strategy} at {', '.join(f'{f} = {v!r}' for f, v in self.assignments)}"


@dataclass(frozen=True)
class Sweep:
    """A validated sweep: the base scenario reference, its axes and strategies."""

    label: str
    base: str
    reference: str
    axes: tuple[Axis, ...]
    strategies: tuple[str, ...]
    simulate: bool = False
    seed: int = 0
    backend: str = "auto"
    #: the axis field along which "optimal" cases start from their neighbour's optimum (None: each from C)
    chain: str | None = None
    #: ``documents_hash`` of the base scenario's file and the paper's (computed when not given)
    contents: str = ""

    def __post_init__(self):
        """The checks of a sweep file, with its TOML paths, for a sweep made in code too."""
        unknown = [name for name in self.strategies if name not in STRATEGIES]
        if unknown or not self.strategies:
            raise ScenarioError("sweep.strategies", f"must be some of {', '.join(STRATEGIES)}, got {list(self.strategies)!r}")
        if not self.axes:
            raise ScenarioError("sweep.axes", "must be a non-empty list of [[sweep.axes]] tables")
        fields: list[str] = []
        for i, axis in enumerate(self.axes):
            _check_axis(axis, f"sweep.axes[{i}]", fields)
            fields.append(axis.field)
        if self.chain is not None and self.chain not in fields:
            raise ScenarioError("sweep.chain", f"must be one of the swept fields ({', '.join(fields)}), got {self.chain!r}")
        if not self.contents:  # a sweep made in code guards its rows against edited files too
            object.__setattr__(self, "contents", documents_hash(self.reference))
        _check_fields(self)
        _check_strategies(self)

    @property
    def columns(self) -> tuple[str, ...]:
        return tuple(axis.field for axis in self.axes) + RESULT_COLUMNS

    def cases(self) -> tuple[Case, ...]:
        """The cartesian product of the axes (in declared order) times the strategies; with a
        chain, each "optimal" case names the case before it along the chain's axis."""
        fields = [axis.field for axis in self.axes]
        cases = [Case(self.base, self.reference, tuple(zip(fields, values)), strategy, self.simulate, self.backend,
                      contents=self.contents)
                 for values in itertools.product(*(axis.values for axis in self.axes)) for strategy in self.strategies]
        if self.chain is None:
            return tuple(cases)
        along = fields.index(self.chain)
        chains: dict[tuple, list[int]] = {}
        for k, case in enumerate(cases):
            if case.strategy == "optimal":
                held = tuple(json.dumps(_canonical(v)) for j, (_, v) in enumerate(case.assignments) if j != along)
                chains.setdefault(held, []).append(k)
        for members in chains.values():
            members.sort(key=lambda k: _sort_order(cases[k].assignments[along][1]))
            middle = (len(members) - 1) // 2
            outward = [(members[j + 1], members[j]) for j in range(middle - 1, -1, -1)]
            outward += [(members[j - 1], members[j]) for j in range(middle + 1, len(members))]
            for before, k in outward:  # each ``before`` is final when its successor is made
                cases[k] = replace(cases[k], after=cases[before].key)
        return tuple(cases)


def read_assignments(strategy: str, assignments: Iterable[tuple[str, object]]) -> tuple[tuple[str, object], ...]:
    """The assignments a strategy's plan reads: only the optimal planner reads the ``[optimal]``
    table, so the other strategies' cases along an ``optimal.*`` axis are one case, planned once."""
    if strategy == "optimal":
        return tuple(assignments)
    return tuple((field, value) for field, value in assignments if not field.startswith("optimal."))


def _canonical(value):
    """A value as the key sees it: every number a float (60 and 60.0 are one case)."""
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else value


def case_key(base: str, assignments: Iterable[tuple[str, object]], strategy: str, after: str | None = None,
             contents: str = "", simulate: bool = False) -> str:
    """sha256 of the base reference, the axis assignments, the strategy, the sweep format, the
    scenario documents' contents (``documents_hash``: an edited base file is a new sweep, not a
    resumed one), whether the case is simulated (its row's max |ω_b|) and, for a chained case,
    its predecessor's key.

    The assignments are sorted by field and numbers written as floats, so that reordering the
    axes or writing 60 for 60.0 does not change the key."""
    payload = {"format": SWEEP_FORMAT, "base": base, "strategy": strategy, "contents": contents, "simulate": bool(simulate),
               "axes": sorted([field, _canonical(value)] for field, value in assignments)}
    if after is not None:
        payload["after"] = after
    return hashlib.sha256(json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


# ---------------------------------------------------------------- reading and validation

def load_sweep(source: str | Path, strategies: Sequence[str] | None = None, backend: str = "auto",
               chain: str | None = None) -> Sweep:
    """Read and validate a sweep file or a shipped sweep's name (``BUILTIN_SWEEPS``);
    ``strategies`` and ``chain`` (a field, or "none") replace the file's (e.g. from the CLI)."""
    document, label = read_document(source, BUILTIN_SWEEPS)
    directory = Path(".") if str(source) in BUILTIN_SWEEPS else Path(source).parent
    return parse_sweep(document, directory, label, strategies, backend, chain)


def parse_sweep(document: Mapping, directory: Path = Path("."), label: str = "sweep",
                strategies: Sequence[str] | None = None, backend: str = "auto", chain: str | None = None) -> Sweep:
    """A Sweep from a parsed TOML document; ScenarioError naming the TOML path of any problem."""
    _check_keys(document, "", {"sweep"}, {"sweep"})
    t = _check_keys(document["sweep"], "sweep", SWEEP_KEYS, {"base", "axes"})
    base = _string(t["base"], "sweep.base")
    reference = _resolve_reference(base, directory)
    _refused_as("sweep.base", lambda: load_scenario(reference))
    seed = t.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError("sweep.seed", f"must be a non-negative integer, got {seed!r}")
    simulate = t.get("simulate", False)
    if not isinstance(simulate, bool):
        raise ScenarioError("sweep.simulate", f"must be true or false, got {simulate!r}")
    given = {"sweep.strategies": "--strategies"} if strategies is not None else {}  # named as the caller gave them
    if chain is not None:
        given["sweep.chain"] = "--chain"
    if chain is None:
        chain = None if "chain" not in t else _string(t["chain"], "sweep.chain")
    elif chain == "none":
        chain = None
    if strategies is None:
        chosen = _strategies(t.get("strategies", ["baseline"]), "sweep.strategies")
    else:
        chosen = _strategies(list(strategies), "--strategies")
    axes_table = t["axes"]
    if not isinstance(axes_table, list) or not axes_table:
        raise ScenarioError("sweep.axes", "must be a non-empty list of [[sweep.axes]] tables")
    axes = tuple(_axis(table, f"sweep.axes[{i}]", (seed, i)) for i, table in enumerate(axes_table))
    try:
        return Sweep(label, base, reference, axes, chosen, simulate, seed, backend, chain)
    except ScenarioError as exc:
        for path, flag in given.items():
            if exc.field == path or exc.field.startswith(f"{path}["):
                raise ScenarioError(flag + exc.field[len(path):], exc.reason) from None
        raise


def documents_hash(reference: str) -> str:
    """sha256 of what a case reads besides its key's fields: the base scenario's document (all
    its cases) and the paper's (strategies A, B and C plan its cases' segments). Parsed TOML, so
    a comment or a layout change leaves it as it was."""
    base, _ = read_document(split_reference(reference)[0])
    paper, _ = read_document("paper")
    return scenario_hash({"base": base, "paper": paper})


def _resolve_reference(base: str, directory: Path) -> str:
    """A scenario file named relative to the sweep file is found next to it; builtin names,
    absolute paths and files not found there are left as written (relative to the working folder)."""
    source, case = split_reference(base)
    candidate = Path(directory) / source
    if source in BUILTIN or Path(source).is_absolute() or not candidate.exists():
        return base
    return f"{candidate}:{case}" if case else str(candidate)


def _refused_as(path: str, build):
    """Run ``build``; a ScenarioError it raises is reported at ``path`` (the TOML key that caused it)."""
    try:
        return build()
    except ScenarioError as exc:
        raise ScenarioError(path, f"the scenario refuses it: {exc}") from None


def _strategies(value, path: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not value:
        raise ScenarioError(path, f"must be a non-empty list of strategies ({', '.join(STRATEGIES)})")
    for k, name in enumerate(value):
        _string(name, f"{path}[{k}]", STRATEGIES)
        if name in value[:k]:
            raise ScenarioError(f"{path}[{k}]", f"{name!r} is listed twice")
    return tuple(value)


def _axis(table, path: str, seed: tuple[int, int]) -> Axis:
    t = _check_keys(table, path, {"field", *SOURCES}, {"field"})
    field = _string(t["field"], f"{path}.field")
    given = [source for source in SOURCES if source in t]
    if len(given) != 1:
        raise ScenarioError(path, f"give exactly one of values, grid or random, got {', '.join(given) or 'none'}")
    source = given[0]
    values = {"values": _listed, "grid": _grid, "random": _random}[source](t[source], f"{path}.{source}", seed)
    return Axis(field, values, source)


def _check_axis(axis: Axis, path: str, before: Sequence[str]) -> None:
    """An axis names one field not swept by the axes ``before`` it and not a result column,
    and gives it at least one value (capture times positive)."""
    if not isinstance(axis.field, str) or not axis.field:
        raise ScenarioError(f"{path}.field", f"must name a scenario field, e.g. object.spin_rate, got {axis.field!r}")
    if axis.field in RESULT_COLUMNS:
        raise ScenarioError(f"{path}.field", f"{axis.field!r} is the name of a result column")
    if axis.field in before:
        raise ScenarioError(f"{path}.field", f"{axis.field!r} is already swept by another axis")
    if axis.source not in SOURCES:
        raise ScenarioError(f"{path}.source", f"must be one of {', '.join(SOURCES)}, got {axis.source!r}")
    if not isinstance(axis.values, tuple):  # Axis makes a list one
        raise ScenarioError(f"{path}.{axis.source}", f"must be a non-empty list of values, got {axis.values!r}")
    _listed(list(axis.values), f"{path}.{axis.source}", None)  # values, each a number, string or boolean, none repeated
    if axis.field == CAPTURE_TIME:
        for j, value in enumerate(axis.values):
            where = f"{path}.values[{j}]" if axis.source == "values" else f"{path}.{axis.source}"
            if _number(value, where) <= 0:
                raise ScenarioError(where, f"a capture time must be positive, got {value!r}")


def _listed(value, path: str, seed) -> tuple:
    if not isinstance(value, list) or not value:
        raise ScenarioError(path, "must be a non-empty list of values")
    for j, item in enumerate(value):
        if not isinstance(item, (int, float, str, bool)):
            raise ScenarioError(f"{path}[{j}]", f"must be a number, string or boolean, got {item!r}")
        same = json.dumps(_canonical(item))
        if any(json.dumps(_canonical(earlier)) == same for earlier in value[:j]):
            raise ScenarioError(f"{path}[{j}]", f"repeats the value {item!r}")
    return tuple(value)


def _count(value, path: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ScenarioError(path, f"must be a positive integer, got {value!r}")
    return value


def _grid(value, path: str, seed) -> tuple[float, ...]:
    t = _check_keys(value, path, {"start", "stop", "num"}, {"start", "stop", "num"})
    start, stop, num = _number(t["start"], f"{path}.start"), _number(t["stop"], f"{path}.stop"), _count(t["num"], f"{path}.num")
    if num > 1 and start == stop:
        raise ScenarioError(f"{path}.stop", f"must differ from start for {num} values, got {stop!r}")
    return tuple(float(f"{v:.{GRID_DIGITS}g}") for v in np.linspace(start, stop, num))


def _random(value, path: str, seed: tuple[int, int]) -> tuple[float, ...]:
    t = _check_keys(value, path, {"low", "high", "count"}, {"low", "high", "count"})
    low, high, count = _number(t["low"], f"{path}.low"), _number(t["high"], f"{path}.high"), _count(t["count"], f"{path}.count")
    if not low < high:
        raise ScenarioError(f"{path}.high", f"must be above low ({low!r}), got {high!r}")
    # one stream per axis, seeded by (seed, axis index): adding an axis does not change the others' draws
    return tuple(float(v) for v in np.random.default_rng(list(seed)).uniform(low, high, count))


def _check_fields(sweep: Sweep) -> None:
    """Build the scenario for every listed value (grids and random axes: their two extremes),
    the other axes at their first value, so a refused field fails here and not in every case."""
    from .optimal import final_intervals

    first = [(axis.field, axis.values[0]) for axis in sweep.axes]
    for i, axis in enumerate(sweep.axes):
        if axis.source == "values":
            checks = [(f"sweep.axes[{i}].values[{j}]", v) for j, v in enumerate(axis.values)]
        else:
            checks = [(f"sweep.axes[{i}].{axis.source}", v) for v in (min(axis.values), max(axis.values))]
        for where, value in checks:
            assignments = tuple((axis.field, value) if k == i else a for k, a in enumerate(first))
            scenario = _refused_as(where, lambda: case_scenario(sweep.reference, assignments))
            if "optimal" in sweep.strategies:  # its closing window must be whole intervals of that case's
                _refused_as(where, lambda: final_intervals(scenario.optimal, scenario.duration))


def _check_strategies(sweep: Sweep) -> None:
    """Each strategy's scenario must build on the base (e.g. the robot has the coordinates it names)."""
    assignments = tuple((axis.field, axis.values[0]) for axis in sweep.axes)
    scenario = case_scenario(sweep.reference, assignments)
    for k, name in enumerate(sweep.strategies):
        if name in STRATEGY_CASES:  # "optimal" starts cold where C cannot be planned (``auto_start``)
            _refused_as(f"sweep.strategies[{k}]", lambda: strategy_scenario(name, scenario, capture_time(assignments)))
        elif name == "optimal" and scenario.object is None:
            raise ScenarioError(f"sweep.strategies[{k}]", "the optimal planner captures an object: the scenario has none")


# ---------------------------------------------------------------- the scenarios of a case

def capture_time(assignments: Iterable[tuple[str, object]]) -> float | None:
    return next((float(v) for f, v in assignments if f == CAPTURE_TIME), None)


def rescaled(document: dict, capture: float) -> dict:
    """A resolved (already validated) document with every segment duration and via time scaled
    by the same factor, so that the segments end at ``capture`` seconds; and the optimal
    planner's final window (``[optimal] final``), which must stay a whole number of intervals."""
    out = copy.deepcopy(document)
    factor = capture / sum(float(s["duration"]) for s in out["segments"])
    for segment in out["segments"]:
        segment["duration"] = segment["duration"] * factor
        for via in segment.get("via", []):
            via["time"] = via["time"] * factor
    final = out.get("optimal", {}).get("final")
    if isinstance(final, (int, float)) and not isinstance(final, bool):  # false: none
        out["optimal"]["final"] = final * factor
    return out


def case_scenario(reference: str, assignments: Iterable[tuple[str, object]]) -> Scenario:
    """The base scenario with the case's fields set (``--set`` semantics) and its capture time applied."""
    assignments = tuple(assignments)
    overrides = tuple(f"{f}={toml_literal(v)}" for f, v in assignments if f != CAPTURE_TIME)
    scenario = load_scenario(reference, overrides=overrides)
    capture = capture_time(assignments)
    return scenario if capture is None else build_scenario(rescaled(scenario.resolved, capture))


def strategy_refusal(name: str, scenario: Scenario) -> ScenarioError | None:
    """Why the paper's strategy ``name`` cannot be planned on ``scenario``, or None: the
    strategies are the paper's segments (IV-A, B, C), made for its two arms of three links and
    an object to capture."""
    if name not in STRATEGY_CASES:
        return ScenarioError("strategy", f"must be A, B or C (the paper's IV-A, IV-B, IV-C), got {name!r}")
    paper = load_robot("paper").structure
    if scenario.robot.structure != paper:
        return ScenarioError("strategy", f"{name} is the paper's {STRATEGY_CASES[name]} plan, made for its {len(paper)} arms "
                                         f"of {paper[0]} links; this robot's arms have {scenario.robot.structure} links: "
                                         "start cold, or from a plan of its own")
    if scenario.object is None:
        return ScenarioError("object", f"strategy {name} captures an object: the scenario has none")
    return None


def planned_strategy(name: str, scenario: Scenario, capture: float | None = None) -> tuple[Scenario | None, ScenarioError | None]:
    """Strategy ``name``'s scenario on ``scenario`` (``strategy_scenario``), or why it cannot be
    planned there: ``strategy_refusal``, or its segments refusing this scenario (e.g. an end
    out of a moved robot's reach)."""
    refusal = strategy_refusal(name, scenario)
    if refusal is not None:
        return None, refusal
    try:
        return _strategy_built(name, scenario, capture), None
    except ScenarioError as exc:
        return None, ScenarioError("strategy", f"{name} (the paper's {STRATEGY_CASES[name]}) cannot be planned on this "
                                               f"scenario: {exc}")


def strategy_problem(name: str, scenario: Scenario, capture: float | None = None) -> ScenarioError | None:
    """Why strategy ``name`` cannot be planned on ``scenario`` (``planned_strategy``), or None."""
    return planned_strategy(name, scenario, capture)[1]


def auto_start(scenario: Scenario, capture: float | None = None) -> str:
    """The start ``auto`` means for the optimal planner: strategy C where it can be planned on
    ``scenario``, else cold ("none")."""
    return "C" if strategy_problem("C", scenario, capture) is None else "none"


def strategy_scenario(name: str, scenario: Scenario, capture: float | None = None) -> Scenario:
    """Strategy A, B or C's segments on ``scenario``'s robot, start, object, planner and control.

    The segments are parsed again with this scenario's object, not kept from the paper case
    (parsed with its 0.02 rad/s): a spin-rate axis moves the strategies' grapple velocities too."""
    refusal = strategy_refusal(name, scenario)
    if refusal is not None:
        raise refusal
    return _strategy_built(name, scenario, capture)


def _strategy_built(name: str, scenario: Scenario, capture: float | None) -> Scenario:
    document, label = read_document("paper")
    resolved = resolve_document(document, STRATEGY_CASES[name])
    resolved.setdefault("name", label)
    for table in SHARED_TABLES:
        if table in scenario.resolved:
            resolved[table] = copy.deepcopy(scenario.resolved[table])
        else:
            resolved.pop(table, None)
    return build_scenario(resolved if capture is None else rescaled(resolved, capture))


# ---------------------------------------------------------------- one case

@lru_cache(maxsize=None)
def worker_backend(structure: tuple[int, ...], prefer: str = "auto") -> Backend:
    """The model functions, built (or loaded from the cache) once per worker process: every
    task a worker runs reuses them (load_backend caches compiled builds, but not in-process ones)."""
    return load_backend(structure, prefer=prefer)


def _plan(scenario: Scenario, backend: Backend) -> Plan:
    from .planner import plan_segments

    return plan_segments(backend, scenario.robot.parameters(), scenario.q0, scenario.segments, scenario.planner,
                         scenario_hash=scenario.hash)


def _planned(case: Case, previous: dict | None = None) -> tuple[Scenario, Plan | None, str, Backend, dict | None]:
    """The case's plan, the scenario it was made for, its status (None: no plan at all) and,
    for a solved "optimal" case, its optimum's nodes (``Optimum.as_dict``); ``previous``: the
    nodes a chained case starts from."""
    scenario = case_scenario(case.reference, case.assignments)
    backend = worker_backend(scenario.robot.structure, case.backend)
    capture = capture_time(case.assignments)
    if case.strategy == "baseline":
        plan = _plan(scenario, backend)
        return scenario, plan, plan.status, backend, None
    if case.strategy in STRATEGY_CASES:
        strategy = strategy_scenario(case.strategy, scenario, capture)
        plan = _plan(strategy, backend)
        return strategy, plan, plan.status, backend, None
    from .optimal import Optimum, optimize

    options = scenario.optimal
    try:
        start = None if previous is None else Optimum.from_dict(previous, "the previous case's optimum")
    except ScenarioError:  # a damaged optima file: start as if there were none
        start = None
    result, note = None, ""
    if start is not None:
        try:
            result = optimize(scenario, backend, options, warm_start=start, warm_label="previous case")
            note = " (from the previous case's optimum)"
        except ScenarioError:  # an optimum of another shape (intervals, joints): from C, as on any failure
            pass
    if result is None or not result.success:
        strategy, _ = planned_strategy("C", scenario, capture)  # "auto": C where it can be planned, else cold
        warm = _plan(strategy, backend) if strategy is not None else None
        again = optimize(scenario, backend, options, warm_start=warm, warm_label="none" if warm is None else "C")
        if result is None or again.success or not result.plan:
            result = again
            start_name = "cold" if warm is None else "from C"
            note = ("" if case.after is None else f" ({start_name}: the start from the previous case's optimum failed)"
                    if start is not None else f" ({start_name}: the case before it in the chain has no optimum)")
    status = (result.status if result.plan is not None else result.describe()) + note
    return scenario, result.plan, status, backend, result.optimum.as_dict() if result.success else None


def _measured(scenario: Scenario, plan: Plan, backend: Backend, simulate: bool) -> dict:
    from .collision import clearances
    from .optimal import plan_energy
    from .pipeline import simulation_options
    from .simulator import simulate_plan

    p = scenario.robot.parameters()
    c = clearances(plan, scenario, backend)
    omega = float("nan")
    if simulate and plan.ok:
        omega = float(simulate_plan(backend, p, plan, simulation_options(scenario)).metrics.max_omega_base)
    return {
        "success": plan.ok,
        "stop_reason": plan.stop.reason if plan.stop else "",
        "stop_time_s": float(plan.stop.time) if plan.stop else float("nan"),
        "energy": plan_energy(backend, p, plan) if plan.ok else float("nan"),
        "min_S": float(plan.S.min()),
        "min_clearance_m": float(c.minimum),
        "collision_free": bool(c.collision_free),
        "max_omega_base": omega,
    }


def run_case(case: Case, previous: dict | None = None) -> dict:
    """One row of the table: the case's inputs and what its plan achieved.

    success : the plan reaches the capture (collisions are the separate collision_free);
    energy : ∫ τᵀτ dt (N^2 m^2 s) of a successful plan; max_omega_base : rad/s under the
    scenario's control, NaN unless the sweep simulates. A case that cannot be planned is a
    result, not an exception: its status reads "error: <message>". ``previous``: the optimum a
    chained case starts from (``_planned``); a solved "optimal" case's row carries its own under
    "optimum", which is not a column.
    """
    started = time.perf_counter()
    if case.contents and documents_hash(case.reference) != case.contents:
        # a row computed now would be filed under the old files' key, and reused were they put back
        raise RlplanError(f"{case.reference}: the scenario files changed since the sweep was read: run the sweep again")
    row = {**case.inputs(), "success": False, "status": "", "stop_reason": "", "stop_time_s": float("nan"),
           "energy": float("nan"), "min_S": float("nan"), "min_clearance_m": float("nan"), "collision_free": None,
           "max_omega_base": float("nan")}
    try:
        scenario, plan, status, backend, optimum = _planned(case, previous)
        row["status"] = status
        if optimum is not None:
            row["optimum"] = optimum
        if plan is not None:
            row.update(_measured(scenario, plan, backend, case.simulate))
    except Exception as exc:  # noqa: BLE001 -- any failure of one case is recorded, and the sweep goes on
        row["status"] = f"error: {' '.join(str(exc).split()) or type(exc).__name__}"
    row["runtime_s"] = time.perf_counter() - started
    row["key"] = case.key
    return row


# ---------------------------------------------------------------- result files

def _cell(value) -> str:
    """A value as written to the CSV: floats exactly (repr round-trips), booleans as true/false."""
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)


def _csv_text(rows: Iterable[Sequence[str]]) -> str:
    text = io.StringIO()
    csv.writer(text, lineterminator="\n").writerows(rows)
    return text.getvalue()


def read_results(path: Path, columns: Sequence[str]) -> dict[str, dict[str, str]]:
    """The finished rows of ``results.csv`` by case key ({} if there is none).

    A run killed while writing leaves at most a partial last line: it is dropped, and the file
    rewritten without it, so that the next appended row starts on a line of its own."""
    path = Path(path)
    if not path.exists():
        return {}
    data = path.read_bytes()
    complete = data[: data.rfind(b"\n") + 1]
    if complete != data:
        atomic_write_bytes(path, complete)
    try:
        lines = list(csv.reader(io.StringIO(complete.decode("utf-8"), newline="")))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ResultFileError(f"{path}: not a sweep results file ({exc})") from None
    if not lines:
        return {}
    if lines[0] != list(columns):
        raise ResultFileError(f"{path}: written by a sweep with the columns {', '.join(lines[0])}, not this one's; "
                              "use another output folder")
    rows = {}
    for number, line in enumerate(lines[1:], start=2):
        if len(line) != len(columns):
            raise ResultFileError(f"{path}: line {number} has {len(line)} fields, expected {len(columns)}")
        row = dict(zip(columns, line))
        rows.setdefault(row["key"], row)
    return rows


def _sort_order(value) -> tuple:
    """Numbers in numeric order, then strings."""
    if isinstance(value, (int, float)):
        return (0, float(value), "")
    return (1, 0.0, str(value))


def table_rows(sweep: Sweep, done: Mapping[str, Mapping[str, str]]) -> list[dict[str, str]]:
    """The finished rows of ``sweep``'s cases, sorted by the axis values and then the strategy order."""
    order = {name: k for k, name in enumerate(sweep.strategies)}
    cases = sorted(sweep.cases(), key=lambda c: (tuple(_sort_order(v) for _, v in c.assignments), order[c.strategy]))
    # a row shared by the cases of an axis the strategy does not read (``read_assignments``)
    # holds the first one's value of that axis: each case shows its own
    return [{**done[c.key], **{field: _cell(value) for field, value in c.assignments}} for c in cases if c.key in done]


@dataclass(frozen=True)
class SweepRun:
    """What ``run_sweep`` did: where it wrote, the table's rows, how many cases it computed,
    how many it found already done in results.csv, and how many took another case's row (a
    strategy that does not read a swept ``optimal.*`` option: ``read_assignments``)."""

    results: Path
    table: Path
    rows: tuple[dict[str, str], ...]
    computed: int
    reused: int
    shared: int = 0
    #: the strategies of the table: this run's and those earlier runs left in the folder
    strategies: tuple[str, ...] = ()


def _start_worker(threads: str) -> None:
    # Ctrl-C reaches the whole process group: the parent stops the sweep and ends the workers,
    # which would otherwise each print a traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ[DERIVATIVE_THREADS] = threads  # the workers share the cores (``derivative_threads``)


def _stop_workers(executor: Executor) -> None:
    """End a process pool's workers now instead of letting them finish their case (an optimal
    case takes up to a minute); its rows are not written, so a rerun computes them again."""
    terminate = getattr(executor, "terminate_workers", None)  # Python 3.14
    if terminate is not None:
        terminate()
        return
    for process in list((getattr(executor, "_processes", None) or {}).values()):
        process.terminate()


def run_sweep(sweep: Sweep, out_dir: str | Path, executor: Executor | None = None, workers: int = 2,
              progress: bool = True) -> SweepRun:
    """Run every case of ``sweep`` not yet in ``out_dir/results.csv`` and write ``out_dir/table.csv``.

    ``executor``: any concurrent.futures Executor (e.g. ``dask_executor``), left open for the
    caller; by default a process pool of ``workers`` processes, shut down at the end, each
    process given its share of the cores for the optimal planner's derivatives
    (``solver.derivative_threads``; a caller's executor's workers read RLPLAN_DERIVATIVE_THREADS
    from their own environment, default 2 threads each on this machine). Each row
    is appended and fsync'd as its case finishes, so an interrupted sweep loses only its
    running cases: run it again to finish. A worker that dies (not a failing case: those are
    rows) raises RlplanError after the finished rows are written.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with _folder_lock(out_dir):
        return _run_sweep(sweep, out_dir, executor, workers, progress)


#: the folders this process's runs hold (``_folder_lock``), and its guard
_HELD: set[str] = set()
_HELD_GUARD = threading.Lock()


def _busy(out_dir: Path, holder: str) -> RlplanError:
    return RlplanError(f"{out_dir}: another sweep ({holder}) is running into this folder; wait for it to end, "
                       f"or give this one a folder of its own")


@contextlib.contextmanager
def _folder_lock(out_dir: Path):
    """Hold ``out_dir``'s lock file for a run, or refuse a second run into the folder while one
    holds it: both would plan the same pending cases, append the same rows and rewrite
    ``sweep.json`` over each other. The lock is a POSIX record lock (``lockf``): it belongs to
    the process, so the workers a pool forks do not inherit it (an ``flock`` they would, and
    hold the folder after the run was killed), and it goes when the process ends, however it
    ends. It does not exclude the process itself, and closing any descriptor of the file would
    drop it, so the folders this process holds are also kept in a set, checked before the file
    is opened. Where ``fcntl`` is missing (Windows) only that set guards."""
    key = str(out_dir.resolve())
    with _HELD_GUARD:
        if key in _HELD:
            raise _busy(out_dir, f"process {os.getpid()}: this one")
        _HELD.add(key)
    try:
        if fcntl is None:  # pragma: no cover - not on the platforms CI runs
            yield
            return
        with open(out_dir / LOCK_NAME, "a+", encoding="utf-8") as handle:
            try:
                fcntl.lockf(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                if exc.errno not in (errno.EACCES, errno.EAGAIN):
                    raise
                handle.seek(0)
                raise _busy(out_dir, handle.read().strip() or "another process") from None
            try:
                handle.seek(0)
                handle.truncate()
                handle.write(f"process {os.getpid()}")
                handle.flush()
                yield
            finally:
                fcntl.lockf(handle, fcntl.LOCK_UN)
    finally:
        with _HELD_GUARD:
            _HELD.discard(key)


def _run_sweep(sweep: Sweep, out_dir: Path, executor: Executor | None, workers: int, progress: bool) -> SweepRun:
    """``run_sweep`` in a folder it holds locked."""
    results, columns = out_dir / RESULTS_NAME, sweep.columns
    done = read_results(results, columns)  # a folder of other columns is refused here, before it is claimed
    strategies = _claim_folder(out_dir, sweep, done)
    every = sweep.cases()
    distinct: dict[str, Case] = {}  # the cases of one key (``read_assignments``) are planned once
    for case in every:
        distinct.setdefault(case.key, case)
    cases, shared = tuple(distinct.values()), len(every) - len(distinct)
    pending = [c for c in cases if c.key not in done]
    reused = len(cases) - len(pending)
    own = executor is None and bool(pending)
    if own:
        executor = ProcessPoolExecutor(max_workers=workers, initializer=_start_worker, initargs=(str(derivative_threads(workers)),))
    from tqdm import tqdm

    futures: dict[Future, Case] = {}
    broken: list[str] = []
    optima = out_dir / OPTIMA_NAME
    # a chained case waits for the case before it, unless that one is done (and its optimum on disk)
    waiting: dict[str, list[Case]] = {}
    pending_keys = {c.key for c in pending}
    ready = []
    for case in pending:
        if case.after in pending_keys:
            waiting.setdefault(case.after, []).append(case)
        else:
            ready.append(case)

    def submit(case: Case) -> None:
        try:
            futures[executor.submit(run_case, case, _read_optimum(optima, case.after))] = case
        except RuntimeError as exc:  # a pool broken by a dead worker takes no more work (BrokenExecutor)
            broken.append(f"{case.describe()}: not started: {type(exc).__name__}: {exc}")

    try:
        with open(results, "a", newline="", encoding="utf-8") as handle, \
                tqdm(total=len(cases), initial=reused, desc="sweep", unit="case", file=sys.stderr,
                     disable=not progress, dynamic_ncols=True) as bar:
            if handle.tell() == 0:
                _append(handle, columns)
            for case in ready:  # one at a time, so an interrupt cancels every one already submitted
                submit(case)
            while futures:
                future = next(as_completed(futures))
                case = futures.pop(future)
                try:
                    row = {**future.result(), "key": case.key}  # this process's key, not a worker's
                except Exception as exc:  # noqa: BLE001 -- the worker failed, not the case: keep the others
                    broken.append(f"{case.describe()}: {type(exc).__name__}: {exc}")
                    row = None
                if row is not None:
                    if "optimum" in row:  # before the row: a row on disk means its optimum is there too
                        atomic_write_bytes(optima / f"{row['key']}.json", json.dumps(row["optimum"]).encode())
                    cells = [_cell(row[c]) for c in columns]
                    _append(handle, cells)
                    done[row["key"]] = dict(zip(columns, cells))
                    bar.update()
                    for successor in waiting.pop(case.key, []):  # those of a lost case wait for the next run
                        submit(successor)
    except BaseException:
        if own:
            # the pool cancels its own pending cases; cancelling them here as well would race
            # its manager thread, which then fails setting "broken pool" on cancelled futures
            # (InvalidStateError) when the workers are stopped
            executor.shutdown(wait=False, cancel_futures=True)
            _stop_workers(executor)
        else:
            for future in futures:
                future.cancel()
        raise
    if own:
        executor.shutdown(wait=True)
    if broken:
        waiting_count = sum(len(cases) for cases in waiting.values())
        later = f", and {waiting_count} chained case(s) wait for them" if waiting_count else ""
        raise RlplanError(f"{len(broken)} case(s) were lost with their worker{later} (run again to retry them); "
                          f"first: {broken[0]}")
    try:  # the table of every strategy run into the folder (one this sweep refuses: its own alone)
        shown = sweep if strategies == sweep.strategies else replace(sweep, strategies=strategies)
    except ScenarioError:
        shown, strategies = sweep, sweep.strategies
    rows = table_rows(shown, done)
    table = write_table(out_dir / TABLE_NAME, columns, rows)
    return SweepRun(results, table, tuple(rows), len(pending), reused, shared, strategies)


def _claim_folder(out_dir: Path, sweep: Sweep, done: Mapping[str, Mapping[str, str]]) -> tuple[str, ...]:
    """Record in ``out_dir`` the study it holds (the sweep's base and the axes' fields), or
    refuse a sweep of another study there (its rows would mix with the first one's in the
    table); the strategies of every run into it, this one's first, are the table's. A folder
    from before the record takes this sweep as its study, with the strategies of its rows."""
    manifest = out_dir / MANIFEST_NAME
    study = {"base": sweep.base, "fields": [axis.field for axis in sweep.axes]}
    try:
        recorded = json.loads(manifest.read_text())
    except FileNotFoundError:
        recorded = {**study, "strategies": list(dict.fromkeys(row["strategy"] for row in done.values()))}
    except (OSError, ValueError) as exc:
        raise ResultFileError(f"{manifest}: cannot read the folder's record of its sweep ({exc})") from None
    if {k: recorded.get(k) for k in study} != study:
        raise ScenarioError(str(out_dir), f"holds the sweep of {recorded.get('base')} over {recorded.get('fields')}; "
                                          f"this one ({sweep.base} over {study['fields']}) needs a folder of its own")
    strategies = tuple(dict.fromkeys((*sweep.strategies, *recorded.get("strategies", []))))
    if not manifest.exists() or list(strategies) != recorded.get("strategies"):
        atomic_write_bytes(manifest, json.dumps({**study, "strategies": list(strategies)}, indent=1).encode())
    return strategies


def _read_optimum(folder: Path, key: str | None) -> dict | None:
    """The optimum a finished case left in ``folder`` (None: no key, or it has none)."""
    if key is None:
        return None
    try:
        return json.loads((folder / f"{key}.json").read_text())
    except (OSError, ValueError):
        return None


def _append(handle, cells: Sequence[str]) -> None:
    """One line, on disk before the next: a killed run loses at most this line, which
    ``read_results`` then drops (a Ctrl-C waits until the line is complete)."""
    with _interrupts_deferred():
        handle.write(_csv_text([cells]))
        handle.flush()
        os.fsync(handle.fileno())


def write_table(path: Path, columns: Sequence[str], rows: Iterable[Mapping[str, str]]) -> Path:
    return atomic_write_bytes(path, _csv_text([list(columns), *([row[c] for c in columns] for row in rows)]).encode())


# ---------------------------------------------------------------- Dask

class DaskExecutor(Executor):
    """A Dask client's concurrent.futures executor that also closes the client, and the local
    cluster it started, when it is shut down."""

    def __init__(self, client, cluster=None):
        self.client, self.cluster = client, cluster
        self._executor = client.get_executor()

    def submit(self, fn, /, *args, **kwargs) -> Future:
        return self._executor.submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._executor.shutdown(wait=wait and not cancel_futures)  # without waiting it cancels
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def __exit__(self, exc_type, exc, traceback) -> bool:
        # leaving on an error (Ctrl-C) cancels what is left: waiting for it could wait forever
        # on tasks whose workers are gone
        self.shutdown(wait=exc_type is None, cancel_futures=exc_type is not None)
        return False


@contextlib.contextmanager
def _interrupts_ignored():
    """SIGINT ignored while the block starts processes: they inherit it (Python keeps an ignored
    SIGINT ignored), so a Ctrl-C stops this process's sweep and not every worker with a traceback."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def dask_executor(address: str, workers: int = 2) -> DaskExecutor:
    """An Executor on the Dask scheduler at ``address``, or on a new local cluster of
    ``workers`` single-threaded processes when ``address`` is "local"."""
    try:
        import distributed
    except ImportError:
        raise RlplanError('Dask sweeps need the distributed package: pip install "rlplan[sweep]"') from None
    if address != "local":
        try:
            return DaskExecutor(distributed.Client(address))
        except (OSError, TimeoutError) as exc:  # OSError would read as a file problem in the CLI
            raise RlplanError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
    # processes, not threads: each worker keeps its own compiled model, and the planners hold the GIL
    with _interrupts_ignored():
        cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                                           silence_logs=logging.ERROR, env={DERIVATIVE_THREADS: str(derivative_threads(workers))})
    try:
        return DaskExecutor(distributed.Client(cluster), cluster)
    except BaseException:
        cluster.close()
        raise


# ---------------------------------------------------------------- reporting

def _true(value) -> bool:
    return value is True or str(value).lower() == "true"


def strategy_summary(rows: Iterable[Mapping], strategies: Sequence[str]) -> list[str]:
    """One line per strategy: cases, successes (collision-free among them), median energy of the successes."""
    rows = list(rows)
    lines = []
    for name in strategies:
        mine = [r for r in rows if r["strategy"] == name]
        ok = [r for r in mine if _true(r["success"])]
        clear = sum(_true(r["collision_free"]) for r in ok)
        energy = f"{statistics.median(float(r['energy']) for r in ok):.4g} N^2 m^2 s" if ok else "-"
        lines.append(f"{name}: {len(mine)} cases, {len(ok)} succeeded ({clear} collision-free), median energy {energy}")
    return lines


def figure_axes(sweep: Sweep) -> tuple[str, str | None] | None:
    """The envelope figure's x and y fields for this sweep (None: it has more than two axes)."""
    fields = [axis.field for axis in sweep.axes]
    if len(fields) > 2:
        return None
    if set(fields) == {CAPTURE_TIME, "object.spin_rate"}:
        return CAPTURE_TIME, "object.spin_rate"
    return fields[0], (fields[1] if len(fields) == 2 else None)


LABELS = {CAPTURE_TIME: "capture time (s)", "object.spin_rate": "object spin rate (rad/s)"}
#: the units of a swept field, by the last part of its path
UNITS = {"mass": "kg", "length": "m", "com": "m", "inertia": "kg m²", "radius": "m", "spin_rate": "rad/s",
         "spin_rate_deg": "deg/s", "duration": "s", "dt": "s", "step": "s", "time": "s", "clearance": "m",
         "max_rate": "rad/s", "max_torque": "N m", "max_time": "s", "mount_angle": "rad", "mount_angle_deg": "deg",
         "final": "s", "pd_base_rate": "rad/s", "tip_exclusion": "m"}


def axis_label(field: str) -> str:
    """A swept field as an axis label: its name, with its units where the field's last part says."""
    if field in LABELS:
        return LABELS[field]
    unit = UNITS.get(re.sub(r"\[\d+\]$", "", field.rsplit(".", 1)[-1]))
    return f"{field} ({unit})" if unit else field


def _axis_values(rows: Sequence[Mapping], field: str | None) -> list:
    if field is None:
        return [None]

    def typed(value):
        try:
            return float(value)
        except (TypeError, ValueError):
            return value

    return sorted({typed(r[field]) for r in rows}, key=_sort_order)


def envelope_figure(table_rows: Sequence[Mapping], out_path: str | Path, x: str = CAPTURE_TIME,
                    y: str | None = "object.spin_rate") -> Path:
    """One panel per strategy, side by side: a cell per case at (x, y), coloured by energy where
    the plan reaches the capture, grey with a cross where it does not; hatched where it collides,
    marked ω where an optimal plan turns the base faster than its PD target. Rows as read from
    table.csv or returned by run_case. Written atomically as a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    from .figures import DPI, _save_atomic
    from .optimal import PD_MISS

    rows = list(table_rows)
    if not rows:
        raise ValueError("no rows to draw")
    strategies = list(dict.fromkeys(r["strategy"] for r in rows))
    xs, ys = _axis_values(rows, x), _axis_values(rows, y)
    energies = [float(r["energy"]) for r in rows if _true(r["success"])]
    positive = [e for e in energies if e > 0]
    # energies span orders of magnitude across strategies (0.013 to 0.56 on III-C): a log scale
    norm = (LogNorm(min(positive), max(positive)) if positive and len(positive) == len(energies) and min(positive) < max(positive)
            else Normalize(min(energies, default=0.0), max(energies, default=1.0)))
    cmap = ScalarMappable(norm, "viridis")
    # the legend's three entries need about 7 in side by side: fewer panels stack them
    stacked = len(strategies) < 3
    fig = Figure(figsize=(max(1.2 + 2.9 * len(strategies), 5.0), (3.4 if y else 2.4) + (0.5 if stacked else 0.0)),
                 layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(strategies), sharey=True, squeeze=False)[0]
    for ax, name in zip(axes, strategies):
        seen = set()
        mine = [r for r in rows if r["strategy"] == name]
        for r in mine:
            i, j = xs.index(_axis_values([r], x)[0]), ys.index(_axis_values([r], y)[0])
            if (i, j) in seen:
                raise ValueError(f"{name}: several cases at {x} = {xs[i]}, {y} = {ys[j]}; the table sweeps more than x and y")
            seen.add((i, j))
            if _true(r["success"]):
                ax.add_patch(Rectangle((i - 0.5, j - 0.5), 1, 1, facecolor=cmap.to_rgba(float(r["energy"])), edgecolor="white"))
                if not _true(r["collision_free"]):
                    ax.add_patch(Rectangle((i - 0.5, j - 0.5), 1, 1, fill=False, hatch="///", edgecolor="0.15", linewidth=0))
                if PD_MISS in r["status"]:
                    ax.plot(i, j, marker="$ω$", color="white", markersize=9)
            else:
                ax.add_patch(Rectangle((i - 0.5, j - 0.5), 1, 1, facecolor="0.85", edgecolor="white"))
                ax.plot(i, j, marker="x", color="0.35", markersize=7)
        ax.set_xlim(-0.5, len(xs) - 0.5)
        ax.set_ylim(-0.5, len(ys) - 0.5)
        ax.set_xticks(range(len(xs)), [f"{v:g}" if isinstance(v, float) else str(v) for v in xs])
        ax.set_xlabel(axis_label(x))
        ax.set_title(f"{name} ({sum(_true(r['success']) for r in mine)}/{len(mine)} reached)", fontsize=10)
    if y:
        axes[0].set_yticks(range(len(ys)), [f"{v:g}" if isinstance(v, float) else str(v) for v in ys])
        axes[0].set_ylabel(axis_label(y))
    else:
        axes[0].set_yticks([])
    fig.colorbar(cmap, ax=list(axes), label="energy ∫τᵀτ dt (N² m² s)", shrink=0.9)
    handles = [Patch(facecolor="0.85", label="× no capture (singular, inaccurate or error)"),
               Patch(facecolor="white", edgecolor="0.15", hatch="///", label="captures, but collides")]
    if any(PD_MISS in r["status"] for r in rows):
        handles.append(Line2D([], [], linestyle="none", marker="$ω$", color="0.15", markersize=9,
                              label="over the PD base-rate target"))
    fig.legend(handles=handles, loc="outside lower center", ncols=1 if stacked else len(handles), fontsize=8, frameon=False)
    out_path = Path(out_path)
    _save_atomic(fig, out_path, DPI)
    return out_path
