"""The shipped spatial scenario (two 7-DOF arms, an object tumbling about a non-principal axis)
and the errors of the spatial scenario reader."""

from __future__ import annotations

import re

import numpy as np
import pytest

from rlplan.backend import load_backend
from rlplan.errors import ScenarioError
from rlplan.scenario import load_robot, load_scenario, load_spatial_scenario
from rlplan.spatial_robot import SpatialStructure
from rlplan.tumbling import tumble


def test_shipped_scenario_is_two_seven_dof_arms_and_a_tumbling_object(shipped):
    assert shipped.robot.structure == SpatialStructure((7, 7))
    assert load_robot("spatial") == shipped.robot
    np.testing.assert_allclose(np.linalg.norm(shipped.q0[3:7]), 1.0, rtol=0, atol=1e-15)
    # the spin axis is at least 20 degrees from every principal axis of the object
    _, axes = np.linalg.eigh(np.array(shipped.object.inertia))
    omega = np.array(shipped.object.omega) / np.linalg.norm(shipped.object.omega)
    assert np.abs(axes.T @ omega).max() < np.cos(np.radians(20.0))


def test_shipped_object_tumbles_with_its_invariants_over_the_capture(shipped):
    motion = tumble(shipped.object, shipped.capture_time)
    energy, L = motion.energy(), motion.momentum()
    assert np.abs(energy / energy[0] - 1).max() <= 1e-12
    assert np.abs(L - L[0]).max() <= 1e-12 * np.linalg.norm(L[0])
    # and at the capture instant every grapple point is within 85 % of its arm's reach, on its
    # arm's side of the base (arm 1 at +y)
    for k, arm in enumerate(shipped.robot.arms):
        position, _ = motion.grapple_pose(k, shipped.capture_time)
        reach = sum(np.linalg.norm(link.offset) for link in arm.links) + np.linalg.norm(arm.tip)
        assert np.linalg.norm(position - np.array(arm.mount)) < 0.85 * reach
        assert np.sign(position[1]) == np.sign(arm.mount[1])


def test_shipped_robot_can_move_reactionlessly_at_the_start(shipped):
    """At q0 Htilde_bm (3 x 14) has full rank: 11 joint rates are free for reactionless motion."""
    b = load_backend(shipped.robot.structure, prefer="casadi")
    Ht = np.asarray(b["reaction_rows"](q=shipped.q0, p=shipped.robot.parameters())["Htilde_bm"])
    assert Ht.shape == (3, 14)
    singular = np.linalg.svd(Ht, compute_uv=False)
    assert singular.min() > 1e-3 * singular.max()


def _edited(tmp_path, old: str, new: str):
    from importlib import resources

    text = resources.files("rlplan.data").joinpath("spatial.toml").read_text()
    assert old in text
    path = tmp_path / "s.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize("old, new, field, reason", [
    ('kind = "tumbling"', 'kind = "spinning"', "object.kind", "must be one of"),
    ("omega_deg = [1.2, -0.9, 1.7]", "omega_deg = [1.2, -0.9, 1.7]\nomega = [0.0, 0.0, 0.1]", "object.omega", "exactly one"),
    ("mass = 600.0", "mass = -600.0", "object.mass", "positive"),
    ('  { name = "g2"', '  { name = "g3", position = [0.0, 0.0, 0.0] },\n  { name = "g2"', "object.grapple", "one grapple frame per arm"),
    ("position = [0.0, 0.35, -0.3] }", "position = [0.0, 0.35, -0.3], frame_axis = [1.0, 0.0, 0.0], frame_angle_deg = 90.0, "
     "frame_quaternion = [0.0, 0.0, 0.0, 1.0] }", "object.grapple[1].frame_axis", "not both"),
    ("size = [1.2, 0.8, 0.6]", "size = [1.2, 0.0, 0.6]", "object.size[1]", "positive"),
    ('{ name = "g1", position = [0.0, -0.35, -0.3] }', '{ name = "g1", position = [0.0, -0.35, -0.2] }',
     "object.grapple[0].position", "inside the object's box"),
    ('{ name = "g2", position = [0.0, 0.35, -0.3] }', '{ name = "g2", position = [0.0, -0.35, -0.3] }',
     "object.grapple[1].position", "another arm's grapple position"),
    ("size = [2.0, 2.0, 2.0]", "size = [2.0, 2.0]", "robot.base.size", "3"),
    ("joints = [0.0, 0.5,", "joints = [0.5,", "start.joints", "14 numbers"),
    ("capture_time = 60.0", "capture_time = 0.0", "capture_time", "positive"),
    ("base_quaternion = [0.0, 0.0, 0.0, 1.0]", "base_quaternion = [0.0, 0.0, 0.0, 0.0]", "start.base_quaternion", "zero"),
])
def test_spatial_scenario_errors_name_the_field(tmp_path, old, new, field, reason):
    with pytest.raises(ScenarioError) as info:
        load_spatial_scenario(_edited(tmp_path, old, new))
    assert info.value.field == field and reason in info.value.reason, (info.value.field, info.value.reason)


