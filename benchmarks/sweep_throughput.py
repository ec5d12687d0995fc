"""Sweep throughput: baseline cases per second on the 5 x 5 grid of ``rlplan/data/sweep-iii-c.toml``
with 1 and with 2 worker processes (the README's "Sweeps" numbers).

Each run starts in an empty folder, so nothing is reused; the time is the whole ``run_sweep``
call (pool start, plans, clearances, energies, writing the CSVs). A case is plan +
clearances + energy, not the plan alone.

    python benchmarks/sweep_throughput.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from rlplan.sweep import load_sweep, run_sweep

ROOT = Path(__file__).resolve().parent.parent


def cases_per_second(workers: int, repeat: int) -> float:
    sweep = load_sweep(ROOT / "rlplan" / "data" / "sweep-iii-c.toml", strategies=["baseline"])
    rates = []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as out:
            started = time.perf_counter()
            run = run_sweep(sweep, out, workers=workers, progress=False)
            rates.append(run.computed / (time.perf_counter() - started))
    return statistics.median(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs per worker count (median)")
    args = parser.parse_args()
    one, two = cases_per_second(1, args.repeat), cases_per_second(2, args.repeat)
    print(f"baseline, 25 cases: 1 worker {one:.2f} cases/s, 2 workers {two:.2f} cases/s, ratio {two / one:.2f}")


if __name__ == "__main__":
    main()
