"""Compiled C or in-process CasADi: one interface to the model functions of a structure.

``load_backend(structure)`` returns the functions of ``rlplan.functions`` either compiled
(generated C in a shared library, cached by a hash of everything that shapes it) or, when no
working C compiler is found, evaluated by CasADi in process. Cache entries are folders
``<tag>-<hash>`` holding the C source, header, library and a ``manifest.json``; a folder is
built under a temporary name and renamed into place, so a killed build never leaves a library
that later loads, and two processes building the same model both end with a correct one.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import socket
import subprocess
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import casadi as ca

from .cache import built_once
from .checks import is_integer
from .errors import BuildError, ScenarioError
from .functions import build_functions
from .model import kinematics_of, structure_tag
from .spatial_robot import SpatialStructure


#: bump when the generated code changes in a way the function graphs do not show
CODEGEN_VERSION = "2"
#: -ffp-contract=off: no fused multiply-add, so C and the CasADi interpreter agree to rounding
CFLAGS = ("-std=c99", "-O3", "-fPIC", "-shared", "-ffp-contract=off")
#: added when the compiler takes them (GCC >= 5, Clang >= 11), else left out: CasADi's helpers
#: (casadi_sq, casadi_copy, ...) are global functions, which a shared library calls through the
#: PLT and never inlines unless told nothing interposes them; inlined, the plan's functions
#: run 12-15 % faster with the same values to the bit
FAST_CFLAGS = ("-fno-semantic-interposition",)
COMPILED, CASADI = "compiled", "casadi"


class BackendWarning(UserWarning):
    """rlplan fell back from compiled C to in-process CasADi."""


@dataclass(frozen=True)
class Backend:
    """The functions of one structure and how they are evaluated (``kind``: compiled | casadi)."""

    structure: tuple[int, ...] | SpatialStructure
    kind: str
    functions: dict[str, ca.Function] = field(repr=False)
    library: Path | None = None
    key: str = ""
    #: cached buffer-interface wrappers (rlplan.calls); not part of the backend's identity
    calls: dict = field(default_factory=dict, repr=False, compare=False)

    def __getitem__(self, name: str) -> ca.Function:
        return self.functions[name]

    def __contains__(self, name: str) -> bool:
        return name in self.functions


def default_cache_dir() -> Path:
    """RLPLAN_CACHE_DIR, else the project's ``generated/`` in a source checkout, else ~/.cache/rlplan."""
    env = os.environ.get("RLPLAN_CACHE_DIR")
    if env:
        return Path(env)
    checkout = Path(__file__).resolve().parent.parent / "generated"
    if checkout.is_dir() and os.access(checkout, os.W_OK):
        return checkout
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "rlplan"


@lru_cache(maxsize=8)
def compiler_identity(cc: str) -> str | None:
    """``cc --version`` first line, or None when ``cc`` does not run."""
    path = shutil.which(cc)
    if path is None:
        return None
    try:
        out = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return f"{path}: {out.stdout.splitlines()[0] if out.stdout else '?'}"


def find_compiler() -> str | None:
    """The C compiler to use: $CC when set (and only it: a compiler the user named that does
    not run is not silently replaced), else cc, else gcc; None when none runs."""
    named = os.environ.get("CC")
    for cc in [named] if named else ["cc", "gcc"]:
        if compiler_identity(cc):
            return cc
    return None


def no_compiler_reason() -> str:
    named = os.environ.get("CC")
    return f"no C compiler: $CC={named!r} does not run" if named else "no C compiler found (tried cc, gcc)"


def cache_key(functions: dict[str, ca.Function], cc: str) -> str:
    """Hash of the function graphs, the casadi version, the compiler and its flags."""
    digest = hashlib.sha256()
    for name in sorted(functions):
        digest.update(name.encode())
        digest.update(functions[name].serialize().encode())
    for part in (ca.__version__, compiler_identity(cc) or cc, " ".join(CFLAGS + FAST_CFLAGS), CODEGEN_VERSION):
        digest.update(part.encode())
    return digest.hexdigest()


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _read_manifest(folder: Path) -> dict | None:
    try:
        return json.loads((folder / "manifest.json").read_text())
    except (OSError, ValueError):
        return None


def _library_intact(folder: Path, manifest: dict) -> bool:
    library = folder / manifest.get("library", "")
    return library.is_file() and _sha256(library) == manifest.get("library_sha256")


def _load_folder(folder: Path, key: str, names: dict[str, str]) -> dict[str, ca.Function] | None:
    """The functions from a cache folder, or None when it is stale, corrupted or incomplete."""
    manifest = _read_manifest(folder)
    if not manifest or manifest.get("key") != key or manifest.get("casadi") != ca.__version__:
        return None
    if manifest.get("functions") != names:
        return None
    if not _library_intact(folder, manifest):
        return None
    library = folder / manifest["library"]
    try:
        return {role: ca.external(symbol, str(library)) for role, symbol in names.items()}
    except RuntimeError:
        return None


_DEFINITION = re.compile(r"^(?:static |CASADI_SYMBOL_EXPORT )*[A-Za-z_][\w\* ]*?\b\w+\(([^)]*)\) \{$")


