"""Scenario files (TOML): a robot, an object, a start, and the segments of a plan.

A file holds shared top-level tables and any number of named cases under ``[cases.NAME]``;
a case's tables are merged over the top-level ones (its ``segments`` replace them). Unknown
keys and invalid values are rejected with the key's dotted path and the reason. Units are SI
(m, kg, kg m^2, s, rad); angles may be given in degrees only through keys ending in ``_deg``.
The shipped ``paper`` scenario holds the paper's robot and its five cases.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .coordinates import LEVELS
from .errors import ScenarioError
from .ik import BRANCHES, arm_ik
from .planner import PlannerOptions, SegmentSpec, ViaPoint, validate_segment
from .robot import Arm, Base, Link, Robot
from .rotations import rotation_matrix
from .spatial_robot import SpatialArm, SpatialBase, SpatialLink, SpatialRobot
from .tumbling import GrapplePoint, TumblingObject
from .urdf import load_urdf

if TYPE_CHECKING:  # the optimal planner reads scenarios: its options are imported where they are made
    from .optimal import OptimalOptions

BUILTIN = ("paper",)
#: shipped spatial scenarios (``load_spatial_scenario``)
SPATIAL_BUILTIN = ("spatial",)
#: what each shipped file holds and the commands that read it, for a name given to another command
SHIPPED_KINDS = {"paper": "'paper' is the shipped file of the paper's planar cases, for rlplan plan, simulate, "
                          "optimize, check and reproduce",
                 "spatial": "'spatial' is the shipped spatial scenario, for rlplan capture and check",
                 "sweep-iii-c": "'sweep-iii-c' is the shipped sweep, for rlplan sweep"}
ROBOT_KINDS = ("planar", "spatial")
SPATIAL_NOT_PLANNED = ("a spatial robot's scenario is read with load_spatial_scenario (a tumbling object and a capture "
                       "time, planned by `rlplan capture`); its segments are planned through the Python API "
                       "(rlplan.planner.plan_segments); this reader takes planar scenarios")
TOP_KEYS = {"name", "description", "robot", "object", "start", "planner", "control", "optimal", "segments", "cases", "case"}


# ---------------------------------------------------------------- reading helpers

def _key_text(key: str) -> str:
    """A key as an error's path shows it: quoted, as in TOML, when it is empty or holds spaces or
    control characters, so that the message stays on one line and says exactly which key."""
    return key if key and key.isprintable() and not any(c.isspace() for c in key) else json.dumps(key)


def _check_keys(table, path: str, allowed: set[str], required: set[str] = frozenset()) -> dict:
    if not isinstance(table, Mapping):
        raise ScenarioError(path, f"must be a table, got {type(table).__name__}")
    for key in table:
        if key not in allowed:
            shown = _key_text(key)
            raise ScenarioError(f"{path}.{shown}" if path else shown, f"unknown key; expected one of {', '.join(sorted(allowed))}")
    for key in required:
        if key not in table:
            raise ScenarioError(f"{path}.{key}" if path else key, "is required")
    return dict(table)


def _number(value, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(path, f"must be a number, got {value!r}")
    try:
        number = float(value)
    except OverflowError:  # TOML integers have no size limit
        raise ScenarioError(path, "is too large to be a number of this model") from None
    if not math.isfinite(number):
        raise ScenarioError(path, f"must be finite, got {value!r}")
    return number


def _vector(value, path: str, length: int | None = None) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)):
        raise ScenarioError(path, f"must be a list of numbers, got {value!r}")
    if length is not None and len(value) != length:
        raise ScenarioError(path, f"must have {length} numbers, got {len(value)}")
    return tuple(_number(v, f"{path}[{i}]") for i, v in enumerate(value))


def _angle(table: dict, key: str, path: str, default: float | None = None) -> float:
    """An angle given as ``key`` (rad) or ``key_deg`` (degrees), not both."""
    rad, deg = table.get(key), table.get(f"{key}_deg")
    if rad is not None and deg is not None:
        raise ScenarioError(f"{path}.{key}", f"give {key} or {key}_deg, not both")
    if deg is not None:
        return math.radians(_number(deg, f"{path}.{key}_deg"))
    if rad is not None:
        return _number(rad, f"{path}.{key}")
    if default is None:
        raise ScenarioError(f"{path}.{key}", "is required")
    return default


def _string(value, path: str, choices=None) -> str:
    if not isinstance(value, str):
        raise ScenarioError(path, f"must be a string, got {value!r}")
    if choices is not None and value not in choices:
        raise ScenarioError(path, f"must be one of {', '.join(choices)}, got {value!r}")
    return value


def _wrapped(build, path: str):
    """Run a dataclass constructor and put ``path`` in front of the field it complains about
    (errors of the arguments, already named with their full path, pass unchanged)."""
    try:
        return build()
    except ScenarioError as exc:
        if path and (exc.field == path or exc.field.startswith(f"{path}.") or exc.field.startswith(f"{path}[")):
            raise
        raise exc.within(path) from None


# ---------------------------------------------------------------- the parts

@dataclass(frozen=True)
class ObjectSpec:
    """The object to capture: a disk spinning at ``spin_rate`` (rad/s) about ``center`` (m).

    grapple : one point per arm (m), their positions at the capture instant.
    """

    center: tuple[float, float]
    radius: float
    spin_rate: float
    grapple: tuple[tuple[float, float], ...]

    def grapple_positions(self, t, capture_time: float) -> np.ndarray:
        """(len(t), arms, 2) the grapple points at times ``t`` (s): where they are at
        ``capture_time``, turned back by the spin over the time still to go."""
        angle = self.spin_rate * (np.asarray(t, dtype=float).reshape(-1) - capture_time)
        c = np.asarray(self.center, dtype=float)
        r = np.asarray(self.grapple, dtype=float) - c
        cos, sin = np.cos(angle)[:, None], np.sin(angle)[:, None]
        return c + np.stack([cos * r[:, 0] - sin * r[:, 1], sin * r[:, 0] + cos * r[:, 1]], axis=-1)

    def grapple_velocity(self, k: int) -> tuple[float, float]:
        """Velocity (m/s) of grapple point k: omega x (g - c)."""
        gx, gy = self.grapple[k]
        cx, cy = self.center
        return (-self.spin_rate * (gy - cy), self.spin_rate * (gx - cx))


@dataclass(frozen=True)
class ControlSpec:
    """Tracking control for simulation: "pd" (eq 13) or "computed_torque"; gains per joint."""

    law: str = "pd"
    kp: float = 49.0
    kd: float = 16.0


def _read_only(array) -> np.ndarray:
    """A copy that cannot be written: a scenario's start stays what its hash says."""
    out = np.array(array, dtype=float)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)  # identity: its arrays have no truth value to compare
