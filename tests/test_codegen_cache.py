"""The generated-C cache: damaged entries are rebuilt (never loaded), concurrent builds agree,
a missing or failing compiler falls back to in-process CasADi once, and the generated C stands
on its own (strict C99, callable from a plain C program without Python)."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import casadi
import numpy as np
import pytest

from rlplan import backend as backend_module
from rlplan.backend import build_library, find_compiler, generate, load_backend
from rlplan.errors import BuildError
from rlplan.functions import build_functions
from rlplan.model import structure_tag
from rlplan.scenario import load_scenario

STRUCTURE = (1,)  # one arm of one link: a few seconds to compile
TAG = structure_tag(STRUCTURE)
CC = find_compiler()
ROLES = ("inertia", "velocity_terms", "jacobians", "forward_dynamics", "inverse_dynamics", "momentum", "observe")



@pytest.fixture(autouse=True)
def _a_compiler():
    """These tests build libraries: without a C compiler they fail, saying so, rather than skip."""
    if CC is None:
        pytest.fail("the code-generation tests need a C compiler: install gcc or cc, or set $CC")


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def inputs(function: casadi.Function, seed: int = 3) -> list[np.ndarray]:
    """Inputs of a physically sensible size and sign: every value in [0.2, 1] (masses, lengths,
    inertias and CoM offsets positive)."""
    rng = np.random.default_rng(seed)
    return [rng.uniform(0.2, 1.0, function.size_in(i)) for i in range(function.n_in())]


def evaluate(functions, roles=ROLES) -> dict[str, list[np.ndarray]]:
    return {role: [np.asarray(out) for out in functions[role].call(inputs(functions[role]))] for role in roles}


def assert_same_values(functions, reference=None) -> None:
    """The functions give the in-process CasADi values (the C is compiled without FMA
    contraction, so it agrees with the interpreter to rounding)."""
    reference = reference or build_functions(STRUCTURE)
    got, want = evaluate(functions), evaluate(reference)
    for role in ROLES:
        for g, w in zip(got[role], want[role]):
            assert np.all(np.isfinite(w))
            np.testing.assert_allclose(g, w, rtol=1e-13, atol=1e-13, err_msg=role)


def entries(cache: Path) -> list[str]:
    return sorted(p.name for p in cache.iterdir()) if cache.exists() else []


def assert_one_installed_entry(cache: Path, folder: Path, key: str) -> dict:
    """The cache holds exactly the installed folder (no .build-* or .stale-* leftovers), and its
    manifest describes the library it sits next to."""
    assert entries(cache) == [folder.name], entries(cache)
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["key"] == key
    assert manifest["casadi"] == casadi.__version__
    assert manifest["structure"] == list(STRUCTURE)
    assert manifest["functions"] == {role: f.name() for role, f in build_functions(STRUCTURE).items()}
    assert sha256(folder / manifest["library"]) == manifest["library_sha256"]
    return manifest


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    """A good build of STRUCTURE, to copy into fresh caches (each copy is a new file, so the
    dynamic loader never hands back a library this process loaded from elsewhere)."""
    cache = tmp_path_factory.mktemp("template-cache")
    folder, functions, key = build_library(STRUCTURE, cache, CC)
    assert_one_installed_entry(cache, folder, key)
    return folder, key


@pytest.fixture
def cache_copy(template, tmp_path):
    folder, key = template
    cache = tmp_path / "cache"
    cache.mkdir()
    shutil.copytree(folder, cache / folder.name)
    return cache, cache / folder.name, key


@pytest.fixture
def spies(monkeypatch):
    """Count compilations and record the SHA-256 of every library file casadi.external opens."""
    compiled, loaded = [], []
    real_compile, real_external = backend_module._compile, casadi.external

    def compile_(source, library, cc):
        compiled.append(library)
        return real_compile(source, library, cc)

    def external(name, *args):
        if args and isinstance(args[0], str):
            loaded.append(sha256(Path(args[0])))
        return real_external(name, *args)

    monkeypatch.setattr(backend_module, "_compile", compile_)
    monkeypatch.setattr(casadi, "external", external)
    return compiled, loaded


def test_an_intact_cache_entry_is_reused_without_compiling(cache_copy, spies):
    cache, folder, key = cache_copy
    compiled, loaded = spies
    before = sha256(folder / f"lib{TAG}.so")
    got_folder, functions, got_key = build_library(STRUCTURE, cache, CC)
    assert (got_folder, got_key) == (folder, key)
    assert compiled == []
    assert loaded and set(loaded) == {before}
    assert_one_installed_entry(cache, folder, key)
    assert_same_values(functions)


def _flip_bytes(folder: Path) -> None:
    library = folder / f"lib{TAG}.so"
    data = bytearray(library.read_bytes())
    middle = len(data) // 2
    for i in range(middle, middle + 64):
        data[i] ^= 0xFF
    library.write_bytes(bytes(data))


def _truncate(folder: Path) -> None:
    library = folder / f"lib{TAG}.so"
    library.write_bytes(library.read_bytes()[: len(library.read_bytes()) // 2])


def _edit_manifest(**changes):
    def edit(folder: Path) -> None:
        manifest = json.loads((folder / "manifest.json").read_text())
        for key, value in changes.items():
            if isinstance(value, dict):
                manifest[key] = {**manifest[key], **value}
            else:
                manifest[key] = value
        (folder / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return edit


def _library_without_the_symbols(folder: Path) -> None:
    """A well-formed library that lacks the model functions, with a manifest that matches it."""
    source = folder / "other.c"
    source.write_text("int rlplan_test_nothing(void);\nint rlplan_test_nothing(void) { return 0; }\n")
    library = folder / f"lib{TAG}.so"
    subprocess.run([CC, "-shared", "-fPIC", "-o", str(library), str(source)], check=True)
    source.unlink()
    _edit_manifest(library_sha256=sha256(library))(folder)


DAMAGE = {
    "library-bytes-flipped": _flip_bytes,
    "library-truncated": _truncate,
    "library-deleted": lambda folder: (folder / f"lib{TAG}.so").unlink(),
    "manifest-wrong-key": _edit_manifest(key="0" * 64),
    "manifest-wrong-casadi-version": _edit_manifest(casadi="0.0.1"),
    "manifest-names-a-missing-symbol": _edit_manifest(functions={"inertia": f"{TAG}_no_such_function"}),
    "library-lacks-the-symbols": _library_without_the_symbols,
    "manifest-not-json": lambda folder: (folder / "manifest.json").write_text('{"key": '),
}


#: which public entry point meets the damaged entry: build_library, load_backend or generate
ENTRY = {
    "library-bytes-flipped": "load_backend",
    "library-truncated": "build_library",
    "library-deleted": "generate",
    "manifest-wrong-key": "build_library",
    "manifest-wrong-casadi-version": "generate",
    "manifest-names-a-missing-symbol": "build_library",
    "library-lacks-the-symbols": "load_backend",
    "manifest-not-json": "build_library",
}


def _through(entry: str, cache: Path):
    """(folder, functions, key) from the damaged cache through one entry point."""
    if entry == "build_library":
        return build_library(STRUCTURE, cache, CC)
    if entry == "load_backend":
        backend = load_backend(STRUCTURE, prefer="compiled", cache_dir=cache)
        assert backend.kind == "compiled"
        return backend.library, backend.functions, backend.key
    result = generate(STRUCTURE, cache)
    assert not result.reused, "generate reported the damaged entry as reused"
    folder, functions, key = build_library(STRUCTURE, cache, CC)
    assert folder == result.folder
    return folder, functions, key


@pytest.mark.parametrize("damage", list(DAMAGE), ids=list(DAMAGE))
def test_a_damaged_cache_entry_is_rebuilt_not_loaded(cache_copy, spies, damage):
    cache, folder, key = cache_copy
    compiled, loaded = spies
    DAMAGE[damage](folder)
    damaged = sha256(folder / f"lib{TAG}.so") if (folder / f"lib{TAG}.so").exists() else None
    got_folder, functions, got_key = _through(ENTRY[damage], cache)
    assert (got_folder, got_key) == (folder, key)
    assert len(compiled) == 1, f"the damaged entry ({damage}) was not rebuilt"
    manifest = assert_one_installed_entry(cache, folder, key)
    if damage == "library-lacks-the-symbols":
        # intact as a file, so only opening it shows what it lacks; it is then replaced
        assert loaded[0] == damaged and set(loaded[1:]) == {manifest["library_sha256"]}
    else:
        # every library casadi opened is the rebuilt one: the damaged file was never loaded
        assert loaded and set(loaded) == {manifest["library_sha256"]}
    assert_same_values(functions)
    # and the next process reuses the repaired entry
    compiled.clear()
    build_library(STRUCTURE, cache, CC)
    assert compiled == []


# ---------------------------------------------------------------- two processes, one cache

WORKER = textwrap.dedent("""
    import json, sys, time
    from pathlib import Path
    import numpy as np
    from rlplan.backend import build_library, find_compiler
    from rlplan.functions import build_functions

    cache, ready, go = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
    structure = tuple(json.loads(sys.argv[4]))
    build_functions(structure)  # the symbolic work first, so both compilers start together
    ready.touch()
    deadline = time.monotonic() + 60
    while not go.exists() and time.monotonic() < deadline:
        time.sleep(0.002)
    folder, functions, key = build_library(structure, cache, find_compiler())
    f = functions["inertia"]
    rng = np.random.default_rng(3)
    args = [rng.uniform(0.2, 1.0, f.size_in(i)) for i in range(f.n_in())]
    print(json.dumps({"folder": str(folder), "key": key, "H": np.asarray(f.call(args)[0]).tolist()}))
