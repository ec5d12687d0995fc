"""The named CasADi functions of one robot structure: what is generated to C and loaded.

Each function has named inputs and outputs; ``build_functions(structure)`` returns them all,
and ``rlplan.backend`` either compiles them or evaluates them in process.
"""

from __future__ import annotations

import casadi as ca

from .cache import built_once
from .integration import DOPRI5, chunk, rk_step
from .model import (
    abs_det_from_qr,
    base_twist,
    expressions,
    kinematics_of,
    partitioned_rates,
    reactionless_task_rates,
    singularity_index,
    split_base,
    structure_tag,
    velocity_terms,
)
from . import planar as planar_kinematics
from .spatial_robot import SpatialStructure

#: steps per generated integration chunk; longer runs call a chunk repeatedly
CHUNK_STEPS = 250
#: steps of the planners' short chunk (``<level>_chunk_tail``) that ends a run, so a run computes
#: fewer than TAIL_STEPS steps it then discards (a whole chunk's worth without it)
TAIL_STEPS = 50
#: columns per call of a plan's output map (``<level>_output_chunk``): a call costs a few
#: microseconds of binding besides the work, so few wide ones; and of its short tail map
OUTPUT_WIDTH, OUTPUT_TAIL = 1000, 50


def _fn(name: str, inputs: dict, outputs: dict) -> ca.Function:
    # common-subexpression elimination: a quarter to a half fewer instructions here
    return ca.Function(name, list(inputs.values()), list(outputs.values()), list(inputs), list(outputs), {"cse": True})


def _arm_blocks(J_g: ca.SX, structure: tuple[int, ...] | SpatialStructure) -> list[ca.SX]:
    """Each arm's own block J_gk of the generalized Jacobian (eq 5, 6)."""
    task_dim = kinematics_of(structure).TASK_DIM
    blocks, row, col = [], 0, 0
    for count in structure:
        blocks.append(J_g[row : row + task_dim, col : col + count])
        row += task_dim
        col += count
    return blocks


