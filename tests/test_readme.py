"""The README's Python example runs as written and prints what it says it does."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"


def _python_block(heading: str) -> str:
    """The first python code block after ``heading`` in the README."""
    text = README.read_text(encoding="utf-8")
    after = text[text.index(heading) :]
    return re.search(r"```python\n(.*?)```", after, re.S).group(1)


def test_the_python_example_runs_and_reproduces_the_paper_s_cases():
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(_python_block("## Using it from Python"), "README.md", "exec"), {})
    lines = printed.getvalue().splitlines()
    assert len(lines) == 3, lines
    status, _, rest = lines[0].partition(" ")
    assert status == "ok" and rest.startswith("120.0 s")
    assert float(lines[0].rsplit(" ", 1)[1]) < 1e-12  # reactionless: H̃_bm φ̇ = 0 along the plan
    assert float(re.search(r"max \|omega_b\| (\S+)", lines[1]).group(1)) < 1e-4
    assert lines[2].startswith("Solve_Succeeded: energy ") and "under PD max" in lines[2]
