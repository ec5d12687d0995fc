"""Spatial robot descriptions: URDF import (against the robot it was written from, against
Pinocchio's own URDF parser, against the same robot written in TOML) and the errors of both
readers."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rlplan.backend import load_backend
from rlplan.errors import ScenarioError
from rlplan.scenario import load_robot, load_scenario
from rlplan.spatial_robot import SpatialRobot
from rlplan.urdf import load_urdf, rpy_matrix
from spatial_robots import random_rotation, random_spatial_robot, random_spatial_state
from test_spatial_pinocchio import velocity_map

# ---------------------------------------------------------------- a URDF writer with non-parallel frames


def _v(x) -> str:
    return " ".join(repr(float(a)) for a in x)


def _rpy_of(R: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw with rpy_matrix(rpy) = R (pitch by atan2: accurate up to gimbal lock itself)."""
    return np.array([math.atan2(R[2, 1], R[2, 2]), math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0])), math.atan2(R[1, 0], R[0, 0])])


def _inertial_xml(mass: float, com: np.ndarray, inertia: np.ndarray, rng) -> str:
    """An <inertial> whose frame is turned by random rpy, the tensor written in that frame."""
    rpy = rng.uniform(-1.2, 1.2, 3)
    E = rpy_matrix(rpy)
    I = E.T @ inertia @ E
    entries = " ".join(f'i{a}="{float(I[i, j])!r}"' for a, (i, j) in
                       {"xx": (0, 0), "xy": (0, 1), "xz": (0, 2), "yy": (1, 1), "yz": (1, 2), "zz": (2, 2)}.items())
    return (f'<inertial><origin xyz="{_v(com)}" rpy="{_v(rpy)}"/><mass value="{float(mass)!r}"/>'
            f'<inertia {entries}/></inertial>')


def _split(name: str, mass: float, com: np.ndarray, inertia: np.ndarray, rng) -> tuple[str, str]:
    """The body as two halves at com +- d (same mass, CoM and inertia): the second one on a
    fixed child link, so the importer has to merge them. Returns (own inertial, child xml)."""
    d = 0.05 * rng.normal(size=3)
    half = 0.5 * (inertia - mass * (d @ d * np.eye(3) - np.outer(d, d)))
    R = random_rotation(rng)  # the child's frame: turned and shifted, its half given in it
    t = rng.normal(size=3) * 0.1
    child = (f'<link name="{name}_half">{_inertial_xml(mass / 2, R.T @ (com - d - t), R.T @ half @ R, rng)}</link>'
             f'<joint name="{name}_fix" type="fixed"><parent link="{name}"/><child link="{name}_half"/>'
             f'<origin xyz="{_v(t)}" rpy="{_v(_rpy_of(R))}"/></joint>')
    return _inertial_xml(mass / 2, com + d, half, rng), child


def urdf_of(robot: SpatialRobot, seed: int) -> str:
    """``robot`` as URDF: every link frame turned by a random rotation from rlplan's
    zero-configuration frame, bodies split over fixed children, a fixed tool link per arm."""
    rng = np.random.default_rng(seed)
    parts = []
    own, child = _split("base", robot.base.mass, np.zeros(3), np.array(robot.base.inertia), rng)
    parts += [f'<link name="base">{own}<visual><geometry><box size="1 1 1"/></geometry></visual></link>', child]
    for arm in robot.arms:
        R_m = np.array(arm.mount_rotation)
        C_parent, P_parent, parent = np.eye(3), np.zeros(3), "base"
        P = np.array(arm.mount)
        for i, link in enumerate(arm.links):
            name = f"{arm.name}_link{i + 1}"
            P = P + R_m @ np.array(link.offset)
            C = R_m @ random_rotation(rng)  # the URDF link frame at zero angles, in base axes
            com, inertia = C.T @ R_m @ np.array(link.com), C.T @ R_m @ np.array(link.inertia) @ R_m.T @ C
            own, child = _split(name, link.mass, com, inertia, rng)
            parts += [f'<link name="{name}">{own}</link>', child,
                      f'<joint name="{arm.name}_joint{i + 1}" type="{"continuous" if i % 2 else "revolute"}">'
                      f'<parent link="{parent}"/><child link="{name}"/>'
                      f'<origin xyz="{_v(C_parent.T @ (P - P_parent))}" rpy="{_v(_rpy_of(C_parent.T @ C))}"/>'
                      f'<axis xyz="{_v(2.0 * C.T @ R_m @ np.array(link.axis))}"/>'
                      f'<limit lower="-3" upper="3" effort="10" velocity="1"/></joint>']
            C_parent, P_parent, parent = C, P, name
        R_tip = C_parent.T @ R_m @ np.array(arm.tip_rotation)
        parts += [f'<link name="{arm.name}"/>',
                  f'<joint name="{arm.name}_tool" type="fixed"><parent link="{parent}"/><child link="{arm.name}"/>'
                  f'<origin xyz="{_v(C_parent.T @ R_m @ np.array(arm.tip))}" rpy="{_v(_rpy_of(R_tip))}"/></joint>']
    return '<?xml version="1.0"?>\n<robot name="servicer">' + "".join(parts) + "</robot>\n"


