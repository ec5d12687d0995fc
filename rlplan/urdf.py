"""Spatial robots from URDF: the kinematic and inertial part of a URDF file, read strictly.

Read with the standard library's ``xml.etree.ElementTree`` (no new dependency): rlplan needs
only links' ``<inertial>`` and joints' type, parent, child, ``<origin>`` and ``<axis>``, and
checks every one of them (a missing or malformed value is a ScenarioError naming the element
and the reason, never a default). Visuals, collisions, materials, transmissions and plugin
tags do not change the dynamics and are ignored. A document type declaration is refused:
URDF needs none, and entity definitions are the XML feature that makes parsing unsafe.

The conversion to ``rlplan.spatial_robot``:

- The root link (the one that is no joint's child) is the floating base; every link attached
  to another by a ``fixed`` joint is merged into it (composite mass, CoM and inertia).
- The base frame has the root link's axes and its origin at the base's composite CoM
  (``UrdfRobot.base_com`` in the root link frame).
- Each arm is the chain from the base to one tip link (``tips``; by default every leaf link,
  in document order) through ``revolute`` or ``continuous`` joints; joint limits are not used.
  A moving joint off every chain, a chain shared by two tips, or a prismatic, planar, floating
  or mimic joint is refused.
- An arm's mount frame is its first joint's frame at zero angles. URDF's later joint frames
  carry fixed rotations, rlplan's zero-configuration frames do not, so each link's rotation
  from the mount frame at zero angles is absorbed into its axis, its offset, its CoM and
  inertia (turned into the mount axes), and into the end-effector rotation.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ScenarioError
from .spatial_robot import SpatialArm, SpatialBase, SpatialLink, SpatialRobot

MOVING = ("revolute", "continuous")
REFUSED = ("prismatic", "planar", "floating")


@dataclass(frozen=True)
class Inertial:
    """A rigid body's mass (kg), CoM (m) and inertia about the CoM (kg m^2), in some link frame."""

    mass: float
    com: np.ndarray
    inertia: np.ndarray


@dataclass(frozen=True)
class Joint:
    name: str
    kind: str
    parent: str
    child: str
    rotation: np.ndarray  # of the child frame in the parent frame
    translation: np.ndarray
    axis: np.ndarray  # unit, child frame


@dataclass(frozen=True)
class UrdfRobot:
    """An imported robot: the model, the URDF joint of each entry of phi, and where the base
    frame's origin (the base CoM) sits in the root link's frame."""

    robot: SpatialRobot
    joints: tuple[str, ...]
    base_com: np.ndarray
    root: str


def _fail(where: str, reason: str):
    raise ScenarioError(where, reason)


def _numbers(text: str | None, where: str, count: int) -> np.ndarray:
    if text is None:
        _fail(where, "is required")
    parts = text.split()
    wanted = f"must hold {count} number{'s' if count > 1 else ''}, got {text!r}"
    if len(parts) != count:
        _fail(where, wanted)
    try:
        values = np.array([float(x) for x in parts])
    except ValueError:
        _fail(where, wanted)
    if not np.all(np.isfinite(values)):
        _fail(where, f"must be finite, got {text!r}")
    return values


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF's fixed-axis roll, pitch, yaw: R = Rz(yaw) Ry(pitch) Rx(roll) (input only; never a state)."""
    (cr, cp, cy), (sr, sp, sy) = np.cos(rpy), np.sin(rpy)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def _origin(element: ET.Element, where: str) -> tuple[np.ndarray, np.ndarray]:
    """(rotation, translation) of an optional ``<origin xyz rpy>`` (absent: identity, as URDF says)."""
    origin = element.find("origin")
    if origin is None:
        return np.eye(3), np.zeros(3)
    xyz = _numbers(origin.get("xyz", "0 0 0"), f"{where}.origin.xyz", 3)
    rpy = _numbers(origin.get("rpy", "0 0 0"), f"{where}.origin.rpy", 3)
    return rpy_matrix(rpy), xyz


