"""Result files: plans and arrays round-trip exactly; truncated, tampered, foreign or malformed
files are refused with a ResultFileError that says why; an interrupted write changes nothing."""

from __future__ import annotations

import dataclasses
import io
import json
import os
import zipfile
from pathlib import Path

import numpy as np
import pytest

from rlplan.errors import ResultFileError
from rlplan.plan import Plan
from rlplan.planner import plan_segments
from rlplan.results import FORMAT, HEADER_DIGEST, PLAN_ARRAYS, atomic_write_files, load_arrays, load_plan, plan_metadata, save_arrays, save_plan
from rlplan.scenario import build_scenario, load_scenario, resolve_document, read_document


@pytest.fixture(scope="module")
def short_plan(paper_backend):
    """The III-B task shortened to 5 s: a complete ("ok") plan of 501 points."""
    resolved = resolve_document(read_document("paper")[0], "III-B")
    resolved["segments"][0]["duration"] = 5.0
    s = build_scenario(resolved)
    plan = plan_segments(paper_backend, s.robot.parameters(), s.q0, s.segments, s.planner, scenario_hash=s.hash)
    assert plan.ok and plan.stop is None
    return plan


@pytest.fixture(scope="module")
def singular_plan(paper_backend):
    """III-C: the plan that stops at the singularity (it carries a Stop with its configuration)."""
    s = load_scenario("paper:III-C")
    plan = plan_segments(paper_backend, s.robot.parameters(), s.q0, s.segments, s.planner, scenario_hash=s.hash)
    assert not plan.ok and plan.stop is not None
    return plan


def assert_same_plan(a: Plan, b: Plan) -> None:
    for name in PLAN_ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert np.array_equal(x, y, equal_nan=True), name
    assert a.segments == b.segments
    assert (a.status, a.backend, a.scenario_hash) == (b.status, b.backend, b.scenario_hash)
    if a.stop is None:
        assert b.stop is None
    else:
        for f in dataclasses.fields(a.stop):
            x, y = getattr(a.stop, f.name), getattr(b.stop, f.name)
            assert np.array_equal(x, y) if f.name == "q" else x == y, f.name