@lru_cache(maxsize=None)
def in_process(structure):
    return load_backend(structure, prefer="casadi")


def model_outputs(robot: SpatialRobot, q: np.ndarray, v: np.ndarray) -> dict[str, np.ndarray]:
    b, p = in_process(robot.structure), robot.parameters()
    out = {}
    for name, inputs in (("inertia", {"q": q, "p": p}), ("jacobians", {"q": q, "p": p}), ("ee_pose", {"q": q, "p": p}),
                         ("velocity_terms", {"q": q, "v": v, "p": p}), ("reaction_rows", {"q": q, "p": p})):
        out.update({k: np.asarray(x, dtype=float) for k, x in b[name](**inputs).items()})
    return out


def assert_same_model(a: SpatialRobot, b: SpatialRobot, seeds=range(3)) -> None:
    assert a.structure == b.structure
    for seed in seeds:
        q, v = random_spatial_state(a, seed)
        x, y = model_outputs(a, q, v), model_outputs(b, q, v)
        for key in x:
            scale = max(1.0, np.abs(x[key]).max())
            assert np.abs(x[key] - y[key]).max() <= 1e-10 * scale, (key, np.abs(x[key] - y[key]).max())


def write(tmp_path, name: str, text: str):
    path = tmp_path / name
    path.write_text(text)
    return path


# ---------------------------------------------------------------- import against the source robot and Pinocchio


@settings(max_examples=8)
@given(st.sampled_from([(2,), (3, 2)]), st.integers(0, 2**31))
def test_urdf_import_gives_the_robot_it_was_written_from(tmp_path_factory, structure, seed):
    robot = random_spatial_robot(seed, structure)
    path = write(tmp_path_factory.mktemp("urdf"), "servicer.urdf", urdf_of(robot, seed))
    imported = load_urdf(path, tips=[arm.name for arm in robot.arms])
    np.testing.assert_allclose(imported.base_com, 0.0, atol=1e-12)
    assert imported.joints == tuple(f"{arm.name}_joint{i + 1}" for arm in robot.arms for i in range(len(arm.links)))
    assert_same_model(robot, imported.robot)


