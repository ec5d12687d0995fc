"""Which integrator for the simulator: rlplan's generated DOPRI5 chunks against SciPy's DOP853
and CasADi's CVODES, at equal accuracy, on 120 s of torque-free motion of the paper's robot.

Accuracy is the largest relative change of kinetic energy and of the momenta (all conserved);
each method is run at tolerances that bring it to about 1e-10. Run (SciPy is the "bench" extra):
    pip install -e ".[bench]" && python benchmarks/integrators.py
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

try:
    from scipy.integrate import solve_ivp
except ModuleNotFoundError:
    raise SystemExit('benchmarks/integrators.py compares with SciPy\'s DOP853: pip install -e ".[bench]"') from None

from rlplan.backend import load_backend
from rlplan.calls import Buffered
from rlplan.scenario import load_scenario
from rlplan.simulator import SimulationOptions, simulate_free


def conservation(backend, p, Q, V):
    out = [np.asarray(backend["momentum"](q, v, p)[k]).ravel() for q, v in zip(Q, V) for k in (0, 1)]
    h = np.array(out[0::2])
    T = np.array(out[1::2]).ravel()
    return float(max(np.abs(h - h[0]).max() / np.abs(h[0]).max(), np.abs(T - T[0]).max() / T[0]))


def main() -> None:
    s = load_scenario("paper:III-B")
    backend = load_backend(s.robot.structure)
    p = s.robot.parameters()
    rng = np.random.default_rng(1)
    n = s.robot.n_joints
    q0 = np.concatenate([[0.1, -0.2, 0.3], rng.uniform(-np.pi, np.pi, n)])
    v0 = 0.3 * rng.normal(size=3 + n)
    rows = []

    started = time.perf_counter()
    sim = simulate_free(backend, p, q0, v0, 120.0, 0.01, SimulationOptions(law="none", tolerance=1e-10))
    rows.append(("rlplan DOPRI5 chunks (generated C)", time.perf_counter() - started, conservation(backend, p, sim.q[::100], sim.v[::100]), f"substeps {sim.substeps}"))

    fd = Buffered(backend["forward_dynamics"])
    zeros_tau, zeros_f = np.zeros(n), np.zeros(6)

    def rhs(_, y):
        return np.concatenate([y[3 + n :], fd(y[: 3 + n], y[3 + n :], zeros_tau, zeros_f, p)[0].ravel()])

    for rtol in (1e-10, 1e-12):
        started = time.perf_counter()
        out = solve_ivp(rhs, (0, 120), np.concatenate([q0, v0]), method="DOP853", rtol=rtol, atol=rtol * 1e-2, t_eval=np.linspace(0, 120, 121))
        Y = out.y.T
        rows.append((f"SciPy DOP853 rtol {rtol:g} (compiled rhs, buffer calls)", time.perf_counter() - started,
                     conservation(backend, p, Y[:, : 3 + n], Y[:, 3 + n :]), f"{out.nfev} rhs evaluations"))

    f = load_backend(s.robot.structure, prefer="casadi")["forward_dynamics"]
    x = ca.SX.sym("x", 2 * (3 + n))
    ode = ca.vertcat(x[3 + n :], f(x[: 3 + n], x[3 + n :], zeros_tau, zeros_f, p))
    for rtol in (1e-10, 1e-12):
        integrator = ca.integrator("F", "cvodes", {"x": x, "ode": ode}, 0, np.linspace(0, 120, 121)[1:],
                                   {"abstol": rtol * 1e-2, "reltol": rtol, "max_num_steps": 10**7})
        started = time.perf_counter()
        X = np.hstack([np.concatenate([q0, v0])[:, None], np.asarray(integrator(x0=np.concatenate([q0, v0]))["xf"])]).T
        rows.append((f"CasADi CVODES rtol {rtol:g} (SX rhs, in process)", time.perf_counter() - started,
                     conservation(backend, p, X[:, : 3 + n], X[:, 3 + n :]), ""))

    print(f"{'method':58s} {'seconds':>8s} {'conservation':>13s}  notes")
    for name, seconds, error, note in rows:
        print(f"{name:58s} {seconds:8.3f} {error:13.2e}  {note}")


if __name__ == "__main__":
    main()
