"""Long runs stop cleanly on Ctrl-C: exit code 130, a one-line message, no partial files."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest


def _interrupt(args, tmp_path, cache_dir, after: float):
    env = {**os.environ, "RLPLAN_CACHE_DIR": str(cache_dir), "MPLBACKEND": "Agg"}
    process = subprocess.Popen([sys.executable, "-m", "rlplan.cli", *args], cwd=tmp_path, env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(after)
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=120)
    return process.returncode, out, err


def _leftovers(folder):
    return [p for p in folder.rglob("*") if p.name.startswith(".") or p.suffix == ".tmp"]


@pytest.mark.parametrize("command, after", [
    (["reproduce", "--out", "out"], 6.0),
    (["optimize", "paper:III-C", "--out", "out/optimal.npz", "--max-time", "60"], 8.0),
])
def test_ctrl_c_stops_cleanly_without_partial_files(command, after, tmp_path, cache_dir, paper_backend):
    code, out, err = _interrupt(command, tmp_path, cache_dir, after)
    assert code == 130, (code, err[-2000:])
    assert "interrupted" in err and "Traceback" not in err
    out_dir = tmp_path / "out"
    if out_dir.exists():
        assert _leftovers(out_dir) == []
        assert not (out_dir / "optimal.npz").exists()