def test_urdf_import_agrees_with_pinocchio_s_urdf_parser(tmp_path):
    """Pinocchio reads the same file (its own parser, fixed joints merged its own way) with a
    free-flyer root at the root link; rlplan's base frame is at the composite base CoM, so
    v_pin = T v with T's linear row [R^T, [c]x R^T] (c: the CoM in the root frame)."""
    robot = random_spatial_robot(21, (3, 2))
    # an extra fixed mass on the base moves the composite CoM away from the root link's origin
    text = urdf_of(robot, 21).replace("</robot>", '<link name="antenna"><inertial><origin xyz="0.3 -0.2 0.4"/><mass value="20"/>'
                                    '<inertia ixx="1" ixy="0" ixz="0" iyy="2" iyz="0" izz="2.5"/></inertial></link>'
                                    '<joint name="antenna_fix" type="fixed"><parent link="base"/><child link="antenna"/>'
                                    '<origin xyz="0.1 0.2 0.3" rpy="0.3 0.2 0.1"/></joint></robot>')
    imported = load_urdf(write(tmp_path, "servicer.urdf", text), tips=["arm1", "arm2"])
    c = imported.base_com
    assert np.linalg.norm(c) > 1e-3
    model = pin.buildModelFromXML(text, pin.JointModelFreeFlyer())
    data = model.createData()
    order = [model.idx_vs[model.getJointId(name)] for name in imported.joints]  # phi entry -> Pinocchio v index
    for seed in range(3):
        q, v = random_spatial_state(imported.robot, seed)
        R = np.array(pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix())
        q_pin = np.zeros(model.nq)
        q_pin[0:3], q_pin[3:7] = q[0:3] - R @ c, q[3:7]
        for k, name in enumerate(imported.joints):
            joint = model.getJointId(name)
            # a continuous joint is unbounded in Pinocchio: q holds (cos, sin) of its angle
            angle = [q[7 + k]] if model.nqs[joint] == 1 else [np.cos(q[7 + k]), np.sin(q[7 + k])]
            q_pin[model.idx_qs[joint] : model.idx_qs[joint] + len(angle)] = angle
        T = np.zeros((model.nv, 6 + imported.robot.n_joints))
        T[0:6, 0:6] = velocity_map(q, 0)
        T[0:3, 3:6] = pin.skew(c) @ R.T  # the root origin moves at v_b - omega x R c
        for k, column in enumerate(order):
            T[column, 6 + k] = 1.0
        M = pin.crba(model, data, q_pin)
        M = np.triu(M) + np.triu(M, 1).T
        H = np.asarray(in_process(imported.robot.structure)["inertia"](q=q, p=imported.robot.parameters())["H"])
        np.testing.assert_allclose(H, T.T @ M @ T, rtol=0, atol=1e-10 * np.abs(H).max())
        # the tool frames' poses
        pin.framesForwardKinematics(model, data, q_pin)
        x_h = np.asarray(in_process(imported.robot.structure)["ee_pose"](q=q, p=imported.robot.parameters())["x_h"]).reshape(-1, 12)
        for k, tip in enumerate(["arm1", "arm2"]):
            placement = data.oMf[model.getFrameId(tip)]
            np.testing.assert_allclose(x_h[k, :3], placement.translation, rtol=0, atol=1e-12)
            np.testing.assert_allclose(x_h[k, 3:].reshape(3, 3, order="F"), placement.rotation, rtol=0, atol=1e-12)


# ---------------------------------------------------------------- the same robot in TOML and in URDF

URDF = """\
<?xml version="1.0"?>
<robot name="two_arms">
  <link name="bus">
    <inertial><origin xyz="0 0 0.1"/><mass value="400"/>
      <inertia ixx="60" ixy="0" ixz="0" iyy="70" iyz="0" izz="80"/></inertial>
  </link>
  <link name="a1"><inertial><origin xyz="0.25 0 0"/><mass value="8"/>
    <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.2" iyz="0" izz="0.2"/></inertial></link>
  <link name="a2"><inertial><origin xyz="0.3 0 0"/><mass value="6"/>
    <inertia ixx="0.04" ixy="0" ixz="0" iyy="0.18" iyz="0" izz="0.18"/></inertial></link>
  <link name="tool_a"/>
  <link name="b1"><inertial><origin xyz="0 0 0.2"/><mass value="5"/>
    <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.02"/></inertial></link>
  <joint name="ja1" type="revolute">
    <parent link="bus"/><child link="a1"/>
    <origin xyz="0 0.5 0.1" rpy="0 0 1.5707963267948966"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <joint name="ja2" type="continuous">
    <parent link="a1"/><child link="a2"/>
    <origin xyz="0.5 0 0"/><axis xyz="0 1 0"/>
  </joint>
  <joint name="tool_a_fix" type="fixed">
    <parent link="a2"/><child link="tool_a"/><origin xyz="0.6 0 0" rpy="1.5707963267948966 0 0"/>
  </joint>
  <joint name="jb1" type="continuous">
    <parent link="bus"/><child link="b1"/>
    <origin xyz="0 -0.5 0.1" rpy="3.141592653589793 0 0"/><axis xyz="1 0 0"/>
  </joint>
</robot>
"""