@built_once(maxsize=16)
def build_functions(structure: tuple[int, ...] | SpatialStructure) -> dict[str, ca.Function]:
    """Every function rlplan evaluates for this structure, keyed by role.

    Rates that are integrated (``*_rate``: the planners' and the simulator's) give qdot, the
    rate of q; with the spatial kinematics that is not v (it holds the base quaternion's rate).
    """
    kin = kinematics_of(structure)
    ex = expressions(structure)
    q, v, p = ex.sym.q, ex.sym.v, ex.sym.p
    n = sum(structure)
    N = kin.TASK_DIM * len(structure)
    nb = kin.BASE_DOF
    H_b, H_bm, H_m = split_base(ex.H, kin)
    c = velocity_terms(q, v, p, structure)
    tau = ca.SX.sym("tau", n)
    F_h = ca.SX.sym("F_h", N)
    J_b, J_m = ex.J[:, :nb], ex.J[:, nb:]
    bodies = kin.bodies(q, p, structure)
    Hv = ex.H @ v
    momentum = ca.vertcat(Hv[: kin.LINEAR_DIM], kin.angular_momentum_about_origin(bodies, q, v))
    kinetic = 0.5 * ca.dot(v, Hv)

    # free floating (eq 1 with F_b = 0): H vdot + c = [0; tau] + J^T F_h
    generalized_force = ca.vertcat(ca.SX.zeros(nb), tau) + ex.J.T @ F_h
    vdot = ca.solve(ex.H, generalized_force - c)

    # computed torque: joint torques that give joint accelerations a with the base floating
    a = ca.SX.sym("phi_ddot", n)
    c_b, c_m = c[:nb], c[nb:]
    base_accel = -ca.solve(H_b, H_bm @ a + c_b)
    tau_id = H_bm.T @ base_accel + H_m @ a + c_m

    mask_t = ca.SX.sym("mask_task", N)
    mask_j = ca.SX.sym("mask_joint", n)
    tag = structure_tag(structure)
    f = {}
    f["inertia"] = _fn(f"{tag}_inertia", {"q": q, "p": p}, {"H": ex.H, "H_b": H_b, "H_bm": H_bm, "H_m": H_m})
    f["velocity_terms"] = _fn(f"{tag}_velocity_terms", {"q": q, "v": v, "p": p}, {"c_b": c_b, "c_m": c_m})
    jacobians = {"J_b": J_b, "J_m": J_m, "J_g": ex.J_g, **({"J_r": ex.J_r} if ex.J_r is not None else {})}
    f["jacobians"] = _fn(f"{tag}_jacobians", {"q": q, "p": p}, jacobians)
    f["ee_pose"] = _fn(f"{tag}_ee_pose", {"q": q, "p": p}, {"x_h": ex.x_h})
    f["chain_points"] = _fn(f"{tag}_chain_points", {"q": q, "p": p}, {"points": kin.chain_points(q, p, structure)})
    f["momentum"] = _fn(f"{tag}_momentum", {"q": q, "v": v, "p": p}, {"h": momentum, "T": kinetic})
    f["forward_dynamics"] = _fn(f"{tag}_forward_dynamics", {"q": q, "v": v, "tau": tau, "F_h": F_h, "p": p}, {"vdot": vdot})
    f["inverse_dynamics"] = _fn(f"{tag}_inverse_dynamics", {"q": q, "v": v, "phi_ddot": a, "p": p}, {"tau": tau_id, "vdot_b": base_accel})

    reaction_outputs = {"Htilde_bm": ex.Htilde_bm}
    if ex.Htilde_bh is not None:
        reaction_outputs["Htilde_bh"] = ex.Htilde_bh
    f["reaction_rows"] = _fn(f"{tag}_reaction_rows", {"q": q, "p": p}, reaction_outputs)

    # planner rates: state q, input [u; xi_dot], constants [mask; p]; in 3-D [mask; rows; p],
    # rows 1 at the reactionless rows held (``rlplan.planner.held_rows``: a robot may have rows
    # that vanish identically, as a planar one's out-of-plane rows)
    spatial = kin is not planar_kinematics
    rows = ca.SX.sym("rows", kin.ANGULAR_DIM) if spatial else None
    constants = (lambda mask: ca.vertcat(mask, rows, p)) if spatial else (lambda mask: ca.vertcat(mask, p))

    def rate_function(name, A, mask, size):
        u = ca.SX.sym("u", size)
        xi = ca.SX.sym("xi_dot", size)
        xdot, S = partitioned_rates(A, mask, u, xi, rows)
        phi_dot = xdot
        if A is ex.Htilde_bh:
            # J_g^-1 loses digits near a dynamic singularity (cond 1e5 on the paper's IV-B path);
            # projecting onto null(Htilde_bm) keeps the plan reactionless to rounding whatever
            # J_g's conditioning, and moves xdot_h only by the error the solve made anyway
            Q, R = ex.J_g_qr
            phi_dot = ca.solve(R, Q.T @ xdot)
            phi_dot = phi_dot - ex.Htilde_bm.T @ ca.solve(ex.Htilde_bm @ ex.Htilde_bm.T, ex.Htilde_bm @ phi_dot)
        v_plan = ca.vertcat(base_twist(ex.elimination, phi_dot), phi_dot)
        qdot = kin.configuration_rate(q, v_plan)
        return _fn(name, {"q": q, "w": ca.vertcat(u, xi), "C": constants(mask)}, {"qdot": qdot, "S": S})

    planners = {"joint": rate_function(f"{tag}_joint_rate", ex.Htilde_bm, mask_j, n)}
    if spatial:
        # in 3-D the rows of a redundant robot's Htilde_bh do not exist (J_g is wide), and a
        # hand's attitude has no coordinates whose rates are omega: the twist coordinates are
        # prescribed in joint space instead, with the self-motion xi_dot in joint space (n)
        u, xi = ca.SX.sym("u", N), ca.SX.sym("xi_dot", n)
        phi_dot, S_task = reactionless_task_rates(ex.J_r, ex.Htilde_bm, mask_t, u, xi, rows)
        qdot_task = kin.configuration_rate(q, ca.vertcat(base_twist(ex.elimination, phi_dot), phi_dot))
        planners["task"] = _fn(f"{tag}_task_rate", {"q": q, "w": ca.vertcat(u, xi), "C": constants(mask_t)},
                               {"qdot": qdot_task, "S": S_task})
    elif ex.Htilde_bh is not None and N == n:
        planners["task"] = rate_function(f"{tag}_task_rate", ex.Htilde_bh, mask_t, N)
    for level, rate in planners.items():
        f[f"{level}_rate"] = rate
        step = rk_step(DOPRI5, rate, f"{tag}_{level}_rk")
        f[f"{level}_chunk"] = chunk(step, CHUNK_STEPS, f"{tag}_{level}_chunk")
        f[f"{level}_chunk_tail"] = chunk(step, TAIL_STEPS, f"{tag}_{level}_chunk_tail")

    # singularity indices at a configuration: S(Htilde_bh^d), S(Htilde_bm^d), S(J_g), S(J_gk), of
    # every reactionless row (the planners' own S drops rows that vanish: ``held_rows``)
    indices = {"S_joint": singularity_index(ex.Htilde_bm @ ca.diag(1 - mask_j))}
    if spatial:  # the task-level planner's own index, of [J_g^i; Htilde_bm]
        indices["S_task"] = reactionless_task_rates(ex.J_r, ex.Htilde_bm, mask_t, ca.SX.zeros(N), ca.SX.zeros(n))[1]
    elif ex.Htilde_bh is not None:
        indices["S_task"] = singularity_index(ex.Htilde_bh @ ca.diag(1 - mask_t))
    indices["S_J_g"] = abs_det_from_qr(ex.J_g_qr[1]) if ex.J_g_qr is not None else singularity_index(ex.J_g)
    indices["S_J_g_arms"] = ca.vertcat(*[singularity_index(block) for block in _arm_blocks(ex.J_g, structure)])
    observed = {
        "x_h": ex.x_h,
        "xdot_h": ex.J @ v,
        "residual": ex.Htilde_bm @ v[nb:],
        "h": momentum,
        "T": kinetic,
        **{k: val for k, val in indices.items() if k in ("S_J_g", "S_J_g_arms")},
    }
    f["observe"] = _fn(f"{tag}_observe", {"q": q, "v": v, "p": p}, observed)
    # a plan's output points: the planner's rate and every observed quantity in one function,
    # so the shared work (H, J_g, Htilde) is done once per point
    for level in ("task", "joint"):
        if f"{level}_rate" not in f:
            continue
        rate = f[f"{level}_rate"]
        qq, ww, CC = (ca.SX.sym(rate.name_in(i), rate.size_in(i)) for i in range(3))
        qdot_, S_ = rate(qq, ww, CC)
        v_ = kin.velocity_of_rate(qq, qdot_)
        seen = f["observe"].call({"q": qq, "v": v_, "p": CC[CC.shape[0] - p.shape[0] :]})
        # a plan keeps neither momentum nor energy (the simulator measures them): left out, the
        # SX function does not compute them at all
        seen = {name: value for name, value in seen.items() if name not in ("h", "T")}
        f[f"{level}_output"] = _fn(f"{tag}_{level}_output", {"q": qq, "w": ww, "C": CC}, {"qdot": qdot_, "S": S_, **seen})
    f["singularity"] = _fn(f"{tag}_singularity", {"q": q, "mask_task": mask_t, "mask_joint": mask_j, "p": p}, indices)

    # simulator: state [q; v]; input w = reference [q_d; qdot_d; qddot_d] (joints);
    # constants [K_p; K_d; feedforward flag; p]
    q_d, qd_d, qdd_d = (ca.SX.sym(s, n) for s in ("phi_d", "phi_dot_d", "phi_ddot_d"))
    K_p, K_d, feedforward = ca.SX.sym("K_p", n), ca.SX.sym("K_d", n), ca.SX.sym("feedforward")
    phi, phi_dot = q[kin.BASE_CONFIGURATION_DOF :], v[nb:]
    error, error_dot = q_d - phi, qd_d - phi_dot
    pd = K_p * error + K_d * error_dot  # eq 13
    tau_ct = ca.substitute(tau_id, a, qdd_d + pd)  # inverse dynamics feed-forward plus PD
    tau_cmd = feedforward * tau_ct + (1 - feedforward) * pd
    controller_inputs = {"q": q, "v": v, "w": ca.vertcat(q_d, qd_d, qdd_d), "C": ca.vertcat(K_p, K_d, feedforward, p)}
    f["controller"] = _fn(f"{tag}_controller", controller_inputs, {"tau": tau_cmd})
    vdot_closed = ca.substitute(vdot, ca.vertcat(tau, F_h), ca.vertcat(tau_cmd, ca.SX.zeros(N)))
    sim_rate = _fn(
        f"{tag}_sim_rate",
        {"y": ca.vertcat(q, v), "w": ca.vertcat(q_d, qd_d, qdd_d), "C": ca.vertcat(K_p, K_d, feedforward, p)},
        {"ydot": ca.vertcat(kin.configuration_rate(q, v), vdot_closed), "tau": tau_cmd},
    )
    f["sim_rate"] = sim_rate
    f["sim_chunk"] = chunk(rk_step(DOPRI5, sim_rate, f"{tag}_sim_rk"), CHUNK_STEPS, f"{tag}_sim_chunk")
    # fixed-size maps for evaluating along a whole plan (rlplan.calls.map_columns)
    for name in ("observe", "inverse_dynamics", "chain_points"):
        f[f"{name}_chunk"] = f[name].map(f"{tag}_{name}_chunk", "serial", CHUNK_STEPS, [], [])
    for name in ("task_output", "joint_output"):
        if name in f:
            f[f"{name}_chunk"] = f[name].map(f"{tag}_{name}_chunk", "serial", OUTPUT_WIDTH, [], [])
            f[f"{name}_chunk_tail"] = f[name].map(f"{tag}_{name}_chunk_tail", "serial", OUTPUT_TAIL, [], [])
    return f
