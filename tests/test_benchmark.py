"""The benchmarks run end to end (quick mode) and write complete, well-formed JSON.

No timing assertions: the machine is shared and noisy; this only proves every section works.
"""

from __future__ import annotations

import json
import math

import pytest

from rlplan.benchmark import run_benchmarks

SECTIONS = ("machine", "config", "c_loop", "step", "plan", "simulator", "optimal", "operations")


def _timed_rows(result: dict) -> list[dict]:
    plan = result["plan"]
    return (result["step"]["rows"] + plan["cases"] + plan["steps_growth"] + plan["links_growth"]
            + result["simulator"]["rows"] + result["optimal"].get("rows", []) + result["operations"]["rows"])


@pytest.mark.slow
def test_quick_benchmarks_write_complete_json(tmp_path):
    returned = run_benchmarks(quick=True, out_dir=tmp_path, quiet=True)
    latest = json.loads((tmp_path / "latest.json").read_text())
    stamped = list(tmp_path.glob("bench-*.json"))
    assert len(stamped) == 1 and json.loads(stamped[0].read_text()) == latest
    assert returned["wall_s"] == latest["wall_s"]

    for section in SECTIONS:
        assert section in latest, section
    machine = latest["machine"]
    for key in ("cpu", "cores", "python", "casadi", "numpy", "date"):
        assert machine[key], key
    assert latest["config"]["quick"] is True

    rows = _timed_rows(latest)
    names = {r["name"] for r in rows}
    assert any(n.startswith("planner step") for n in names)
    assert any(n.startswith("constraint matrices") for n in names)
    assert {r["backend"] for r in latest["step"]["rows"]} >= {"casadi", "numpy"}
    assert len(latest["plan"]["cases"]) >= 4 and len(latest["plan"]["links_growth"]) >= 2
    assert latest["simulator"]["rows"]
    for r in rows:
        assert r["n"] >= 1, r["name"]
        assert r["backend"], r["name"]
        for key in ("median", "min", "max"):
            value = r[key]
            assert isinstance(value, float) and math.isfinite(value) and value > 0, (r["name"], key, value)
        assert r["min"] <= r["median"] <= r["max"], r["name"]
        assert r["iqr"] >= 0, r["name"]
    # the NumPy implementation was checked against rlplan before it was timed
    assert latest["step"]["numpy_scaled_error"] <= 1e-9
    assert latest["optimal"]["status"] in ("ok", "not available", "failed")
    if latest["c_loop"]["status"] == "ok":
        assert latest["c_loop"]["info"]["outputs_scaled_error_vs_in_process"] <= 1e-9
        assert any(r["backend"] == "C loop" for r in latest["step"]["rows"])
    for role, counts in latest["operations"]["functions"].items():
        assert counts["n_instructions"] > 0, role
