"""Clearances along a plan: every link against the object (a disk), the other arms and the base.

A link is the segment between consecutive joints (the last one ends at the end-effector).
Clearances are signed distances in metres: negative means penetration. Contact is reported
where a clearance falls below ``-tolerance``; the end-effectors touching the object at the
grapple points at the capture instant have clearance zero, which is not a collision.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .calls import map_columns

#: a link's first joint sits on the base; its first centimetre is not checked against the base
MOUNT_MARGIN = 0.01


@dataclass(frozen=True)
class Contact:
    """A time span (s) in which ``what`` penetrates (clearance below -tolerance)."""

    what: str
    start: float
    end: float
    depth: float


@dataclass(frozen=True)
class Clearances:
    """t : (M,) s; object : (M, n) per link against the disk; arms : (M,) closest approach of
    links of different arms; base : (M,) links against the base rectangle; all in metres."""

    t: np.ndarray
    object: np.ndarray
    object_per_arm: tuple[np.ndarray, ...]
    arms: np.ndarray
    base: np.ndarray
    contacts: tuple[Contact, ...]

    @property
    def minimum(self) -> float:
        parts = [self.object.min(initial=np.inf), self.arms.min(initial=np.inf), self.base.min(initial=np.inf)]
        return float(min(parts))

    @property
    def collision_free(self) -> bool:
        return not self.contacts

    def describe(self, shown: int = 3) -> str:
        """"collision-free (min clearance ... m)", or the first ``shown`` contacts: what, when
        and how deep."""
        if self.collision_free:
            return f"collision-free (min clearance {self.minimum:.3g} m)"
        spans = "; ".join(f"{x.what} {x.start:.2f}-{x.end:.2f} s, {x.depth * 1e3:.3g} mm deep" for x in self.contacts[:shown])
        more = f"; and {len(self.contacts) - shown} more" if len(self.contacts) > shown else ""
        return f"collides: {spans}{more}"


def point_segment_distance(p, a, b):
    """Distance from points p to segments ab; all (..., 2)."""
    ab = b - a
    t = np.clip(np.einsum("...i,...i", p - a, ab) / np.maximum(np.einsum("...i,...i", ab, ab), 1e-300), 0, 1)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def _cross(u, v):
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def segment_segment_distance(a, b, c, d):
    """Distance between segments ab and cd; zero where they cross. All (..., 2)."""
    d1, d2 = b - a, d - c
    denom = _cross(d1, d2)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = _cross(c - a, d2) / denom
        u = _cross(c - a, d1) / denom
    crossing = (np.abs(denom) > 1e-300) & (s >= 0) & (s <= 1) & (u >= 0) & (u <= 1)
    ends = np.minimum.reduce([
        point_segment_distance(a, c, d), point_segment_distance(b, c, d),
        point_segment_distance(c, a, b), point_segment_distance(d, a, b),
    ])
    return np.where(crossing, 0.0, ends)


def segment_box_clearance(a, b, half):
    """Signed clearance of segments ab from the box |x| <= half[0], |y| <= half[1] (box frame).

    Positive: the distance. Non-positive: the segment reaches into the box; the value is minus
    the depth of its deepest point.
    """
    corners = np.array([[half[0], half[1]], [-half[0], half[1]], [-half[0], -half[1]], [half[0], -half[1]]])
    outside = np.minimum.reduce([segment_segment_distance(a, b, np.broadcast_to(corners[i], a.shape),
                                                          np.broadcast_to(corners[(i + 1) % 4], a.shape)) for i in range(4)])
    depth = _deepest(a, b, half)
    return np.where(depth > 0, -depth, outside)


def _deepest(a, b, half):
    """The largest depth min(half_x - |x|, half_y - |y|) along segments ab, exactly: the depth is
    concave and piecewise linear along a segment, so its largest value is at an end, where x
    or y is zero, or where the two terms are equal (|x| - |y| = half_x - half_y)."""
    d = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        kinks = [-a[..., 0] / d[..., 0], -a[..., 1] / d[..., 1]]
        kinks += [(half[0] - half[1] - sx * a[..., 0] + sy * a[..., 1]) / (sx * d[..., 0] - sy * d[..., 1])
                  for sx in (1.0, -1.0) for sy in (1.0, -1.0)]
    s = np.stack([np.zeros(a.shape[:-1]), np.ones(a.shape[:-1]), *kinks], axis=-1)
    s = np.clip(np.where(np.isfinite(s), s, 0.0), 0.0, 1.0)
    points = a[..., None, :] + s[..., None] * d[..., None, :]
    return np.minimum(half[0] - np.abs(points[..., 0]), half[1] - np.abs(points[..., 1])).max(axis=-1)


def _spans(t: np.ndarray, values: np.ndarray, what: str, tolerance: float) -> list[Contact]:
    inside = values < -tolerance
    out, i = [], 0
    while i < len(t):
        if inside[i]:
            j = i
            while j + 1 < len(t) and inside[j + 1]:
                j += 1
            out.append(Contact(what, float(t[i]), float(t[j]), float(-values[i : j + 1].min())))
            i = j + 1
        else:
            i += 1
    return out


def clearances(plan, scenario, backend=None, tolerance: float = 1e-6) -> Clearances:
    """All clearances along ``plan`` for the robot and object of ``scenario``."""
    from .backend import load_backend

    backend = backend or load_backend(scenario.robot.structure, prefer="casadi")
    p = scenario.robot.parameters()
    columns = sum(n + 1 for n in scenario.robot.structure)
    points = map_columns(backend, "chain_points", plan.q.T, p)[0]  # 2 x (M * columns)
    points = points.reshape(2, len(plan.t), columns).transpose(1, 2, 0)  # (M, columns, 2)
    links, owner, first, c = [], [], [], 0
    for k, n in enumerate(scenario.robot.structure):
        for i in range(n):
            links.append((c + i, c + i + 1))
            owner.append(k)
            first.append(i == 0)
        c += n + 1
    A = np.stack([points[:, i] for i, _ in links], axis=1)  # (M, L, 2)
    B = np.stack([points[:, j] for _, j in links], axis=1)
    contacts: list[Contact] = []
    M = len(plan.t)
    if scenario.object is not None:
        centre = np.asarray(scenario.object.center)
        obj = point_segment_distance(np.broadcast_to(centre, A.shape), A, B) - scenario.object.radius
    else:
        obj = np.full((M, len(links)), np.inf)
    per_arm = tuple(obj[:, [i for i, o in enumerate(owner) if o == k]].min(axis=1) for k in range(len(scenario.robot.arms)))
    for i in range(len(links)):
        contacts += _spans(plan.t, obj[:, i], f"arm{owner[i] + 1} link {i + 1 - owner.index(owner[i])} / object", tolerance)
    pairs = [(i, j) for i in range(len(links)) for j in range(i) if owner[i] != owner[j]]
    arms = np.full(M, np.inf)
    for i, j in pairs:
        d = segment_segment_distance(A[:, i], B[:, i], A[:, j], B[:, j])
        arms = np.minimum(arms, d)
        contacts += _spans(plan.t, d, f"arm{owner[i] + 1} link / arm{owner[j] + 1} link", tolerance)
    # the base rectangle, in the base frame
    c_, s_ = np.cos(plan.q[:, 2]), np.sin(plan.q[:, 2])
    def to_base(P):
        rel = P - plan.q[:, None, 0:2]
        return np.stack([c_[:, None] * rel[..., 0] + s_[:, None] * rel[..., 1], -s_[:, None] * rel[..., 0] + c_[:, None] * rel[..., 1]], axis=-1)
    a_base, b_base = to_base(A), to_base(B)
    length = np.linalg.norm(B - A, axis=-1, keepdims=True)
    shift = np.where(np.array(first)[None, :, None], MOUNT_MARGIN / np.maximum(length, 1e-12), 0.0)
    a_base = a_base + shift * (b_base - a_base)
    half = np.asarray(scenario.robot.base.size) / 2
    base_each = segment_box_clearance(a_base, b_base, half)
    base = base_each.min(axis=1)
    for i in range(len(links)):
        contacts += _spans(plan.t, base_each[:, i], f"arm{owner[i] + 1} link {i + 1 - owner.index(owner[i])} / base", tolerance)
    return Clearances(plan.t, obj, per_arm, arms, base, tuple(contacts))
