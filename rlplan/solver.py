"""IPOPT through CasADi, with CasADi's bundled linear algebra held to one thread.

CasADi's wheel ships its own OpenBLAS (pthreads) and GNU OpenMP runtime, which MUMPS calls.
Their worker threads spin between the small dense kernels of this project's KKT systems, and
spinning threads take a core another solve could use. Measured with two III-C solves from
cold (106 iterations) at once, as a sweep's two workers run them: 11.8 and 12.1 s of IPOPT
with two threads each, 9.0 and 8.9 s with one; alone, a solve takes the same time either
way. So before the first solver is made rlplan sets
both runtimes to ``RLPLAN_SOLVER_THREADS`` threads (default 1). Only CasADi's private copies
are touched: NumPy's BLAS and the process's own OpenMP settings are left as they are.
"""

from __future__ import annotations

import ctypes
import logging
import os
from functools import lru_cache
from pathlib import Path

import casadi as ca

from .errors import ScenarioError

log = logging.getLogger("rlplan")

#: (library file pattern in CasADi's folder, the function that sets its thread count)
RUNTIMES = (("libcasadi-tp-openblas.so*", "openblas_set_num_threads"), ("libgomp*.so*", "omp_set_num_threads"))


def solver_threads() -> int:
    """RLPLAN_SOLVER_THREADS as a positive integer (default 1)."""
    value = os.environ.get("RLPLAN_SOLVER_THREADS", "1")
    try:
        threads = int(value)
    except ValueError:
        threads = 0
    if threads < 1:
        raise ScenarioError("RLPLAN_SOLVER_THREADS", f"must be a positive integer, got {value!r}")
    return threads


@lru_cache(maxsize=1)
def _runtimes() -> tuple[tuple[str, object], ...]:
    """(library name, its thread-count setter) of each runtime the CasADi wheel ships."""
    folder = Path(ca.__file__).resolve().parent
    found = []
    for pattern, setter in RUNTIMES:
        for path in sorted(folder.glob(pattern)):
            try:
                found.append((path.name, getattr(ctypes.CDLL(str(path)), setter)))
            except (OSError, AttributeError):
                continue
            break
    log.debug("bundled solver runtimes: %s", ", ".join(name for name, _ in found) or "none found")
    return tuple(found)


def limit_threads(threads: int) -> tuple[str, ...]:
    """Set CasADi's bundled OpenBLAS and OpenMP runtimes to ``threads``; returns the libraries
    set (none when the wheel ships neither, e.g. a CasADi built against system libraries)."""
    for _, setter in _runtimes():
        setter(ctypes.c_int(threads))
    return tuple(name for name, _ in _runtimes())


def ipopt(name: str, problem: dict, options: dict) -> ca.Function:
    """``casadi.nlpsol(name, "ipopt", problem, options)`` after ``limit_threads``."""
    limit_threads(solver_threads())
    return ca.nlpsol(name, "ipopt", problem, options)