class Scenario:
    """A resolved, validated scenario: everything needed to plan and simulate one case."""

    name: str
    case: str
    description: str
    robot: Robot
    object: ObjectSpec | None
    base_pose: tuple[float, float, float]
    q0: np.ndarray = field(repr=False)
    segments: tuple[SegmentSpec, ...] = field(repr=False)
    planner: PlannerOptions
    control: ControlSpec
    resolved: dict = field(repr=False)
    hash: str = ""
    #: the optimal planner's options from the ``[optimal]`` table (``rlplan.optimal.OptimalOptions``;
    #: its defaults without one)
    optimal: OptimalOptions | None = None

    @property
    def label(self) -> str:
        return f"{self.name}:{self.case}" if self.case else self.name

    @property
    def duration(self) -> float:
        return sum(s.duration for s in self.segments)

    def __post_init__(self) -> None:
        object.__setattr__(self, "q0", _read_only(self.q0))  # also through dataclasses.replace


def _robot_kind(table, path="robot") -> str:
    kind = table.get("kind", "planar") if isinstance(table, Mapping) else "planar"
    return _string(kind, f"{path}.kind", ROBOT_KINDS)


def _robot(table, path="robot", folder: Path | None = None) -> Robot | SpatialRobot:
    """The robot table: planar (the default) or ``kind = "spatial"``; ``folder`` resolves a
    relative ``urdf`` path of a spatial robot."""
    if _robot_kind(table, path) == "spatial":
        return _spatial_robot(table, path, folder)
    t = _check_keys(table, path, {"kind", "base", "arms"}, {"base", "arms"})
    b = _check_keys(t["base"], f"{path}.base", {"mass", "inertia", "size"}, {"mass", "inertia"})
    base = _wrapped(lambda: Base(_number(b["mass"], f"{path}.base.mass"), _number(b["inertia"], f"{path}.base.inertia"),
                                 _vector(b.get("size", [1.0, 1.0]), f"{path}.base.size", 2)), f"{path}.base")
    if not isinstance(t["arms"], list) or not t["arms"]:
        raise ScenarioError(f"{path}.arms", "must be a non-empty list of arms")
    arms = []
    for a, arm_table in enumerate(t["arms"]):
        ap = f"{path}.arms[{a}]"
        at = _check_keys(arm_table, ap, {"name", "mount", "mount_angle", "mount_angle_deg", "links"}, {"mount", "links"})
        if not isinstance(at["links"], list) or not at["links"]:
            raise ScenarioError(f"{ap}.links", "must be a non-empty list of links")
        links = []
        for i, link_table in enumerate(at["links"]):
            lp = f"{ap}.links[{i}]"
            lt = _check_keys(link_table, lp, {"length", "mass", "inertia", "com", "max_rate", "max_torque"}, {"length", "mass", "inertia"})
            length = _number(lt["length"], f"{lp}.length")
            com = _number(lt["com"], f"{lp}.com") if "com" in lt else length / 2
            limits = {name: _number(lt[name], f"{lp}.{name}") for name in ("max_rate", "max_torque") if name in lt}
            links.append(_wrapped(lambda: Link(length, _number(lt["mass"], f"{lp}.mass"), _number(lt["inertia"], f"{lp}.inertia"), com,
                                               **limits), lp))
        name = _string(at.get("name", f"arm{a + 1}"), f"{ap}.name")
        arms.append(_wrapped(lambda: Arm(name, _vector(at["mount"], f"{ap}.mount", 2), _angle(at, "mount_angle", ap, math.pi / 2), tuple(links)), ap))
    return _wrapped(lambda: Robot(base, tuple(arms)), path)


def _matrix3(value, path: str) -> tuple[tuple[float, ...], ...]:
    if not isinstance(value, list) or len(value) != 3:
        raise ScenarioError(path, f"must be a 3 x 3 matrix [[..], [..], [..]], got {value!r}")
    return tuple(_vector(row, f"{path}[{i}]", 3) for i, row in enumerate(value))


def _direction(value, path: str) -> tuple[float, float, float]:
    """A nonzero 3-vector, normalized (a direction's length carries no meaning)."""
    x = np.array(_vector(value, path, 3))
    norm = np.linalg.norm(x)
    if not norm > 1e-12:
        raise ScenarioError(path, f"must be a nonzero direction, got {list(value)!r}")
    return tuple(float(v) for v in x / norm)


ROTATION_FORMS = ("rotation", "quaternion", "axis")


def _rotation(t: dict, prefix: str, path: str) -> tuple[tuple[float, ...], ...]:
    """A rotation given as ``<prefix>_rotation`` (3 x 3 matrix), ``<prefix>_quaternion``
    ([x, y, z, w], normalized) or ``<prefix>_axis`` with ``<prefix>_angle``/``_angle_deg``;
    at most one form, none for the identity."""
    given = [form for form in ROTATION_FORMS if f"{prefix}_{form}" in t]
    if len(given) > 1:
        raise ScenarioError(f"{path}.{prefix}_{given[1]}", f"give {prefix}_{given[0]} or {prefix}_{given[1]}, not both")
    angle_keys = [k for k in (f"{prefix}_angle", f"{prefix}_angle_deg") if k in t]
    if angle_keys and given != ["axis"]:
        raise ScenarioError(f"{path}.{angle_keys[0]}", f"an angle needs {prefix}_axis")
    if not given:
        return ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    key = f"{prefix}_{given[0]}"
    if given[0] == "rotation":
        return _matrix3(t[key], f"{path}.{key}")
    if given[0] == "quaternion":
        quat = np.array(_vector(t[key], f"{path}.{key}", 4))
        if not np.linalg.norm(quat) > 1e-12:
            raise ScenarioError(f"{path}.{key}", "must not be zero")
        R = np.array(rotation_matrix(quat))
    else:
        a = np.array(_direction(t[key], f"{path}.{key}"))
        angle = _angle(t, f"{prefix}_angle", path)
        K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        R = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * (K @ K)
    return tuple(tuple(float(x) for x in row) for row in R)


def _rotation_keys(prefix: str) -> set[str]:
    return {f"{prefix}_{form}" for form in ROTATION_FORMS} | {f"{prefix}_angle", f"{prefix}_angle_deg"}