# the same robot by hand: base frame at the bus CoM (z = 0.1 in the bus link frame), arm a's
# link frames parallel to its mount frame (turned 90 degrees about z), arm b's mount turned
# 180 degrees about x (so its link's CoM at +0.2 z of its URDF frame is at -0.2 z of the base)
TOML = """\
[robot]
kind = "spatial"
[robot.base]
mass = 400.0
inertia = [[60.0, 0.0, 0.0], [0.0, 70.0, 0.0], [0.0, 0.0, 80.0]]
[[robot.arms]]
name = "tool_a"
mount = [0.0, 0.5, 0.0]
mount_axis = [0.0, 0.0, 1.0]
mount_angle_deg = 90.0
tip = [0.6, 0.0, 0.0]
tip_quaternion = [0.7071067811865476, 0.0, 0.0, 0.7071067811865476]
links = [
  { offset = [0.0, 0.0, 0.0], axis = [0.0, 0.0, 1.0], mass = 8.0, com = [0.25, 0.0, 0.0], inertia = [[0.05, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.2]] },
  { offset = [0.5, 0.0, 0.0], axis = [0.0, 2.0, 0.0], mass = 6.0, com = [0.3, 0.0, 0.0], inertia = [[0.04, 0.0, 0.0], [0.0, 0.18, 0.0], [0.0, 0.0, 0.18]] },
]
[[robot.arms]]
name = "b1"
mount = [0.0, -0.5, 0.0]
mount_rotation = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
tip = [0.0, 0.0, 0.0]
links = [
  { offset = [0.0, 0.0, 0.0], axis = [1.0, 0.0, 0.0], mass = 5.0, com = [0.0, 0.0, 0.2], inertia = [[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.02]] },
]
"""


def test_urdf_and_toml_descriptions_of_one_robot_agree(tmp_path):
    write(tmp_path, "two_arms.urdf", URDF)
    from_toml = load_robot(write(tmp_path, "by_hand.toml", TOML))
    from_urdf = load_robot(write(tmp_path, "from_urdf.toml", '[robot]\nkind = "spatial"\nurdf = "two_arms.urdf"\n'))
    assert isinstance(from_toml, SpatialRobot) and [arm.name for arm in from_urdf.arms] == ["tool_a", "b1"]
    assert_same_model(from_toml, from_urdf)
    # and the parameters themselves: both readers build the same zero-configuration frames
    np.testing.assert_allclose(from_urdf.parameters(), from_toml.parameters(), rtol=0, atol=1e-15)


def test_a_urdf_robot_takes_its_base_box_from_the_scenario(tmp_path):
    """URDF gives no base box rlplan can use (its collision boxes have frames of their own), so
    ``base_size`` gives it, as ``[robot.base] size`` does; wrong values name that key."""
    write(tmp_path, "two_arms.urdf", URDF)
    header = '[robot]\nkind = "spatial"\nurdf = "two_arms.urdf"\n'
    boxed = load_robot(write(tmp_path, "boxed.toml", header + "base_size = [1.2, 1.0, 0.8]\n"))
    assert boxed.base.size == (1.2, 1.0, 0.8)
    assert load_robot(write(tmp_path, "bare.toml", header)).base.size is None
    assert_same_model(boxed, load_robot(write(tmp_path, "bare2.toml", header)), seeds=range(1))
    for value, reason in (("[1.2, 1.0]", "3 numbers"), ("[1.2, -1.0, 0.8]", "positive")):
        with pytest.raises(ScenarioError) as info:
            load_robot(write(tmp_path, "bad.toml", header + f"base_size = {value}\n"))
        assert info.value.field == "robot.base_size" and reason in info.value.reason, (info.value.field, info.value.reason)
    with pytest.raises(ScenarioError) as info:
        load_robot(write(tmp_path, "by_hand.toml", _toml('kind = "spatial"', 'kind = "spatial"\nbase_size = [1.0, 1.0, 1.0]')))
    assert info.value.field == "robot.base_size" and "[robot.base] size" in info.value.reason


# ---------------------------------------------------------------- errors name the field and the reason


def _broken(old: str, new: str) -> str:
    assert old in URDF
    return URDF.replace(old, new, 1)