def test_a_grapple_point_out_of_reach_at_the_capture_time_is_refused_when_read():
    """The base moves reactionlessly but keeps the centre of mass: a grapple point farther from
    its arm's mount than the arm's reach and the base's largest travel cannot be captured
    (before, one 50 m away passed ``check`` and the capture refused it after 8 s). The shipped
    object, 2 m out, is within reach; 3 m out, or drifting 6 m by the capture time, it is not."""
    load_spatial_scenario("spatial")
    for override in ("object.center=[50.0, 0.0, 0.0]", "object.center=[3.0, 0.0, 0.0]", "object.velocity=[0.0, 0.1, 0.0]"):
        with pytest.raises(ScenarioError) as info:
            load_spatial_scenario("spatial", overrides=(override,))
        assert info.value.field == "object.grapple[0].position", info.value
        nearest, reach, travel = (float(re.search(pattern, info.value.reason).group(1))
                                  for pattern in (r"at least ([\d.]+) m", r"reach \(([\d.]+) m\)", r"travel \(([\d.]+) m\)"))
        assert "beyond the arm's reach" in info.value.reason and nearest > reach + travel and reach == pytest.approx(1.55, abs=0.005)


def test_the_planar_pipeline_refuses_the_shipped_spatial_scenario_by_its_kind():
    from importlib import resources

    with pytest.raises(ScenarioError) as info:
        load_scenario(str(resources.files("rlplan.data").joinpath("spatial.toml")))
    assert info.value.field == "robot.kind" and "load_spatial_scenario" in info.value.reason


def test_codegen_from_the_command_line_builds_a_spatial_robot(tmp_path, cache_dir, capsys):
    """``rlplan codegen --scenario FILE`` takes the structure from a spatial robot's file."""
    from rlplan.cli import main

    path = tmp_path / "one_link.toml"
    path.write_text('[robot]\nkind = "spatial"\n[robot.base]\nmass = 100.0\n'
                    'inertia = [[10.0, 0.0, 0.0], [0.0, 12.0, 0.0], [0.0, 0.0, 14.0]]\n'
                    '[[robot.arms]]\nmount = [0.5, 0.0, 0.0]\ntip = [0.0, 0.0, 0.4]\n'
                    'links = [{ offset = [0.0, 0.0, 0.0], axis = [0.0, 1.0, 0.0], mass = 5.0, com = [0.0, 0.0, 0.2], '
                    'inertia = [[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.01]] }]\n')
    assert main(["codegen", "--scenario", str(path), "--out", str(cache_dir)]) == 0
    out = capsys.readouterr().out
    assert "SpatialStructure(links=(1,))" in out and "s3_a1-" in out


def test_the_degree_of_redundancy_of_a_spatial_robot_is_explicit():
    """Three reactionless rows: at most n - 3 joints (N - 3 task coordinates) can be prescribed."""
    from rlplan.coordinates import coordinate_names, mask_of

    structure = SpatialStructure((7, 7))
    assert coordinate_names("task", structure)[:6] == ("ee1.x", "ee1.y", "ee1.z", "ee1.rx", "ee1.ry", "ee1.rz")
    joints = coordinate_names("joint", structure)
    assert mask_of("joint", structure, joints[:11], "segments[0].independent").sum() == 11
    with pytest.raises(ScenarioError) as info:
        mask_of("joint", structure, joints[:12], "segments[0].independent")
    assert info.value.field == "segments[0].independent" and "3 row(s)" in info.value.reason and "at most 11" in info.value.reason