def _spatial_robot(table, path: str, folder: Path | None) -> SpatialRobot:
    """``kind = "spatial"``: either ``urdf = FILE`` (with optional ``tips``, and ``base_size``:
    the edge lengths of the base's box, centred on the base's composite CoM along the root
    link's axes, as ``[robot.base] size`` gives them) or base and arms tables."""
    t = _check_keys(table, path, {"kind", "urdf", "tips", "base_size", "base", "arms"})
    if ("urdf" in t) == ("base" in t or "arms" in t):
        raise ScenarioError(path, "a spatial robot is either urdf = FILE or [robot.base] and [[robot.arms]] tables, exactly one")
    if "urdf" in t:
        tips = None
        if "tips" in t:
            if not isinstance(t["tips"], list) or not t["tips"]:
                raise ScenarioError(f"{path}.tips", "must be a non-empty list of link names")
            tips = [_string(x, f"{path}.tips[{i}]") for i, x in enumerate(t["tips"])]
        file = Path(_string(t["urdf"], f"{path}.urdf"))
        robot = load_urdf(file if file.is_absolute() or folder is None else folder / file, tips).robot
        if "base_size" not in t:
            return robot
        try:
            base = replace(robot.base, size=_vector(t["base_size"], f"{path}.base_size", 3))
        except ScenarioError as exc:
            raise ScenarioError(f"{path}.base_size", exc.reason) from None
        return replace(robot, base=base)
    for key in ("tips", "base_size"):
        if key in t:
            raise ScenarioError(f"{path}.{key}", "belongs to a urdf robot" + (" ([robot.base] size gives the box here)" if key == "base_size" else ""))
    for key in ("base", "arms"):
        if key not in t:
            raise ScenarioError(f"{path}.{key}", "is required")
    b = _check_keys(t["base"], f"{path}.base", {"mass", "inertia", "size"}, {"mass", "inertia"})
    base = _wrapped(lambda: SpatialBase(_number(b["mass"], f"{path}.base.mass"), _matrix3(b["inertia"], f"{path}.base.inertia"),
                                        _optional_vector(b, "size", f"{path}.base")), f"{path}.base")
    if not isinstance(t["arms"], list) or not t["arms"]:
        raise ScenarioError(f"{path}.arms", "must be a non-empty list of arms")
    arms = []
    for a, arm_table in enumerate(t["arms"]):
        ap = f"{path}.arms[{a}]"
        at = _check_keys(arm_table, ap, {"name", "mount", "tip", "links"} | _rotation_keys("mount") | _rotation_keys("tip"),
                         {"mount", "tip", "links"})
        if not isinstance(at["links"], list) or not at["links"]:
            raise ScenarioError(f"{ap}.links", "must be a non-empty list of links")
        links = []
        for i, link_table in enumerate(at["links"]):
            lp = f"{ap}.links[{i}]"
            lt = _check_keys(link_table, lp, {"offset", "axis", "mass", "com", "inertia"}, {"offset", "axis", "mass", "com", "inertia"})
            links.append(_wrapped(lambda: SpatialLink(_vector(lt["offset"], f"{lp}.offset", 3), _direction(lt["axis"], f"{lp}.axis"),
                                                      _number(lt["mass"], f"{lp}.mass"), _vector(lt["com"], f"{lp}.com", 3),
                                                      _matrix3(lt["inertia"], f"{lp}.inertia")), lp))
        name = _string(at.get("name", f"arm{a + 1}"), f"{ap}.name")
        arms.append(_wrapped(lambda: SpatialArm(name, _vector(at["mount"], f"{ap}.mount", 3), _rotation(at, "mount", ap), tuple(links),
                                                _vector(at["tip"], f"{ap}.tip", 3), _rotation(at, "tip", ap)), ap))
    return _wrapped(lambda: SpatialRobot(base, tuple(arms)), path)


def _object(table, n_arms: int, path="object") -> ObjectSpec:
    t = _check_keys(table, path, {"center", "radius", "spin_rate", "spin_rate_deg", "grapple"}, {"center", "radius", "grapple"})
    radius = _number(t["radius"], f"{path}.radius")
    if radius <= 0:
        raise ScenarioError(f"{path}.radius", f"must be positive, got {radius}")
    if not isinstance(t["grapple"], list) or len(t["grapple"]) != n_arms:
        raise ScenarioError(f"{path}.grapple", f"must list one [x, y] point per arm ({n_arms})")
    grapple = tuple(_vector(g, f"{path}.grapple[{k}]", 2) for k, g in enumerate(t["grapple"]))
    center = _vector(t["center"], f"{path}.center", 2)
    for k, g in enumerate(grapple):
        inside = radius - math.dist(g, center)
        # a hand at it would be inside the object; a rim point written to a few decimals is not
        if inside > 1e-4 * radius:
            raise ScenarioError(f"{path}.grapple[{k}]", f"lies {inside:.3g} m inside the object (radius {radius:g} m): a "
                                                        "grapple point is on its surface or outside it")
        twin = next((j for j in range(k) if math.dist(grapple[j], g) < 1e-4 * radius), None)
        if twin is not None:
            raise ScenarioError(f"{path}.grapple[{k}]", f"is grapple[{twin}]'s point: each arm needs a point of its own")
    return ObjectSpec(center, radius, _angle(t, "spin_rate", path, 0.0), grapple)


def _start(table, robot: Robot, path="start") -> tuple[tuple[float, float, float], np.ndarray]:
    t = _check_keys(table, path, {"base", "joints", "ee"})
    base = _vector(t.get("base", [0.0, 0.0, 0.0]), f"{path}.base", 3)
    if ("joints" in t) == ("ee" in t):
        raise ScenarioError(path, "give the start either as joints = [...] or as ee = [...] poses, exactly one")
    if "joints" in t:
        phi = np.array(_vector(t["joints"], f"{path}.joints", robot.n_joints))
    else:
        if not isinstance(t["ee"], list) or len(t["ee"]) != len(robot.arms):
            raise ScenarioError(f"{path}.ee", f"must list one pose per arm ({len(robot.arms)})")
        parts = []
        for k, (arm, pose) in enumerate(zip(robot.arms, t["ee"])):
            ep = f"{path}.ee[{k}]"
            keys = {"x", "y", "theta", "theta_deg", "branch"} if len(arm.links) == 3 else {"x", "y", "branch"}
            pt = _check_keys(pose, ep, keys, {"x", "y", "branch"})
            target = [_number(pt["x"], f"{ep}.x"), _number(pt["y"], f"{ep}.y")]
            if len(arm.links) == 3:
                target.append(_angle(pt, "theta", ep))
            parts.append(arm_ik(arm, base, tuple(target), _string(pt["branch"], f"{ep}.branch", BRANCHES), ep))
        phi = np.concatenate(parts)
    return base, np.concatenate([base, phi])