def _inertial(link: ET.Element, where: str) -> Inertial:
    """A link's ``<inertial>`` in the link frame; a link without one is massless (URDF's reading)."""
    element = link.find("inertial")
    if element is None:
        return Inertial(0.0, np.zeros(3), np.zeros((3, 3)))
    mass_element = element.find("mass")
    if mass_element is None:
        _fail(f"{where}.inertial.mass", "is required")
    mass = _numbers(mass_element.get("value"), f"{where}.inertial.mass.value", 1)[0]
    if mass < 0:
        _fail(f"{where}.inertial.mass.value", f"must not be negative, got {mass}")
    tensor = element.find("inertia")
    if tensor is None:
        _fail(f"{where}.inertial.inertia", "is required")
    e = {k: _numbers(tensor.get(k), f"{where}.inertial.inertia.{k}", 1)[0] for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
    I = np.array([[e["ixx"], e["ixy"], e["ixz"]], [e["ixy"], e["iyy"], e["iyz"]], [e["ixz"], e["iyz"], e["izz"]]])
    R, com = _origin(element, f"{where}.inertial")
    return Inertial(mass, com, R @ I @ R.T)


def _joint(element: ET.Element, where: str, links: set[str]) -> Joint:
    name = element.get("name")
    kind = element.get("type")
    if kind in REFUSED:
        _fail(f"{where}.type", f"{kind} joints are not supported: rlplan models revolute arms")
    if kind not in MOVING + ("fixed",):
        _fail(f"{where}.type", f"must be one of revolute, continuous, fixed, got {kind!r}")
    if element.find("mimic") is not None:
        _fail(f"{where}.mimic", "mimic joints are not supported: every joint is a coordinate of its own")
    ends = []
    for end in ("parent", "child"):
        tag = element.find(end)
        target = tag.get("link") if tag is not None else None
        if target is None:
            _fail(f"{where}.{end}", "needs a link attribute")
        if target not in links:
            _fail(f"{where}.{end}", f"names the link {target!r}, which the file does not define")
        ends.append(target)
    R, t = _origin(element, where)
    axis = np.array([1.0, 0.0, 0.0])  # URDF's default axis
    if element.find("axis") is not None:
        axis = _numbers(element.find("axis").get("xyz"), f"{where}.axis.xyz", 3)
    norm = np.linalg.norm(axis)
    if kind in MOVING and norm < 1e-9:
        _fail(f"{where}.axis.xyz", f"must not be zero, got {axis.tolist()}")
    return Joint(name, kind, ends[0], ends[1], R, t, axis / norm if norm > 0 else axis)


def parse(text: str, source: str) -> tuple[str, dict[str, Inertial], list[Joint], list[str]]:
    """(robot name, inertials by link, joints, link names in document order) of a URDF text."""
    if "<!DOCTYPE" in text or "<!ENTITY" in text:
        _fail(source, "has a document type declaration; URDF needs none and rlplan refuses entity definitions")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        _fail(source, f"is not well-formed XML: {exc}")
    if root.tag != "robot":
        _fail(source, f"the root element must be <robot>, got <{root.tag}>")
    names = _names(root.findall("link"), "link", source)
    inertials = {link.get("name"): _inertial(link, f"{source}: link {link.get('name')!r}") for link in root.findall("link")}
    joints, children = [], set()
    for element, name in zip(root.findall("joint"), _names(root.findall("joint"), "joint", source)):
        joint = _joint(element, f"{source}: joint {name!r}", set(names))
        if joint.child in children:
            _fail(f"{source}: joint {name!r}.child", f"link {joint.child!r} already has a parent joint: a URDF is a tree")
        children.add(joint.child)
        joints.append(joint)
    if not names:
        _fail(source, "defines no link")
    return root.get("name", ""), inertials, joints, names


def _names(elements: list[ET.Element], kind: str, source: str) -> list[str]:
    """The elements' names, each present and unique."""
    names = []
    for i, element in enumerate(elements):
        name = element.get("name")
        if not name:
            _fail(f"{source}: {kind}[{i}]", "needs a name")
        if name in names:
            _fail(f"{source}: {kind} {name!r}", "is defined twice")
        names.append(name)
    return names


def _root(names: list[str], joints: list[Joint], source: str) -> str:
    roots = [n for n in names if n not in {j.child for j in joints}]
    if len(roots) != 1:
        _fail(source, f"must have exactly one root link (no parent joint), got {roots}: a cycle or a forest")
    return roots[0]


def _combine(parts: list[tuple[Inertial, np.ndarray, np.ndarray]]) -> Inertial:
    """The composite of bodies given in their own frames with (rotation, translation) into a
    common frame: total mass, CoM, and inertia about that CoM (parallel-axis theorem)."""
    mass = sum(body.mass for body, _, _ in parts)
    if mass <= 0:
        return Inertial(0.0, np.zeros(3), np.zeros((3, 3)))
    com = sum(body.mass * (R @ body.com + t) for body, R, t in parts) / mass
    inertia = np.zeros((3, 3))
    for body, R, t in parts:
        d = R @ body.com + t - com
        inertia += R @ body.inertia @ R.T + body.mass * (d @ d * np.eye(3) - np.outer(d, d))
    return Inertial(mass, com, inertia)


def _as_tuple(x: np.ndarray):
    return tuple(_as_tuple(row) for row in x) if np.ndim(x) > 1 else tuple(float(v) for v in x)


def to_robot(inertials: dict[str, Inertial], joints: list[Joint], names: list[str], tips: list[str] | None,
             source: str) -> UrdfRobot:
    """The rlplan model of a parsed URDF (see the module docstring)."""
    root = _root(names, joints, source)
    parent_joint = {j.child: j for j in joints}
    # zero-configuration pose of every link in the root frame, and the head of its rigid group
    # (the nearest link at or above it reached through a moving joint, or the root)
    pose, head = {root: (np.eye(3), np.zeros(3))}, {root: root}
    pending = list(joints)
    while pending:
        ready = [j for j in pending if j.parent in pose]
        if not ready:
            _fail(source, "its joints do not connect every link to the root")
        for j in ready:
            R, t = pose[j.parent]
            pose[j.child] = (R @ j.rotation, R @ j.translation + t)
            head[j.child] = j.child if j.kind in MOVING else head[j.parent]
            pending.remove(j)
    children = {n: [j.child for j in joints if j.parent == n] for n in names}
    tips = tips if tips is not None else [n for n in names if not children[n] and n != root]
    if not tips:
        _fail(f"{source}: tips", "the robot has no arm: give the end-effector links")
    for i, tip in enumerate(tips):
        if tip not in pose:
            _fail(f"{source}: tips[{i}]", f"names the link {tip!r}, which the file does not define")

    def group(h: str) -> Inertial:
        """A rigid group's composite inertial in its head's frame."""
        R_h, t_h = pose[h]
        parts = [(inertials[n], R_h.T @ pose[n][0], R_h.T @ (pose[n][1] - t_h)) for n in names if head[n] == h]
        return _combine(parts)

    base = group(root)
    if base.mass <= 0:
        _fail(f"{source}: link {root!r}", "the base (root link and its fixed children) has no mass")
    arms, joint_names, used = [], [], {}
    for k, tip in enumerate(tips):
        chain, link = [], tip
        while link != root:
            j = parent_joint[link]
            if j.kind in MOVING:
                if j.name in used:
                    _fail(f"{source}: tips[{k}]", f"shares joint {j.name!r} with tip {used[j.name]!r}: arms must be separate chains")
                used[j.name] = tip
                chain.append(j)
            link = j.parent
        chain.reverse()
        if not chain:
            _fail(f"{source}: tips[{k}]", f"link {tip!r} is fixed to the base: an arm needs a revolute joint")
        # the mount frame: the first joint's frame at zero angles; every quantity of the arm in its axes
        M, mount = pose[chain[0].child]
        links, previous = [], mount
        for j in chain:
            C, p = pose[j.child]
            body = group(j.child)
            where = f"{source}: link {j.child!r}"
            if body.mass <= 0:
                _fail(where, f"moves (joint {j.name!r}) but has no mass: give it an <inertial>")
            A = M.T @ C  # the link's URDF axes in the mount frame
            links.append(_built(lambda: SpatialLink(_as_tuple(M.T @ (p - previous)), _as_tuple(A @ j.axis), float(body.mass),
                                                    _as_tuple(A @ body.com), _as_tuple(A @ body.inertia @ A.T)), where))
            previous = p
            joint_names.append(j.name)
        R_tip, t_tip = pose[tip]
        arms.append(_built(lambda: SpatialArm(tip, _as_tuple(mount - base.com), _as_tuple(M), tuple(links),
                                              _as_tuple(M.T @ (t_tip - previous)), _as_tuple(M.T @ R_tip)), f"{source}: tips[{k}]"))
    off_chain = [j.name for j in joints if j.kind in MOVING and j.name not in used]
    if off_chain:
        _fail(f"{source}: joint {off_chain[0]!r}", "is on no chain from the base to a tip: add its branch's end to tips")
    base_body = _built(lambda: SpatialBase(float(base.mass), _as_tuple(base.inertia)), f"{source}: link {root!r}")
    return UrdfRobot(SpatialRobot(base_body, tuple(arms)), tuple(joint_names), base.com, root)


def _built(build, where: str):
    """Run a dataclass constructor; its complaint about a field is named with the URDF element."""
    try:
        return build()
    except ScenarioError as exc:
        raise ScenarioError(f"{where}.{exc.field}", exc.reason) from None


def load_urdf(path: str | Path, tips: list[str] | None = None) -> UrdfRobot:
    """Read a URDF file into a spatial robot; ``tips``: the end-effector link of each arm."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(str(path), f"cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ScenarioError(str(path), "is not a UTF-8 text file") from None
    _, inertials, joints, names = parse(text, path.name)
    return to_robot(inertials, joints, names, tips, path.name)
