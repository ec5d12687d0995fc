"""Long runs stop cleanly on Ctrl-C: exit code 130, a one-line message, no partial files; an
interrupted sweep keeps its finished rows and resumes from them."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time

import pytest


def _foreground() -> None:
    """In the child before exec: SIGINT at its default, as for a command run from a terminal.
    A shell starts background jobs with SIGINT ignored and Python keeps it ignored, so a suite
    run with ``&`` would otherwise test nothing but that convention."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _interrupt(args, tmp_path, cache_dir, after: float, busy: str | None = None):
    """Run the command and send it SIGINT ``after`` s, counted from when the file ``busy``
    (relative to tmp_path) appears if given: the command is then surely mid-run, however
    fast the machine (a whole ``reproduce`` can take under 6 s with a warm cache)."""
    env = {**os.environ, "RLPLAN_CACHE_DIR": str(cache_dir), "MPLBACKEND": "Agg"}
    process = subprocess.Popen([sys.executable, "-m", "rlplan.cli", *args], cwd=tmp_path, env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_foreground)
    deadline = time.monotonic() + 120
    while busy is not None and not (tmp_path / busy).exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(after)
    assert process.poll() is None, "the command ended before it could be interrupted"
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=120)
    return process.returncode, out, err


def _leftovers(folder):
    return [p for p in folder.rglob("*") if p.name.startswith(".") or p.suffix == ".tmp"]


@pytest.mark.parametrize("command, after, busy", [
    (["reproduce", "--out", "out"], 0.2, "out/III-B-plan.npz"),  # then four cases and the figures remain
    # the exact path (3.7 s of IPOPT after 5 s of building): 8 s in, it is inside IPOPT
    (["optimize", "paper:III-C", "--out", "out/optimal.npz", "--max-time", "60", "--no-quick-start"], 8.0, None),
])
def test_ctrl_c_stops_cleanly_without_partial_files(command, after, busy, tmp_path, cache_dir, paper_backend):
    code, out, err = _interrupt(command, tmp_path, cache_dir, after, busy)
    assert code == 130, (code, err[-2000:])
    assert "interrupted" in err and "Traceback" not in err
    # one line: CasADi's own warning of a Ctrl-C inside IPOPT is not shown
    assert err.strip().splitlines() == ["rlplan: interrupted; no partial result was written"], err[-2000:]
    out_dir = tmp_path / "out"
    if out_dir.exists():
        assert _leftovers(out_dir) == []
        assert not (out_dir / "optimal.npz").exists()


def test_an_interrupted_sweep_keeps_its_rows_and_resumes(tmp_path, cache_dir, paper_backend):
    """Ctrl-C in the middle of a sweep (8 cases on one worker): exit 130, whole rows only; the
    same command then computes only the cases that were missing."""
    from test_sweep import TINY

    (tmp_path / "tiny.toml").write_text(TINY)
    env = {**os.environ, "RLPLAN_CACHE_DIR": str(cache_dir), "MPLBACKEND": "Agg"}
    command = [sys.executable, "-m", "rlplan.cli", "sweep", "tiny.toml", "--workers", "1", "--out", "out"]
    process = subprocess.Popen(command, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               preexec_fn=_foreground)
    results = tmp_path / "out" / "results.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (results.exists() and results.read_text().count("\n") >= 3):
        time.sleep(0.02)
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 130, (process.returncode, err[-2000:])
    assert "interrupted" in err and "Traceback" not in err
    rows = list(csv.reader(results.read_text().splitlines()))
    done = len(rows) - 1
    assert 2 <= done < 8 and all(len(row) == len(rows[0]) for row in rows)  # no broken row
    again = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert f"8 cases: {8 - done} computed, {done} already in" in again.stdout


def test_casadi_s_interrupt_warning_is_dropped_from_stderr_and_other_lines_pass():
    """CasADi writes its warning in pieces; the filter drops that line only."""
    import io

    from rlplan.optimal import _WithoutInterruptWarning

    sink = io.StringIO()
    filtered = _WithoutInterruptWarning(sink)
    for piece in ("CasADi - 2026-12-24 WARNING(\"", "KeyboardInterruptException", "\") [", ".../ipopt_nlp.cpp:132", "]\n",
                  "a line of its own\n", "and a rest"):
        filtered.write(piece)
    assert sink.getvalue() == "a line of its own\n"
    filtered.release()
    assert sink.getvalue() == "a line of its own\nand a rest"