@pytest.mark.parametrize("text, field, reason", [
    (_broken('type="continuous">\n    <parent link="a1"/>', 'type="prismatic">\n    <parent link="a1"/>'), "joint 'ja2'.type", "not supported"),
    (_broken('<mass value="6"/>', '<mass value="six"/>'), "link 'a2'.inertial.mass.value", "number"),
    (_broken('<mass value="6"/>', ""), "link 'a2'.inertial.mass", "required"),
    (_broken('ixx="0.04"', 'ixx="-0.04"'), "link 'a2'", "positive definite"),
    (_broken('<axis xyz="0 1 0"/>', '<axis xyz="0 0 0"/>'), "joint 'ja2'.axis.xyz", "zero"),
    (_broken('<parent link="a1"/><child link="a2"/>', '<parent link="a1"/><child link="a9"/>'), "joint 'ja2'.child", "does not define"),
    (_broken('<child link="b1"/>', '<child link="a2"/>'), "joint 'jb1'.child", "already has a parent"),
    (_broken('<origin xyz="0.5 0 0"/>', '<origin xyz="0.5 0"/>'), "joint 'ja2'.origin.xyz", "3 numbers"),
    (_broken("<robot name", '<!DOCTYPE r [<!ENTITY a "x">]>\n<robot name'), "two_arms.urdf", "document type"),
    (_broken("</robot>", "<joint"), "two_arms.urdf", "well-formed"),
    (_broken('<inertial><origin xyz="0.3 0 0"/><mass value="6"/>\n    <inertia ixx="0.04" ixy="0" ixz="0" iyy="0.18" iyz="0" izz="0.18"/></inertial>', ""),
     "link 'a2'", "no mass"),
    (_broken('<joint name="ja2" type="continuous">', '<joint name="ja2" type="continuous"><mimic joint="ja1"/>'), "joint 'ja2'.mimic", "not supported"),
])
def test_urdf_errors_name_the_element_and_the_reason(tmp_path, text, field, reason):
    with pytest.raises(ScenarioError) as info:
        load_urdf(write(tmp_path, "two_arms.urdf", text))
    assert field in info.value.field and reason in info.value.reason, (info.value.field, info.value.reason)


def test_urdf_tips_must_be_separate_chains(tmp_path):
    path = write(tmp_path, "two_arms.urdf", URDF)
    with pytest.raises(ScenarioError, match="shares joint 'ja2' with tip 'a2'"):
        load_urdf(path, tips=["a2", "tool_a"])
    with pytest.raises(ScenarioError, match="on no chain"):
        load_urdf(path, tips=["tool_a"])
    with pytest.raises(ScenarioError, match="does not define"):
        load_urdf(path, tips=["tool_z"])


def _toml(old: str, new: str) -> str:
    assert old in TOML
    return TOML.replace(old, new, 1)


@pytest.mark.parametrize("text, field, reason", [
    (_toml("mass = 8.0", "mass = -8.0"), "robot.arms[0].links[0].mass", "positive"),
    (_toml("[0.0, 0.0, 0.02]]", "[0.0, 0.0, 0.5]]"), "robot.arms[1].links[0].inertia", "triangle inequality"),
    (_toml("inertia = [[60.0, 0.0, 0.0]", "inertia = [[60.0, 1.0, 0.0]"), "robot.base.inertia", "symmetric"),
    (_toml("mount_angle_deg = 90.0", "mount_angle_deg = 90.0\nmount_quaternion = [0.0, 0.0, 0.0, 1.0]"),
     "robot.arms[0].mount_axis", "not both"),
    (_toml("[0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]", "[0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]"), "robot.arms[1].mount_rotation", "reflection"),
    (_toml("axis = [1.0, 0.0, 0.0]", "axis = [0.0, 0.0, 0.0]"), "robot.arms[1].links[0].axis", "nonzero"),
    (_toml("com = [0.3, 0.0, 0.0]", "com = [0.3, 0.0]"), "robot.arms[0].links[1].com", "3 numbers"),
    (_toml("tip = [0.0, 0.0, 0.0]", "tip = [0.0, 0.0, 0.0]\nlength = 1.0"), "robot.arms[1].length", "unknown key"),
    (_toml('kind = "spatial"', 'kind = "spatial"\nurdf = "x.urdf"'), "robot", "exactly one"),
    (_toml('kind = "spatial"', 'kind = "curved"'), "robot.kind", "must be one of"),
])
def test_toml_errors_name_the_field_and_the_reason(tmp_path, text, field, reason):
    with pytest.raises(ScenarioError) as info:
        load_robot(write(tmp_path, "robot.toml", text))
    assert info.value.field == field and reason in info.value.reason, (info.value.field, info.value.reason)


def test_a_spatial_scenario_is_refused_by_the_planar_pipeline(tmp_path):
    path = write(tmp_path, "s.toml", TOML + '[start]\njoints = [0.0, 0.0, 0.0]\n[[segments]]\nlevel = "joint"\nduration = 1.0\nindependent = ["phi1"]\n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.field == "robot.kind" and "planner" in info.value.reason
