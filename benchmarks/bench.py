#!/usr/bin/env python3
"""rlplan benchmarks: where the time goes, from one generated function call to a whole plan.

    python benchmarks/bench.py [--quick] [--out DIR] [--quiet]      (or: rlplan bench)

For the paper's robot (``paper:III-B``, two arms of three links) it measures

1. one evaluation of the constraint matrices (``reaction_rows`` + ``jacobians``: Htilde_bh, J_g)
   and one planner step (``task_rate``), called (a) from a C loop (a harness written and
   compiled here against the generated C), (b) from Python through ``casadi.external`` of the
   generated library (ordinary call and ``Function.buffer()``), (c) from Python on the
   in-process CasADi functions (ordinary and buffer) and (d) as a plain NumPy implementation
   of the same equations (``NumpyModel`` below, checked against rlplan to 1e-9 first);
2. whole 120 s plans of the paper's cases at 10 ms and 1 ms output steps, how the time grows
   with the number of steps and with the links per arm (joint-level planner);
3. the simulator (120 s of the III-B plan under PD);
4. the optimal planner (``rlplan.optimal.optimize``) when it is importable;
5. the operation counts of the generated functions and the time they imply at this machine's
   measured scalar floating-point rate.

Every timing is repeated; the table shows the median, min, max and IQR of the repeats and
``x limit``: how many times slower than the limit of its section (the C loop for 1, the C-loop
time of the same integration steps for 2 and 3, the time implied by the operation count for 5).
Results go to ``<out>/bench-<timestamp>.json`` and ``<out>/latest.json``. ``--quick`` proves
that everything runs (few repeats, no 1 ms plans, 2 and 3 links in process) in well under a
minute. The machine is noisy: compare ratios measured in one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import gc
import hashlib
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import rlplan.calls as rlplan_calls
from rlplan.results import atomic_write_bytes, json_safe

ROOT = Path(__file__).resolve().parent.parent
try:
    import rlplan
except ImportError:  # a checkout that is not installed: use the package next to this folder
    sys.path.insert(0, str(ROOT))
    import rlplan

import casadi as ca

from rlplan import PlannerOptions, SegmentSpec, SimulationOptions, load_backend, load_scenario, plan_segments, simulate_plan
from rlplan.backend import Backend, compiler_identity, default_cache_dir, find_compiler
from rlplan.coordinates import coordinate_names, mask_of
from rlplan.calls import schedule
from rlplan.functions import CHUNK_STEPS, TAIL_STEPS
from rlplan.model import structure_tag
from rlplan.robot import Arm, Robot

PAPER = "paper:III-B"
CASES = ("III-B", "IV-A", "IV-B", "IV-C")
OPERATION_ROLES = ("task_rate", "joint_rate", "sim_rate", "reaction_rows", "jacobians", "forward_dynamics")
#: ordinary-call row labels
C_LOOP, NUMPY = "C loop", "numpy"


# ---------------------------------------------------------------- configuration and statistics

@dataclass(frozen=True)
class Config:
    """How hard to measure: repeats and the seconds one timed batch should last."""

    quick: bool
    repeats: int  # repeats of a per-call measurement
    batch_s: float  # target duration of one timed batch of calls
    run_repeats: int  # repeats of a whole plan / simulation
    run_budget_s: float  # at most this many seconds of repeats per plan row
    long_s: float  # a run longer than this is measured once, without a separate warm-up
    dts: tuple[float, ...]  # output steps of the paper-case plans
    growth_dts: tuple[float, ...]
    links: tuple[int, ...]
    links_prefer: str
    casadi_cases: tuple[str, ...]

    @staticmethod
    def make(quick: bool) -> "Config":
        if quick:
            return Config(True, 3, 0.02, 2, 2.0, 2.0, (0.01,), (0.1, 0.01), (2, 3), "casadi", ("III-B",))
        return Config(False, 7, 0.1, 5, 6.0, 8.0, (0.01, 0.001), (0.1, 0.01, 0.001), (2, 3, 4, 5, 6), "auto", CASES)


def summarize(samples) -> dict:
    """median, min, max, IQR (s) and n of repeated measurements."""
    a = np.asarray(samples, dtype=float)
    q1, q3 = np.percentile(a, [25, 75])
    return {"median": float(np.median(a)), "min": float(a.min()), "max": float(a.max()), "iqr": float(q3 - q1),
            "n": int(a.size), "samples": [float(x) for x in a]}


class _GcOff:
    """Garbage collection off while timing (collected once before)."""

    def __enter__(self):
        gc.collect()
        self.was = gc.isenabled()
        gc.disable()

    def __exit__(self, *exc):
        if self.was:
            gc.enable()


def time_calls(fn, cfg: Config, warmup: int = 20) -> tuple[list[float], int]:
    """Seconds per call of ``fn()``: ``cfg.repeats`` batches of N calls, N sized to ``cfg.batch_s``."""
    for _ in range(warmup):
        fn()
    n, elapsed = 1, 0.0
    perf = time.perf_counter
    while True:
        t0 = perf()
        for _ in range(n):
            fn()
        elapsed = perf() - t0
        if elapsed >= cfg.batch_s / 10 or n >= 1 << 22:
            break
        n *= 4
    n = max(1, int(n * cfg.batch_s / max(elapsed, 1e-9)))
    samples = []
    with _GcOff():
        for _ in range(cfg.repeats):
            t0 = perf()
            for _ in range(n):
                fn()
            samples.append((perf() - t0) / n)
    return samples, n


def time_runs(fn, cfg: Config) -> tuple[list[float], object]:
    """Seconds per run of ``fn()`` (a whole plan or simulation) and its last result.

    One warm-up run, then up to ``cfg.run_repeats`` timed runs within ``cfg.run_budget_s``; a run
    longer than ``cfg.long_s`` is timed once and that first run is the measurement.
    """
    perf = time.perf_counter
    with _GcOff():
        t0 = perf()
        result = fn()
        first = perf() - t0
    if first > cfg.long_s:
        return [first], result
    repeats = max(1, min(cfg.run_repeats, int(cfg.run_budget_s / max(first, 1e-9))))
    samples = []
    for _ in range(repeats):
        with _GcOff():
            t0 = perf()
            result = fn()
            samples.append(perf() - t0)
    return samples, result


def row(section: str, name: str, backend: str, samples, limit: float | None = None, **extra) -> dict:
    """One measured row: times in seconds; ``x_limit`` = median / limit."""
    out = {"section": section, "name": name, "backend": backend, **summarize(samples)}
    out["limit_s"] = limit
    out["x_limit"] = out["median"] / limit if limit else None
    out.update(extra)
    return out


# ---------------------------------------------------------------- machine

def machine_info() -> dict:
    cpu = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cc = find_compiler()
    try:
        affinity = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = None
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "cores_available": affinity,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "casadi": ca.__version__,
        "numpy": np.__version__,
        "rlplan": getattr(rlplan, "__version__", "?"),
        "compiler": compiler_identity(cc) if cc else None,
        "date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "loadavg_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


# ---------------------------------------------------------------- the plain NumPy model

def _perp(v: np.ndarray) -> np.ndarray:
    """z x v in the plane: the velocity of a point at offset v from a joint turning at 1 rad/s."""
    return np.array([-v[1], v[0]])


class NumpyModel:
    """The paper's equations in plain NumPy, as a user without rlplan would write them.

    Link positions by trigonometry, analytic planar Jacobians, the mass matrix as a sum over
    bodies, J_g = J_m - J_b H_b^-1 H_bm, Htilde_bm = H_bmw - H_bc H_bv^-1 H_bmv,
    Htilde_bh = Htilde_bm J_g^-1, then the partitioned task rates, J_g^-1 and the base twist
    from zero momentum (rlplan's ``task_rate``, including its projection onto null(Htilde_bm)).
    """

    def __init__(self, robot: Robot):
        self.base_mass, self.base_inertia = robot.base.mass, robot.base.inertia
        self.arms = [(np.asarray(arm.mount, float), arm.mount_angle,
                      [(l.length, l.mass, l.inertia, l.com) for l in arm.links]) for arm in robot.arms]
        self.nq = 3 + robot.n_joints

    def kinematics(self, q: np.ndarray):
        """Bodies [(m, I, Jv (2, nq), Jw (nq,))] and the end-effector Jacobian J (3k, nq)."""
        nq = self.nq
        xb, th = q[:2], q[2]
        c, s = math.cos(th), math.sin(th)
        R = np.array([[c, -s], [s, c]])
        Jv = np.zeros((2, nq))
        Jv[0, 0] = Jv[1, 1] = 1.0
        Jw = np.zeros(nq)
        Jw[2] = 1.0
        bodies = [(self.base_mass, self.base_inertia, Jv, Jw)]
        tips = []
        col = 3
        for mount, mount_angle, links in self.arms:
            joint = xb + R @ mount
            angle = th + mount_angle
            joints = []  # (column of q, position of the joint)
            for length, mass, inertia, com in links:
                angle += q[col]
                joints.append((col, joint))
                col += 1
                direction = np.array([math.cos(angle), math.sin(angle)])
                centre = joint + com * direction
                Jv = np.zeros((2, nq))
                Jv[0, 0] = Jv[1, 1] = 1.0
                Jv[:, 2] = _perp(centre - xb)
                Jw = np.zeros(nq)
                Jw[2] = 1.0
                for j, position in joints:
                    Jv[:, j] = _perp(centre - position)
                    Jw[j] = 1.0
                bodies.append((mass, inertia, Jv, Jw))
                joint = joint + length * direction
            J = np.zeros((3, nq))
            J[0, 0] = J[1, 1] = 1.0
            J[:2, 2] = _perp(joint - xb)
            J[2, 2] = 1.0
            for j, position in joints:
                J[:2, j] = _perp(joint - position)
                J[2, j] = 1.0
            tips.append(J)
        return bodies, np.vstack(tips)

    def constraint_matrices(self, q: np.ndarray):
        """(Htilde_bm (n,), Htilde_bh (N,), J_g (N, n)) and the blocks the rates need."""
        bodies, J = self.kinematics(q)
        H = np.zeros((self.nq, self.nq))
        for mass, inertia, Jv, Jw in bodies:
            H += mass * (Jv.T @ Jv) + inertia * np.outer(Jw, Jw)
        H_b, H_bm = H[:3, :3], H[:3, 3:]
        J_b, J_m = J[:, :3], J[:, 3:]
        J_g = J_m - J_b @ np.linalg.solve(H_b, H_bm)
        Htilde_bm = H_bm[2] - H_b[2, :2] @ np.linalg.solve(H_b[:2, :2], H_bm[:2])
        Htilde_bh = np.linalg.solve(J_g.T, Htilde_bm)
        return Htilde_bm, Htilde_bh, J_g, H_b, H_bm

    def task_rate(self, q: np.ndarray, w: np.ndarray, mask: np.ndarray):
        """(qdot, S): rlplan's ``task_rate`` with w = [u; xi_dot]."""
        N = len(mask)
        u, xi = w[:N], w[N:]
        Htilde_bm, A, J_g, H_b, H_bm = self.constraint_matrices(q)
        dependent = 1.0 - mask
        A_d = A * dependent
        gram = A_d @ A_d
        x_i = mask * u
        z = dependent * xi
        xdot = x_i - A_d * ((A @ x_i) / gram) + z - A_d * ((A_d @ z) / gram)
        phi_dot = np.linalg.solve(J_g, xdot)
        phi_dot -= Htilde_bm * ((Htilde_bm @ phi_dot) / (Htilde_bm @ Htilde_bm))
        v_b = -np.linalg.solve(H_b, H_bm @ phi_dot)
        return np.concatenate([v_b, phi_dot]), math.sqrt(max(gram, 0.0))


def _scaled_error(a, b) -> float:
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


def verify_numpy(model: NumpyModel, backend: Backend, p, states, mask, rng) -> float:
    """Largest scaled difference between NumpyModel and rlplan; raises above 1e-9."""
    worst = 0.0
    for q in states:
        u = rng.normal(scale=0.01, size=len(mask))
        xi = rng.normal(scale=0.01, size=len(mask))
        w = np.concatenate([u, xi])
        Htilde_bm, Htilde_bh, J_g, _, _ = model.constraint_matrices(q)
        rr = backend["reaction_rows"](q=q, p=p)
        jac = backend["jacobians"](q=q, p=p)
        qdot, S = model.task_rate(q, w, mask)
        ref_qdot, ref_S = backend["task_rate"](q, w, np.concatenate([mask, p]))
        for mine, ref in ((Htilde_bm, rr["Htilde_bm"]), (Htilde_bh, rr["Htilde_bh"]), (J_g, jac["J_g"]),
                          (qdot, ref_qdot), (S, ref_S)):
            worst = max(worst, _scaled_error(mine, np.asarray(ref)))
    if not worst <= 1e-9:
        raise RuntimeError(f"the NumPy implementation disagrees with rlplan by {worst:.3g} (scaled); not timing it")
    return worst


# ---------------------------------------------------------------- C harness (generated C in a C loop)

@dataclass
class CCall:
    role: str
    symbol: str
    inputs: list  # float64 arrays in CasADi's column-major order
    shapes: list  # input shapes, for the in-process check
    out_sizes: list


@dataclass
class CCase:
    name: str
    calls: list
    steps: int = 1  # integration steps per case call (chunks: CHUNK_STEPS)


HARNESS = r"""/* written by benchmarks/bench.py: time generated CasADi functions in a C loop */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "@HEADER@"

typedef int (*eval_t)(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int);
typedef int (*work_t)(casadi_int*, casadi_int*, casadi_int*, casadi_int*);
typedef int (*checkout_t)(void);
typedef void (*release_t)(int);

typedef struct {
  const char* symbol; eval_t eval; work_t work; checkout_t checkout; release_t release;
  int n_in; long in_offset[@MAXIO@]; int n_out; long out_size[@MAXIO@];
  const casadi_real** arg; casadi_real** res; casadi_int* iw; casadi_real* w; int mem;
} call_t;

typedef struct { const char* name; int n_calls; int call[@MAXCALLS@]; } case_t;

static call_t calls[] = {
@CALLS@
};
static const case_t cases[] = {
@CASES@
};

static double now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static void setup(call_t* c, const casadi_real* data) {
  casadi_int sz_arg = 0, sz_res = 0, sz_iw = 0, sz_w = 0;
  int i;
  if (c->work(&sz_arg, &sz_res, &sz_iw, &sz_w)) { fprintf(stderr, "%s_work failed\n", c->symbol); exit(3); }
  if (sz_arg < c->n_in) sz_arg = c->n_in;
  if (sz_res < c->n_out) sz_res = c->n_out;
  c->arg = calloc((size_t)sz_arg, sizeof *c->arg);
  c->res = calloc((size_t)sz_res, sizeof *c->res);
  c->iw = calloc((size_t)sz_iw + 1, sizeof *c->iw);
  c->w = calloc((size_t)sz_w + 1, sizeof *c->w);
  for (i = 0; i < c->n_in; i++) c->arg[i] = data + c->in_offset[i];
  for (i = 0; i < c->n_out; i++) c->res[i] = calloc((size_t)c->out_size[i] + 1, sizeof(casadi_real));
  c->mem = c->checkout();
}

static void run(const case_t* k, long n) {
  long it;
  int j;
  for (it = 0; it < n; it++) {
    for (j = 0; j < k->n_calls; j++) {
      call_t* c = &calls[k->call[j]];
      if (c->eval(c->arg, c->res, c->iw, c->w, c->mem)) { fprintf(stderr, "%s failed\n", c->symbol); exit(3); }
    }
  }
}

int main(int argc, char** argv) {
  FILE* f;
  long size, i, n, r;
  int c, j, repeats;
  double target, t0, t;
  casadi_real* data;
  if (argc != 4) { fprintf(stderr, "usage: %s inputs.bin seconds repeats\n", argv[0]); return 2; }
  f = fopen(argv[1], "rb");
  if (!f) { perror(argv[1]); return 2; }
  fseek(f, 0, SEEK_END);
  size = ftell(f);
  fseek(f, 0, SEEK_SET);
  data = malloc((size_t)size + sizeof(casadi_real));
  if (fread(data, 1, (size_t)size, f) != (size_t)size) { fprintf(stderr, "short read\n"); return 2; }
  fclose(f);
  target = atof(argv[2]);
  repeats = atoi(argv[3]);
  for (c = 0; c < (int)(sizeof calls / sizeof calls[0]); c++) {
    setup(&calls[c], data);
    if (calls[c].eval(calls[c].arg, calls[c].res, calls[c].iw, calls[c].w, calls[c].mem)) return 3;
    for (j = 0; j < calls[c].n_out; j++) {
      printf("OUTPUT %d %d", c, j);
      for (i = 0; i < calls[c].out_size[j]; i++) printf(" %.17g", calls[c].res[j][i]);
      printf("\n");
    }
  }
  for (c = 0; c < (int)(sizeof cases / sizeof cases[0]); c++) {
    const case_t* k = &cases[c];
    run(k, 3);
    n = 1;
    for (;;) {
      t0 = now();
      run(k, n);
      t = now() - t0;
      if (t >= target / 10 || n >= (1L << 40)) break;
      n *= 2;
    }
    n = (long)((double)n * target / (t > 1e-9 ? t : 1e-9));
    if (n < 1) n = 1;
    printf("CASE %s %ld", k->name, n);
    for (r = 0; r < repeats; r++) {
      t0 = now();
      run(k, n);
      printf(" %.6e", (now() - t0) / (double)n);
    }
    printf("\n");
    fflush(stdout);
  }
  for (c = 0; c < (int)(sizeof calls / sizeof calls[0]); c++) calls[c].release(calls[c].mem);
  return 0;
}
"""

FLOPS = r"""/* written by benchmarks/bench.py: scalar multiply-add rate, dependent and independent chains */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static double now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int main(int argc, char** argv) {
  volatile double va = 0.9999999, vb = 1e-7;
  double a = va, b = vb, t0, t;
  long i, n = argc > 1 ? atol(argv[1]) : 100000000L;
  int r, repeats = argc > 2 ? atoi(argv[2]) : 5;
  for (r = 0; r < repeats; r++) {
    double x = 1.0;
    double y0 = 1.0, y1 = 1.1, y2 = 1.2, y3 = 1.3, y4 = 1.4, y5 = 1.5, y6 = 1.6, y7 = 1.7, y8 = 1.8, y9 = 1.9,
           y10 = 2.0, y11 = 2.1;
    t0 = now();
    for (i = 0; i < n; i++) x = x * a + b;
    t = now() - t0;
    printf("DEPENDENT %.6e %.17g\n", t / (2.0 * (double)n), x);
    t0 = now();
    for (i = 0; i < n / 12; i++) {
      y0 = y0 * a + b; y1 = y1 * a + b; y2 = y2 * a + b; y3 = y3 * a + b; y4 = y4 * a + b; y5 = y5 * a + b;
      y6 = y6 * a + b; y7 = y7 * a + b; y8 = y8 * a + b; y9 = y9 * a + b; y10 = y10 * a + b; y11 = y11 * a + b;
    }
    t = now() - t0;
    printf("INDEPENDENT %.6e %.17g\n", t / (24.0 * (double)(n / 12)),
           y0 + y1 + y2 + y3 + y4 + y5 + y6 + y7 + y8 + y9 + y10 + y11);
  }
  return 0;
}
"""

HARNESS_FLAGS = ("-std=c99", "-O3", "-ffp-contract=off")  # the backend's flags, without -shared/-fPIC
FLOPS_FLAGS = ("-std=c99", "-O2", "-fno-tree-vectorize", "-fno-tree-slp-vectorize", "-ffp-contract=off")


def _run(cmd, timeout=600, **kw) -> subprocess.CompletedProcess:
    out = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout, **kw)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd[:3]))} ... failed ({out.returncode}):\n{out.stderr[-2000:]}")
    return out


