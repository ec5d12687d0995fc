r"""The symbolic floating-base model (CasADi SX), derived once per robot structure.

Every quantity is a ``casadi.Function`` of the configuration ``q``, the velocity ``v`` and the
robot parameters ``p`` (``Robot.parameters()``). The structure's type chooses the kinematics
(``kinematics_of``): a tuple of link counts is a planar robot (``rlplan.planar``), a
``SpatialStructure`` a spatial one (``rlplan.spatial``); everything below is derived from
either by the same code. Symbol table (planar sizes; k arms, n joints, N = 3k task
coordinates; in 3-D the base blocks are 6 x 6, Htilde_bm has 3 rows, N = 6k and x_h holds 12
entries per arm, see ``rlplan.spatial``):

==================  =====================  ==========  ==================================================  ========
paper               code                   shape       meaning                                             equation
==================  =====================  ==========  ==================================================  ========
H                   ``H``                  (3+n, 3+n)  system mass matrix                                  1
H_b                 ``H_b``                (3, 3)      base inertia block                                  1
H_bm                ``H_bm``               (3, n)      base-manipulator coupling inertia                   1, 2a
H_m                 ``H_m``                (n, n)      manipulator inertia block                           1, 2a
c_b                 ``c_b``                (3,)        base velocity-dependent terms                       1
c_m                 ``c_m``                (n,)        manipulator velocity-dependent terms                1
J_b                 ``J_b``                (N, 3)      end-effector twists from the base twist             1, 2a
J_m                 ``J_m``                (N, n)      end-effector twists from the joint rates            1, 2a
J_g                 ``J_g``                (N, n)      generalized Jacobian, J_m - J_b H_b^-1 H_bm         5, 6, 8
\tilde H_bm         ``Htilde_bm``          (1, n)      reaction-null-space rows                            3b, 4
\tilde H_bh         ``Htilde_bh``          (1, N)      task-level reactionless rows, Htilde_bm J_g^-1      7, 8
S                   ``S``                  scalar      singularity index sqrt(det(A A^T))                  14
x_h                 ``x_h``                (N,)        end-effector poses (x, y, theta) per arm            --
\dot x_h            ``xdot_h``             (N,)        end-effector twists                                 5, 6
\dot\xi             ``xi_dot``             (N,)|(n,)   null-space velocity                                 9, 15, 17
==================  =====================  ==========  ==================================================  ========

``SYMBOLS`` holds this table as data; a test checks it against the exported functions.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType

import casadi as ca
import numpy as np

from . import planar, spatial
from .cache import built_once
from .errors import ScenarioError
from .spatial_robot import SpatialStructure

#: (paper symbol, code name, function that outputs it, equation)
SYMBOLS = (
    ("H", "H", "inertia", "1"),
    ("H_b", "H_b", "inertia", "1"),
    ("H_bm", "H_bm", "inertia", "1, 2a"),
    ("H_m", "H_m", "inertia", "1, 2a"),
    ("c_b", "c_b", "velocity_terms", "1"),
    ("c_m", "c_m", "velocity_terms", "1"),
    ("J_b", "J_b", "jacobians", "1, 2a"),
    ("J_m", "J_m", "jacobians", "1, 2a"),
    ("J_g", "J_g", "jacobians", "5, 6, 8"),
    (r"\tilde H_bm", "Htilde_bm", "reaction_rows", "3b, 4"),
    (r"\tilde H_bh", "Htilde_bh", "reaction_rows", "7, 8"),
    ("x_h", "x_h", "ee_pose", "--"),
)


def kinematics_of(structure: tuple[int, ...] | SpatialStructure) -> ModuleType:
    """The kinematics module of a structure: ``spatial`` for a SpatialStructure, else ``planar``."""
    return spatial if isinstance(structure, SpatialStructure) else planar


def arm_links(structure: tuple[int, ...] | SpatialStructure) -> tuple[int, ...]:
    """Links per arm, in the plane or in 3-D."""
    return tuple(int(n) for n in structure)


def checked_parameters(structure: tuple[int, ...] | SpatialStructure, p, where: str = "p") -> np.ndarray:
    """``p`` as floats once it has the structure's length and finite entries; ScenarioError
    naming ``where`` otherwise (not a shape error from inside CasADi, nor a NaN that surfaces
    later as a 'singular' plan)."""
    expected = kinematics_of(structure).n_parameters(structure)
    try:
        values = np.asarray(p, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(where, f"must be {expected} numbers (Robot.parameters()), got {type(p).__name__}") from None
    if values.ndim == 2 and min(values.shape) == 1:  # a column or a row
        values = values.ravel()
    if values.shape != (expected,):
        raise ScenarioError(where, f"must hold the {expected} parameters of a robot with arms of {tuple(structure)} links "
                                   f"(Robot.parameters()), got shape {np.shape(p)}: are the model functions (the "
                                   "backend) made for this robot's structure?")
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise ScenarioError(where, f"entry {bad[0]} is {values[bad[0]]} (entries must be finite; Robot.parameter_names() names them)")
    return values


def structure_tag(structure: tuple[int, ...] | SpatialStructure) -> str:
    """A C-identifier-safe name of a structure, e.g. (3, 3) -> 'p2_a3_3', spatial (7, 7) -> 's3_a7_7'."""
    return f"{kinematics_of(structure).TAG_PREFIX}_a" + "_".join(str(n) for n in structure)


@dataclass(frozen=True)
class Symbols:
    q: ca.SX
    v: ca.SX
    p: ca.SX


def make_symbols(structure: tuple[int, ...] | SpatialStructure) -> Symbols:
    kin, n = kinematics_of(structure), sum(structure)
    return Symbols(
        q=ca.SX.sym("q", kin.BASE_CONFIGURATION_DOF + n),
        v=ca.SX.sym("v", kin.BASE_DOF + n),
        p=ca.SX.sym("p", kin.n_parameters(structure)),
    )


def _is_tensor(inertia: ca.SX) -> bool:
    """A spatial body's inertia is a 3 x 3 tensor; a planar one's the scalar I_zz."""
    return inertia.shape != (1, 1)


def mass_matrix(q: ca.SX, p: ca.SX, structure: tuple[int, ...] | SpatialStructure) -> ca.SX:
    """H (eq 1): sum over bodies of m J_v^T J_v + J_omega^T I J_omega (I a scalar in the plane)."""
    kin = kinematics_of(structure)
    H = 0
    for body in kin.bodies(q, p, structure):
        J_v, J_w = kin.body_jacobians(body, q)
        rotational = J_w.T @ (body.inertia @ J_w) if _is_tensor(body.inertia) else body.inertia * (J_w.T @ J_w)
        H += body.mass * (J_v.T @ J_v) + rotational
    return H


def split_base(M: ca.SX, kin: ModuleType) -> tuple[ca.SX, ca.SX, ca.SX]:
    """(H_b, H_bm, H_m) blocks of the mass matrix (eq 1); ``kin`` the structure's kinematics."""
    b = kin.BASE_DOF
    return M[:b, :b], M[:b, b:], M[b:, b:]