""")


def test_two_processes_building_into_one_empty_cache_both_succeed(tmp_path):
    cache = tmp_path / "shared-cache"
    go = tmp_path / "go"
    workers = []
    for i in range(2):
        ready = tmp_path / f"ready{i}"
        workers.append((ready, subprocess.Popen(
            [sys.executable, "-c", WORKER, str(cache), str(ready), str(go), json.dumps(list(STRUCTURE))],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)))
    deadline = time.monotonic() + 60
    while not all(r.exists() for r, _ in workers) and time.monotonic() < deadline:
        time.sleep(0.01)
    go.touch()
    results = []
    for _, process in workers:
        out, err = process.communicate(timeout=300)
        assert process.returncode == 0, err
        results.append(json.loads(out.strip().splitlines()[-1]))
    assert results[0]["folder"] == results[1]["folder"] and results[0]["key"] == results[1]["key"]
    folder = Path(results[0]["folder"])
    assert_one_installed_entry(cache, folder, results[0]["key"])
    reference = build_functions(STRUCTURE)["inertia"]
    want = np.asarray(reference.call(inputs(reference))[0])
    for result in results:
        np.testing.assert_allclose(np.asarray(result["H"]), want, rtol=1e-13, atol=1e-13)
    # the installed library loads in a third process (this one) without a rebuild
    folder_again, functions, _ = build_library(STRUCTURE, cache, CC)
    assert folder_again == folder
    assert_one_installed_entry(cache, folder, results[0]["key"])
    assert_same_values(functions)


# ---------------------------------------------------------------- no compiler, a broken compiler

FALLBACK = textwrap.dedent("""
    import json, sys, warnings
    from pathlib import Path
    import numpy as np
    from rlplan import backend
    from rlplan.errors import BuildError
    from rlplan.functions import build_functions

    cache = Path(sys.argv[1])
    structures = [tuple(s) for s in json.loads(sys.argv[2])]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        loaded = [backend.load_backend(s, cache_dir=cache) for s in structures]
    report = {
        "kinds": [b.kind for b in loaded],
        "backend_warnings": [str(w.message) for w in caught if issubclass(w.category, backend.BackendWarning)],
        "other_warnings": [f"{w.category.__name__}: {w.message}" for w in caught
                           if not issubclass(w.category, backend.BackendWarning)],
    }
    f, ref = loaded[0]["inertia"], build_functions(structures[0])["inertia"]
    args = [np.random.default_rng(3).uniform(0.2, 1.0, f.size_in(i)) for i in range(f.n_in())]
    report["same_values"] = bool(np.array_equal(np.asarray(f.call(args)[0]), np.asarray(ref.call(args)[0])))
    for name, call in (("compiled", lambda: backend.load_backend(structures[0], prefer="compiled", cache_dir=cache)),
                       ("generate", lambda: backend.generate(structures[0], cache))):
        try:
            call()
            report[name] = None
        except BuildError as exc:
            report[name] = str(exc)
    print(json.dumps(report))