def _xi_function(table, names: tuple[str, ...], duration: float, path: str):
    """xi_dot as {coordinate: constant or [c0, c1, ...] polynomial in s = t/duration}."""
    t = _check_keys(table, path, set(names))
    if not t:
        return None
    coefficients = {names.index(k): _vector(v if isinstance(v, list) else [v], f"{path}.{k}") for k, v in t.items()}
    for k, v in t.items():
        if isinstance(v, list) and not v:
            raise ScenarioError(f"{path}.{k}", "must be a number or a non-empty list of polynomial coefficients, got []")

    def xi_dot(time: np.ndarray) -> np.ndarray:
        s = np.asarray(time) / duration
        out = np.zeros((len(s), len(names)))
        for i, cs in coefficients.items():
            out[:, i] = np.polynomial.polynomial.polyval(s, cs)
        return out

    return xi_dot


def _coordinate_table(value, path: str) -> dict[str, float]:
    if not isinstance(value, Mapping):
        raise ScenarioError(path, f"must be a table of coordinate = value, got {value!r}")
    return {k: _number(v, f"{path}.{k}") for k, v in value.items()}


SEGMENT_KEYS = {"level", "duration", "independent", "end", "end_velocity", "start_velocity", "via", "xi_dot",
                "capture", "capture_orientation"}


def _segment(table, robot: Robot, obj: ObjectSpec | None, path: str) -> SegmentSpec:
    from .coordinates import coordinate_names  # local: coordinates are needed only here

    t = _check_keys(table, path, SEGMENT_KEYS, {"level", "duration", "independent"})
    level = _string(t["level"], f"{path}.level", LEVELS)
    duration = _number(t["duration"], f"{path}.duration")
    if duration <= 0:
        raise ScenarioError(f"{path}.duration", f"must be positive, got {duration}")
    if not isinstance(t["independent"], list) or not all(isinstance(x, str) for x in t["independent"]):
        raise ScenarioError(f"{path}.independent", "must be a list of coordinate names")
    independent = tuple(t["independent"])
    names = coordinate_names(level, robot.structure)
    for i, name in enumerate(independent):
        if name not in names:
            raise ScenarioError(f"{path}.independent[{i}]", f"unknown {level}-level coordinate {name!r}; expected one of {', '.join(names)}")
    end = _coordinate_table(t.get("end", {}), f"{path}.end")
    end_velocity = _coordinate_table(t.get("end_velocity", {}), f"{path}.end_velocity")
    start_velocity = _coordinate_table(t["start_velocity"], f"{path}.start_velocity") if "start_velocity" in t else None
    for flag in ("capture", "capture_orientation"):
        if not isinstance(t.get(flag, False), bool):
            raise ScenarioError(f"{path}.{flag}", f"must be true or false, got {t[flag]!r}")
    if t.get("capture") or t.get("capture_orientation"):
        if level != "task":
            raise ScenarioError(f"{path}.capture", "capture needs a task-level segment")
        if obj is None:
            raise ScenarioError(f"{path}.capture", "capture needs an [object] table")
        for k in range(len(robot.arms)):
            coordinates = []
            if t.get("capture"):
                vx, vy = obj.grapple_velocity(k)
                coordinates += [(f"ee{k + 1}.x", obj.grapple[k][0], vx), (f"ee{k + 1}.y", obj.grapple[k][1], vy)]
            if t.get("capture_orientation"):
                coordinates.append((f"ee{k + 1}.theta", None, obj.spin_rate))
            for name, position, velocity in coordinates:
                if name not in independent:
                    continue
                for table_name, table_, value in (("end", end, position), ("end_velocity", end_velocity, velocity)):
                    if value is None:
                        continue
                    if name in table_:
                        raise ScenarioError(f"{path}.{table_name}.{name}", "is set by capture; give one or the other")
                    table_[name] = value
    via = []
    vias = t.get("via", [])
    if not isinstance(vias, list):
        raise ScenarioError(f"{path}.via", "must be a list of via points")
    for j, v in enumerate(vias):
        vp = f"{path}.via[{j}]"
        vt = _check_keys(v, vp, {"time", "position", "velocity"}, {"time", "position"})
        via.append(ViaPoint(_number(vt["time"], f"{vp}.time"), _coordinate_table(vt["position"], f"{vp}.position"),
                            _coordinate_table(vt.get("velocity", {}), f"{vp}.velocity")))
    xi = _xi_function(t["xi_dot"], names, duration, f"{path}.xi_dot") if "xi_dot" in t else None
    return SegmentSpec(level, duration, independent, end, end_velocity, start_velocity, tuple(via), xi)


def _planner(table, path="planner") -> PlannerOptions:
    t = _check_keys(table, path, {"dt", "S_min", "S_relative", "tolerance", "max_refinements"})
    values = {k: (_number(v, f"{path}.{k}") if k != "max_refinements" else v) for k, v in t.items()}
    return _wrapped(lambda: PlannerOptions(**values), "")


def _control(table, path="control") -> ControlSpec:
    t = _check_keys(table, path, {"law", "kp", "kd"})
    law = _string(t.get("law", "pd"), f"{path}.law", ("pd", "computed_torque"))
    kp, kd = _number(t.get("kp", 49.0), f"{path}.kp"), _number(t.get("kd", 16.0), f"{path}.kd")
    for key, value in (("kp", kp), ("kd", kd)):
        if value < 0:
            raise ScenarioError(f"{path}.{key}", f"must not be negative, got {value}")
    return ControlSpec(law, kp, kd)


#: the ``[optimal]`` table's keys: OptimalOptions' fields but ``verbose`` (a run's choice, not a study's)
OPTIMAL_NUMBERS = ("final", "S_margin", "J_margin", "J_margin_path", "clearance", "tip_exclusion", "jerk_weight", "pd_base_rate",
                   "orientation_weight", "mu_init", "max_time", "tolerance")
