"""A tumbling object: a torque-free rigid body with grapple points fixed on it.

The body's CoM moves at a constant velocity; its attitude follows Euler's equations

    I omegadot_b = -omega_b x (I omega_b),    quatdot = 1/2 quat (x) [omega_b; 0],

with omega_b the angular velocity in the body frame and ``quat`` (``[x, y, z, w]``,
``rlplan.rotations``) the attitude. About a non-principal axis omega_b wanders around the body
(nutation) while the body turns about the fixed world angular momentum L = R I omega_b
(precession). Kinetic energy and L are the invariants; they are not imposed, so they check
the integration.

Integration: Dormand-Prince 5(4) steps (``rlplan.integration``, the planners' integrator) of
at most ``max_angle`` radians of rotation each, from t = 0 to the horizon, once; the state at
any time is one shorter step from the last step before it, so it is as accurate as the steps
themselves. With the default 0.005 rad per step a step's error estimate is ~1e-17 and energy
and L hold to a few 1e-15 relative over a 120 s capture (measured in tests/test_tumbling.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .cache import built_once
from .integration import DOPRI5, chunk, rk_step
from .robot import _finite, _positive, _require
from .rotations import normalized, quaternion_rate_body, rotation_matrix
from .spatial_robot import IDENTITY, Matrix3, Vector3, check_inertia, check_rotation, check_size, check_vector3, inertia_entries

#: steps per integration chunk
STEPS = 200


@dataclass(frozen=True)
class GrapplePoint:
    """A frame fixed on the object: origin (m) and axes, both in the object's body frame
    (origin at its CoM)."""

    name: str
    position: Vector3
    rotation: Matrix3 = IDENTITY

    def __post_init__(self) -> None:
        _require(isinstance(self.name, str) and self.name != "", "name", "must be a non-empty string")
        check_vector3(self.position, "position")
        check_rotation(self.rotation, "rotation")


@dataclass(frozen=True)
class TumblingObject:
    """A free rigid body: its inertia and initial state, and the grapple points on it.

    mass : kg (for capture dynamics; the free motion does not depend on it)
    inertia : kg m^2, 3 x 3 about the CoM, body frame
    omega : rad/s, angular velocity at t = 0 in the body frame
    attitude : quaternion [x, y, z, w] at t = 0 (normalized)
    center : m, the CoM at t = 0, world frame
    velocity : m/s, the CoM's constant velocity, world frame
    size : m, the edge lengths of the box it occupies along its body axes, centred on its CoM
        (None: no shape, nothing to collide with)
    """

    mass: float
    inertia: Matrix3
    omega: Vector3
    grapple: tuple[GrapplePoint, ...]
    attitude: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    center: Vector3 = (0.0, 0.0, 0.0)
    velocity: Vector3 = (0.0, 0.0, 0.0)
    size: Vector3 | None = None

    def __post_init__(self) -> None:
        _positive(self.mass, "mass")
        check_size(self.size, "size")
        check_inertia(self.inertia, "inertia")
        for name in ("omega", "center", "velocity"):
            check_vector3(getattr(self, name), name)
        _require(len(self.attitude) == 4, "attitude", f"must be a quaternion [x, y, z, w], got {self.attitude!r}")
        for i, x in enumerate(self.attitude):
            _finite(x, f"attitude[{i}]")
        _require(np.linalg.norm(self.attitude) > 1e-12, "attitude", "must not be zero")
        _require(len(self.grapple) >= 1, "grapple", "needs at least one grapple point")

    @property
    def L_world(self) -> np.ndarray:
        """The angular momentum about the CoM in the world frame (constant)."""
        return rotation(np.array(self.attitude)) @ np.array(self.inertia) @ np.array(self.omega)


@built_once(maxsize=1)
def _rotation_function() -> ca.Function:
    quat = ca.SX.sym("quat", 4)
    return ca.Function("rotation", [quat], [ca.vec(rotation_matrix(quat))], ["quat"], ["R"])


def rotation(quat: np.ndarray) -> np.ndarray:
    """R(quat) (3, 3); for quaternions (K, 4), the rotations (K, 3, 3)."""
    quat = np.asarray(quat, dtype=float)
    if quat.ndim == 1:
        return np.asarray(_rotation_function()(quat), dtype=float).reshape(3, 3, order="F")
    columns = np.asarray(_rotation_function().map(len(quat))(quat.T), dtype=float)  # (9, K)
    return columns.T.reshape(-1, 3, 3).transpose(0, 2, 1)  # each column holds R column by column


@built_once(maxsize=1)
def _step() -> tuple[ca.Function, ca.Function, ca.Function]:
    """(rate, one DOPRI5 step, a chunk of STEPS steps) of y = [quat; omega_b], C = inertia entries."""
    y = ca.SX.sym("y", 7)
    w = ca.SX.sym("w", 0)
    C = ca.SX.sym("C", 6)
    xx, yy, zz, xy, xz, yz = (C[i] for i in range(6))
    I = ca.vertcat(ca.horzcat(xx, xy, xz), ca.horzcat(xy, yy, yz), ca.horzcat(xz, yz, zz))
    quat, omega = y[0:4], y[4:7]
    omega_dot = ca.solve(I, -ca.cross(omega, I @ omega))  # Euler's equations, torque free
    rate = ca.Function("tumbling_rate", [y, w, C], [ca.vertcat(quaternion_rate_body(quat, omega), omega_dot), ca.SX(0, 1)],
                       ["y", "w", "C"], ["ydot", "aux"])
    step = rk_step(DOPRI5, rate, "tumbling_step")
    # the single step is evaluated point by point (the state between steps): as SX it costs
    # microseconds instead of the MX virtual machine's hundreds
    return rate, step.expand(), chunk(step, STEPS, "tumbling_chunk")


@dataclass(frozen=True)
class Tumbling:
    """The object's attitude motion over [0, horizon], sampled at the integration steps."""

    object: TumblingObject
    times: np.ndarray = field(repr=False)  # (K,)
    states: np.ndarray = field(repr=False)  # (K, 7): quat, omega_b
    rates: np.ndarray = field(repr=False)  # (K, 7): d/dt of the states (carried into the next step)
    error: float  # largest error estimate of a step

    @property
    def horizon(self) -> float:
        return float(self.times[-1])

    def state(self, t: float) -> np.ndarray:
        """[quat (normalized); omega_b] at time t (0 <= t <= horizon)."""
        if not 0.0 <= t <= self.horizon * (1 + 1e-15):
            raise ValueError(f"t = {t!r} is outside the integrated horizon [0, {self.horizon!r}]")
        k = min(int(np.searchsorted(self.times, t, side="right")) - 1, len(self.times) - 1)
        y = self.states[k]
        dt = t - self.times[k]
        if dt > 0.0:
            _, step, _ = _step()
            W = np.zeros((0, DOPRI5.stages - 1))
            y = np.asarray(step(y, self.rates[k], W, _inertia_entries(self.object), dt)[0], dtype=float).ravel()
        return np.concatenate([y[0:4] / np.linalg.norm(y[0:4]), y[4:7]])

    def rotation(self, t: float) -> np.ndarray:
        """R(t): the body frame's axes in the world frame."""
        return rotation(self.state(t)[0:4])

    def omega_world(self, t: float) -> np.ndarray:
        return self._attitude(t)[1]

    def _attitude(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(R(t), omega in the world frame) from one evaluation of the state."""
        y = self.state(t)
        R = rotation(y[0:4])
        return R, R @ y[4:7]

    def center(self, t: float) -> np.ndarray:
        return np.array(self.object.center) + t * np.array(self.object.velocity)

    def grapple_pose(self, k: int, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(position, rotation) of grapple frame k in the world frame at time t."""
        R, g = self.rotation(t), self.object.grapple[k]
        return self.center(t) + R @ np.array(g.position), R @ np.array(g.rotation)

    def grapple_twist(self, k: int, t: float) -> np.ndarray:
        """(v, omega) of grapple frame k in the world frame: v = v_c + omega x R g."""
        R, omega = self._attitude(t)
        return np.concatenate([np.array(self.object.velocity) + np.cross(omega, R @ np.array(self.object.grapple[k].position)), omega])

    def capture_target(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Every grapple frame's pose in the layout of a spatial x_h (position, rotation column
        by column, 12 per frame) and its twist in the layout of xdot_h (6 per frame)."""
        poses, twists = [], []
        for k in range(len(self.object.grapple)):
            position, R = self.grapple_pose(k, t)
            poses += [position, R.ravel(order="F")]
            twists.append(self.grapple_twist(k, t))
        return np.concatenate(poses), np.concatenate(twists)

    def energy(self) -> np.ndarray:
        """Kinetic energy 1/2 omega_b^T I omega_b at every step."""
        I, omega = np.array(self.object.inertia), self.states[:, 4:7]
        return 0.5 * np.einsum("ki,ij,kj->k", omega, I, omega)

    def momentum(self) -> np.ndarray:
        """The world angular momentum R I omega_b at every step, (K, 3)."""
        I = np.array(self.object.inertia)
        return np.einsum("kij,jl,kl->ki", rotation(self.states[:, 0:4]), I, self.states[:, 4:7])


def _inertia_entries(obj: TumblingObject) -> np.ndarray:
    return np.array(inertia_entries(obj.inertia))


def tumble(obj: TumblingObject, horizon: float, max_angle: float = 0.005) -> Tumbling:
    """Integrate the object's attitude over [0, horizon] s, steps of at most ``max_angle`` rad."""
    _positive(horizon, "horizon")
    _positive(max_angle, "max_angle")
    # |omega_b| changes under Euler's equations (the energy does not): 2E = omega^T I omega
    # >= I_min |omega|^2 bounds it over the whole motion
    I, omega = np.array(obj.inertia), np.array(obj.omega)
    largest_rate = np.sqrt(omega @ I @ omega / np.linalg.eigvalsh(I)[0])
    steps = max(1, int(np.ceil(horizon * largest_rate / max_angle)))
    h = horizon / steps
    rate, _, run = _step()
    C = _inertia_entries(obj)
    y = np.concatenate([np.asarray(normalized(ca.DM(obj.attitude))).ravel(), obj.omega])
    k1 = np.asarray(rate(y, np.zeros(0), C)[0], dtype=float).ravel()
    states, rates, errors = [y], [k1], []
    for start in range(0, steps, STEPS):
        Y, K, _, E = (np.asarray(x, dtype=float) for x in run(y, k1, np.zeros((0, STEPS)), C, h))
        take = min(STEPS, steps - start)
        states += list(Y[:, :take].T)
        rates += list(K[:, :take].T)
        errors.append(E[0, :take].max())
        y, k1 = Y[:, take - 1], K[:, take - 1]
    times = h * np.arange(steps + 1)
    times[-1] = horizon
    return Tumbling(obj, times, np.array(states), np.array(rates), float(max(errors)))