def velocity_terms(q: ca.SX, v: ca.SX, p: ca.SX, structure: tuple[int, ...] | SpatialStructure) -> ca.SX:
    """c(q, v) (eq 1): sum over bodies of m J_v^T (Jdot_v v) + J_omega^T (I Jdot_omega v + omega x I omega).

    The Newton-Euler equations of each body projected on v. Jdot v is a directional derivative
    along qdot (six times fewer instructions than differentiating H). In the plane a body's
    angular velocity is a sum of rates, so Jdot_omega = 0 and omega x I omega = 0: no
    gyroscopic term, and the planar graph has none.
    """
    kin = kinematics_of(structure)
    qdot = kin.configuration_rate(q, v)
    c = 0
    for body in kin.bodies(q, p, structure):
        J_v, J_w = kin.body_jacobians(body, q)
        c += body.mass * (J_v.T @ ca.jtimes(J_v @ v, q, qdot))
        if _is_tensor(body.inertia):
            omega = J_w @ v
            c += J_w.T @ (body.inertia @ ca.jtimes(omega, q, qdot) + ca.cross(omega, body.inertia @ omega))
    return c


def generalized_jacobian(H: ca.SX, J: ca.SX, kin: ModuleType) -> ca.SX:
    """J_g = J_m - J_b H_b^-1 H_bm (eq 5, 6, 8), with the coupling blocks' minus sign (NOTES)."""
    H_b, H_bm, _ = split_base(H, kin)
    b = kin.BASE_DOF
    J_b, J_m = J[:, :b], J[:, b:]
    return J_m - J_b @ ca.solve(H_b, H_bm)