def mark_parameters_used(source: str) -> str:
    """Add ``(void)name;`` for every parameter at the top of each function definition.

    CasADi's generated functions share one signature and leave some parameters unused, which
    ``-Wextra -Werror`` rejects; the casts make the C clean for onboard builds without a pragma.
    """
    out = []
    for line in source.splitlines():
        out.append(line)
        match = _DEFINITION.match(line)
        if match and match.group(1).strip() not in ("", "void"):
            names = [re.findall(r"\w+", part)[-1] for part in match.group(1).split(",")]
            out.append("  " + " ".join(f"(void){name};" for name in names))
    return "\n".join(out) + "\n"


def generate_sources(functions: dict[str, ca.Function], folder: Path, basename: str) -> Path:
    """Write the self-contained C99 source and header of ``functions`` into ``folder``."""
    generator = ca.CodeGenerator(f"{basename}.c", {"with_header": True, "verbose": False})
    for name in sorted(functions):
        generator.add(functions[name])
    generator.generate(str(folder) + os.sep)
    source = folder / f"{basename}.c"
    source.write_text(mark_parameters_used(source.read_text()))
    return source


def _compile(source: Path, library: Path, cc: str) -> tuple[str, ...]:
    """Compile ``source`` into ``library``; returns the flags used: CFLAGS with FAST_CFLAGS, or
    CFLAGS alone when the compiler rejects those (the key hashes both, the compiler decides)."""
    for flags in (CFLAGS + FAST_CFLAGS, CFLAGS):
        cmd = [cc, *flags, "-o", str(library), str(source), "-lm"]
        try:
            out = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        except (OSError, subprocess.SubprocessError) as exc:
            raise BuildError(f"compiler {cc!r} did not run: {exc}") from exc
        if out.returncode == 0:
            return flags
    raise BuildError(f"compiling {source.name} with {cc!r} failed:\n{out.stderr[-2000:]}")


def build_library(structure: tuple[int, ...] | SpatialStructure, cache_dir: Path, cc: str, force: bool = False) -> tuple[Path, dict[str, ca.Function], str]:
    """Generate, compile and install the library of ``structure``; reuse it when the key matches
    (unless ``force``)."""
    functions = build_functions(structure)
    key = cache_key(functions, cc)
    tag = structure_tag(structure)
    folder = cache_dir / f"{tag}-{key[:16]}"
    names = {role: f.name() for role, f in functions.items()}
    loaded = None if force else _load_folder(folder, key, names)
    if loaded is not None:
        return folder, loaded, key
    cache_dir.mkdir(parents=True, exist_ok=True)
    remove_abandoned(cache_dir)
    work = Path(tempfile.mkdtemp(prefix=f".build-{tag}-{_builder()}-", dir=cache_dir))
    try:
        source = generate_sources(functions, work, tag)
        library = work / f"lib{tag}.so"
        flags = _compile(source, library, cc)
        manifest = {
            "key": key,
            "structure": list(structure),
            "kinematics": kinematics_of(structure).__name__,
            "casadi": ca.__version__,
            "compiler": compiler_identity(cc),
            "cflags": list(flags),
            "codegen_version": CODEGEN_VERSION,
            "library": library.name,
            "library_sha256": _sha256(library),
            "functions": names,
        }
        (work / "manifest.json").write_text(json.dumps(manifest, indent=2))
        os.chmod(work, 0o755)  # mkdtemp makes it private; the cache is shared like any build output
        _install(work, folder)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    loaded = _load_folder(folder, key, names)
    if loaded is None:
        raise BuildError(f"the library built in {folder} does not load")
    return folder, loaded, key


#: a build folder left this long (s) by a process that is gone is removed by the next build: a
#: pid means nothing in another pid namespace (a container) on the same host, whose live
#: builds keep writing their folder
ABANDONED_AGE = 3600.0


def _builder() -> str:
    """This process as its build folders name it: host and pid (a pid means nothing on another
    machine sharing the cache)."""
    return f"{re.sub(r'[^A-Za-z0-9_]', '_', socket.gethostname()) or 'host'}-{os.getpid()}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True  # another user's process (or no such number): not ours to judge
    return True


def remove_abandoned(cache_dir: Path, now: float | None = None) -> list[Path]:
    """Remove the build folders of this host's processes that are gone: a build killed (SIGTERM,
    SIGKILL) leaves its ``.build-<tag>-<host>-<pid>-*`` folder, which no ``finally`` removed.
    Only a folder untouched for ABANDONED_AGE is judged. Another host's folders, a live
    process's, and any folder not named this way are left alone."""
    host = _builder().rsplit("-", 1)[0]
    now = time.time() if now is None else now
    removed = []
    for work in Path(cache_dir).glob(".build-*-*-*-*"):
        parts = work.name.split("-")
        if len(parts) != 5 or parts[2] != host or not parts[3].isdecimal() or _alive(int(parts[3])):
            continue
        try:
            if not work.is_dir() or now - work.stat().st_mtime < ABANDONED_AGE:
                continue
        except OSError:  # another process removed it first
            continue
        shutil.rmtree(work, ignore_errors=True)
        removed.append(work)
    return removed


