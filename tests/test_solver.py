"""CasADi's bundled OpenBLAS on the thread count rlplan sets (rlplan.solver)."""

from __future__ import annotations

import ctypes
from pathlib import Path

import casadi as ca
import pytest

from rlplan.errors import ScenarioError
from rlplan.solver import _loaded, ipopt, limit_threads, solver_threads

QUIET = {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes"}}


def used_openblas() -> ctypes.CDLL:
    """The copy of the bundled OpenBLAS that IPOPT has loaded, after a plain CasADi solve."""
    x = ca.SX.sym("x")
    ca.nlpsol("plain", "ipopt", {"x": x, "f": (x - 1) ** 2}, QUIET)(x0=0)
    loaded = _loaded(Path(ca.__file__).resolve().parent)
    assert [p.name for p in loaded] == ["libcasadi-tp-openblas.so.0"]  # the SONAME's file, not .so or .so.0.3
    return ctypes.CDLL(str(loaded[0]))


def test_the_copy_ipopt_uses_takes_the_thread_count():
    openblas = used_openblas()
    try:
        for threads in (2, 1, 2):
            assert limit_threads(threads) == ("libcasadi-tp-openblas.so.0",)
            assert openblas.openblas_get_num_threads() == threads
    finally:
        limit_threads(solver_threads())


def test_a_solver_is_made_on_the_configured_threads(monkeypatch):
    monkeypatch.setenv("RLPLAN_SOLVER_THREADS", "1")
    openblas = used_openblas()
    openblas.openblas_set_num_threads(2)
    x = ca.SX.sym("x")
    solver = ipopt("square", {"x": x, "f": (x - 3) ** 2}, QUIET)
    assert float(solver(x0=0)["x"]) == pytest.approx(3.0)
    assert openblas.openblas_get_num_threads() == 1


@pytest.mark.parametrize("value", ["0", "-2", "two", "1.5"])
def test_a_bad_thread_count_is_refused_by_name(monkeypatch, value):
    monkeypatch.setenv("RLPLAN_SOLVER_THREADS", value)
    with pytest.raises(ScenarioError, match="RLPLAN_SOLVER_THREADS: must be a positive integer"):
        solver_threads()


@pytest.mark.parametrize("value", ["0", "-2", "two", "1.5"])
def test_a_bad_derivative_thread_count_is_refused_by_name(monkeypatch, value):
    from rlplan.solver import derivative_threads

    monkeypatch.setenv("RLPLAN_DERIVATIVE_THREADS", value)
    with pytest.raises(ScenarioError, match="RLPLAN_DERIVATIVE_THREADS: must be a positive integer"):
        derivative_threads()


def test_the_derivative_threads_default_to_the_cores_and_sweep_workers_share_them(monkeypatch):
    from rlplan.solver import derivative_threads

    monkeypatch.delenv("RLPLAN_DERIVATIVE_THREADS", raising=False)
    for cores, alone, each_of_two in ((1, 1, 1), (2, 2, 1), (8, 2, 2)):
        monkeypatch.setattr("os.cpu_count", lambda: cores)
        assert derivative_threads() == alone and derivative_threads(2) == each_of_two
    monkeypatch.setenv("RLPLAN_DERIVATIVE_THREADS", "3")
    assert derivative_threads() == 3 and derivative_threads(2) == 3


def test_an_ipopt_that_stopped_before_iterating_reports_no_iterations():
    """CasADi leaves the iteration count unset when IPOPT refuses its options (292,523,184 was
    read once): without the per-iteration record there were no iterations. Here, without HSL's
    MC19, equilibration scaling is refused; a wheel with HSL would solve, and count."""
    import casadi as ca

    from rlplan.solver import ipopt, iterations

    assert iterations({"iter_count": 292523184, "return_status": "Invalid_Option"}) == 0
    assert iterations({"iter_count": 3, "iterations": {"obj": [1.0, 0.5, 0.2, 0.1]}}) == 3
    x = ca.SX.sym("x", 2)
    for extra in ({"nlp_scaling_method": "equilibration-based"}, {}):
        solver = ipopt("tiny", {"x": x, "f": ca.sumsqr(x - 1)}, {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes", **extra}})
        solver(x0=[3.0, -2.0])
        stats = solver.stats()
        refused = stats["return_status"] == "Invalid_Option"
        assert refused or stats["return_status"] == "Solve_Succeeded"
        assert iterations(stats) == (0 if refused else stats["iter_count"]) and (refused or iterations(stats) >= 1)