#: the numbers that may be None, written false (TOML has no null): a case or an axis can then
#: set one back to "none" over a top-level value
OPTIMAL_NONE = ("final", "J_margin_path", "pd_base_rate")
#: the table's true-or-false keys
OPTIMAL_FLAGS = ("keep_J_sign", "quick_start")
OPTIMAL_KEYS = {"intervals", *OPTIMAL_FLAGS, "objective", "mu_strategy", "orientation", "capture_angular_velocity", *OPTIMAL_NUMBERS}


def arm_number(value, arms: int, path: str) -> int:
    """The index of arm number ``value`` (1 for ee1): an integer, or its decimal text."""
    if isinstance(value, str) and value.strip().isdecimal() and value.strip().isascii():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= arms:
        raise ScenarioError(path, f"arms are numbered 1 to {arms} (1 for ee1), got {value!r}")
    return value - 1


def _orientation(table, arms: int, path: str) -> dict[int, float]:
    """{arm index: angle (rad)} from a table of arm numbers (its keys, text in TOML) and angles."""
    if not isinstance(table, Mapping):
        raise ScenarioError(path, "must be a table of arm numbers and angles (rad), e.g. { 2 = 0.3 }")
    out = {}
    for arm, angle in table.items():
        where = f"{path}.{_key_text(arm)}"
        index = arm_number(arm, arms, where)
        if index in out:
            raise ScenarioError(where, f"gives arm {index + 1} twice")
        out[index] = _number(angle, where)
    return out


def _arm_list(listed, arms: int, path: str) -> tuple[int, ...]:
    """Arm indices from a list of distinct arm numbers."""
    if not isinstance(listed, list):
        raise ScenarioError(path, f"must be a list of arm numbers, e.g. [2], got {listed!r}")
    out = []
    for i, arm in enumerate(listed):
        if isinstance(arm, str):  # only a table's keys are text in TOML: here an arm is a number
            raise ScenarioError(f"{path}[{i}]", f"must be an arm number, got {arm!r}")
        out.append(arm_number(arm, arms, f"{path}[{i}]"))
    if len(set(out)) != len(out):
        raise ScenarioError(path, f"lists an arm twice: {listed!r}")
    return tuple(out)


def optimal_options(table, structure: tuple[int, ...], duration: float | None = None) -> OptimalOptions:
    """The optimal planner's options (``rlplan.optimal.OptimalOptions``) from an ``[optimal]``
    table. Its keys are the fields' names; arms are numbered from 1, as ee1 is
    (``orientation = { 2 = 0.3 }`` in rad, ``capture_angular_velocity = [2]``); TOML has no null,
    so ``pd_base_rate = false`` imposes no PD bound (and ``final``, ``J_margin_path`` false are
    their defaults, None). With the scenario's ``duration``, ``final`` must be shorter; that it is a
    whole number of intervals is checked when solving (``optimal.final_intervals``), since a flag
    may set the intervals."""
    from .optimal import OptimalOptions, check_turning  # that module reads scenarios: imported when used

    path = "optimal"  # the name OptimalOptions' own errors give
    values = dict(_check_keys(table, path, OPTIMAL_KEYS))
    for key in OPTIMAL_NONE:
        if values.get(key) is False:
            values[key] = None
        elif values.get(key) is True:
            raise ScenarioError(f"{path}.{key}", "must be a number, or false for none")
    for key in OPTIMAL_NUMBERS:
        if values.get(key) is not None:
            values[key] = _number(values[key], f"{path}.{key}")
    for key in OPTIMAL_FLAGS:
        if not isinstance(values.get(key, False), bool):
            raise ScenarioError(f"{path}.{key}", f"must be true or false, got {values[key]!r}")
    if "orientation" in values:
        values["orientation"] = _orientation(values["orientation"], len(structure), f"{path}.orientation")
    if "capture_angular_velocity" in values:
        values["capture_angular_velocity"] = _arm_list(values["capture_angular_velocity"], len(structure),
                                                       f"{path}.capture_angular_velocity")
    options = OptimalOptions(**values)
    check_turning(structure, options.capture_angular_velocity)
    if duration is not None and options.final is not None and not options.final < duration:
        raise ScenarioError(f"{path}.final", f"must be shorter than the duration ({duration:g} s), got {options.final!r}")
    return options


def optimal_table(options: OptimalOptions) -> dict:
    """``options`` as an ``[optimal]`` table (``optimal_options``' inverse): a plan file's record of them."""
    table = {key: getattr(options, key) for key in sorted(OPTIMAL_KEYS)}
    table["orientation"] = {str(arm + 1): angle for arm, angle in options.orientation.items()}
    table["capture_angular_velocity"] = [arm + 1 for arm in options.capture_angular_velocity]
    return {key: False if key in OPTIMAL_NONE and value is None else value for key, value in table.items()}


def toml_literal(value) -> str:
    """``value`` in TOML syntax, as ``apply_override`` reads it: scalars, lists, inline tables."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a TOML basic string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    if isinstance(value, Mapping):
        items = ", ".join(f"{json.dumps(str(k))} = {toml_literal(v)}" for k, v in value.items())
        return f"{{ {items} }}" if value else "{}"
    return repr(value)  # ints; floats round-trip exactly (inf and nan are TOML too)


# ---------------------------------------------------------------- documents

def merge(base: dict, over: dict) -> dict:
    """``over`` merged into a copy of ``base``: tables recursively, everything else replaced."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


_PATH_PART = re.compile(r"([A-Za-z_][A-Za-z0-9_\-]*)|\[(\d+)\]")


def apply_override(document: dict, assignment: str) -> dict:
    """``document`` with one ``dotted.path[0].key=value`` assignment applied (value in TOML syntax)."""
    if "=" not in assignment:
        raise ScenarioError(assignment, "an override reads path=value, e.g. object.spin_rate=0.03")
    path, text = (s.strip() for s in assignment.split("=", 1))
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text  # a bare word is a string
    parts = []
    for piece in path.split("."):
        tokens = _PATH_PART.findall(piece)
        if not tokens or "".join(n or f"[{i}]" for n, i in tokens) != piece:
            hint = f" (a list item is written [{piece}], as in robot.arms[0].links[1].mass)" if piece.isdigit() else ""
            raise ScenarioError(path, f"cannot read the path part {piece!r}{hint}")
        parts += [n if n else int(i) for n, i in tokens]
    out = copy.deepcopy(document)
    node, walked = out, ""

    def step_into(node, here):
        # a list takes [k], a table takes names: anything else is a path into what is not there
        if isinstance(here, int) and not isinstance(node, list):
            raise ScenarioError(path, f"{walked or 'the document'} is {_kind(node)}, not a list: it has no [{here}]")
        if isinstance(here, str) and not isinstance(node, dict):
            raise ScenarioError(path, f"{walked} is {_kind(node)}, not a table: it has no key {here!r}")
        if isinstance(here, int) and not -len(node) <= here < len(node):
            raise ScenarioError(path, f"{walked} has {len(node)} entr{'y' if len(node) == 1 else 'ies'}: [{here}] does not exist")

    for here, nxt in zip(parts, parts[1:]):
        step_into(node, here)
        node = node[here] if isinstance(here, int) else node.setdefault(here, [] if isinstance(nxt, int) else {})
        walked += f"[{here}]" if isinstance(here, int) else f"{'.' if walked else ''}{here}"
    step_into(node, parts[-1])
    if isinstance(node, dict) and isinstance(parts[-1], str):
        # an angle's other form (rad or _deg) goes: the override replaces the value, in either form
        node.pop(parts[-1].removesuffix("_deg") if parts[-1].endswith("_deg") else f"{parts[-1]}_deg", None)
    node[parts[-1]] = value
    return out


