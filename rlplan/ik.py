"""Inverse kinematics of one planar arm for a start pose, with an explicit branch."""

from __future__ import annotations

import math

import numpy as np

from .errors import ScenarioError
from .robot import Arm

BRANCHES = ("positive", "negative")


def arm_ik(arm: Arm, base_pose: tuple[float, float, float], target: tuple[float, ...], branch: str, field: str) -> np.ndarray:
    """Joint angles of ``arm`` putting its end-effector at ``target``.

    Three links: target (x, y, theta), the pose. Two links: target (x, y). ``branch`` is the
    sign of the elbow angle (the second joint): "positive" or "negative". Raises a
    ScenarioError naming ``field`` when the pose is out of reach or the branch is not one of
    the two.
    """
    if branch not in BRANCHES:
        raise ScenarioError(f"{field}.branch", f"must be one of {BRANCHES}, got {branch!r}")
    count = len(arm.links)
    if count not in (2, 3) or len(target) != count:
        raise ScenarioError(field, f"IK needs an arm of 2 links with (x, y) or 3 links with (x, y, theta); "
                                   f"this arm has {count} links and the target has {len(target)} values: give joint angles")
    xb, yb, thb = base_pose
    c, s = math.cos(thb), math.sin(thb)
    mx = xb + c * arm.mount[0] - s * arm.mount[1]
    my = yb + s * arm.mount[0] + c * arm.mount[1]
    x, y = target[0] - mx, target[1] - my
    if count == 3:
        l3 = arm.links[2].length
        x -= l3 * math.cos(target[2])
        y -= l3 * math.sin(target[2])
    l1, l2 = arm.links[0].length, arm.links[1].length
    r2 = x * x + y * y
    cos_elbow = (r2 - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    if not -1.0 <= cos_elbow <= 1.0:
        reach = "beyond" if cos_elbow > 1 else "inside"
        raise ScenarioError(field, f"unreachable: the wrist point is {math.sqrt(r2):.4g} m from the mount, {reach} "
                                   f"the reach [{abs(l1 - l2):.4g}, {l1 + l2:.4g}] m of links 1-2")
    elbow = math.acos(cos_elbow) * (1 if branch == "positive" else -1)
    # the shoulder's absolute angle is kept in (-pi, pi] and the last joint takes the rest, so
    # the end-effector angle equals the target exactly (not modulo 2 pi): the task planner
    # prescribes theta, and an offset of 2 pi would turn the hand once around
    shoulder_abs = math.atan2(y, x) - math.atan2(l2 * math.sin(elbow), l1 + l2 * math.cos(elbow))
    shoulder_abs = math.atan2(math.sin(shoulder_abs), math.cos(shoulder_abs))
    phi1 = shoulder_abs - thb - arm.mount_angle
    angles = [phi1, elbow]
    if count == 3:
        angles.append(target[2] - thb - arm.mount_angle - phi1 - elbow)
    return np.array(angles)
