"""Saving and loading results: an ``.npz`` of arrays plus a JSON header, written atomically.

The header records the format, the scenario and its hash, the backend and versions, and a
SHA-256 of every array, so a truncated or tampered file is refused on load. Files are
written to a temporary name in the same folder and renamed into place: an interrupted run
never leaves a partial file or overwrites an earlier result.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import re
import secrets
import shutil
import signal
import tempfile
import threading
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .errors import ResultFileError
from .plan import Plan, SegmentRecord, Stop

FORMAT = "rlplan-result/2"
#: the formats read, each with whether its header must checksum itself: the first version's did not
READABLE = {"rlplan-result/1": False, FORMAT: True}
PLAN_ARRAYS = ("t", "q", "qdot", "qddot", "x_h", "xdot_h", "S", "S_J_g", "S_J_g_arms", "segment", "residual", "error")


def json_safe(value):
    """``value`` as strict JSON can hold it: NaN and infinities as null (JSON has no NaN, and
    jq, JavaScript and most readers refuse Python's), numpy scalars and arrays and paths as Python."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, Path):
        return str(value)
    return value


def json_bytes(value, indent: int | None = 1) -> bytes:
    """Strict JSON of ``value`` (``json_safe``), for files other programs read."""
    return json.dumps(json_safe(value), indent=indent, allow_nan=False).encode()


@contextlib.contextmanager
def _interrupts_deferred():
    """Hold a Ctrl-C that arrives inside the block until it ends, then raise it: a write is then
    either complete or never started, with no temporary file left between the two."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    seen: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if seen:
        raise KeyboardInterrupt


def _temporary(path: Path, data: bytes) -> str:
    """``data`` in a new temporary file beside ``path``, synced to disk; its name."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o644)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return tmp


def _kept(path: Path) -> str:
    """A second name for ``path``'s present content (a hard link, or a copy where the file
    system has none), to put back should a later rename of the same set fail."""
    keep = str(path.parent / f".{path.name}.{secrets.token_hex(6)}.old")
    try:
        os.link(path, keep)
    except OSError:
        try:
            shutil.copy2(path, keep)
        except BaseException:
            Path(keep).unlink(missing_ok=True)
            raise
    return keep


def atomic_write_files(files: dict[Path, bytes]) -> tuple[Path, ...]:
    """Write each of ``files`` ({path: data}) through a temporary file in its folder, then
    rename them all with Ctrl-C held: the set (a plan and its CSV) is then all new or all as it
    was, also when a rename fails (an unwritable CSV beside a plan). Should putting a file back
    fail too, its earlier content stays beside it and the error says where."""
    paths = [Path(p) for p in files]
    if len({os.path.realpath(p) for p in paths}) != len(paths):
        raise ValueError(f"a set of files names one file twice: {[str(p) for p in paths]}")
    current = paths[0] if paths else None
    try:
        with _interrupts_deferred():
            temporary, kept, replaced, stranded = {}, {}, [], {}
            try:
                for current, data in zip(paths, files.values()):
                    current.parent.mkdir(parents=True, exist_ok=True)
                    temporary[current] = _temporary(current, data)
                for current in paths:
                    if len(paths) > 1 and current.exists():
                        kept[current] = _kept(current)
                    os.replace(temporary[current], current)
                    del temporary[current]
                    replaced.append(current)
            except BaseException as failure:
                for path in reversed(replaced):  # back to the set as it was, each file as far as it goes
                    try:
                        if path in kept:
                            os.replace(kept[path], path)
                            del kept[path]
                        else:
                            path.unlink(missing_ok=True)
                    except OSError:
                        stranded[path] = kept.pop(path, None)
                if stranded:
                    where = "; ".join(f"{path} (its earlier content is in {old})" if old else str(path)
                                      for path, old in stranded.items())
                    raise OSError(getattr(failure, "errno", None) or 5, f"could not put back {where}",
                                  str(next(iter(stranded)))) from failure
                raise
            finally:
                for name in (*temporary.values(), *kept.values()):
                    Path(name).unlink(missing_ok=True)
    except OSError as exc:  # the user's path, not the temporary file's, is what the message must name
        if exc.filename in {str(p) for p in paths}:
            raise
        raise type(exc)(exc.errno, exc.strerror, str(current)) from None
    return tuple(paths)


def atomic_write_bytes(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    return atomic_write_files({Path(path): data})[0]


def file_stem(label: str) -> str:
    """A scenario's label (name and case) as a file name: every character but letters, digits,
    "-" and "." as "_", so that a name of "../x" or "a/b" stays in the folder it is written to."""
    stem = re.sub(r"[^A-Za-z0-9.\-]", "_", label)
    return "_" + stem if stem.startswith(".") else stem


def _digest(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array).tobytes() + str(array.dtype).encode() + str(array.shape).encode()).hexdigest()


#: the header's field holding the checksum of the rest of the header
HEADER_DIGEST = "header_sha256"


def _header_digest(header: dict) -> str:
    """sha256 of the header's fields but its own checksum, as canonical JSON."""
    rest = {k: v for k, v in header.items() if k != HEADER_DIGEST}
    return hashlib.sha256(json.dumps(rest, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def save_arrays(path: Path, kind: str, arrays: dict[str, np.ndarray], header: dict) -> Path:
    """Write an npz of ``arrays`` with a ``header`` (JSON) that checksums them and itself."""
    return atomic_write_bytes(path, arrays_bytes(kind, arrays, header))


def arrays_bytes(kind: str, arrays: dict[str, np.ndarray], header: dict) -> bytes:
    """The npz file ``save_arrays`` writes, as bytes (to write it with another file at once)."""
    header = {**header, "format": FORMAT, "kind": kind, "arrays": {k: _digest(np.asarray(v)) for k, v in arrays.items()}}
    header = json.loads(json.dumps(header, default=str))  # the values as they will be read back
    header[HEADER_DIGEST] = _header_digest(header)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, __header__=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8), **arrays)
    return buffer.getvalue()


def load_arrays(path: Path, kind: str) -> tuple[dict[str, np.ndarray], dict]:
    """The arrays and header of a result file, verified; ResultFileError if anything is off."""
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            if handle.read(4) != b"PK\x03\x04":  # not a zip archive: numpy would advise unpickling it
                raise ResultFileError(f"{path}: not an rlplan result (not an .npz archive)")
            handle.seek(0)
            data = np.load(handle, allow_pickle=False)
            if not isinstance(data, np.lib.npyio.NpzFile):
                raise ResultFileError(f"{path}: not an rlplan result (a single array, not an archive)")
            with data:
                contents = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise ResultFileError(f"{path}: no such file") from None
    except ResultFileError:
        raise
    except Exception as exc:  # noqa: BLE001
        # a damaged archive fails wherever the damage is read: the zip reader (BadZipFile,
        # NotImplementedError), the decompressor (zlib.error), the .npy header parser
        # (ValueError, SyntaxError, tokenize.TokenError) ...: each means the file is unusable
        raise ResultFileError(f"{path}: not a readable rlplan result ({type(exc).__name__}: {exc})") from None
    if "__header__" not in contents:
        raise ResultFileError(f"{path}: no rlplan header")
    try:
        header = json.loads(contents.pop("__header__").tobytes().decode())
    except (ValueError, UnicodeDecodeError):
        raise ResultFileError(f"{path}: the header is corrupted") from None
    if not isinstance(header, dict) or not isinstance(header.get("arrays", {}), dict):
        raise ResultFileError(f"{path}: the header is corrupted (not a table of fields)")
    if header.get("format") not in READABLE or header.get("kind") != kind:
        raise ResultFileError(f"{path}: expected a {FORMAT} {kind!r} file, found {header.get('format')!r} {header.get('kind')!r}")
    # a file of the first format (before 2026-12-24) has no header checksum: its arrays' checksums still hold
    if READABLE[header["format"]] and header.get(HEADER_DIGEST) != _header_digest(header):
        raise ResultFileError(f"{path}: the header does not match its checksum (its scenario, metadata or "
                              "checksums were modified)")
    expected = header.get("arrays", {})
    if set(expected) != set(contents):
        raise ResultFileError(f"{path}: arrays {sorted(set(expected) ^ set(contents))} are missing or unexpected")
    for name, digest in expected.items():
        if _digest(contents[name]) != digest:
            raise ResultFileError(f"{path}: array {name!r} does not match its checksum (the file was modified)")
    return contents, header


def save_plan(plan: Plan, path: Path, metadata: dict | None = None) -> Path:
    """Write ``plan`` to ``path`` (.npz) with ``metadata`` in its header: the CLI's plan files
    carry the scenario there (``{"scenario": scenario.resolved}``), which ``rlplan simulate``
    and ``animate`` read; ``load_plan`` reads the plan back."""
    return atomic_write_bytes(path, plan_bytes(plan, metadata))


def plan_bytes(plan: Plan, metadata: dict | None = None) -> bytes:
    """The plan file ``save_plan`` writes, as bytes."""
    arrays = {name: getattr(plan, name) for name in PLAN_ARRAYS}
    if plan.stop is not None:
        arrays["stop_q"] = plan.stop.q
    header = {
        "status": plan.status,
        "backend": plan.backend,
        "scenario_hash": plan.scenario_hash,
        "arm_links": list(plan.arm_links),
        "base_dof": plan.base_dof,
        "segments": [asdict(s) for s in plan.segments],
        "stop": None if plan.stop is None else {k: v for k, v in asdict(plan.stop).items() if k != "q"},
        "metadata": metadata or {},
    }
    return arrays_bytes("plan", arrays, header)


def load_plan(path: Path) -> Plan:
    """The plan in a plan file (``save_plan``'s, or the CLI's), its checksums verified; its
    metadata is ``plan_metadata(path)``."""
    arrays, header = load_arrays(path, "plan")
    try:
        segments = tuple(SegmentRecord(s["level"], tuple(s["independent"]), s["t0"], s["t1"]) for s in header["segments"])
        stop = None
        if header["stop"] is not None:
            stop = Stop(q=arrays.pop("stop_q"), **header["stop"])
        arm_links = tuple(int(k) for k in header.get("arm_links", ()))
        base_dof = _base_dof(path, header, arrays["q"].shape[1], arm_links)
        return Plan(**{name: arrays[name] for name in PLAN_ARRAYS}, segments=segments, status=header["status"],
                    stop=stop, backend=header["backend"], scenario_hash=header["scenario_hash"],
                    arm_links=arm_links, base_dof=base_dof)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ResultFileError(f"{path}: incomplete plan header ({exc})") from None


#: the base's entries in q: in the plane (x, y, theta), in 3-D (the CoM and a quaternion)
BASE_DOFS = (3, 7)


def _base_dof(path: Path, header: dict, columns: int, arm_links: tuple[int, ...]) -> int:
    """The base's entries in q. A file from before they were recorded that names its arms
    has them as q's columns less its joints (a spatial plan: 7, not the plane's 3); one that
    names neither is from before the spatial model, so planar."""
    if "base_dof" in header:
        base_dof = int(header["base_dof"])
    else:
        base_dof = columns - sum(arm_links) if arm_links else BASE_DOFS[0]
    if base_dof not in BASE_DOFS or (arm_links and base_dof + sum(arm_links) != columns):
        raise ResultFileError(f"{path}: q has {columns} columns, which do not hold a base of {base_dof} entries "
                              f"and arms of {list(arm_links)} joints")
    return base_dof


def plan_metadata(path: Path) -> dict:
    """The ``metadata`` a plan was saved with (scenario, versions ...)."""
    return load_arrays(path, "plan")[1].get("metadata", {})