def _assignments(overrides) -> tuple[str, ...]:
    """The overrides as a tuple; one given as a string is one override (not one per character)."""
    return (overrides,) if isinstance(overrides, str) else tuple(overrides)


def _kind(value) -> str:
    return "a table" if isinstance(value, dict) else "a list" if isinstance(value, list) else f"the value {value!r}"


def read_document(source: str | Path, builtin: tuple[str, ...] = BUILTIN) -> tuple[dict, str]:
    """The TOML document of a file or a builtin name (a file of ``rlplan/data``), and a label for it."""
    text_source = str(source)
    if text_source in builtin:
        text = resources.files("rlplan.data").joinpath(f"{text_source}.toml").read_text()
        label = text_source
    else:
        path = Path(text_source)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            shipped = split_reference(text_source)[0]
            hint = f"; {SHIPPED_KINDS[shipped]}" if shipped in SHIPPED_KINDS and shipped not in builtin else ""
            raise ScenarioError("", f"cannot read {path}: {exc.strerror or exc}{hint}") from None
        except UnicodeDecodeError:
            raise ScenarioError("", f"{path} is not a UTF-8 text file{_not_toml(path)}") from None
        label = path.stem
    try:
        return tomllib.loads(text), label
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("", f"{text_source} is not valid TOML: {exc}{_not_toml(Path(text_source))}") from None
    except RecursionError:
        raise ScenarioError("", f"{text_source} is not valid TOML: nested too deeply") from None


def _not_toml(path: Path) -> str:
    """A hint for a file of another kind given as a scenario: a plan's CSV, a figure ..."""
    suffix = path.suffix.lower()
    return "" if suffix in ("", ".toml") else f" (a scenario is a .toml file; {path.name} is a {suffix} file)"


def split_reference(reference: str) -> tuple[str, str | None]:
    """'paper:III-C' -> ('paper', 'III-C'); a plain path has no case."""
    if ":" in reference and not Path(reference).exists():
        source, case = reference.rsplit(":", 1)
        return source, case or None
    return reference, None


def case_names(document: dict) -> tuple[str, ...]:
    return tuple(document.get("cases", {}) or {})


def resolve_document(document: dict, case: str | None) -> dict:
    """The top-level tables with the case merged over them (no validation of values)."""
    _check_keys(document, "", TOP_KEYS)
    cases = document.get("cases", {})
    if not isinstance(cases, Mapping):
        raise ScenarioError("cases", "must be a table of named cases")
    top = {k: v for k, v in document.items() if k != "cases"}
    if case is None:
        if cases and "segments" not in top:
            raise ScenarioError("cases", f"this file has several cases; choose one of {', '.join(cases)}")
        return top
    if case not in cases:
        raise ScenarioError("cases", f"no case {case!r}; the file has {', '.join(cases) or 'none'}")
    over = _check_keys(cases[case], f"cases.{case}", TOP_KEYS - {"cases", "case", "name"})
    resolved = merge(top, over)
    resolved["case"] = case
    return resolved


def scenario_hash(resolved: dict) -> str:
    return hashlib.sha256(json.dumps(resolved, sort_keys=True, default=str).encode()).hexdigest()


def build_scenario(resolved: dict) -> Scenario:
    """Validate a resolved document into a Scenario."""
    t = _check_keys(resolved, "", TOP_KEYS - {"cases"}, {"robot", "start", "segments"})
    if _robot_kind(t["robot"]) == "spatial":
        raise ScenarioError("robot.kind", SPATIAL_NOT_PLANNED)
    robot = _robot(t["robot"])
    obj = _object(t["object"], len(robot.arms)) if "object" in t else None
    base_pose, q0 = _start(t["start"], robot)
    if not isinstance(t["segments"], list) or not t["segments"]:
        raise ScenarioError("segments", "must be a non-empty list of segments")
    segments = tuple(_segment(s, robot, obj, f"segments[{i}]") for i, s in enumerate(t["segments"]))
    planner = _planner(t.get("planner", {}))
    for i, segment in enumerate(segments):
        validate_segment(segment, robot.structure, planner, f"segments[{i}]")
        _check_capture(t["segments"][i], segment, len(robot.arms), f"segments[{i}]")
    grapples = ([(f"object.grapple[{k}]", k, g) for k, g in enumerate(obj.grapple)]
                if obj is not None and any(isinstance(s, Mapping) and s.get("capture") for s in t["segments"]) else [])
    _check_reach(robot, base_pose, [*grapples, *_hand_targets(segments, len(robot.arms))])
    return Scenario(
        name=_string(t.get("name", "scenario"), "name"),
        case=_string(t.get("case", ""), "case"),
        description=_string(t.get("description", ""), "description"),
        robot=robot, object=obj, base_pose=base_pose, q0=q0, segments=segments,
        planner=planner, control=_control(t.get("control", {})),
        resolved=resolved, hash=scenario_hash(resolved),
        optimal=optimal_options(t.get("optimal", {}), robot.structure, sum(segment.duration for segment in segments)),
    )


def _check_capture(table: Mapping, segment: SegmentSpec, arms: int, path: str) -> None:
    """A capture coordinate that is not independent would be left to the reaction rows, silently:
    the hand would end wherever they take it, not at the grapple point."""
    if table.get("capture"):
        for k in range(arms):
            missing = [f"ee{k + 1}.{c}" for c in ("x", "y") if f"ee{k + 1}.{c}" not in segment.independent]
            if missing:
                raise ScenarioError(f"{path}.capture", f"puts every hand at its grapple point, so {' and '.join(missing)} "
                                                       f"must be in {path}.independent")
    if table.get("capture_orientation") and not any(f"ee{k + 1}.theta" in segment.independent for k in range(arms)):
        raise ScenarioError(f"{path}.capture_orientation", "turns the hands whose angle is independent with the object: "
                                                           f"none is in {path}.independent")


