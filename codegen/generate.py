"""The code-generation step: export the model functions of a robot structure as C into generated/.

A thin driver over ``rlplan.backend.generate``; it derives nothing itself. The same step is
``rlplan codegen``. Usage:

    python codegen/generate.py                 # the paper's robot (two arms of three links)
    python codegen/generate.py --structure 3,3,2 --force
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rlplan.backend import generate
from rlplan.cli import parse_structure
from rlplan.errors import BuildError, ScenarioError
from rlplan.scenario import load_robot

GENERATED = Path(__file__).resolve().parent.parent / "generated"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="paper", help="take the robot structure from this scenario")
    parser.add_argument("--structure", help="links per arm, e.g. 3,3")
    parser.add_argument("--out", default=str(GENERATED), help=f"output folder (default {GENERATED})")
    parser.add_argument("--force", action="store_true", help="rebuild even when the build is current")
    args = parser.parse_args(argv)
    try:
        structure = parse_structure(args.structure) if args.structure is not None else load_robot(args.scenario).structure
        result = generate(structure, Path(args.out), force=args.force)
    except ScenarioError as exc:  # as ``rlplan codegen`` says it
        print(f"codegen: {exc}", file=sys.stderr)
        return 2
    except BuildError as exc:
        print(f"codegen: {exc}", file=sys.stderr)
        return 5
    print(f"{structure}: {'reused' if result.reused else 'built'} {result.folder} in {result.seconds:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