def _object_cache() -> Path:
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"rlplan-bench-{uid}"


def compiled_object(cc: str, source: Path, log) -> tuple[Path, float, bool]:
    """The generated .c compiled to an object with HARNESS_FLAGS, cached by its hash (seconds, reused)."""
    digest = hashlib.sha256(source.read_bytes())
    for part in (compiler_identity(cc) or cc, " ".join(HARNESS_FLAGS)):
        digest.update(part.encode())
    cache = _object_cache()
    cache.mkdir(parents=True, exist_ok=True)
    obj = cache / f"{source.stem}-{digest.hexdigest()[:16]}.o"
    if obj.is_file():
        return obj, 0.0, True
    log(f"compiling {source.name} ({source.stat().st_size // 1024} kB) with {' '.join(HARNESS_FLAGS)} ...")
    t0 = time.perf_counter()
    partial = obj.with_name(f".{obj.name}.{os.getpid()}")
    _run([cc, *HARNESS_FLAGS, "-c", source, "-o", partial], timeout=1800)
    os.replace(partial, obj)
    return obj, time.perf_counter() - t0, False


def build_harness(cc: str, backend: Backend, cases: list[CCase], work: Path, log) -> tuple[Path, Path, list[CCall], dict]:
    """Write, compile and return the harness executable, its input file and its calls."""
    folder = backend.library
    tag = structure_tag(backend.structure)
    source, header = folder / f"{tag}.c", folder / f"{tag}.h"
    if not (source.is_file() and header.is_file()):
        raise RuntimeError(f"generated source {source} or header {header} not found")
    calls: list[CCall] = []
    index: dict[int, int] = {}
    for case in cases:
        for call in case.calls:
            if id(call) not in index:
                index[id(call)] = len(calls)
                calls.append(call)
    blobs, offset, entries = [], 0, []
    max_io = max(max(len(c.inputs), len(c.out_sizes)) for c in calls)
    for call in calls:
        offsets = []
        for data in call.inputs:
            offsets.append(offset)
            blobs.append(np.asarray(data, dtype=np.float64).ravel(order="F"))
            offset += blobs[-1].size
        s = call.symbol
        entries.append(f'  {{"{s}", {s}, {s}_work, {s}_checkout, {s}_release, {len(call.inputs)}, {{{", ".join(map(str, offsets))}}}, '
                       f'{len(call.out_sizes)}, {{{", ".join(map(str, call.out_sizes))}}}, 0, 0, 0, 0, 0}}')
    max_calls = max(len(c.calls) for c in cases)
    case_entries = [f'  {{"{c.name}", {len(c.calls)}, {{{", ".join(str(index[id(x)]) for x in c.calls)}}}}}' for c in cases]
    text = (HARNESS.replace("@HEADER@", header.name).replace("@MAXIO@", str(max_io)).replace("@MAXCALLS@", str(max_calls))
            .replace("@CALLS@", ",\n".join(entries)).replace("@CASES@", ",\n".join(case_entries)))
    (work / "harness.c").write_text(text)
    inputs = work / "inputs.bin"
    np.concatenate(blobs).astype("<f8").tofile(inputs)
    obj, compile_s, reused = compiled_object(cc, source, log)
    exe = work / "harness"
    t0 = time.perf_counter()
    _run([cc, *HARNESS_FLAGS, "-I", folder, work / "harness.c", obj, "-lm", "-o", exe])
    info = {"generated_source": str(source), "object": str(obj), "object_compile_s": compile_s, "object_reused": reused,
            "harness_compile_s": time.perf_counter() - t0, "flags": list(HARNESS_FLAGS)}
    return exe, inputs, calls, info


