"""CasADi's bundled linear algebra on the thread count rlplan sets (rlplan.solver)."""

from __future__ import annotations

import ctypes
from pathlib import Path

import casadi as ca
import pytest

from rlplan.errors import ScenarioError
from rlplan.solver import ipopt, limit_threads, solver_threads


def bundled(pattern: str) -> ctypes.CDLL:
    return ctypes.CDLL(str(sorted(Path(ca.__file__).resolve().parent.glob(pattern))[0]))


def test_the_bundled_runtimes_take_the_thread_count():
    """The wheel ships both runtimes; each then reports the count set, and back."""
    openblas, gomp = bundled("libcasadi-tp-openblas.so*"), bundled("libgomp*.so*")
    try:
        for threads in (2, 1, 2):
            assert len(limit_threads(threads)) == 2
            assert openblas.openblas_get_num_threads() == threads and gomp.omp_get_max_threads() == threads
    finally:
        limit_threads(solver_threads())


def test_a_solver_is_made_on_the_configured_threads(monkeypatch):
    monkeypatch.setenv("RLPLAN_SOLVER_THREADS", "1")
    bundled("libcasadi-tp-openblas.so*").openblas_set_num_threads(2)
    x = ca.SX.sym("x")
    solver = ipopt("square", {"x": x, "f": (x - 3) ** 2}, {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes"}})
    assert float(solver(x0=0)["x"]) == pytest.approx(3.0)
    assert bundled("libcasadi-tp-openblas.so*").openblas_get_num_threads() == 1


@pytest.mark.parametrize("value", ["0", "-2", "two", "1.5"])
def test_a_bad_thread_count_is_refused_by_name(monkeypatch, value):
    monkeypatch.setenv("RLPLAN_SOLVER_THREADS", value)
    with pytest.raises(ScenarioError, match="RLPLAN_SOLVER_THREADS: must be a positive integer"):
        solver_threads()
