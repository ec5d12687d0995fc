"""Scenario validation under fuzzing: every input builds a valid Scenario or is refused with a
ScenarioError that names the offending field, never another exception and never a hang.

(a) mutations of the shipped paper document (delete a key, replace a leaf or a table by a value
    of another type / negative / NaN / inf / huge / empty, add an unknown key, duplicate, drop or
    swap list items), checked both as dicts and through a TOML file;
(b) random TOML text, random bytes, random small TOML documents and text-level mutations of
    paper.toml through ``load_scenario(path)``;
(c) explicit physically impossible robots and tasks, each refused by ``build_scenario`` (before
    any computation) with the named field.
"""

from __future__ import annotations

import collections
import contextlib
import copy
import math
import re
import signal
import time
from collections.abc import Mapping
from importlib import resources

import numpy as np
import pytest
from hypothesis import given, note, settings
from hypothesis import strategies as st

from rlplan.coordinates import coordinate_names, mask_of
from rlplan.errors import PlanError, ScenarioError
from rlplan.functions import build_functions
from rlplan.scenario import Scenario, build_scenario, load_scenario, read_document, resolve_document

PAPER_DOCUMENT, _ = read_document("paper")
PAPER_TEXT = resources.files("rlplan.data").joinpath("paper.toml").read_text(encoding="utf-8")
CASES = tuple(PAPER_DOCUMENT["cases"])
BUDGET_S = 5.0  # per example: validating a scenario is a few milliseconds of work

#: examples tried per fuzz test (printed at the end of the module with ``-s``)
TRIED: collections.Counter = collections.Counter()


@pytest.fixture(scope="module", autouse=True)
def _report_counts():
    yield
    if TRIED:
        print("\nfuzzed inputs tried: " + ", ".join(f"{k} {v}" for k, v in sorted(TRIED.items()))
              + f"; total {sum(TRIED.values())}")


class Hang(Exception):
    """An example ran past its time budget."""


@contextlib.contextmanager
def time_budget(seconds: float = BUDGET_S):
    """Fail an example that takes longer than ``seconds`` (SIGALRM interrupts a hang)."""

    def expired(signum, frame):
        raise Hang(f"an example ran longer than its {seconds} s budget")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    started = time.perf_counter()
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    assert time.perf_counter() - started < seconds


# ---------------------------------------------------------------- a tiny TOML writer