def _check_reach(robot: Robot, base_pose, targets) -> None:
    """Each target ((field, arm, (x, y)): a grapple point, a task-level segment's end or via
    position) within its arm's reach of where the mount can be: the planners are reactionless,
    so the base keeps its attitude, and with the momentum zero the system's centre of mass
    stays put, so the base moves by Σ m_i Δρ_i / M at most (ρ_i: link i's centre of mass from
    the base's, |Δρ_i| ≤ 2 × its distance along the arm from the mount). A point beyond that
    cannot be reached by any plan."""
    travel = _largest_travel(robot.base.mass, [[(link.mass, along + link.com) for link, along in
                                      zip(arm.links, itertools.accumulate((l.length for l in arm.links), initial=0.0))]
                                     for arm in robot.arms])
    x, y, theta = base_pose
    for where, k, (px, py) in targets:
        arm = robot.arms[k]
        mx = x + math.cos(theta) * arm.mount[0] - math.sin(theta) * arm.mount[1]
        my = y + math.sin(theta) * arm.mount[0] + math.cos(theta) * arm.mount[1]
        distance = math.hypot(px - mx, py - my)
        reach = sum(link.length for link in arm.links)
        if distance > reach + travel:
            raise ScenarioError(where, f"is {distance:.3g} m from arm {k + 1}'s mount at the start: beyond its reach "
                                       f"({reach:.3g} m) and the base's largest travel ({travel:.2g} m)")


def _largest_travel(base_mass: float, arms) -> float:
    """m, the most the base can move with the system's centre of mass held (``_check_reach``):
    Σ 2 m_i r_i / M over every link i, r_i its centre of mass's distance along the arm from
    the mount, M the whole robot's mass (``arms``: per arm, the links' (m_i, r_i))."""
    total = base_mass + sum(mass for arm in arms for mass, _ in arm)
    return sum(2 * mass * distance / total for arm in arms for mass, distance in arm)


def _check_spatial_reach(robot: SpatialRobot, q0: np.ndarray, obj: TumblingObject, capture_time: float) -> None:
    """Each grapple point within its arm's reach of where the mount can be at the capture
    time, as ``_check_reach``. The point is c + v T + R(T) g; without integrating the tumble,
    |c + v T - mount| - |g| is its nearest possible distance, so a point refused here is out
    of reach however the object turns."""
    norm = lambda v: float(np.linalg.norm(v))
    chains = [list(itertools.accumulate((norm(link.offset) for link in arm.links), initial=0.0)) for arm in robot.arms]
    travel = _largest_travel(robot.base.mass, [[(link.mass, along + norm(link.com)) for link, along in zip(arm.links, chain[1:])]
                                     for arm, chain in zip(robot.arms, chains)])
    R_b = np.asarray(rotation_matrix(q0[3:7]), dtype=float)
    moved = np.asarray(obj.center) + capture_time * np.asarray(obj.velocity)
    for k, (arm, chain) in enumerate(zip(robot.arms, chains)):
        mount = q0[:3] + R_b @ np.asarray(arm.mount)
        nearest = norm(moved - mount) - norm(obj.grapple[k].position)
        reach = chain[-1] + norm(arm.tip)
        if nearest > reach + travel:
            raise ScenarioError(f"object.grapple[{k}].position",
                                f"is at least {nearest:.3g} m from arm {k + 1}'s mount (where it starts) at the capture time, "
                                f"{capture_time:g} s, when the object's centre is at center + velocity x capture_time = "
                                f"[{', '.join(f'{x:.3g}' for x in moved)}]: beyond the arm's reach "
                                f"({reach:.3g} m) and the base's largest travel ({travel:.2g} m)")


def _hand_targets(segments, arms: int):
    """(field, arm, (x, y)) of every task-level end and via position that gives a hand's x and y."""
    for i, segment in enumerate(segments):
        if segment.level != "task":
            continue
        places = [(f"segments[{i}].end", segment.end)]
        places += [(f"segments[{i}].via[{j}].position", via.position) for j, via in enumerate(segment.via)]
        for where, position in places:
            for k in range(arms):
                x, y = position.get(f"ee{k + 1}.x"), position.get(f"ee{k + 1}.y")
                if x is not None and y is not None:
                    yield where, k, (float(x), float(y))


def load_scenario(reference: str | Path, case: str | None = None, overrides: tuple[str, ...] = ()) -> Scenario:
    """Load and validate a scenario: a path or builtin name, optionally 'NAME:CASE'."""
    source, ref_case = split_reference(str(reference))
    if case and ref_case and case != ref_case:
        raise ScenarioError("case", f"{reference} names case {ref_case!r}, and case= names {case!r}: give one")
    document, label = read_document(source)
    if _robot_kind(document.get("robot")) == "spatial":  # before its keys, which are a spatial scenario's
        raise ScenarioError("robot.kind", SPATIAL_NOT_PLANNED)
    resolved = resolve_document(document, case or ref_case)
    resolved.setdefault("name", label)
    for assignment in _assignments(overrides):
        resolved = apply_override(resolved, assignment)
    return build_scenario(resolved)


def load_robot(reference: str | Path) -> Robot | SpatialRobot:
    """Only the robot of a scenario file or builtin name (the first case's, if cases override it);
    a spatial robot's relative ``urdf`` path is read from the scenario file's folder."""
    source, case = split_reference(str(reference))
    document, _ = read_document(source, BUILTIN + SPATIAL_BUILTIN)
    folder = Path(str(resources.files("rlplan.data"))) if source in BUILTIN + SPATIAL_BUILTIN else Path(source).parent
    if _robot_kind(document.get("robot")) == "spatial":  # a spatial scenario (load_spatial_scenario) has no cases
        _check_keys(document, "", SPATIAL_TOP_KEYS)
        return _robot(document["robot"], folder=folder)
    names = case_names(document)
    resolved = resolve_document(document, case or (names[0] if names and "segments" not in document else None))
    if "robot" not in resolved:
        raise ScenarioError("robot", "is required")
    return _robot(resolved["robot"], folder=folder)


# ---------------------------------------------------------------- spatial scenarios