def listing(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


# ---------------------------------------------------------------- round trips

@pytest.mark.parametrize("which", ["short_plan", "singular_plan"])
def test_a_plan_round_trips_exactly(which, request, tmp_path):
    plan = request.getfixturevalue(which)
    metadata = {"scenario_label": "paper:III-B", "nested": {"x": [1, 2.5, None]}, "versions": {"numpy": np.__version__}}
    path = save_plan(plan, tmp_path / "plan.npz", metadata)
    assert path == tmp_path / "plan.npz" and path.is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.npz"]  # no temporary file left
    assert_same_plan(load_plan(path), plan)
    assert plan_metadata(path) == metadata


def test_arrays_round_trip_with_their_dtypes_and_header(tmp_path):
    arrays = {
        "t": np.linspace(0, 1, 7),
        "q": np.arange(12.0).reshape(3, 4),
        "index": np.arange(5, dtype=np.int32),
        "flags": np.array([True, False]),
        "empty": np.zeros((0, 3)),
        "scalar": np.array(3.5),
        "special": np.array([np.nan, np.inf, -np.inf, -0.0, 5e-324]),
    }
    header = {"law": "pd", "metrics": {"max": 1e-6}}
    path = save_arrays(tmp_path / "sim.npz", "simulation", arrays, header)
    loaded, got = load_arrays(path, "simulation")
    assert loaded.keys() == arrays.keys()
    for k, v in arrays.items():
        assert loaded[k].dtype == v.dtype and loaded[k].shape == v.shape, k
        assert np.array_equal(loaded[k], v, equal_nan=True) and np.array_equal(np.signbit(loaded[k]), np.signbit(v)), k
    assert got["law"] == "pd" and got["metrics"] == {"max": 1e-6}
    assert got["format"] == FORMAT and got["kind"] == "simulation"


# ---------------------------------------------------------------- damaged files

def _small_file(tmp_path) -> tuple[Path, dict[str, np.ndarray]]:
    rng = np.random.default_rng(0)
    arrays = {"a": rng.normal(size=50), "b": np.arange(10), "c": rng.normal(size=(2, 3))}
    return save_arrays(tmp_path / "small.npz", "plan", arrays, {"x": 1}), arrays


def _written_without(path: Path, plan: Plan, drop: tuple[str, ...]) -> Path:
    """``plan`` saved, then written again as an older rlplan wrote it: without the header's ``drop`` fields."""
    arrays, header = load_arrays(save_plan(plan, path), "plan")
    return save_arrays(path, "plan", arrays, {k: v for k, v in header.items() if k not in (*drop, "format", "kind", "arrays")})


def test_a_file_from_before_the_base_was_recorded_reads_it_from_its_arms(short_plan, tmp_path):
    """A plan file without ``base_dof`` that names its arms has q's columns less its joints
    as the base: a spatial plan's 7 (they were read as the plane's 3, so its joint angles were
    four columns off). One that names neither is planar; a header that contradicts q is refused."""
    def columns(a):
        return np.hstack([np.zeros((a.shape[0], 4)), a])

    spatial = dataclasses.replace(short_plan, q=columns(short_plan.q), qdot=columns(short_plan.qdot),
                                  qddot=columns(short_plan.qddot), arm_links=(3, 3), base_dof=7)
    loaded = load_plan(_written_without(tmp_path / "spatial.npz", spatial, ("base_dof",)))
    assert loaded.base_dof == 7
    np.testing.assert_array_equal(loaded.phi, short_plan.phi)
    assert load_plan(_written_without(tmp_path / "planar.npz", short_plan, ("base_dof", "arm_links"))).base_dof == 3
    with pytest.raises(ResultFileError, match="q has 13 columns, which do not hold a base of 3 entries and arms of"):
        load_plan(save_plan(dataclasses.replace(spatial, base_dof=3), tmp_path / "wrong.npz"))


def test_a_truncated_file_is_refused(short_plan, tmp_path):
    good = save_plan(short_plan, tmp_path / "good.npz").read_bytes()
    bad = tmp_path / "bad.npz"
    lengths = sorted({0, 1, 4, 30, 100, len(good) - 1, len(good) - 22, *range(0, len(good), max(1, len(good) // 60))})
    for n in lengths:
        bad.write_bytes(good[:n])
        with pytest.raises(ResultFileError) as info:
            load_plan(bad)
        assert str(bad) in str(info.value), n


def test_truncations_of_a_small_file_are_refused(tmp_path):
    path, _ = _small_file(tmp_path)
    good = path.read_bytes()
    for n in sorted({*range(0, len(good), 5), *range(max(0, len(good) - 40), len(good))}):
        path.write_bytes(good[:n])
        with pytest.raises(ResultFileError):
            load_arrays(path, "plan")


def test_flipped_bytes_are_refused_or_harmless(tmp_path):
    """A flipped bit anywhere in the file is refused with a ResultFileError, or (in bytes that
    carry no data, e.g. a timestamp) leaves the loaded arrays exactly as saved."""
    path, arrays = _small_file(tmp_path)
    good = path.read_bytes()
    escaped = {}
    # every byte of the zip structures (local header, central directory, end record), every
    # third byte of the compressed members between them
    for i in sorted({*range(0, 64), *range(64, len(good), 3), *range(max(0, len(good) - 300), len(good))}):
        damaged = bytearray(good)
        damaged[i] ^= 0x01
        path.write_bytes(bytes(damaged))
        try:
            loaded, _ = load_arrays(path, "plan")
        except ResultFileError:
            continue
        except Exception as exc:  # noqa: BLE001 - the point of the test
            escaped.setdefault(f"{type(exc).__module__}.{type(exc).__name__}", []).append(i)
            continue
        assert loaded.keys() == arrays.keys()
        for k in arrays:
            assert np.array_equal(loaded[k], arrays[k]), f"byte {i} changed array {k!r} unnoticed"
    assert not escaped, "flipped bytes raised other exceptions than ResultFileError: " + "; ".join(
        f"{name} at {len(at)} offsets (first {at[:5]})" for name, at in escaped.items())


def test_flipped_bytes_in_a_plan_file_are_refused_or_harmless(short_plan, tmp_path):
    good = save_plan(short_plan, tmp_path / "plan.npz").read_bytes()
    bad = tmp_path / "bad.npz"
    escaped = []
    for i in range(0, len(good), max(1, len(good) // 400)):
        damaged = bytearray(good)
        damaged[i] ^= 0xFF
        bad.write_bytes(bytes(damaged))
        try:
            assert_same_plan(load_plan(bad), short_plan)
        except ResultFileError:
            pass
        except Exception as exc:  # noqa: BLE001
            escaped.append((i, f"{type(exc).__name__}: {exc}"[:120]))
    assert not escaped, f"{len(escaped)} flipped bytes escaped as other exceptions, e.g. {escaped[:3]}"


def _resave(path: Path, change) -> None:
    """Re-save an npz keeping its members (header included) except what ``change`` edits."""
    with np.load(path, allow_pickle=False) as data:
        members = {k: data[k] for k in data.files}
    change(members)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **members)
    path.write_bytes(buffer.getvalue())


def _header_json(members) -> dict:
    return json.loads(members["__header__"].tobytes().decode())


def _set_header(members, header) -> None:
    """A header written in place of the file's; a table as the first format wrote it, without
    its checksum, so that what is read past the checksum is tested."""
    if isinstance(header, dict) and header.get("format") == FORMAT:
        header = {**{k: v for k, v in header.items() if k != HEADER_DIGEST}, "format": "rlplan-result/1"}
    members["__header__"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)


def _bump(members):
    q = members["q"].copy()
    q[5, 3] = np.nextafter(q[5, 3], np.inf)
    members["q"] = q


TAMPERING = {
    "one-value-changed": (_bump, "'q'"),
    "dtype-changed": (lambda m: m.update(t=m["t"].astype(np.float32)), "'t'"),
    "shape-changed": (lambda m: m.update(S=m["S"][:-1]), "'S'"),
    "array-removed": (lambda m: m.pop("residual"), "residual"),
    "array-added": (lambda m: m.update(extra=np.zeros(3)), "extra"),
}


def test_an_edited_header_is_refused_and_a_file_from_before_its_checksum_still_reads(short_plan, tmp_path):
    """A PD gain edited in a plan's recorded scenario: before, ``rlplan simulate`` tracked the
    plan with it and said nothing (4.6e-05 rad/s against 4.5e-06)."""
    path = save_plan(short_plan, tmp_path / "plan.npz", {"scenario": {"control": {"kp": 49.0}}})
    header = _header_json(dict(np.load(path)))
    edited = {**header, "metadata": {"scenario": {"control": {"kp": 4.0}}}}
    _resave(path, lambda m: m.update(__header__=np.frombuffer(json.dumps(edited).encode(), dtype=np.uint8)))
    with pytest.raises(ResultFileError, match="the header does not match its checksum"):
        load_plan(path)
    without = {k: v for k, v in edited.items() if k != HEADER_DIGEST}  # the checksum taken out: still refused
    _resave(path, lambda m: m.update(__header__=np.frombuffer(json.dumps(without).encode(), dtype=np.uint8)))
    with pytest.raises(ResultFileError, match="the header does not match its checksum"):
        load_plan(path)
    _resave(path, lambda m: _set_header(m, edited))  # a file of the first format (before 2026-12-24): no checksum
    assert plan_metadata(path)["scenario"]["control"]["kp"] == 4.0


@pytest.mark.parametrize("tampering", list(TAMPERING))
def test_a_modified_array_under_the_old_header_is_refused(short_plan, tmp_path, tampering):
    change, named = TAMPERING[tampering]
    path = save_plan(short_plan, tmp_path / "plan.npz")
    _resave(path, change)
    with pytest.raises(ResultFileError) as info:
        load_plan(path)
    assert named in str(info.value) and str(path) in str(info.value)


MALFORMED_HEADERS = {
    "missing": lambda m: m.pop("__header__"),
    "not-json": lambda m: m.update(__header__=np.frombuffer(b"{not json", dtype=np.uint8)),
    "not-utf8": lambda m: m.update(__header__=np.frombuffer(b"\xff\xfe\x00", dtype=np.uint8)),
    "json-list": lambda m: _set_header(m, [1, 2, 3]),
    "json-string": lambda m: _set_header(m, "rlplan-result/1"),
    "arrays-not-a-table": lambda m: _set_header(m, {**_header_json(m), "arrays": sorted(k for k in m if k != "__header__")}),
    "segments-missing": lambda m: _set_header(m, {k: v for k, v in _header_json(m).items() if k != "segments"}),
    "segments-malformed": lambda m: _set_header(m, {**_header_json(m), "segments": ["task"]}),
    "stop-malformed": lambda m: _set_header(m, {**_header_json(m), "stop": {"reason": "singular"}}),
    "header-as-floats": lambda m: m.update(__header__=np.frombuffer(m["__header__"].tobytes()[:16], dtype=np.float64)),
}


@pytest.mark.parametrize("malformed", list(MALFORMED_HEADERS))
def test_a_missing_or_malformed_header_is_refused(short_plan, tmp_path, malformed):
    path = save_plan(short_plan, tmp_path / "plan.npz")
    _resave(path, MALFORMED_HEADERS[malformed])
    with pytest.raises(ResultFileError) as info:
        load_plan(path)
    assert str(path) in str(info.value)


def test_a_missing_header_says_so(tmp_path):
    path = tmp_path / "plain.npz"
    np.savez_compressed(path, t=np.arange(3.0))
    with pytest.raises(ResultFileError, match="no rlplan header"):
        load_plan(path)


def test_a_file_of_the_wrong_kind_or_format_is_refused(short_plan, tmp_path):
    sim = save_arrays(tmp_path / "sim.npz", "simulation", {"t": np.arange(3.0)}, {})
    with pytest.raises(ResultFileError) as info:
        load_plan(sim)
    assert "'plan'" in str(info.value) and "'simulation'" in str(info.value)
    plan = save_plan(short_plan, tmp_path / "plan.npz")
    with pytest.raises(ResultFileError, match="'simulation'"):
        load_arrays(plan, "simulation")
    _resave(plan, lambda m: _set_header(m, {**_header_json(m), "format": "rlplan-result/0"}))
    with pytest.raises(ResultFileError, match="rlplan-result/0"):
        load_plan(plan)


def _npy(path):
    with open(path, "wb") as handle:  # np.save(path) would append .npy to the name
        np.save(handle, np.arange(4.0))


def _zip_without_arrays(path):
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("notes.txt", "hello")


FOREIGN = {
    "missing": lambda path: None,
    "empty": lambda path: path.write_bytes(b""),
    "text": lambda path: path.write_text("t,q\n0,1\n"),
    "json": lambda path: path.write_text(json.dumps({"format": FORMAT, "kind": "plan"})),
    "npy-not-npz": _npy,
    "zip-of-text": _zip_without_arrays,
    "directory": lambda path: path.mkdir(),
}


@pytest.mark.parametrize("foreign", list(FOREIGN))
def test_a_file_that_is_not_a_result_is_refused(tmp_path, foreign):
    path = tmp_path / "thing.npz"
    FOREIGN[foreign](path)
    with pytest.raises(ResultFileError) as info:
        load_plan(path)
    assert str(path) in str(info.value) and "pickle" not in str(info.value)  # numpy's advice to unpickle is not passed on
    if foreign == "missing":
        assert "no such file" in str(info.value)
    if foreign in ("empty", "text", "json", "npy-not-npz"):
        assert "not an .npz archive" in str(info.value)


# ---------------------------------------------------------------- interrupted writes

@pytest.mark.parametrize("interruption", [KeyboardInterrupt, OSError, SystemExit])
def test_an_interrupted_write_leaves_the_earlier_file_intact(short_plan, singular_plan, tmp_path, monkeypatch, interruption):
    folder = tmp_path / "results"
    path = save_plan(short_plan, folder / "plan.npz", {"run": 1})
    before = listing(folder)

    def interrupted(src, dst):
        raise interruption("interrupted at the rename")

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(interruption):
        save_plan(singular_plan, path, {"run": 2})
    with pytest.raises(interruption):
        save_arrays(folder / "sim.npz", "simulation", {"t": np.arange(3.0)}, {})
    monkeypatch.undo()
    assert listing(folder) == before  # the earlier plan byte for byte, no temporary files, no new file
    assert_same_plan(load_plan(path), short_plan)
    assert plan_metadata(path) == {"run": 1}


def test_an_interrupted_write_to_a_new_folder_leaves_no_file(short_plan, tmp_path, monkeypatch):
    folder = tmp_path / "new"

    def interrupted(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        save_plan(short_plan, folder / "plan.npz")
    monkeypatch.undo()
    assert not folder.exists() or list(folder.iterdir()) == []


def test_an_interrupted_flush_leaves_the_earlier_file_intact(short_plan, singular_plan, tmp_path, monkeypatch):
    path = save_plan(short_plan, tmp_path / "plan.npz")
    before = listing(tmp_path)

    def interrupted(fd):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "fsync", interrupted)
    with pytest.raises(KeyboardInterrupt):
        save_plan(singular_plan, path)
    monkeypatch.undo()
    assert listing(tmp_path) == before
    assert_same_plan(load_plan(path), short_plan)


@pytest.mark.parametrize("interruption", [KeyboardInterrupt, OSError])
@pytest.mark.parametrize("existing", [True, False])
def test_a_set_of_files_is_written_all_or_none(tmp_path, monkeypatch, interruption, existing):
    """A plan and its CSV: a failure at the second rename puts the first file back (or removes
    it, when it is new), so the set is never half new."""
    plan, table = tmp_path / "plan.npz", tmp_path / "plan.csv"
    if existing:
        atomic_write_files({plan: b"old plan", table: b"old table"})
    before = listing(tmp_path)
    renames = []
    replace = os.replace

    def second_fails(src, dst):
        renames.append((src, dst))
        if Path(dst) == table:
            raise interruption("interrupted at the second rename")
        return replace(src, dst)

    monkeypatch.setattr(os, "replace", second_fails)
    with pytest.raises(interruption) as info:
        atomic_write_files({plan: b"new plan", table: b"new table"})
    monkeypatch.undo()
    assert [Path(dst) for _, dst in renames[:2]] == [plan, table]  # the first rename happened
    assert listing(tmp_path) == before
    if interruption is OSError:  # the message names the user's file, not a temporary one
        assert info.value.filename == str(table)


def test_a_directory_in_the_way_of_the_csv_keeps_the_plan(tmp_path):
    """The real failure, unpatched: the CSV's name is taken by a folder, so its rename fails
    after the plan's, and the plan file is put back as it was."""
    plan, table = tmp_path / "plan.npz", tmp_path / "plan.csv"
    plan.write_bytes(b"old plan")
    table.mkdir()
    with pytest.raises(OSError):
        atomic_write_files({plan: b"new plan", table: b"new table"})
    assert plan.read_bytes() == b"old plan"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.csv", "plan.npz"]


def test_json_for_other_programs_is_strict():
    """NaN and infinities become null (JSON has none); numpy values become Python's."""
    from rlplan.results import json_bytes

    value = {"nan": float("nan"), "inf": np.float64(-np.inf), "array": np.array([1.0, np.nan]), "n": np.int64(3),
             "flag": np.bool_(True), "nested": [(np.float32(0.5),)], "path": Path("a/b")}
    text = json_bytes(value).decode()
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in strict JSON")) == {
        "nan": None, "inf": None, "array": [1.0, None], "n": 3, "flag": True, "nested": [[0.5]], "path": "a/b"}


def test_a_set_naming_one_file_twice_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    plan = tmp_path / "plan.npz"
    plan.write_bytes(b"old")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match="one file twice"):
        atomic_write_files({plan: b"new", "plan.npz": b"newer"})  # absolute and relative
    assert plan.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["plan.npz"]
    assert atomic_write_files({}) == ()


def test_without_hard_links_the_earlier_file_is_kept_as_a_copy(tmp_path, monkeypatch):
    """On a file system without hard links the backup is a copy, and a failed second rename
    still puts the first file back."""
    plan, table = tmp_path / "plan.npz", tmp_path / "plan.csv"
    plan.write_bytes(b"old plan")
    table.mkdir()  # the CSV's rename fails

    def no_links(src, dst):
        raise OSError(1, "Operation not permitted")

    monkeypatch.setattr(os, "link", no_links)
    with pytest.raises(OSError):
        atomic_write_files({plan: b"new plan", table: b"new table"})
    assert plan.read_bytes() == b"old plan" and sorted(p.name for p in tmp_path.iterdir()) == ["plan.csv", "plan.npz"]


def test_a_file_that_cannot_be_put_back_is_named_with_where_its_content_is(tmp_path, monkeypatch):
    """The rename of the second file fails, and so does putting the first one back: the error
    says where the first file's earlier content is, and that copy is not deleted."""
    plan, table = tmp_path / "plan.npz", tmp_path / "plan.csv"
    plan.write_bytes(b"old plan")
    table.write_bytes(b"old table")
    replace = os.replace

    def failing(src, dst):
        if Path(dst) == table or Path(src).name.endswith(".old"):
            raise OSError(13, "Permission denied")
        return replace(src, dst)

    monkeypatch.setattr(os, "replace", failing)
    with pytest.raises(OSError, match="could not put back") as info:
        atomic_write_files({plan: b"new plan", table: b"new table"})
    monkeypatch.undo()
    kept = [p for p in tmp_path.iterdir() if p.name.endswith(".old")]
    assert len(kept) == 1 and kept[0].read_bytes() == b"old plan" and str(kept[0]) in str(info.value)
    assert table.read_bytes() == b"old table"