def _escape(text: str) -> str:
    out = []
    for ch in text:
        if ch == "\\":
            out.append("\\\\")
        elif ch == '"':
            out.append('\\"')
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return _escape(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{_escape(str(k))} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML for {value!r}")


def to_toml(document: Mapping) -> str:
    """``document`` as TOML: one top-level ``"key" = value`` line each, tables inline."""
    return "".join(f"{_escape(str(k))} = {toml_value(v)}\n" for k, v in document.items())


def same(a, b) -> bool:
    """Equality of TOML data, with NaN equal to NaN and int distinct from float and bool."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    if isinstance(a, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    return a == b


def test_the_toml_writer_round_trips_the_paper_document():
    import tomllib

    assert same(tomllib.loads(to_toml(PAPER_DOCUMENT)), PAPER_DOCUMENT)
    odd = {"": [1, 2.5, -0.0, math.inf, "a\"b\\c\n\x00\x7f", [], {}], "k.e y": {"x": [True, {"y": 10**30}]}}
    assert same(tomllib.loads(to_toml(odd)), odd)


# ---------------------------------------------------------------- where an error points

_INDEX = re.compile(r"\[(\d+)\]")


def locates(document, field: str) -> bool:
    """True when ``field`` names a node of ``document``, or a missing key of a table in it.

    Keys may contain dots (coordinate names such as ``ee1.x``), so at each table the longest key
    that matches the rest of the path is taken.
    """
    node, rest = document, field
    while rest:
        if rest.startswith("["):
            match = _INDEX.match(rest)
            if not match or not isinstance(node, list) or int(match.group(1)) >= len(node):
                return False
            node, rest = node[int(match.group(1))], rest[match.end():]
        else:
            if not isinstance(node, Mapping):
                return False
            keys = [k for k in node if isinstance(k, str) and (rest == k or rest.startswith(k + ".") or rest.startswith(k + "["))]
            if not keys:
                return "." not in rest and "[" not in rest  # a missing key of this table
            key = max(keys, key=len)
            node, rest = node[key], rest[len(key):]
        if rest.startswith("."):
            rest = rest[1:]
            if not rest:
                return False
    return True


def check_refusal(exc: ScenarioError, *documents) -> None:
    """A refusal names a non-empty field, in its message, that points into one of ``documents``."""
    assert isinstance(exc.field, str) and exc.field, f"ScenarioError without a field: {exc}"
    assert exc.field in str(exc), f"the message {str(exc)!r} does not name the field {exc.field!r}"
    assert exc.reason and str(exc).strip(), "a refusal needs a reason"
    assert "\n" not in str(exc), f"a one-line message, got {str(exc)!r}"
    assert any(locates(d, exc.field) for d in documents if d is not None), (
        f"the field {exc.field!r} of {str(exc)!r} names no place in the document")


def check_scenario(s: Scenario) -> None:
    """What every built Scenario guarantees."""
    assert isinstance(s, Scenario)
    assert s.q0.shape == (3 + s.robot.n_joints,) and np.all(np.isfinite(s.q0))
    assert s.segments and all(math.isfinite(seg.duration) and seg.duration > 0 for seg in s.segments)
    assert np.all(np.isfinite(s.robot.parameters())) and len(s.hash) == 64


# ---------------------------------------------------------------- (a) mutations of the paper document

SPECIAL = (
    0, -1, 1, -1.0, 0.0, -0.0, 0.5, 1e308, -1e308, 5e-324, 1e300, -1e300, math.nan, math.inf, -math.inf,
    2**63 - 1, -(2**63), 10**400, -(10**400),
    "", " ", "nan", "1.0", "positive", "negative", "task", "joint", "pd", "ee1.x", "ee1.theta", "ee3.x", "phi1", "phi7",
    True, False, [], {}, [[]], [{}], [0.0], [0.0, 0.0], [0.0, 0.0, 0.0], [1.0, math.nan], {"": 1.0}, {"ee1.x": 1.0},
)
KNOWN_KEYS = ("mass", "inertia", "size", "length", "com", "mount", "mount_angle", "mount_angle_deg", "links", "arms",
              "base", "joints", "ee", "x", "y", "theta", "theta_deg", "branch", "spin_rate", "spin_rate_deg", "grapple",
              "center", "radius", "level", "duration", "independent", "end", "end_velocity", "start_velocity", "via",
              "xi_dot", "capture", "capture_orientation", "time", "position", "velocity", "dt", "S_min",
              "max_refinements", "law", "kp", "kd", "name", "case", "cases", "segments", "object", "robot", "start")

values = st.one_of(
    st.sampled_from(SPECIAL),
    st.booleans(),
    st.integers(-1000, 1000),
    st.floats(),
    st.text(max_size=10),
    st.lists(st.floats(), max_size=4),
    st.lists(st.integers(-3, 3), max_size=3),
    st.dictionaries(st.sampled_from(KNOWN_KEYS) | st.text(max_size=5), st.floats() | st.integers(-3, 3), max_size=2),
).map(copy.deepcopy)


def _nodes(node, path=()):
    yield path, node
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _nodes(value, path + (key,))
    elif isinstance(node, list):
        for index, value in enumerate(node):
            yield from _nodes(value, path + (index,))


def _at(document, path):
    for part in path:
        document = document[part]
    return document


def _show(path) -> str:
    return "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in path).lstrip(".") or "<root>"


OPERATIONS = ("delete", "replace", "replace", "replace", "numeric", "add_key", "duplicate_item", "remove_item", "swap_items")


@st.composite
def mutated_documents(draw):
    """The paper document with 1-3 random mutations, a case to resolve, and what was done."""
    document = copy.deepcopy(PAPER_DOCUMENT)
    case = draw(st.sampled_from(CASES + (None,)))
    # mostly mutate what the chosen case uses: the shared tables and its own table
    focused = draw(st.integers(0, 9)) > 0
    done = []
    for _ in range(draw(st.integers(1, 3))):
        operation = draw(st.sampled_from(OPERATIONS))
        nodes = [n for n in _nodes(document)
                 if not (focused and len(n[0]) >= 2 and n[0][0] == "cases" and n[0][1] != case)]
        if operation in ("delete", "replace"):
            path, _ = draw(st.sampled_from([n for n in nodes if n[0]]))
            parent = _at(document, path[:-1])
            if operation == "delete":
                del parent[path[-1]]
            else:
                parent[path[-1]] = draw(values)
                done.append(f"{operation} {_show(path)} = {parent[path[-1]]!r}")
                continue
        elif operation == "numeric":
            numeric = [n for n in nodes if n[0] and isinstance(n[1], (int, float)) and not isinstance(n[1], bool)]
            path, value = draw(st.sampled_from(numeric))
            factor = draw(st.sampled_from((-1.0, 0.0, 1e300, -1e300, 1e-300, math.nan, math.inf, 2.0, 1.0 + 1e-12)))
            _at(document, path[:-1])[path[-1]] = new = value * factor
            done.append(f"numeric {_show(path)} = {new!r}")
            continue
        elif operation == "add_key":
            path, table = draw(st.sampled_from([n for n in nodes if isinstance(n[1], dict)]))
            key = draw(st.sampled_from(KNOWN_KEYS) | st.text(min_size=1, max_size=12))
            table[key] = draw(values)
            done.append(f"add {_show(path + (key,))} = {table[key]!r}")
            continue
        else:
            lists = [n for n in nodes if isinstance(n[1], list) and n[1]]
            path, items = draw(st.sampled_from(lists))
            i = draw(st.integers(0, len(items) - 1))
            if operation == "duplicate_item":
                items.insert(draw(st.integers(0, len(items))), copy.deepcopy(items[i]))
            elif operation == "remove_item":
                del items[i]
            else:
                j = draw(st.integers(0, len(items) - 1))
                items[i], items[j] = items[j], items[i]
            path = path + (i,)
        done.append(f"{operation} {_show(path)}")
    return document, case, done


def _build(document, case):
    """(resolved or None, Scenario or ScenarioError); any other exception propagates."""
    resolved = None
    try:
        resolved = resolve_document(document, case)
        return resolved, build_scenario(copy.deepcopy(resolved))
    except ScenarioError as exc:
        return resolved, exc


def load_file_within_budget(path, text: str, case):
    """``text`` written to ``path`` and loaded: the Scenario, or the ScenarioError it raised."""
    path.write_text(text, encoding="utf-8")
    with time_budget():
        try:
            return load_scenario(path, case=case)
        except ScenarioError as exc:
            return exc


@settings(max_examples=400)
@given(mutated_documents())
def test_mutated_paper_documents_build_or_name_the_field(tmp_path, mutation):
    document, case, done = mutation
    note(f"case {case}; mutations: {done}")
    TRIED["mutations"] += 1
    with time_budget():
        resolved, outcome = _build(document, case)
    if isinstance(outcome, ScenarioError):
        check_refusal(outcome, resolved, document)
    else:
        check_scenario(outcome)
    # the same document through a TOML file and load_scenario gives the same answer
    try:
        text = to_toml(document)
    except TypeError:
        return
    loaded = load_file_within_budget(tmp_path / "mutated.toml", text, case)
    if isinstance(outcome, ScenarioError):
        assert isinstance(loaded, ScenarioError), f"the dict was refused ({outcome}) but the file was accepted"
        assert loaded.field == outcome.field, (loaded, outcome)
    else:
        assert isinstance(loaded, Scenario), f"the dict built but the file was refused: {loaded}"
        if "name" in document:  # without a name the file's stem names the scenario
            assert loaded.hash == outcome.hash


def planner_preconditions(s: Scenario) -> None:
    """The checks ``plan_segments`` makes of each segment before it integrates anything (as the
    planner makes them: rlplan.planner, plan_segments and _profiles), made on their own."""
    structure = s.robot.structure
    for i, spec in enumerate(s.segments):
        where = f"segments[{i}]"
        if spec.level == "task" and "task_rate" not in build_functions(structure):
            raise ScenarioError(f"{where}.level", f"task level is not available for structure {structure}")
        mask_of(spec.level, structure, tuple(spec.independent), f"{where}.independent")
        independent = set(spec.independent)
        for table in ("end", "end_velocity", "start_velocity"):
            for key in getattr(spec, table) or {}:
                if key not in independent:
                    raise ScenarioError(f"{where}.{table}.{key}", "is not an independent coordinate of this segment")
        times = [0.0, *(via.time for via in spec.via), spec.duration]
        if not all(b > a for a, b in zip(times, times[1:])):
            raise ScenarioError(f"{where}.via", f"via times must lie strictly inside (0, {spec.duration}) and increase")
        for j, via in enumerate(spec.via):
            for key in (*via.position, *via.velocity):
                if key not in independent:
                    raise ScenarioError(f"{where}.via[{j}].{key}", "is not an independent coordinate of this segment")
                if key not in via.position:
                    raise ScenarioError(f"{where}.via[{j}].velocity.{key}", "a via velocity needs a via position")
        if spec.xi_dot is not None:
            n = len(coordinate_names(spec.level, structure))
            xi = np.asarray(spec.xi_dot(np.linspace(0.0, spec.duration, 5)), dtype=float)
            if xi.shape != (5, n) or not np.all(np.isfinite(xi)):
                raise PlanError(f"{where}.xi_dot gives {xi.shape} values, not finite (5, {n})")


@settings(max_examples=300)
@given(mutated_documents())
def test_accepted_mutations_pass_the_planners_own_checks(mutation):
    """A scenario build_scenario accepts is one the planner accepts: it is refused at load, with
    its field, rather than after the robot has been compiled and the planner started."""
    document, case, done = mutation
    note(f"case {case}; mutations: {done}")
    TRIED["mutations, planner checks"] += 1
    with time_budget():
        _, outcome = _build(document, case)
        if isinstance(outcome, Scenario):
            try:
                planner_preconditions(outcome)
            except (ScenarioError, PlanError) as exc:
                pytest.fail(f"build_scenario accepted a scenario that planning refuses: {exc}")


# ---------------------------------------------------------------- (b) random files through load_scenario

def _load_file(path):
    """load_scenario(path) within the budget: the Scenario or the ScenarioError."""
    with time_budget():
        try:
            return load_scenario(path)
        except ScenarioError as exc:
            return exc


@settings(max_examples=300)
@given(st.text(max_size=300))
def test_random_text_is_refused_as_a_scenario_error(tmp_path, text):
    TRIED["random text"] += 1
    path = tmp_path / "random.toml"
    path.write_text(text, encoding="utf-8")
    outcome = _load_file(path)
    assert isinstance(outcome, ScenarioError)
    assert str(outcome).strip()


@settings(max_examples=200)
@given(st.binary(max_size=300))
def test_random_bytes_are_refused_as_a_scenario_error(tmp_path, data):
    TRIED["random bytes"] += 1
    path = tmp_path / "random.toml"
    path.write_bytes(data)
    outcome = _load_file(path)
    assert isinstance(outcome, ScenarioError)
    assert str(outcome).strip()


toml_leaves = st.one_of(st.sampled_from(SPECIAL), st.booleans(), st.integers(), st.floats(), st.text(max_size=6))
toml_keys = st.sampled_from(KNOWN_KEYS + ("III-B", "robot", "segments", "start", "object")) | st.text(min_size=1, max_size=6)
toml_documents = st.dictionaries(
    toml_keys,
    st.recursive(toml_leaves, lambda inner: st.lists(inner, max_size=3) | st.dictionaries(toml_keys, inner, max_size=3),
                 max_leaves=12),
    max_size=6,
)


@settings(max_examples=300)
@given(toml_documents)
def test_random_toml_documents_are_refused_with_a_field(tmp_path, document):
    TRIED["random TOML documents"] += 1
    note(to_toml(document))
    path = tmp_path / "random.toml"
    path.write_text(to_toml(document), encoding="utf-8")
    outcome = _load_file(path)
    if isinstance(outcome, ScenarioError):
        check_refusal(outcome, document)
    else:
        check_scenario(outcome)


@st.composite
def mutated_paper_texts(draw):
    """paper.toml with 1-3 text edits: lines dropped, doubled or swapped, characters replaced,
    random text inserted, or the file cut short."""
    lines = PAPER_TEXT.splitlines(keepends=True)
    for _ in range(draw(st.integers(1, 3))):
        edit = draw(st.sampled_from(("drop", "double", "swap", "char", "insert", "cut")))
        i = draw(st.integers(0, len(lines) - 1))
        if edit == "drop":
            del lines[i]
        elif edit == "double":
            lines.insert(i, lines[i])
        elif edit == "swap":
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif edit in ("char", "insert") and lines[i]:
            k = draw(st.integers(0, len(lines[i]) - 1))
            piece = draw(st.sampled_from(("-", "0", "9e999", "]", "[", "=", "\"", "{", ",", "#", "nan", " ", "\n"))
                         | st.text(min_size=1, max_size=4))
            lines[i] = lines[i][:k] + piece + lines[i][k + (edit == "char"):]
        elif edit == "cut":
            lines = lines[:i]
        if not lines:
            lines = [""]
    return "".join(lines), draw(st.sampled_from(CASES))


@settings(max_examples=300)
@given(mutated_paper_texts())
def test_edited_paper_files_build_or_name_the_field(tmp_path, edited):
    import tomllib

    text, case = edited
    TRIED["edited paper.toml"] += 1
    outcome = load_file_within_budget(tmp_path / "edited.toml", text, case)
    if isinstance(outcome, Scenario):
        check_scenario(outcome)
        return
    assert str(outcome).strip()
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        assert "TOML" in str(outcome)  # a file-level refusal: the file is named, no field
        return
    check_refusal(outcome, document, document.get("cases", {}).get(case) if isinstance(document.get("cases"), dict) else None,
                  _resolved_or_none(document, case))


def _resolved_or_none(document, case):
    try:
        return resolve_document(document, case)
    except ScenarioError:
        return None


# ---------------------------------------------------------------- inputs that broke the validation

def test_an_integer_beyond_float_range_is_refused_with_its_field(tmp_path):
    """TOML integers have arbitrary size in tomllib; 10**400 kg must be refused, not crash."""
    path = tmp_path / "huge.toml"
    path.write_text(PAPER_TEXT.replace("mass = 500.0", "mass = 1" + "0" * 400, 1), encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, case="III-B")
    assert info.value.field == "robot.base.mass"


@pytest.mark.parametrize("where, expected", [
    (("robot", "base", "mass"), "robot.base.mass"),
    (("object", "radius"), "object.radius"),
    (("segments", 0, "duration"), "segments[0].duration"),
    (("start", "ee", 0, "x"), "start.ee[0].x"),
])
def test_huge_integers_anywhere_are_refused_with_their_field(where, expected):
    resolved = resolve_document(PAPER_DOCUMENT, "III-B")
    _at(resolved, where[:-1])[where[-1]] = 10**400
    with pytest.raises(ScenarioError) as info:
        build_scenario(resolved)
    assert info.value.field == expected


@pytest.mark.parametrize("text", [
    "a = " + "[" * 5000 + "]" * 5000,
    "a = " + "{b = " * 3000 + "1" + "}" * 3000,
], ids=["nested-arrays", "nested-tables"])
def test_deeply_nested_toml_is_a_scenario_error(tmp_path, text):
    """A malformed or malicious file: a ScenarioError naming the file, not a RecursionError."""
    path = tmp_path / "deep.toml"
    path.write_text(text, encoding="utf-8")
    with time_budget():
        with pytest.raises(ScenarioError) as info:
            load_scenario(path)
    assert "deep" in str(info.value) or "TOML" in str(info.value)


@pytest.mark.parametrize("where, value, expected", [
    (("robot", "base", "mass"), "heavy", "robot.base.mass"),
    (("robot", "base", "mass"), math.nan, "robot.base.mass"),
    (("robot", "base", "inertia"), math.inf, "robot.base.inertia"),
    (("robot", "base", "size"), [1.0], "robot.base.size"),
    (("robot", "arms", 0, "links", 1, "mass"), "10", "robot.arms[0].links[1].mass"),
    (("robot", "arms", 0, "links", 1, "inertia"), math.nan, "robot.arms[0].links[1].inertia"),
    (("robot", "arms", 1, "mount"), [0.0], "robot.arms[1].mount"),
    (("robot", "arms", 1, "mount"), [0.0, math.nan], "robot.arms[1].mount[1]"),
    (("robot", "arms", 1, "mount_angle_deg"), "ninety", "robot.arms[1].mount_angle_deg"),
])
def test_type_errors_inside_robot_parts_name_the_field_once(where, value, expected):
    """Errors raised while a Base/Link/Arm is being constructed keep a single path prefix
    (not robot.base.robot.base.mass)."""
    resolved = resolve_document(PAPER_DOCUMENT, "III-B")
    _at(resolved, where[:-1])[where[-1]] = value
    with pytest.raises(ScenarioError) as info:
        build_scenario(resolved)
    assert info.value.field == expected
    assert str(info.value).startswith(expected + ":")


@pytest.mark.parametrize("where", ["top-level", "in-a-table"])
def test_an_empty_key_is_refused_with_a_field(tmp_path, where):
    """TOML allows the empty key ``""``; the refusal must still say which key it is (a field,
    and not one ending in a bare dot such as ``robot.base.``)."""
    if where == "top-level":
        text = '"" = 1\n' + PAPER_TEXT
    else:
        text = PAPER_TEXT.replace("[robot.base]\n", '[robot.base]\n"" = 1\n', 1)
    path = tmp_path / "empty-key.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, case="III-B")
    field = info.value.field
    assert field and not field.endswith("."), info.value
    if where == "in-a-table":
        assert field.startswith("robot.base"), info.value


# ---------------------------------------------------------------- (c) impossible robots and tasks

def _paper(case="III-B"):
    return copy.deepcopy(resolve_document(PAPER_DOCUMENT, case))


def _set(path, value):
    def edit(d):
        _at(d, path[:-1])[path[-1]] = value
    return edit


def _delete(path):
    def edit(d):
        del _at(d, path[:-1])[path[-1]]
    return edit


def _all_task_coordinates(d):
    d["segments"][0]["independent"] = ["ee1.x", "ee1.y", "ee1.theta", "ee2.x", "ee2.y", "ee2.theta"]


def _all_joints(d):
    d["segments"][1]["independent"] = [f"phi{i}" for i in range(1, 7)]


def _via_out_of_order(d):
    via = d["segments"][0]["via"]
    via.append({"time": 30.0, "position": {"ee1.x": 1.0}})


def _two_link_arms_task_level(d):
    for arm in d["robot"]["arms"]:
        arm["links"] = arm["links"][:2]
    d["start"] = {"joints": [0.5, -1.0, -0.5, 1.0]}
    d["segments"][0]["independent"] = ["ee1.x", "ee1.y"]
    d["segments"][0].pop("end")


def _via_velocity_without_position(d):
    d["segments"][0]["via"][0]["position"].pop("ee1.x")


IMPOSSIBLE = [
    # robots
    ("base-mass-negative", "III-B", _set(("robot", "base", "mass"), -500.0), "robot.base.mass"),
    ("base-mass-zero", "III-B", _set(("robot", "base", "mass"), 0.0), "robot.base.mass"),
    ("base-inertia-negative", "III-B", _set(("robot", "base", "inertia"), -83.61), "robot.base.inertia"),
    ("base-inertia-zero", "III-B", _set(("robot", "base", "inertia"), 0), "robot.base.inertia"),
    ("base-size-zero", "III-B", _set(("robot", "base", "size"), [0.0, 1.0]), "robot.base.size[0]"),
    ("link-mass-zero", "III-B", _set(("robot", "arms", 1, "links", 2, "mass"), 0.0), "robot.arms[1].links[2].mass"),
    ("link-mass-negative", "III-B", _set(("robot", "arms", 0, "links", 0, "mass"), -10.0), "robot.arms[0].links[0].mass"),
    ("link-length-zero", "III-B", _set(("robot", "arms", 0, "links", 0, "length"), 0.0), "robot.arms[0].links[0].length"),
    ("link-length-negative", "III-B", _set(("robot", "arms", 1, "links", 1, "length"), -1.0), "robot.arms[1].links[1].length"),
    ("link-inertia-zero", "III-B", _set(("robot", "arms", 0, "links", 1, "inertia"), 0.0), "robot.arms[0].links[1].inertia"),
    ("link-inertia-negative", "III-B", _set(("robot", "arms", 0, "links", 2, "inertia"), -1.05), "robot.arms[0].links[2].inertia"),
    ("com-beyond-length", "III-B", _set(("robot", "arms", 0, "links", 0, "com"), 1.5), "robot.arms[0].links[0].com"),
    ("com-negative", "III-B", _set(("robot", "arms", 1, "links", 2, "com"), -0.1), "robot.arms[1].links[2].com"),
    ("coincident-mounts", "III-B", _set(("robot", "arms", 1, "mount"), [0.0, 0.5]), "robot.arms[1].mount"),
    ("arm-without-links", "III-B", _set(("robot", "arms", 0, "links"), []), "robot.arms[0].links"),
    ("no-arms", "III-B", _set(("robot", "arms"), []), "robot.arms"),
    ("mount-angle-twice", "III-B", _set(("robot", "arms", 0, "mount_angle"), 1.5708), "robot.arms[0].mount_angle"),
    ("duplicate-arm-names", "III-B", _set(("robot", "arms", 1, "name"), "arm1"), "robot.arms"),
    # start
    ("unreachable-start", "III-B", _set(("start", "ee", 0, "x"), 50.0), "start.ee[0]"),
    ("unreachable-start-far", "III-B", _set(("start", "ee", 1, "y"), -1e6), "start.ee[1]"),
    ("unknown-branch", "III-B", _set(("start", "ee", 0, "branch"), "up"), "start.ee[0].branch"),
    ("start-joints-and-ee", "III-B", _set(("start", "joints"), [0.0] * 6), "start"),
    ("start-joints-too-few", "III-B", lambda d: d["start"].update(joints=[0.0] * 5) or d["start"].pop("ee"), "start.joints"),
    # object
    ("object-radius-zero", "III-B", _set(("object", "radius"), 0.0), "object.radius"),
    ("grapple-count", "III-B", _set(("object", "grapple"), [[2.0, 1.5]]), "object.grapple"),
    ("spin-rate-twice", "III-C", _set(("object", "spin_rate_deg"), 1.0), "object.spin_rate"),
    ("grapple-inside", "III-B", _set(("object", "grapple", 0), [2.0, 1.1]), "object.grapple[0]"),
    ("grapple-shared", "III-B", _set(("object", "grapple", 1), [2.0, 1.5]), "object.grapple[1]"),
    # segments
    ("duration-zero", "III-B", _set(("segments", 0, "duration"), 0.0), "segments[0].duration"),
    ("duration-negative", "III-B", _set(("segments", 0, "duration"), -120.0), "segments[0].duration"),
    ("unknown-coordinate", "III-B", _set(("segments", 0, "independent", 1), "ee1.z"), "segments[0].independent[1]"),
    ("unknown-arm-coordinate", "III-B", _set(("segments", 0, "independent", 0), "ee3.x"), "segments[0].independent[0]"),
    ("joint-name-at-task-level", "III-B", _set(("segments", 0, "independent", 0), "phi1"), "segments[0].independent[0]"),
    ("unknown-level", "III-B", _set(("segments", 0, "level"), "cartesian"), "segments[0].level"),
    ("capture-without-object", "III-B", _delete(("object",)), "segments[0].capture"),
    ("capture-at-joint-level", "IV-C", _set(("segments", 1, "capture"), True), "segments[1].capture"),
    ("end-beyond-reach", "IV-C", _set(("segments", 0, "end", "ee1.x"), 50.0), "segments[0].end"),
    ("gain-negative", "III-B", _set(("control", "kp"), -49.0), "control.kp"),
    ("planner-dt-zero", "III-B", _set(("planner", "dt"), 0.0), "planner.dt"),
    ("planner-refinements-bool", "III-B", _set(("planner", "max_refinements"), True), "planner.max_refinements"),
    # tasks the planner refuses, which must be refused before it starts
    ("via-times-out-of-order", "IV-B", _via_out_of_order, "segments[0].via"),
    ("via-time-after-the-end", "IV-B", _set(("segments", 0, "via", 0, "time"), 150.0), "segments[0].via"),
    ("via-time-at-the-end", "IV-B", _set(("segments", 0, "via", 0, "time"), 120.0), "segments[0].via"),
    ("via-time-negative", "IV-B", _set(("segments", 0, "via", 0, "time"), -10.0), "segments[0].via"),
    ("via-time-zero", "IV-B", _set(("segments", 0, "via", 0, "time"), 0.0), "segments[0].via"),
    ("via-velocity-without-position", "IV-B", _via_velocity_without_position, "segments[0].via[0]"),
    ("via-unknown-coordinate", "IV-B", _set(("segments", 0, "via", 0, "position", "ee9.x"), 1.0), "segments[0].via[0]"),
    ("all-six-task-coordinates", "III-B", _all_task_coordinates, "segments[0].independent"),
    ("all-six-joints", "IV-C", _all_joints, "segments[1].independent"),
    ("coordinate-listed-twice", "IV-A", _set(("segments", 0, "independent", 3), "ee1.x"), "segments[0].independent"),
    ("end-of-a-dependent-coordinate", "IV-A", _set(("segments", 0, "end"), {"ee1.theta": 0.0}), "segments[0].end.ee1.theta"),
    ("task-level-without-three-link-arms", "III-B", _two_link_arms_task_level, "segments[0].level"),
    # a capture the plan could only pretend to: the hand's coordinates left to the reaction rows
    ("capture-of-a-dependent-hand", "III-B", _set(("segments", 0, "independent"), ["ee1.x", "ee1.y", "ee2.theta"]),
     "segments[0].capture"),
    ("capture-orientation-without-an-angle", "IV-A", _set(("segments", 0, "capture_orientation"), True),
     "segments[0].capture_orientation"),
    ("xi-dot-without-coefficients", "IV-A", _set(("segments", 0, "xi_dot"), {"ee1.theta": []}), "segments[0].xi_dot.ee1.theta"),
    ("grapple-point-out-of-reach", "III-B", _set(("object", "grapple", 0), [50.0, 50.0]), "object.grapple[0]"),
    ("grapple-point-just-out-of-reach", "III-B", _set(("object", "grapple", 1), [3.4, -0.5]), "object.grapple[1]"),  # 3.32 m
    ("optimal-final-beyond-the-duration", "III-C", _set(("optimal",), {"final": 150.0}), "optimal.final"),
]


@pytest.mark.parametrize("case, edit, expected", [item[1:] for item in IMPOSSIBLE], ids=[item[0] for item in IMPOSSIBLE])
def test_impossible_robots_and_tasks_are_refused_before_planning(case, edit, expected):
    resolved = _paper(case)
    edit(resolved)
    with time_budget(2.0):
        try:
            scenario = build_scenario(resolved)
        except ScenarioError as exc:
            error = exc
        else:
            reason = ""
            try:
                planner_preconditions(scenario)
            except (ScenarioError, PlanError) as exc:
                reason = f"; the planner refuses it only later: {exc}"
            pytest.fail(f"build_scenario accepted it{reason}")
    assert error.field == expected or error.field.startswith((expected + ".", expected + "[")), (
        f"refused, but the field is {error.field!r}, expected {expected!r}: {error}")
    assert expected in str(error)


def test_impossible_scenarios_are_refused_by_load_scenario_and_overrides():
    """The same refusal through the public entry point and a --set style override."""
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper:III-B", overrides=("robot.base.mass=-500.0",))
    assert info.value.field == "robot.base.mass"
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper:III-B", overrides=("start.ee[0].branch=sideways",))
    assert info.value.field == "start.ee[0].branch"
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper:III-B", overrides=("robot..mass=1",))
    assert info.value.field


@pytest.mark.parametrize("override, field, message", [
    ("object[0].x=1", "object[0].x", "object is a table, not a list: it has no [0]"),
    ("object[1]=1", "object[1]", "object is a table, not a list: it has no [1]"),
    ("object.spin_rate.x=1", "object.spin_rate.x", "object.spin_rate is the value 0.0, not a table: it has no key 'x'"),
    ("segments[5].duration=3", "segments[5].duration", "segments has 1 entry: [5] does not exist"),
    ("segments[0].independent[9]=1", "segments[0].independent[9]", "segments[0].independent has 5 entries: [9] does not exist"),
    ("segments.duration=3", "segments.duration", "segments is a list, not a table: it has no key 'duration'"),
    ("robot.arms.0.links.0.mass=1", "robot.arms.0.links.0.mass",
     "cannot read the path part '0' (a list item is written [0], as in robot.arms[0].links[1].mass)"),
])
def test_an_override_into_what_is_not_there_names_the_path(override, field, message):
    """Not a KeyError or an AttributeError from inside the parser: the path, and what it ran into."""
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper:III-B", overrides=(override,))
    assert info.value.field == field and str(info.value) == f"{field}: {message}"