@dataclass(frozen=True)
class BaseElimination:
    """H_b v_b + H_bm phi_dot = 0 solved by blocks (eq 3b): the base's linear rows first.

    ``Htilde_bm`` = H_bmomega - H_bc V (the reaction rows); ``V`` = H_bv^-1 H_bmv and ``W`` =
    H_bv^-1 H_bvomega (the base's velocity per joint rate and per base rotation);
    ``Itilde_b`` = H_bomega - H_bc W (the inertia the base's rotation meets: in 3-D the
    system's, about its CoM).
    """

    Htilde_bm: ca.SX
    V: ca.SX
    W: ca.SX
    Itilde_b: ca.SX


def base_elimination(H: ca.SX, kin: ModuleType) -> BaseElimination:
    """``BaseElimination`` from the blocks of H."""
    H_b, H_bm, _ = split_base(H, kin)
    lin = kin.LINEAR_DIM
    H_bv, H_bc = H_b[:lin, :lin], H_b[lin:, :lin]
    V, W = ca.solve(H_bv, H_bm[:lin, :]), ca.solve(H_bv, H_b[:lin, lin:])
    return BaseElimination(H_bm[lin:, :] - H_bc @ V, V, W, H_b[lin:, lin:] - H_bc @ W)


def base_twist(e: BaseElimination, phi_dot: ca.SX) -> ca.SX:
    """The base twist of zero momentum, H_b v_b + H_bm phi_dot = 0 (eq 1), by blocks:
    omega_b = -Itilde_b^-1 Htilde_bm phi_dot (zero on reactionless motion), v_b = -V phi_dot - W omega_b."""
    omega_b = -ca.solve(e.Itilde_b, e.Htilde_bm @ phi_dot)
    return ca.vertcat(-(e.V @ phi_dot) - e.W @ omega_b, omega_b)


def reaction_rows(H: ca.SX, kin: ModuleType) -> ca.SX:
    """Htilde_bm = H_bmomega - H_bc H_bv^-1 H_bmv (eq 3b, read as in NOTES)."""
    return base_elimination(H, kin).Htilde_bm


def task_rows(Htilde_bm: ca.SX, J_g: ca.SX, qr: tuple[ca.SX, ca.SX] | None = None) -> ca.SX:
    """Htilde_bh = Htilde_bm J_g^-1 (eq 8); least squares when J_g has more rows than columns.

    ``qr``: a QR factorisation (Q, R) of a square J_g to reuse: J_g^-T = Q R^-T, a triangular
    solve instead of a second factorisation.
    """
    rows, cols = J_g.shape
    if rows == cols:
        if qr is not None:
            Q, R = qr
            return (Q @ ca.solve(R.T, Htilde_bm.T)).T
        return ca.solve(J_g.T, Htilde_bm.T).T
    if rows > cols:
        # J_g^+ = (J_g^T J_g)^-1 J_g^T; Htilde_bh J_g = Htilde_bm still holds with full column rank
        return ca.solve(J_g.T @ J_g, Htilde_bm.T).T @ J_g.T
    raise ValueError("the task-level rows need J_g with at least as many rows as joints")


def singularity_index(A: ca.SX) -> ca.SX:
    """S = sqrt(det(A A^T)) (eq 14), of the short side's Gram matrix; for square A, |det A|.

    A tall A (more rows than columns) uses A^T A: A A^T would be rank-deficient, always 0.
    Beyond 3 x 3 a symbolic determinant grows factorially, so S is the product of |R_ii| of
    a QR factorisation instead (the same value: det(A^T A) = det(R)^2).
    """
    tall = A.shape[0] > A.shape[1]
    M = A if tall else A.T
    if M.shape[1] <= 3:
        return ca.sqrt(ca.fmax(ca.det(M.T @ M), 0))
    _, R = ca.qr(M)
    diagonal = ca.diag(R)
    S = 1
    for i in range(diagonal.numel()):
        S = S * ca.fabs(diagonal[i])
    return S


def abs_det_from_qr(R: ca.SX) -> ca.SX:
    """|det A| = prod |R_ii| of A = QR: S (eq 14) of a square matrix already factorised."""
    S = 1
    for i in range(R.shape[0]):
        S = S * ca.fabs(R[i, i])
    return S