def run_harness(exe: Path, inputs: Path, cfg: Config) -> tuple[dict, dict]:
    """({case: [seconds per call]}, {(call, output): values}) from the harness' printout."""
    out = _run([exe, inputs, cfg.batch_s, cfg.repeats], timeout=1800).stdout
    times, outputs = {}, {}
    for line in out.splitlines():
        parts = line.split()
        if parts and parts[0] == "CASE":
            times[parts[1]] = [float(x) for x in parts[3:]]
        elif parts and parts[0] == "OUTPUT":
            outputs[(int(parts[1]), int(parts[2]))] = np.array([float(x) for x in parts[3:]])
    return times, outputs


def check_harness_outputs(calls: list[CCall], outputs: dict, reference: Backend) -> float:
    """Largest scaled difference between the harness' outputs and the in-process functions."""
    worst = 0.0
    for i, call in enumerate(calls):
        f = reference[call.role]
        args = [ca.DM(np.reshape(np.asarray(d, float).ravel(order="F"), shape, order="F")) for d, shape in zip(call.inputs, call.shapes)]
        res = f.call(args)
        for j in range(len(call.out_sizes)):
            ref = np.array(res[j].nonzeros())  # the C output holds the nonzeros, column by column
            worst = max(worst, _scaled_error(outputs[(i, j)], ref))
    return worst


