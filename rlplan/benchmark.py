"""``rlplan bench``: run the benchmarks of a source checkout (``benchmarks/bench.py``).

The benchmarks are not part of the installed package: they write and compile C harnesses
against the generated sources and compare rlplan with a plain NumPy implementation, so they
live next to the package in the repository. This module only finds and runs them.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

from .errors import RlplanError

#: where the benchmarks sit relative to this package in a source checkout
BENCH_FILE = Path(__file__).resolve().parent.parent / "benchmarks" / "bench.py"
_MODULE = "rlplan_benchmarks_bench"


def _load(path: Path = BENCH_FILE):
    if not path.is_file():
        raise RlplanError("the benchmarks need a source checkout: benchmarks/ not found")
    module = sys.modules.get(_MODULE)
    if module is not None and getattr(module, "__file__", None) == str(path):
        return module
    spec = importlib.util.spec_from_file_location(_MODULE, path)
    if spec is None or spec.loader is None:
        raise RlplanError(f"cannot import the benchmarks from {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[_MODULE] = module  # dataclasses look their module up while the file executes
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(_MODULE, None)
        raise
    return module


def run_benchmarks(quick: bool, out_dir: Path, quiet: bool) -> dict:
    """Run ``benchmarks/bench.py``: print its table (unless ``quiet``), write
    ``<out_dir>/bench-<timestamp>.json`` and ``<out_dir>/latest.json``, return the results."""
    return _load().run(quick=quick, out_dir=Path(out_dir), quiet=quiet)