def partitioned_rates(A: ca.SX, mask: ca.SX, u: ca.SX, xi_dot: ca.SX, rows: ca.SX | None = None) -> tuple[ca.SX, ca.SX]:
    """Rates that satisfy A xdot = 0 with the independent entries prescribed (eq 10, 11, 15, 16, 17).

    ``mask`` is 1 at independent coordinates (taking ``u``), 0 at dependent ones, which are
    xdot^d = -(A^d)^+ A^i xdot^i + (E - (A^d)^+ A^d) xi_dot^d. The masked matrix
    A_d = A diag(1 - mask) has zero columns at the independent coordinates, so its
    pseudo-inverse A_d^T (A_d A_d^T)^-1 is (A^d)^+ padded with zero rows, and one generated
    function serves every partition. ``rows``, if given, is 1 at the rows of A to hold and 0 at
    rows to drop (identically zero ones: a planar robot has no out-of-plane reaction); the
    dropped rows are zeroed and the Gram matrix padded with 1 there, which leaves S that of the
    rows held. Returns (xdot, S(A^d)).
    """
    dependent = 1 - mask
    if rows is not None:
        A = ca.diag(rows) @ A
    A_d = A @ ca.diag(dependent)
    gram = A_d @ A_d.T
    if rows is not None:
        padding = ca.diag(1 - rows)
        gram = gram + padding
        A_d_padded = ca.horzcat(A_d, padding)
    else:
        A_d_padded = A_d
    x_i = mask * u
    z = dependent * xi_dot
    x_d = -A_d.T @ ca.solve(gram, A @ x_i)
    x_null = z - A_d.T @ ca.solve(gram, A_d @ z)
    return x_i + x_d + x_null, singularity_index(A_d_padded)


def reactionless_jacobian(J: ca.SX, V: ca.SX, kin: ModuleType) -> ca.SX:
    """J_r = J_m - J_bv V, V = H_bv^-1 H_bmv: J_g on reactionless motion (eq 5, 6, 8, omega_b = 0).

    With Htilde_bm phi_dot = 0 the base does not turn, and zero linear momentum leaves it the
    velocity -V phi_dot, so J_g phi_dot = J_r phi_dot. In full, J_g = J_r - X Htilde_bm
    (X = (J_bw - J_bv H_bv^-1 H_bvw) (H_bw - H_bc H_bv^-1 H_bvw)^-1, the block elimination of
    H_b): [J_g^i; Htilde_bm] is a unit block-triangular matrix times [J_r^i; Htilde_bm], so the
    two have the same solutions and the same S, and J_r needs no solve with H_b. With reactionless
    rows dropped (``rows``) this holds to the size of the dropped rows, which the planners keep
    below 1e-12 of the others at a segment's start (``rlplan.planner.held_rows``).
    """
    return J[:, kin.BASE_DOF:] - J[:, :kin.LINEAR_DIM] @ V