SPATIAL_TOP_KEYS = {"name", "description", "robot", "object", "start", "capture_time"}


@dataclass(frozen=True, eq=False)  # identity, as Scenario
class SpatialScenario:
    """A spatial robot, a tumbling object, the start and the capture time (s).

    q0 : [base CoM position (3), base quaternion [x, y, z, w] (4), joint angles (n)]
    """

    name: str
    description: str
    robot: SpatialRobot
    object: TumblingObject
    q0: np.ndarray = field(repr=False)
    capture_time: float
    resolved: dict = field(repr=False)
    hash: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "q0", _read_only(self.q0))  # as Scenario's


def _quaternion(value, path: str) -> tuple[float, float, float, float]:
    quat = np.array(_vector(value, path, 4))
    norm = np.linalg.norm(quat)
    if not norm > 1e-12:
        raise ScenarioError(path, "must not be zero")
    return tuple(float(x) for x in quat / norm)


def _rate_vector(t: dict, key: str, path: str) -> tuple[float, float, float]:
    """A 3-vector in rad/s as ``key`` or in deg/s as ``key_deg``, exactly one."""
    if (key in t) == (f"{key}_deg" in t):
        raise ScenarioError(f"{path}.{key}", f"give {key} (rad/s) or {key}_deg (deg/s), exactly one")
    if key in t:
        return _vector(t[key], f"{path}.{key}", 3)
    return tuple(math.radians(x) for x in _vector(t[f"{key}_deg"], f"{path}.{key}_deg", 3))


def _optional_vector(table: dict, key: str, path: str) -> tuple[float, float, float] | None:
    return _vector(table[key], f"{path}.{key}", 3) if key in table else None


def _tumbling_object(table, n_arms: int, path="object") -> TumblingObject:
    """``kind = "tumbling"``: a torque-free rigid body and one grapple frame per arm."""
    t = _check_keys(table, path, {"kind", "mass", "inertia", "omega", "omega_deg", "attitude_quaternion", "center", "velocity",
                                  "grapple", "size"}, {"kind", "mass", "inertia", "grapple"})
    _string(t["kind"], f"{path}.kind", ("tumbling",))
    if not isinstance(t["grapple"], list) or len(t["grapple"]) != n_arms:
        raise ScenarioError(f"{path}.grapple", f"must list one grapple frame per arm ({n_arms})")
    grapple = []
    for k, g in enumerate(t["grapple"]):
        gp = f"{path}.grapple[{k}]"
        gt = _check_keys(g, gp, {"name", "position"} | _rotation_keys("frame"), {"position"})
        name = _string(gt.get("name", f"g{k + 1}"), f"{gp}.name")
        grapple.append(_wrapped(lambda: GrapplePoint(name, _vector(gt["position"], f"{gp}.position", 3), _rotation(gt, "frame", gp)), gp))
    size = _optional_vector(t, "size", path)
    for k, g in enumerate(grapple):
        # the capture's NLP would look for a hand inside the box, whose distance rows have no
        # derivative at its centre (NaN); a face point written to a few decimals is on it
        if size is not None and all(s_ > 0 for s_ in size) and max(2 * abs(x) / s_ for x, s_ in zip(g.position, size)) < 1 - 1e-4:
            raise ScenarioError(f"{path}.grapple[{k}].position", f"lies inside the object's box (size {list(size)} m, in its "
                                                                 "body frame): a grapple frame is on its surface or outside it")
        if any(np.allclose(g.position, other.position, rtol=0, atol=1e-9) for other in grapple[:k]):
            raise ScenarioError(f"{path}.grapple[{k}].position", "is another arm's grapple position: each arm needs its own")
    return _wrapped(lambda: TumblingObject(
        _number(t["mass"], f"{path}.mass"), _matrix3(t["inertia"], f"{path}.inertia"), _rate_vector(t, "omega", path), tuple(grapple),
        _quaternion(t.get("attitude_quaternion", [0.0, 0.0, 0.0, 1.0]), f"{path}.attitude_quaternion"),
        _vector(t.get("center", [0.0, 0.0, 0.0]), f"{path}.center", 3), _vector(t.get("velocity", [0.0, 0.0, 0.0]), f"{path}.velocity", 3),
        size),
        path)


def _spatial_start(table, robot: SpatialRobot, path="start") -> np.ndarray:
    t = _check_keys(table, path, {"base_position", "base_quaternion", "joints"}, {"joints"})
    position = _vector(t.get("base_position", [0.0, 0.0, 0.0]), f"{path}.base_position", 3)
    quat = _quaternion(t.get("base_quaternion", [0.0, 0.0, 0.0, 1.0]), f"{path}.base_quaternion")
    return np.concatenate([position, quat, _vector(t["joints"], f"{path}.joints", robot.n_joints)])


def load_spatial_scenario(reference: str | Path, overrides: tuple[str, ...] = ()) -> SpatialScenario:
    """A spatial scenario: a path or a shipped name (``spatial``); its robot has ``kind = "spatial"``
    and its object ``kind = "tumbling"``."""
    source = str(reference)
    document, label = read_document(source, SPATIAL_BUILTIN)
    resolved = dict(document)
    resolved.setdefault("name", label)
    for assignment in _assignments(overrides):
        resolved = apply_override(resolved, assignment)
    # the kind first: a planar file's own keys would otherwise be named as unknown
    if _robot_kind(resolved.get("robot")) != "spatial":
        raise ScenarioError("robot.kind", 'a spatial scenario needs kind = "spatial"; this robot is planar '
                                          "(plan, simulate and optimize read planar scenarios)")
    t = _check_keys(resolved, "", SPATIAL_TOP_KEYS, {"robot", "object", "start", "capture_time"})
    folder = Path(str(resources.files("rlplan.data"))) if source in SPATIAL_BUILTIN else Path(source).parent
    robot = _robot(t["robot"], folder=folder)
    capture_time = _number(t["capture_time"], "capture_time")
    if capture_time <= 0:
        raise ScenarioError("capture_time", f"must be positive, got {capture_time}")
    obj, q0 = _tumbling_object(t["object"], len(robot.arms)), _spatial_start(t["start"], robot)
    _check_spatial_reach(robot, q0, obj, capture_time)
    return SpatialScenario(
        name=_string(t["name"], "name"), description=_string(t.get("description", ""), "description"), robot=robot,
        object=obj, q0=q0, capture_time=capture_time, resolved=resolved, hash=scenario_hash(resolved),
    )