def _install(work: Path, folder: Path) -> None:
    """Rename the finished build into place; a stale or broken folder there is moved aside first."""
    for _ in range(3):
        try:
            os.rename(work, folder)
            return
        except OSError:
            existing = _read_manifest(folder)
            if existing is not None and existing == _read_manifest(work) and _library_intact(folder, existing):
                return  # another process installed the same build first
            stale = folder.with_name(f".stale-{folder.name}-{os.getpid()}")
            try:
                os.rename(folder, stale)
            except OSError:
                continue
            shutil.rmtree(stale, ignore_errors=True)
    raise BuildError(f"could not install the build into {folder}")


@lru_cache(maxsize=1)
def _warn_once(message: str) -> None:
    # a warning, not also a log record: the command line shows both, as the same line twice
    warnings.warn(message, BackendWarning, stacklevel=3)


def load_backend(structure: tuple[int, ...] | SpatialStructure, prefer: str = "auto", cache_dir: Path | None = None) -> Backend:
    """The model functions of ``structure``: compiled when a C compiler works, else in process.

    ``prefer``: "auto" (compiled with fallback), "compiled" (raise BuildError if impossible) or
    "casadi" (in process, no compiler needed).
    """
    if prefer not in ("auto", COMPILED, CASADI):
        raise ValueError(f"prefer must be 'auto', 'compiled' or 'casadi', got {prefer!r}")
    structure = normalized_structure(structure)
    if prefer == CASADI:
        return Backend(structure, CASADI, build_functions(structure))
    return _load_compiled(structure, prefer, Path(cache_dir) if cache_dir else default_cache_dir())


def normalized_structure(structure) -> tuple[int, ...] | SpatialStructure:
    """A planar structure as a tuple of ints (so (3, 3) and [3, 3] share a cache entry); a
    SpatialStructure as it is. ScenarioError unless every arm has a whole, positive number of links."""
    if isinstance(structure, SpatialStructure):
        return structure
    if isinstance(structure, (str, bytes)) or not hasattr(structure, "__iter__"):
        raise ScenarioError("structure", f"must be links per arm, e.g. (3, 3), got {structure!r}")
    links = tuple(structure)
    if not links or not all(is_integer(n) and n >= 1 for n in links):
        raise ScenarioError("structure", f"must be links per arm, each a whole number of at least 1, e.g. (3, 3), got {structure!r}")
    return tuple(int(n) for n in links)


@built_once(maxsize=16)
def _load_compiled(structure: tuple[int, ...] | SpatialStructure, prefer: str, cache_dir: Path) -> Backend:
    cc = find_compiler()
    try:
        if cc is None:
            raise BuildError(no_compiler_reason())
        folder, functions, key = build_library(structure, cache_dir, cc)
    except BuildError as exc:
        if prefer == COMPILED:
            raise
        _warn_once(f"using in-process CasADi instead of compiled C ({exc})".splitlines()[0])
        return Backend(structure, CASADI, build_functions(structure))
    return Backend(structure, COMPILED, functions, folder, key)


@dataclass(frozen=True)
class Generated:
    """What ``generate`` did: the cache folder, the seconds it took, whether it reused a build."""

    folder: Path
    seconds: float
    reused: bool


def write_sources(structure: tuple[int, ...] | SpatialStructure, folder: Path) -> tuple[Path, Path]:
    """The self-contained C99 source and header of ``structure``'s functions, written into
    ``folder`` together (no compiler needed: to cross-compile them for a flight computer)."""
    from .results import atomic_write_files

    structure = normalized_structure(structure)
    tag = structure_tag(structure)
    folder = Path(folder)
    with tempfile.TemporaryDirectory() as scratch:
        generate_sources(build_functions(structure), Path(scratch), tag)
        files = {folder / f"{tag}{suffix}": (Path(scratch) / f"{tag}{suffix}").read_bytes() for suffix in (".c", ".h")}
    return atomic_write_files(files)


def generate(structure: tuple[int, ...] | SpatialStructure, cache_dir: Path | None = None, force: bool = False) -> Generated:
    """Generate and compile the C functions of ``structure`` (the ``codegen`` step).

    Reuses a current build unless ``force``; raises BuildError when no compiler works.
    """
    import time

    cache_dir = Path(cache_dir) if cache_dir else default_cache_dir()
    cc = find_compiler()
    if cc is None:
        raise BuildError(f"{no_compiler_reason()}: building the library needs one (--sources-only writes the C alone)")
    started = time.perf_counter()
    structure = normalized_structure(structure)
    functions = build_functions(structure)
    key = cache_key(functions, cc)
    reused = not force and _load_folder(cache_dir / f"{structure_tag(structure)}-{key[:16]}", key,
                                        {r: f.name() for r, f in functions.items()}) is not None
    folder, _, _ = build_library(structure, cache_dir, cc, force=force)
    _load_compiled.cache_clear()
    return Generated(folder, time.perf_counter() - started, reused)