def reactionless_task_rates(J_r: ca.SX, Htilde_bm: ca.SX, mask: ca.SX, u: ca.SX,
                            xi_dot: ca.SX, rows: ca.SX | None = None) -> tuple[ca.SX, ca.SX]:
    """Joint rates that give the prescribed end-effector twist coordinates and no base rotation
    (eq 7, 15 for arms of any redundancy): A phi_dot = [0; u^i] with A = [Htilde_bm; J_g^i].

    ``J_r`` is J_g or ``reactionless_jacobian`` (the same solutions and S, fewer operations).
    ``mask`` is 1 at the prescribed twist coordinates (taking ``u``). Of the solutions, the one
    nearest ``xi_dot`` (a joint-space velocity): phi_dot = A^+ [0; u^i] + (E - A^+ A) xi_dot, the
    null-space term being the self-motion the prescription leaves (n - m - rows degrees).
    ``rows`` as in ``partitioned_rates``: reactionless rows to drop. One generated function
    serves every partition: modified Gram-Schmidt on A's rows, A^T = Q R, with a row not
    prescribed (or dropped) zero, so that its q is zero and its R_jj is set to 1; then
    A^+ b = Q R^-T b and A^+ A = Q Q^T. The rows of Htilde_bm come first, so that their q span
    its row space, and a last projection on their complement keeps the motion reactionless to
    rounding whatever A's conditioning near a singularity. Returns (phi_dot,
    S = sqrt(det(A^i A^iT)) = prod R_jj, eq 14); with more rows held and prescribed than
    joints, A^i has no full row rank and S vanishes (to rounding), which the planners stop on.
    """
    k = Htilde_bm.shape[0]
    held = ca.SX.ones(k) if rows is None else rows
    columns = [held[i] * Htilde_bm[i, :].T for i in range(k)] + [mask[i] * J_r[i, :].T for i in range(J_r.shape[0])]
    taken = ca.vertcat(held, mask)
    b = ca.vertcat(ca.SX.zeros(k), mask * u)
    q, y, S = [], [], 1
    for j, a in enumerate(columns):
        # a's component orthogonal to the earlier q, and R^-T b by forward substitution alongside
        c = b[j]
        for i in range(j):
            r_ij = ca.dot(q[i], a)
            a = a - r_ij * q[i]
            c = c - r_ij * y[i]
        # 1 at a row not taken (a = 0 there), and a derivative everywhere a is not zero
        r_jj = ca.sqrt(ca.sumsqr(a) + (1 - taken[j]))
        # a taken row that is exactly dependent (a = 0: a planar robot's out-of-plane rows, all
        # held) gives q = 0 rather than 0/0, so that S is 0, not NaN
        q.append(a / ca.if_else(r_jj > 0, r_jj, 1))
        y.append(c / r_jj)
        S = S * r_jj
    Q = ca.horzcat(*q)
    phi_dot = xi_dot + Q @ (ca.vertcat(*y) - Q.T @ xi_dot)
    Q_h = Q[:, :k]
    return phi_dot - Q_h @ (Q_h.T @ phi_dot), S


def base_rates(H: ca.SX, phi_dot: ca.SX) -> ca.SX:
    """Base twist from zero total momentum: H_b v_b + H_bm phi_dot = 0 (eq 1, free floating)."""
    b = H.shape[0] - phi_dot.shape[0]  # the base's share of v: 3 in the plane, 6 in 3-D
    H_b, H_bm = H[:b, :b], H[:b, b:]
    return -ca.solve(H_b, H_bm @ phi_dot)


@dataclass(frozen=True)
class Expressions:
    """Every derived quantity as an SX expression in (q, v, p), shared by all functions."""

    structure: tuple[int, ...] | SpatialStructure
    sym: Symbols
    H: ca.SX
    J: ca.SX
    J_g: ca.SX
    #: ``reactionless_jacobian``: J_g on reactionless motion, for the spatial task level (3-D only)
    J_r: ca.SX | None
    Htilde_bm: ca.SX
    #: the base's blocks eliminated: ``base_twist`` of a joint motion
    elimination: BaseElimination
    Htilde_bh: ca.SX | None
    x_h: ca.SX
    #: (Q, R) of J_g when it is square: one factorisation serves J_g^-1, J_g^-T and S(J_g)
    J_g_qr: tuple[ca.SX, ca.SX] | None = None


@built_once(maxsize=32)
def expressions(structure: tuple[int, ...] | SpatialStructure) -> Expressions:
    kin = kinematics_of(structure)
    sym = make_symbols(structure)
    H = mass_matrix(sym.q, sym.p, structure)
    J = kin.ee_twist_jacobian(sym.q, sym.p, structure)
    J_g = generalized_jacobian(H, J, kin)
    spatial_robot = kin is spatial
    if spatial_robot:  # by composite bodies, without H
        elimination = BaseElimination(*spatial.reaction_blocks(sym.q, sym.p, structure))
    else:
        elimination = base_elimination(H, kin)
    Htilde_bm = elimination.Htilde_bm
    n, N = sum(structure), kin.TASK_DIM * len(structure)
    J_g_qr = ca.qr(J_g) if N == n else None
    Htilde_bh = task_rows(Htilde_bm, J_g, J_g_qr) if N >= n else None
    J_r = reactionless_jacobian(J, elimination.V, kin) if spatial_robot else None
    return Expressions(structure, sym, H, J, J_g, J_r, Htilde_bm, elimination, Htilde_bh,
                       kin.ee_pose(sym.q, sym.p, structure), J_g_qr)