def measure_flops(cc: str, work: Path, cfg: Config) -> dict:
    """Seconds per scalar floating-point operation, dependent chain and 12 independent chains."""
    (work / "flops.c").write_text(FLOPS)
    exe = work / "flops"
    _run([cc, *FLOPS_FLAGS, work / "flops.c", "-o", exe])
    n = 20_000_000 if cfg.quick else 100_000_000
    out = _run([exe, n, max(3, cfg.repeats)]).stdout
    dep = [float(l.split()[1]) for l in out.splitlines() if l.startswith("DEPENDENT")]
    ind = [float(l.split()[1]) for l in out.splitlines() if l.startswith("INDEPENDENT")]
    return {"dependent": dep, "independent": ind, "flags": list(FLOPS_FLAGS), "ops_per_iteration": "1 mul + 1 add"}


# ---------------------------------------------------------------- instrumented backend (plan breakdown)

class _Ledger(dict):
    def add(self, bucket: str, seconds: float, steps: int = 0) -> None:
        entry = self.setdefault(bucket, [0.0, 0, 0])
        entry[0] += seconds
        entry[1] += 1
        entry[2] += steps


class _Timed:
    """A CasADi function that adds its call time to a ledger; ``map`` returns a timed function too."""

    def __init__(self, fn, bucket: str, ledger: _Ledger, steps: int = 0):
        self._fn, self._bucket, self._ledger, self._steps = fn, bucket, ledger, steps

    def __call__(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return self._fn(*args, **kwargs)
        finally:
            self._ledger.add(self._bucket, time.perf_counter() - t0, self._steps)

    def map(self, *args, **kwargs):
        t0 = time.perf_counter()
        mapped = self._fn.map(*args, **kwargs)
        self._ledger.add("map construction", time.perf_counter() - t0)
        return _Timed(mapped, "mapped calls (accel, observe)", self._ledger)

    def __getattr__(self, name):
        return getattr(self._fn, name)


#: the integration chunks (mapaccum of CHUNK_STEPS steps, their tails of TAIL_STEPS) and their
#: steps per call; other "_chunk" functions are column maps. A tail is counted with its chunk.
INTEGRATION_CHUNKS = {"task_chunk": CHUNK_STEPS, "joint_chunk": CHUNK_STEPS, "sim_chunk": CHUNK_STEPS,
                      "task_chunk_tail": TAIL_STEPS, "joint_chunk_tail": TAIL_STEPS}


def _chunk_bucket(role: str) -> str:
    return role.removesuffix("_tail")


def instrumented(backend: Backend) -> tuple[Backend, _Ledger]:
    """A copy of ``backend`` whose calls are timed into a ledger: ordinary calls through timed
    function wrappers, buffer-interface calls (``rlplan.calls.Buffered``, how the planner and the
    simulator call chunks and column maps) through a timed ``__call__``."""
    ledger = _Ledger()
    functions = {}
    roles = {}
    for role, f in backend.functions.items():
        roles[f.name()] = role
        bucket = _chunk_bucket(role) if role in INTEGRATION_CHUNKS else ("single rate calls" if role.endswith("_rate") else "other function calls")
        functions[role] = _Timed(f, bucket, ledger, INTEGRATION_CHUNKS.get(role, 0))
    timed = dataclasses.replace(backend, functions=functions, calls={})
    original = rlplan_calls.Buffered.__call__

    def timed_call(self, *args):
        t0 = time.perf_counter()
        try:
            return original(self, *args)
        finally:
            role = roles.get(self.f.name(), "other function calls")
            if getattr(self, "_ledger", None) is ledger:
                bucket = _chunk_bucket(role) if role in INTEGRATION_CHUNKS else "column maps (outputs, observations)"
                ledger.add(bucket, time.perf_counter() - t0, INTEGRATION_CHUNKS.get(role, 0))

    class TimedBuffered(rlplan_calls.Buffered):
        def __init__(self, f):
            super().__init__(f._fn if isinstance(f, _Timed) else f)
            self._ledger = ledger

        __call__ = timed_call

        def run(self):  # map_columns points the buffer at one block after another and runs it
            t0 = time.perf_counter()
            try:
                super().run()
            finally:
                ledger.add("column maps (outputs, observations)", time.perf_counter() - t0)

    class Calls(dict):
        def __missing__(self, name):
            self[name] = TimedBuffered(timed[name])
            return self[name]

    object.__setattr__(timed, "calls", Calls())
    return timed, ledger


def breakdown(ledger: _Ledger, total: float, c_step: dict[str, float]) -> dict:
    """Where one run's time went; ``c_limit_s``: its integration steps at the C-loop time per step."""
    buckets = {k: {"seconds": v[0], "calls": v[1]} for k, v in ledger.items()}
    chunk_s = sum(v[0] for k, v in ledger.items() if k.endswith("_chunk"))
    steps = {k: v[2] for k, v in ledger.items() if k.endswith("_chunk")}
    accounted = sum(v[0] for v in ledger.values())
    limit = sum(n * c_step[k] for k, n in steps.items() if k in c_step) if steps and all(k in c_step for k in steps) else None
    return {"total_s": total, "buckets": buckets, "chunk_s": chunk_s, "steps": sum(steps.values()),
            "steps_by_chunk": steps, "python_numpy_s": total - accounted,
            "chunk_fraction": chunk_s / total if total > 0 else None, "c_limit_s": limit}


# ---------------------------------------------------------------- sections

def _log_factory(quiet: bool):
    started = time.perf_counter()

    def log(message: str) -> None:
        if not quiet:
            print(f"[bench {time.perf_counter() - started:6.1f} s] {message}", file=sys.stderr, flush=True)
    return log


def _buffer(f: ca.Function, inputs: list[np.ndarray]):
    """A ``Function.buffer()`` bound to ``inputs`` and fresh outputs; returns (trigger, outputs, keep-alive)."""
    buf, trigger = f.buffer()
    inputs = [np.ascontiguousarray(np.asarray(x, float).ravel(order="F")) for x in inputs]
    outputs = [np.zeros(f.nnz_out(j)) for j in range(f.n_out())]
    for i, x in enumerate(inputs):
        buf.set_arg(i, memoryview(x))
    for j, o in enumerate(outputs):
        buf.set_res(j, memoryview(o))
    return trigger, outputs, (buf, inputs)


def step_inputs(scenario, backend: Backend):
    """Representative inputs: the III-B start, its partition, modest task velocities."""
    p = scenario.robot.parameters()
    structure = scenario.robot.structure
    spec = scenario.segments[0]
    mask_t = mask_of("task", structure, tuple(spec.independent), "bench")
    u = np.array([0.010, -0.006, 0.0, 0.008, 0.012, 0.002]) * mask_t
    w_t = np.concatenate([u, np.zeros(len(u))])
    mask_j = mask_of("joint", structure, tuple(f"phi{i}" for i in range(2, sum(structure) + 1)), "bench")
    w_j = np.concatenate([0.01 * mask_j, np.zeros(len(mask_j))])
    q = np.asarray(scenario.q0, float)
    return p, q, mask_t, w_t, mask_j, w_j


def c_call(functions: dict, role: str, *inputs) -> CCall:
    """A C-loop call of ``functions[role]`` on these inputs."""
    fn = functions[role]
    shapes = [(fn.size1_in(i), fn.size2_in(i)) for i in range(fn.n_in())]
    data = [np.reshape(np.asarray(x, float), shape, order="F") for x, shape in zip(inputs, shapes)]
    return CCall(role, fn.name(), data, shapes, [fn.nnz_out(j) for j in range(fn.n_out())])


def c_chunk_call(functions: dict, level_role: str, rate_role: str, y0, w, C, h) -> CCall:
    """A C-loop call of an integration chunk: CHUNK_STEPS steps of ``h`` from ``y0``, constant input."""
    rate = functions[rate_role]
    k1 = np.asarray(rate(y0, w, C)[0]).ravel()
    stages = functions[level_role].size1_in(2) // len(w)
    W = np.repeat(np.tile(w, stages)[:, None], CHUNK_STEPS, axis=1)
    return c_call(functions, level_role, y0, k1, W, np.repeat(np.asarray(C)[:, None], CHUNK_STEPS, axis=1), np.full((1, CHUNK_STEPS), h))


def harness_cases(scenario, backend: Backend) -> tuple[list[CCase], dict]:
    """The C-loop cases: section 1's two items, the chunks, and section 5's functions."""
    p, q, mask_t, w_t, mask_j, w_j = step_inputs(scenario, backend)
    n = len(mask_j)
    C_t, C_j = np.concatenate([mask_t, p]), np.concatenate([mask_j, p])
    f = backend.functions
    qdot = np.asarray(f["task_rate"](q, w_t, C_t)[0]).ravel()
    sim_C = np.concatenate([np.full(n, 49.0), np.full(n, 16.0), [0.0], p])
    sim_w = np.concatenate([q[3:] + 0.01, qdot[3:], np.zeros(n)])
    y = np.concatenate([q, qdot])

    def call(role, *inputs):
        return c_call(f, role, *inputs)

    def chunk_call(level_role, rate_role, y0, w, C, h):
        return c_chunk_call(f, level_role, rate_role, y0, w, C, h)

    calls = {
        "task_rate": call("task_rate", q, w_t, C_t),
        "joint_rate": call("joint_rate", q, w_j, C_j),
        "sim_rate": call("sim_rate", y, sim_w, sim_C),
        "reaction_rows": call("reaction_rows", q, p),
        "jacobians": call("jacobians", q, p),
        "forward_dynamics": call("forward_dynamics", q, qdot, 0.1 * np.ones(n), np.zeros(len(mask_t)), p),
        "task_chunk": chunk_call("task_chunk", "task_rate", q, w_t, C_t, 0.01),
        "joint_chunk": chunk_call("joint_chunk", "joint_rate", q, w_j, C_j, 0.01),
        "sim_chunk": chunk_call("sim_chunk", "sim_rate", y, sim_w, sim_C, 0.01),
    }
    cases = [CCase("constraint_matrices", [calls["reaction_rows"], calls["jacobians"]])]
    cases += [CCase(role, [calls[role]]) for role in OPERATION_ROLES]
    cases += [CCase(role, [calls[role]], CHUNK_STEPS) for role in ("task_chunk", "joint_chunk", "sim_chunk")]
    return cases, {"p": p, "q": q, "mask_t": mask_t, "w_t": w_t, "C_t": C_t}


def bench_c_loop(cfg, scenario, compiled: Backend, casadi_b: Backend, work: Path, log) -> dict:
    """Section 1(a) and the C-loop references of sections 2, 3 and 5."""
    cc = find_compiler()
    if cc is None or compiled.kind != "compiled" or compiled.library is None:
        return {"status": "not available", "reason": "no C compiler or no compiled backend"}
    cases, _ = harness_cases(scenario, compiled)
    exe, inputs, calls, info = build_harness(cc, compiled, cases, work, log)
    log("running the C harness ...")
    times, outputs = run_harness(exe, inputs, cfg)
    info["outputs_scaled_error_vs_in_process"] = check_harness_outputs(calls, outputs, casadi_b)
    if not info["outputs_scaled_error_vs_in_process"] <= 1e-9:
        raise RuntimeError(f"the C harness' outputs differ from the in-process functions by "
                           f"{info['outputs_scaled_error_vs_in_process']:.3g}")
    per_step = {c.name: [t / c.steps for t in times[c.name]] for c in cases}
    return {"status": "ok", "info": info, "per_call": times, "per_step": per_step,
            "median_per_step": {k: float(np.median(v)) for k, v in per_step.items()}}


def bench_step(cfg, scenario, compiled: Backend, casadi_b: Backend, c_loop: dict, log) -> dict:
    """Section 1: constraint matrices and one planner step, every way of calling them."""
    p, q, mask_t, w_t, _, _ = step_inputs(scenario, compiled)
    C_t = np.concatenate([mask_t, p])
    model = NumpyModel(scenario.robot)
    coarse = plan_segments(compiled, p, scenario.q0, scenario.segments, PlannerOptions(dt=0.1))
    states = [coarse.q[np.searchsorted(coarse.t, t)] for t in (0.0, 30.0, 60.0, 90.0, 120.0)]
    states += [q + np.random.default_rng(k).normal(scale=0.05, size=q.size) for k in range(3)]
    verified = verify_numpy(model, casadi_b, p, states, mask_t, np.random.default_rng(0))
    log(f"NumPy implementation agrees with rlplan to {verified:.1e} (scaled) at {len(states)} states")
    rows = []
    items = {
        "constraint matrices": {
            "roles": ("reaction_rows", "jacobians"),
            "args": ((q, p), (q, p)),
            "numpy": lambda: model.constraint_matrices(q),
            "c_case": "constraint_matrices",
        },
        "planner step": {
            "roles": ("task_rate",),
            "args": ((q, w_t, C_t),),
            "numpy": lambda: model.task_rate(q, w_t, mask_t),
            "c_case": "task_rate",
        },
    }
    for item, spec in items.items():
        limit = None
        if c_loop.get("status") == "ok":
            samples = c_loop["per_call"][spec["c_case"]]
            limit = float(np.median(samples))
            rows.append(row("step", f"{item}: generated C, C loop", C_LOOP, samples, limit))
        for backend, label in ((compiled, "casadi.external" if compiled.kind == "compiled" else "in-process"),
                               (casadi_b, "in-process CasADi")):
            fns = [backend[r] for r in spec["roles"]]
            args = spec["args"]
            if len(fns) == 1:
                f0, a0 = fns[0], args[0]
                ordinary = lambda f0=f0, a0=a0: f0(*a0)  # noqa: E731
            else:
                (f0, a0), (f1, a1) = zip(fns, args)
                ordinary = lambda f0=f0, a0=a0, f1=f1, a1=a1: (f0(*a0), f1(*a1))  # noqa: E731
            samples, n = time_calls(ordinary, cfg)
            rows.append(row("step", f"{item}: {label}, ordinary call", backend.kind, samples, limit, calls_per_batch=n))
            triggers = [_buffer(f, list(a)) for f, a in zip(fns, args)]
            if len(triggers) == 1:
                buffered = triggers[0][0]
            else:
                t0_, t1_ = triggers[0][0], triggers[1][0]
                buffered = lambda t0_=t0_, t1_=t1_: (t0_(), t1_())  # noqa: E731
            samples, n = time_calls(buffered, cfg)
            rows.append(row("step", f"{item}: {label}, buffer()", backend.kind, samples, limit, calls_per_batch=n))
        samples, n = time_calls(spec["numpy"], cfg, warmup=5)
        rows.append(row("step", f"{item}: plain NumPy", NUMPY, samples, limit, calls_per_batch=n))
    return {"rows": rows, "numpy_scaled_error": verified, "numpy_states_checked": len(states)}


def _plan_row(section, name, backend, scenario_q0, segments, p, dt, cfg, c_step, options=None, note=""):
    timed, ledger = instrumented(backend)
    options = options or PlannerOptions(dt=dt)

    def once():
        ledger.clear()
        t0 = time.perf_counter()
        plan = plan_segments(timed, p, scenario_q0, segments, options)
        return plan, time.perf_counter() - t0

    samples, (plan, total) = time_runs(once, cfg)
    parts = breakdown(ledger, total, c_step)
    steps = parts["steps"]
    # steps of one pass without refinement, counted like the ledger: the chunk and tail calls of
    # each segment's integration steps (``options.step`` apart, whole output steps, see planner)
    one_pass = sum(_padded_steps(segment.duration, options) for segment in segments)
    return row(section, name, backend.kind, samples, parts["c_limit_s"], dt=dt, status=plan.status,
               stop=plan.stop.describe() if plan.stop else "", points=len(plan.t), steps=steps, one_pass_steps=one_pass,
               per_step_s=float(np.median(samples)) / steps if steps else None, breakdown=parts, note=note)


def _padded_steps(duration: float, options: PlannerOptions) -> int:
    """Integration steps the chunk calls of one unrefined segment compute, padding included."""
    base_steps = max(1, round(duration / options.dt))
    steps = math.ceil(base_steps / max(1, min(base_steps, round(options.step / options.dt))))
    calls = schedule(steps, (CHUNK_STEPS, TAIL_STEPS))
    return calls[-1][0] + calls[-1][1]


def paper_robot_with(links: int, robot: Robot) -> Robot:
    """The paper's robot with ``links`` copies of its link per arm (same base, mounts, link data)."""
    arms = tuple(Arm(a.name, a.mount, a.mount_angle, (a.links[0],) * links) for a in robot.arms)
    return dataclasses.replace(robot, arms=arms)


def bench_plans(cfg, compiled: Backend, casadi_b: Backend, c_loop: dict, log) -> dict:
    """Section 2: whole plans of the paper's cases; growth with steps and with links per arm."""
    c_step = c_loop.get("median_per_step", {}) if c_loop.get("status") == "ok" else {}
    c_step = {k: v for k, v in c_step.items() if k.endswith("_chunk")}
    cases, growth_steps, growth_links = [], [], []
    done = {}
    for dt in cfg.dts:
        for case in CASES:
            s = load_scenario(f"paper:{case}")
            log(f"plan {case} at dt = {dt * 1e3:g} ms, {compiled.kind} ...")
            r = _plan_row("plan", f"plan {case}, 120 s at {dt * 1e3:g} ms", compiled, s.q0, s.segments,
                          s.robot.parameters(), dt, cfg, c_step)
            cases.append(r)
            done[(case, dt)] = r
    for case in cfg.casadi_cases:
        s = load_scenario(f"paper:{case}")
        log(f"plan {case} at dt = 10 ms, in-process CasADi ...")
        cases.append(_plan_row("plan", f"plan {case}, 120 s at 10 ms", casadi_b, s.q0, s.segments,
                               s.robot.parameters(), 0.01, cfg, c_step))
    # growth with the number of steps: IV-A, which plans at 10 ms and 1 ms in one pass
    s = load_scenario("paper:IV-A")
    for dt in cfg.growth_dts:
        r = done.get(("IV-A", dt))
        if r is None:
            log(f"plan IV-A at dt = {dt * 1e3:g} ms ...")
            r = _plan_row("plan", f"plan IV-A, 120 s at {dt * 1e3:g} ms", compiled, s.q0, s.segments,
                          s.robot.parameters(), dt, cfg, c_step)
        growth_steps.append({**r, "section": "steps", "name": f"IV-A, {round(120 / dt)} output steps (dt {dt * 1e3:g} ms)"})
    # growth with links per arm: joint level, every joint but phi1 independent
    paper = load_scenario(PAPER).robot
    for links in cfg.links:
        robot = paper_robot_with(links, paper)
        before = set(os.listdir(default_cache_dir())) if default_cache_dir().is_dir() else set()
        t0 = time.perf_counter()
        backend = load_backend(robot.structure, prefer=cfg.links_prefer)
        load_s = time.perf_counter() - t0
        built = backend.kind == "compiled" and backend.library is not None and backend.library.name not in before
        log(f"plan joint level, {links} links per arm ({backend.kind}, load/build {load_s:.1f} s) ...")
        angles = [0.1 + 0.4 * (-1) ** i for i in range(links)]
        q0 = np.array([0.0, 0.0, 0.0] + angles + [-a for a in angles])
        names = coordinate_names("joint", robot.structure)
        end = {name: float(q0[3 + i + 1] + 0.1 * (-1) ** i) for i, name in enumerate(names[1:])}
        segment = SegmentSpec("joint", 120.0, tuple(names[1:]), end=end)
        r = _plan_row("links", f"{links} links per arm, joint level, 120 s at 10 ms", backend, q0, (segment,),
                      robot.parameters(), 0.01, cfg, {})
        r.update(links=links, structure=list(robot.structure), load_s=load_s, built=built,
                 joint_rate_instructions=int(load_backend(robot.structure, prefer="casadi")["joint_rate"].n_instructions()))
        growth_links.append(r)
    return {"cases": cases, "steps_growth": growth_steps, "links_growth": growth_links}


def bench_simulator(cfg, compiled: Backend, c_loop: dict, log) -> dict:
    """Section 3: 120 s of the III-B plan under PD."""
    c_step = c_loop.get("median_per_step", {}) if c_loop.get("status") == "ok" else {}
    c_step = {k: v for k, v in c_step.items() if k.endswith("_chunk")}
    s = load_scenario(PAPER)
    p = s.robot.parameters()
    plan = plan_segments(compiled, p, s.q0, s.segments, PlannerOptions(dt=0.01))
    timed, ledger = instrumented(compiled)

    def once():
        ledger.clear()
        t0 = time.perf_counter()
        sim = simulate_plan(timed, p, plan, SimulationOptions())
        return sim, time.perf_counter() - t0

    log("simulate III-B under PD ...")
    samples, (sim, total) = time_runs(once, cfg)
    parts = breakdown(ledger, total, c_step)
    r = row("simulator", "simulate III-B, 120 s, PD (eq 13)", compiled.kind, samples, parts["c_limit_s"],
            substeps=sim.substeps, steps=parts["steps"], breakdown=parts,
            max_omega_base=sim.metrics.max_omega_base, points=len(sim.t))
    return {"rows": [r]}


def bench_optimal(cfg, compiled: Backend, log, scenario_name: str = "paper:III-C") -> dict:
    """Section 4: the optimal planner on the III-C case, cold (``optimal.cold_start``) and warm
    (from strategy C, with its quick first solve), against the number of collocation
    intervals, and at 12 intervals also from C without the quick solve (``quick_start`` off,
    full run only). Every run is reported with its IPOPT status, iterations and times,
    converged or not."""
    from rlplan import optimal

    scenario = load_scenario(scenario_name)
    warm = optimal.strategy_plan("C", scenario, compiled)
    grid = (12,) if cfg.quick else (8, 12, 16)
    limit = 20.0 if cfg.quick else 60.0  # quick: twice the 10 s cold target, so the quick solve gets 5 s on a slow VM
    rows = []
    for intervals in grid:
        starts = [("cold", None, True), ("warm C", warm, True)]
        if not cfg.quick and intervals == 12:  # the exact path alone (OptimalOptions.quick_start)
            starts += [("warm C, no quick solve", warm, False)]
        for label, start, quick in starts:
            log(f"optimal planner on {scenario_name}, {intervals} intervals, {label} ...")
            options = optimal.OptimalOptions(intervals=intervals, max_time=limit, quick_start=quick)
            t0 = time.perf_counter()
            try:
                result = optimal.optimize(scenario, compiled, options, warm_start=start, warm_label=label)
            except Exception as exc:  # noqa: BLE001 - report, do not fail the other sections
                rows.append(row("optimal", f"optimize III-C, {intervals} intervals, {label}", compiled.kind,
                                [time.perf_counter() - t0], None, status=f"failed: {type(exc).__name__}: {exc}".splitlines()[0]))
                continue
            seconds = time.perf_counter() - t0
            # timed in IPOPT's time: the first call of a shape also makes the NLP's functions
            # (setup_seconds), which a cold row would otherwise count as solving
            rows.append(row("optimal", f"optimize III-C, {intervals} intervals, {label} (IPOPT time)", compiled.kind,
                            [float(result.solve_seconds)], None, success=bool(result.success), status=result.status,
                            iterations=int(result.iterations), solve_seconds=float(result.solve_seconds),
                            setup_seconds=float(result.setup_seconds), wall_seconds=seconds, energy=float(result.energy),
                            intervals=intervals, time_limit_s=limit))
            if label == "warm C" and result.success:  # a trade study's next case, from this optimum
                rows.append(_neighbour_row(scenario_name, compiled, result, intervals, limit))
    return {"status": "ok", "rows": rows}


def _neighbour_row(scenario_name: str, compiled: Backend, previous, intervals: int, limit: float) -> dict:
    """The case next to ``previous`` (the object spinning 5 % faster) started from its optimum:
    the wall time includes making the refinement solver (under a second: it shares the first
    solver's derivative functions)."""
    from rlplan import optimal

    spin = 1.05 * load_scenario(scenario_name).object.spin_rate
    scenario = load_scenario(scenario_name, overrides=(f"object.spin_rate={spin!r}",))
    t0 = time.perf_counter()
    result = optimal.optimize(scenario, compiled, optimal.OptimalOptions(intervals=intervals, max_time=limit),
                              warm_start=previous, warm_label="neighbour")
    return row("optimal", f"optimize III-C at {spin:g} rad/s, {intervals} intervals, from the neighbour's optimum", compiled.kind,
               [time.perf_counter() - t0], None, success=bool(result.success), status=result.status,
               iterations=int(result.iterations), solve_seconds=float(result.solve_seconds),
               setup_seconds=float(result.setup_seconds), energy=float(result.energy), intervals=intervals, time_limit_s=limit)


def _op_counts(f: ca.Function) -> dict:
    names = {getattr(ca, n): n[3:].lower() for n in dir(ca) if n.startswith("OP_")}
    counts: dict[str, int] = {}
    for k in range(f.n_instructions()):
        name = names.get(f.instruction_id(k), str(f.instruction_id(k)))
        counts[name] = counts.get(name, 0) + 1
    moves = sum(counts.get(k, 0) for k in ("input", "output", "const", "parameter", "assign"))
    transcendental = sum(v for k, v in counts.items() if k in ("sin", "cos", "tan", "exp", "log", "atan2", "sqrt", "pow"))
    return {"n_instructions": f.n_instructions(), "operations": f.n_instructions() - moves,
            "transcendental_and_sqrt": transcendental, "by_op": counts}


def bench_operations(cfg, casadi_b: Backend, c_loop: dict, flops: dict) -> dict:
    """Section 5: instruction counts and the time they imply at the measured scalar rate."""
    dep = float(np.median(flops["dependent"])) if flops.get("dependent") else None
    ind = float(np.median(flops["independent"])) if flops.get("independent") else None
    rows = []
    if ind:
        rows.append(row("operations", "scalar mul+add, 12 independent chains (per flop)", C_LOOP, flops["independent"],
                        None, flops_per_s=1.0 / ind))
        rows.append(row("operations", "scalar mul+add, one dependent chain (per flop)", C_LOOP, flops["dependent"],
                        None, flops_per_s=1.0 / dep))
    functions = {}
    for role in OPERATION_ROLES:
        counts = _op_counts(casadi_b[role])
        implied_ind = counts["n_instructions"] * ind if ind else None
        implied_dep = counts["n_instructions"] * dep if dep else None
        functions[role] = {**counts, "implied_s_independent": implied_ind, "implied_s_dependent": implied_dep}
        if c_loop.get("status") == "ok":
            rows.append(row("operations", f"{role}: {counts['n_instructions']} instr, C loop", C_LOOP,
                            c_loop["per_call"][role], implied_ind, **functions[role]))
    return {"rows": rows, "flop_rate": {"independent_flops_per_s": 1 / ind if ind else None,
                                        "dependent_flops_per_s": 1 / dep if dep else None, **flops},
            "functions": functions}


# ---------------------------------------------------------------- printing

def fmt_time(s) -> str:
    if s is None or not math.isfinite(s):
        return "-"
    for unit, scale in (("s", 1.0), ("ms", 1e-3), ("us", 1e-6), ("ns", 1e-9)):
        if abs(s) >= scale or unit == "ns":
            v = s / scale
            return f"{v:.3g} {unit}" if v < 100 else f"{v:.0f} {unit}"
    return "-"


def _note(r: dict) -> str:
    parts = []
    if r.get("status") not in (None, "ok") and r["section"] in ("plan", "steps", "links"):
        parts.append(f"status {r['status']} ({r.get('stop', '')})")
    b = r.get("breakdown")
    if b:
        if b.get("steps"):
            parts.append(f"{b['steps']} steps, {fmt_time(r['median'] / b['steps'])}/step")
            if r.get("one_pass_steps") and b["steps"] > 1.05 * r["one_pass_steps"]:
                parts.append(f"{b['steps'] / r['one_pass_steps']:.1f}x the steps of one pass (refined)")
        if b.get("chunk_fraction") is not None:
            parts.append(f"{100 * b['chunk_fraction']:.0f}% in chunks")
    if r["section"] == "links":
        parts.append(f"joint_rate {r['joint_rate_instructions']} instr, {'built' if r['built'] else 'load'} {r['load_s']:.1f} s")
    if r.get("flops_per_s"):
        parts.append(f"{r['flops_per_s'] / 1e9:.2f} Gflop/s")
    if r["section"] == "operations" and r.get("implied_s_independent"):
        parts.append(f"{r['operations']} ops ({r['transcendental_and_sqrt']} sin/cos/sqrt); implied "
                     f"{fmt_time(r['implied_s_independent'])} indep., {fmt_time(r['implied_s_dependent'])} dep.")
    if r["section"] == "simulator":
        parts.append(f"substeps {r.get('substeps')}")
    if r["section"] == "optimal":
        parts.append(", ".join(f"{k} {r[k]}" for k in ("status", "iterations", "solve_seconds") if k in r))
    return "; ".join(parts)


TITLES = {
    "step": "1. one evaluation (paper robot, 3+3 links); x limit = / C loop",
    "plan": "2. whole plans, 120 s; x limit = / C-loop time of the same integration steps",
    "steps": "2b. growth with the number of steps (IV-A)",
    "links": "2c. growth with links per arm (joint level, phi1 dependent)",
    "simulator": "3. simulator; x limit = / C-loop time of the same integration steps",
    "optimal": "4. optimal planner",
    "operations": "5. operation counts; x limit = C loop / (instructions x time per independent flop)",
}


def table(result: dict) -> str:
    rows = list(result["step"]["rows"]) + result["plan"]["cases"] + result["plan"]["steps_growth"] + \
        result["plan"]["links_growth"] + result["simulator"]["rows"] + result["optimal"].get("rows", []) + \
        result["operations"]["rows"]
    header = ("benchmark", "backend", "median", "min", "max", "IQR", "n", "x limit", "notes")
    body, sections = [], []
    for r in rows:
        body.append((r["name"], r["backend"], fmt_time(r["median"]), fmt_time(r["min"]), fmt_time(r["max"]),
                     fmt_time(r["iqr"]) if r["n"] > 1 else "-", str(r["n"]), f"{r['x_limit']:.3g}" if r.get("x_limit") else "-", _note(r)))
        sections.append(r["section"])
    widths = [max(len(header[i]), *(len(b[i]) for b in body)) for i in range(len(header) - 1)]
    right = {2, 3, 4, 5, 6, 7}

    def line(cells):
        out = [c.rjust(widths[i]) if i in right else c.ljust(widths[i]) for i, c in enumerate(cells[:-1])]
        return "  ".join(out + [cells[-1]]).rstrip()

    m = result["machine"]
    lines = [f"rlplan benchmarks ({'quick' if result['config']['quick'] else 'full'}), {m['date']}",
             f"{m['cpu']}, {m['cores']} cores; Python {m['python']}, casadi {m['casadi']}, numpy {m['numpy']}; "
             f"{m['compiler'] or 'no C compiler'}"]
    fr = result["operations"]["flop_rate"]
    if fr.get("independent_flops_per_s"):
        lines.append(f"scalar flop rate: {fr['independent_flops_per_s'] / 1e9:.2f} Gflop/s independent, "
                     f"{fr['dependent_flops_per_s'] / 1e9:.2f} Gflop/s dependent")
    lines += ["", line(header), line(["-" * w for w in widths] + ["-----"])]
    current = None
    for cells, section in zip(body, sections):
        if section != current:
            lines.append(TITLES.get(section, section))
            current = section
        lines.append(line(cells))
    if result["optimal"].get("status") != "ok":
        lines.append(TITLES["optimal"])
        lines.append(f"  {result['optimal']['status']}: {result['optimal'].get('reason', '')}")
    lines.append("")
    lines.append(f"wall time {result['wall_s']:.1f} s")
    return "\n".join(lines)


# ---------------------------------------------------------------- main

def run(quick: bool = False, out_dir: Path | str | None = None, quiet: bool = False) -> dict:
    """Run every section; print the table (unless ``quiet``); write the JSON; return the results."""
    started = time.perf_counter()
    cfg = Config.make(quick)
    out_dir = Path(out_dir) if out_dir is not None else ROOT / "benchmarks" / "results"
    log = _log_factory(quiet)
    machine = machine_info()
    scenario = load_scenario(PAPER)
    log("loading the backends ...")
    compiled = load_backend(scenario.robot.structure)
    casadi_b = load_backend(scenario.robot.structure, prefer="casadi")
    machine["backend_default"] = compiled.kind
    machine["backend_library"] = str(compiled.library) if compiled.library else None
    cc = find_compiler()
    work = Path(tempfile.mkdtemp(prefix="rlplan-bench-"))
    try:
        c_loop = bench_c_loop(cfg, scenario, compiled, casadi_b, work, log)
        flops = measure_flops(cc, work, cfg) if cc else {}
    finally:
        shutil.rmtree(work, ignore_errors=True)
    log("section 1: one evaluation, every way of calling it ...")
    step = bench_step(cfg, scenario, compiled, casadi_b, c_loop, log)
    plans = bench_plans(cfg, compiled, casadi_b, c_loop, log)
    simulator = bench_simulator(cfg, compiled, c_loop, log)
    optimal = bench_optimal(cfg, compiled, log)
    operations = bench_operations(cfg, casadi_b, c_loop, flops)
    machine["loadavg_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    result = {
        "machine": machine,
        "config": dataclasses.asdict(cfg),
        "c_loop": c_loop,
        "step": step,
        "plan": plans,
        "simulator": simulator,
        "optimal": optimal,
        "operations": operations,
        "wall_s": time.perf_counter() - started,
    }
    result = json_safe(result)
    out_dir.mkdir(parents=True, exist_ok=True)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    text = json.dumps(result, indent=1, allow_nan=False)
    path = out_dir / f"bench-{stamp}.json"
    atomic_write_bytes(path, text.encode())
    atomic_write_bytes(out_dir / "latest.json", text.encode())
    result["json"] = str(path)
    if not quiet:
        print(table(result))
        print(f"wrote {path} and {out_dir / 'latest.json'}")
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="few repeats, no 1 ms plans, 2 and 3 links in process")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"), help="folder for the JSON")
    parser.add_argument("--quiet", action="store_true", help="print nothing")
    args = parser.parse_args(argv)
    run(quick=args.quick, out_dir=Path(args.out), quiet=args.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main())
