"""IPOPT through CasADi, with CasADi's bundled OpenBLAS held to one thread.

CasADi's wheel ships its own OpenBLAS (pthreads), which MUMPS and IPOPT call. Its worker
threads spin between the small dense kernels of this project's KKT systems, and spinning
threads take a core another solve could use. Measured with two III-C solves from cold at once
(``mu_init=0.01``, 106 iterations), as a sweep's two workers run them: 11.8 and 12.1 s of IPOPT
with two threads each, 9.0 and 8.9 s with one; with MUMPS's own scaling off (optimal.MUMPS)
8.9-9.1 s against 7.1-9.0 s; alone, a solve takes the same time either way.
So before each solver is made rlplan sets that OpenBLAS to ``RLPLAN_SOLVER_THREADS`` threads
(default 1). Only CasADi's private copy is touched: NumPy's BLAS is left as it is.

The wheel holds the library three times (``.so``, ``.so.0``, ``.so.0.3``, separate files), and
IPOPT loads the one its SONAME names (``.so.0``). Setting another copy would change nothing,
so the copies already in the process are set, or, before IPOPT has loaded one, the SONAME's.
"""

from __future__ import annotations

import ctypes
import logging
import os
import re
from functools import lru_cache
from pathlib import Path

import casadi as ca

from .errors import ScenarioError

log = logging.getLogger("rlplan")

#: CasADi's bundled OpenBLAS, its thread-count setter, and the file its SONAME names
OPENBLAS, SETTER, SONAME = "libcasadi-tp-openblas.so*", "openblas_set_num_threads", re.compile(r"\.so\.\d+$")


def _positive_count(name: str, default: int) -> int:
    """The environment variable ``name`` as a positive integer (``default`` when unset)."""
    value = os.environ.get(name, str(default))
    try:
        count = int(value)
    except ValueError:
        count = 0
    if count < 1:
        raise ScenarioError(name, f"must be a positive integer, got {value!r}")
    return count


def solver_threads() -> int:
    """RLPLAN_SOLVER_THREADS as a positive integer (default 1)."""
    return _positive_count("RLPLAN_SOLVER_THREADS", 1)


#: the environment variable of the optimal planner's derivative threads (``derivative_threads``)
DERIVATIVE_THREADS = "RLPLAN_DERIVATIVE_THREADS"


def derivative_threads(processes: int = 1) -> int:
    """RLPLAN_DERIVATIVE_THREADS as a positive integer: the threads on which the optimal
    planner evaluates its NLP's Jacobian and Hessian (``optimal._split_derivatives``). By
    default each of ``processes`` sharing the machine (a sweep's workers) gets its share of the
    cores, at most 2 (measured on 2)."""
    return _positive_count(DERIVATIVE_THREADS, max(1, min(2, (os.cpu_count() or 1) // processes)))


def _folder() -> Path:
    return Path(ca.__file__).resolve().parent


def _loaded(folder: Path) -> list[Path]:
    """The copies of the bundled OpenBLAS this process has mapped (none where /proc is missing)."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return []
    paths = {Path(line.split(maxsplit=5)[-1]) for line in maps.splitlines() if "libcasadi-tp-openblas" in line}
    return sorted(p for p in paths if p.parent == folder and p.match(OPENBLAS))


@lru_cache(maxsize=4)
def _setters(loaded: tuple[Path, ...]) -> tuple[tuple[str, object], ...]:
    """(file name, thread-count setter) of each copy to set: those ``loaded``, else the SONAME's."""
    copies = list(loaded) or sorted(_folder().glob(OPENBLAS), key=lambda p: not SONAME.search(p.name))[:1]
    found = []
    for path in copies:
        try:
            found.append((path.name, getattr(ctypes.CDLL(str(path)), SETTER)))
        except (OSError, AttributeError):
            continue
    return tuple(found)


def limit_threads(threads: int) -> tuple[str, ...]:
    """Set CasADi's bundled OpenBLAS to ``threads``; returns the files set (none when the wheel
    ships no OpenBLAS of its own, e.g. a CasADi built against system libraries)."""
    setters = _setters(tuple(_loaded(_folder())))
    for _, setter in setters:
        setter(ctypes.c_int(threads))
    log.debug("solver threads %d: %s", threads, ", ".join(name for name, _ in setters) or "no bundled OpenBLAS")
    return tuple(name for name, _ in setters)


def ipopt(name: str, problem: dict, options: dict) -> ca.Function:
    """``casadi.nlpsol(name, "ipopt", problem, options)`` after ``limit_threads``."""
    limit_threads(solver_threads())
    return ca.nlpsol(name, "ipopt", problem, options)


def iterations(stats: dict) -> int:
    """IPOPT's iteration count from a solver's ``stats()``: 0 when it stopped before its first
    iteration (CasADi then leaves the count unset: 292,523,184 was read after an Invalid_Option)."""
    return int(stats.get("iter_count", 0)) if "iterations" in stats else 0