""")


def _fallback_run(tmp_path, env_changes: dict, structures) -> dict:
    env = {**os.environ, **env_changes}
    out = subprocess.run([sys.executable, "-c", FALLBACK, str(tmp_path / "cache"), json.dumps(structures)],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_without_a_compiler_rlplan_falls_back_once(tmp_path):
    empty = tmp_path / "empty-path"
    empty.mkdir()
    report = _fallback_run(tmp_path, {"CC": str(tmp_path / "no" / "such" / "cc"), "PATH": str(empty)},
                           [[1], [2], [1]])
    assert report["kinds"] == ["casadi"] * 3
    assert len(report["backend_warnings"]) == 1, report["backend_warnings"]
    assert "compiler" in report["backend_warnings"][0] and "\n" not in report["backend_warnings"][0]
    assert report["other_warnings"] == []
    assert report["same_values"]
    for name in ("compiled", "generate"):
        assert report[name] is not None, f"{name}: no BuildError without a compiler"
        assert "no C compiler" in report[name], report[name]
    assert entries(tmp_path / "cache") == []


FAKE_CC = {
    # exits 1 for everything, even --version: not a compiler at all
    "always-exits-1": "#!/bin/sh\necho 'fakecc: broken' >&2\nexit 1\n",
    # answers --version, then fails to compile
    "fails-to-compile": "#!/bin/sh\nif [ \"$1\" = \"--version\" ]; then echo 'fakecc 1.0'; exit 0; fi\n"
                        "echo 'fakecc: internal compiler error' >&2\nexit 1\n",
}


@pytest.mark.parametrize("kind", list(FAKE_CC))
def test_a_failing_compiler_falls_back_once(tmp_path, kind):
    empty = tmp_path / "empty-path"
    empty.mkdir()
    fake = tmp_path / "fakecc"
    fake.write_text(FAKE_CC[kind])
    fake.chmod(0o755)
    report = _fallback_run(tmp_path, {"CC": str(fake), "PATH": str(empty)}, [[1], [1]])
    assert report["kinds"] == ["casadi"] * 2
    assert len(report["backend_warnings"]) == 1, report["backend_warnings"]
    assert "\n" not in report["backend_warnings"][0]
    assert report["other_warnings"] == []
    assert report["same_values"]
    assert report["compiled"] is not None, "prefer='compiled' did not raise BuildError"
    if kind == "fails-to-compile":
        assert "failed" in report["compiled"] and "fakecc" in report["compiled"], report["compiled"]
        assert "internal compiler error" in report["compiled"]  # the compiler's own message
    else:
        assert "no C compiler" in report["compiled"], report["compiled"]
    # nothing installed and no temporary build folder left behind
    leftovers = [name for name in entries(tmp_path / "cache") if name.startswith(TAG) or name.startswith(".")]
    assert leftovers == [], leftovers


def test_build_library_raises_build_error_when_the_compiler_fails(tmp_path):
    fake = tmp_path / "fakecc"
    fake.write_text(FAKE_CC["fails-to-compile"])
    fake.chmod(0o755)
    with pytest.raises(BuildError, match="internal compiler error"):
        build_library(STRUCTURE, tmp_path / "cache", str(fake))
    assert entries(tmp_path / "cache") == []


def test_a_killed_build_s_folder_is_removed_by_the_next_build(tmp_path):
    """A build stopped by SIGTERM leaves its work folder (no ``finally`` runs): a later build in
    that cache removes it once it is ABANDONED_AGE old, but not a live process's, another
    host's, a recent one (a live build in another pid namespace), nor a folder no process names."""
    cache = tmp_path / "cache"
    tag, host = structure_tag(STRUCTURE), backend_module._builder().rsplit("-", 1)[0]
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True).stdout.strip()
    dead = cache / f".build-{tag}-{host}-{gone}-abc_123"
    recent = cache / f".build-{tag}-{host}-{gone}-rec_000"
    live = cache / f".build-{tag}-{host}-{os.getpid()}-def_456"
    elsewhere = cache / f".build-{tag}-another_host-{gone}-jkl_012"
    unnamed = cache / f".build-{tag}-ghi_789"
    old = time.time() - 2 * backend_module.ABANDONED_AGE
    for folder in (dead, recent, live, elsewhere, unnamed):
        (folder / "src").mkdir(parents=True)
        if folder is not recent:
            os.utime(folder, (old, old))
    killed = subprocess.run([sys.executable, "-c", "import os, signal, sys; sys.path.insert(0, sys.argv[1]); "
                             "from rlplan.backend import build_library, find_compiler; import rlplan.backend as b; "
                             "b._compile = lambda *a: os.kill(os.getpid(), signal.SIGTERM); "
                             f"build_library({STRUCTURE!r}, __import__('pathlib').Path(sys.argv[2]), find_compiler())",
                             str(Path(__file__).resolve().parent.parent), str(cache)], capture_output=True, text=True)
    assert killed.returncode == -signal.SIGTERM, killed.stderr
    assert not dead.exists()  # that build removed the dead process's old folder before starting its own
    kept = (recent, live, elsewhere, unnamed)
    assert all(folder.is_dir() for folder in kept)
    (left,) = [p for p in cache.glob(".build-*") if p not in kept]  # the killed build's own
    assert left.name.startswith(f".build-{tag}-{host}-") and (left / f"{tag}.c").exists()
    assert backend_module.remove_abandoned(cache) == []  # it is recent
    later = time.time() + 2 * backend_module.ABANDONED_AGE
    assert sorted(backend_module.remove_abandoned(cache, now=later)) == sorted([left, recent])
    assert live.is_dir() and elsewhere.is_dir() and unnamed.is_dir()


# ---------------------------------------------------------------- the generated C on its own

MAIN_C = """\
#include <stdio.h>
#include <stdlib.h>
#include "{header}"

int main(void) {{
  static const casadi_real q[{nq}] = {{ {q} }};
  static const casadi_real p[{np}] = {{ {p} }};
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i, j, k, nrow, ncol;
  const casadi_real **arg;
  casadi_real **res, *w, *H, *dense;
  casadi_int *iw;
  const casadi_int *sp;
  int mem;
  if ({fn}_n_in() != 2 || {fn}_n_out() < 1) return 2;
  {fn}_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = malloc(sizeof(*arg) * (size_t)(sz_arg > 2 ? sz_arg : 2));
  res = malloc(sizeof(*res) * (size_t)(sz_res > 1 ? sz_res : 1));
  iw = malloc(sizeof(*iw) * (size_t)(sz_iw > 0 ? sz_iw : 1));
  w = malloc(sizeof(*w) * (size_t)(sz_w > 0 ? sz_w : 1));
  sp = {fn}_sparsity_out(0);
  nrow = sp[0];
  ncol = sp[1];
  H = calloc((size_t)(nrow * ncol), sizeof(*H));
  dense = calloc((size_t)(nrow * ncol), sizeof(*dense));
  if (!arg || !res || !iw || !w || !H || !dense) return 3;
  arg[0] = q;
  arg[1] = p;
  res[0] = H;
  for (i = 1; i < sz_res; ++i) res[i] = 0;
  {fn}_incref();
  mem = {fn}_checkout();
  if ({fn}(arg, res, iw, w, mem)) return 4;
  {fn}_release(mem);
  {fn}_decref();
  if (sp[2] == 1) {{
    /* the compact dense pattern {{nrow, ncol, 1}}; a column-compressed one starts colind at 0 */
    for (k = 0; k < nrow * ncol; ++k) dense[k] = H[k];
  }} else {{
    const casadi_int *colind = sp + 2, *row = sp + 3 + ncol;
    for (j = 0; j < ncol; ++j)
      for (k = colind[j]; k < colind[j + 1]; ++k) dense[row[k] + j * nrow] = H[k];
  }}
  printf("%lld %lld\\n", (long long)nrow, (long long)ncol);
  for (i = 0; i < nrow; ++i) {{
    for (j = 0; j < ncol; ++j) printf("%.17g ", dense[i + j * nrow]);
    printf("\\n");
  }}
  free(arg); free(res); free(iw); free(w); free(H); free(dense);
  return 0;
}}
"""

STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]


def test_generated_c_compiles_standalone_and_gives_the_mass_matrix(paper_backend, paper_casadi, tmp_path):
    folder = Path(paper_backend.library)
    manifest = json.loads((folder / "manifest.json").read_text())
    tag = structure_tag(paper_backend.structure)
    name = paper_backend["inertia"].name()
    assert manifest["functions"]["inertia"] == name == f"{tag}_inertia"
    source, header = folder / f"{tag}.c", folder / f"{tag}.h"
    assert source.is_file() and header.is_file()

    # the generated C alone, strict C99: no warnings at all
    out = subprocess.run([CC, *STRICT, "-c", str(source), "-o", str(tmp_path / "model.o")],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and out.stderr.strip() == "", out.stderr

    # a plain C program that calls the mass-matrix function at the paper's start configuration
    s = load_scenario("paper:III-B")
    q0, p = np.asarray(s.q0, float), s.robot.parameters()
    main = tmp_path / "main.c"
    main.write_text(MAIN_C.format(header=header.name, fn=name, nq=len(q0), np=len(p),
                                  q=", ".join(repr(float(x)) for x in q0), p=", ".join(repr(float(x)) for x in p)))
    program = tmp_path / "inertia"
    out = subprocess.run([CC, *STRICT, f"-I{folder}", "-o", str(program), str(main), str(tmp_path / "model.o"), "-lm"],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and out.stderr.strip() == "", out.stderr
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    run = subprocess.run([str(program)], capture_output=True, text=True, timeout=60, env=env)
    assert run.returncode == 0, run.stderr
    lines = run.stdout.split("\n")
    nrow, ncol = (int(x) for x in lines[0].split())
    H_c = np.array([[float(x) for x in line.split()] for line in lines[1 : 1 + nrow]])
    assert H_c.shape == (nrow, ncol) == (len(q0), len(q0))

    H_py = np.asarray(paper_casadi["inertia"](q=q0, p=p)["H"])
    np.testing.assert_allclose(H_c, H_py, rtol=1e-12, atol=1e-12)
    H_compiled = np.asarray(paper_backend["inertia"](q=q0, p=p)["H"])
    np.testing.assert_allclose(H_c, H_compiled, rtol=1e-12, atol=1e-12)
    total_mass = s.robot.base.mass + sum(link.mass for arm in s.robot.arms for link in arm.links)
    assert total_mass == 560.0
    assert abs(H_c[0, 0] - 560.0) <= 1e-12 and abs(H_c[1, 1] - 560.0) <= 1e-12
    np.testing.assert_allclose(H_c, H_c.T, rtol=0, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(H_c) > 0)


def test_generated_sources_carry_no_unused_parameter_pragmas(paper_backend):
    """The -Wextra cleanliness comes from (void) casts, not from switching warnings off."""
    folder = Path(paper_backend.library)
    text = (folder / f"{structure_tag(paper_backend.structure)}.c").read_text()
    assert not re.search(r"#pragma\s+GCC\s+diagnostic\s+ignored", text)
