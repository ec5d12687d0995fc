"""Fast calls of CasADi functions from NumPy: the buffer interface and fixed-size column maps.

An ordinary call converts every argument to a CasADi matrix and back (tens of microseconds);
``Buffered`` binds preallocated column-major arrays to ``Function.buffer()`` once, so a call
costs about a microsecond plus the function itself. ``map_columns`` evaluates a function over
any number of columns through its generated fixed-size map (``<name>_chunk``), block by block,
the rest through a shorter map (``<name>_chunk_tail``) where one is generated; ``schedule``
plans such blocks for any fixed-size function and its tail.
"""

from __future__ import annotations

import threading

import casadi as ca
import numpy as np


class Buffered:
    """``f`` called through its buffer: dense inputs and outputs in preallocated arrays.

    Inputs may be given with the function's shape, or as one column (or a scalar) that is
    repeated across the columns. Returned outputs are copies with the function's shapes.
    """

    def __init__(self, f: ca.Function):
        if any(f.nnz_in(i) != f.numel_in(i) for i in range(f.n_in())) or any(
            f.nnz_out(j) != f.numel_out(j) for j in range(f.n_out())
        ):
            raise ValueError(f"{f.name()} has sparse inputs or outputs: call it the ordinary way")
        self.f = f
        self._buffer, self._trigger = f.buffer()
        # an (rows, cols) column-major matrix is the C-order array of shape (cols, rows)
        self._in = [np.zeros((f.size2_in(i), f.size1_in(i))) for i in range(f.n_in())]
        self._out = [np.zeros((f.size2_out(j), f.size1_out(j))) for j in range(f.n_out())]
        self.bind(self._in, self._out)

    def bind(self, inputs: list[np.ndarray], outputs: list[np.ndarray]) -> None:
        """Point the buffer at these C-contiguous arrays (each the C-order form of an argument)."""
        for i, x in enumerate(inputs):
            self.set_input(i, memoryview(x.reshape(-1)))
        for j, x in enumerate(outputs):
            self.set_output(j, memoryview(x.reshape(-1)))

    def set_input(self, i: int, view: memoryview) -> None:
        """Point input ``i`` at a contiguous float64 memoryview of its size."""
        self._buffer.set_arg(i, view)

    def set_output(self, j: int, view: memoryview) -> None:
        """Point output ``j`` at a contiguous float64 memoryview of its size."""
        self._buffer.set_res(j, view)

    def run(self) -> None:
        """Evaluate on whatever the buffer points at."""
        self._trigger()

    def restore(self) -> None:
        """Point the buffer back at the wrapper's own arrays (after ``bind``)."""
        self.bind(self._in, self._out)

    def __call__(self, *args) -> list[np.ndarray]:
        for target, value in zip(self._in, args):
            value = np.asarray(value, dtype=float)
            target[...] = value.reshape(target.shape[1], -1).T if value.ndim == 2 else value.reshape(1, -1) if value.size > 1 else value
        self._trigger()
        return [x.T.copy() for x in self._out]


#: the key in ``backend.calls`` of the other threads' wrappers (a threading.local)
_THREADS = "threads"


def _thread_calls(backend):
    """The wrappers of this thread: a wrapper's buffers are state, so two threads sharing one
    (one backend, load_backend's cached one) would overwrite each other's arguments mid-call:
    wrong plans, or a crash. The main thread uses ``backend.calls`` itself; another thread's
    wrappers live in a threading.local, and go with the thread."""
    if threading.current_thread() is threading.main_thread():
        return backend.calls
    local = backend.calls.setdefault(_THREADS, threading.local())  # dict.setdefault is atomic
    if not hasattr(local, "calls"):
        local.calls = {}
    return local.calls


def buffered(backend, name: str) -> Buffered:
    """The backend's cached ``Buffered`` wrapper of function ``name``, one per thread."""
    cache = _thread_calls(backend)
    try:
        return cache[name]  # a cache may build missing entries itself (the benchmarks' timed one does)
    except KeyError:
        cache[name] = Buffered(backend[name])
        return cache[name]


def with_tail(backend, name: str) -> list[Buffered]:
    """The cached calls of the fixed-size function ``name`` and, when the backend has it, of its
    shorter version ``<name>_tail`` that finishes a run of columns with less padding."""
    return [buffered(backend, n) for n in (name, f"{name}_tail") if n in backend]


def schedule(count: int, widths: tuple[int, ...]) -> list[tuple[int, int]]:
    """Calls (start, width) covering ``count`` columns with fixed-size functions of ``widths``
    (largest first): as many of each as fit whole, then one of the smallest for the rest, padded."""
    calls, start = [], 0
    for width in widths:
        while count - start >= width:
            calls.append((start, width))
            start += width
    if start < count:
        calls.append((start, widths[-1]))
    return calls


def map_columns(backend, name: str, *inputs) -> list[np.ndarray]:
    """``name`` evaluated column by column: each input is (rows, M) or one constant column.

    Uses the generated map ``<name>_chunk`` over blocks of its width, and its short version
    ``<name>_chunk_tail`` (when generated) for the rest; the last block is padded by repeating
    its final column, the padding discarded. Outputs are (rows, M).
    """
    calls = {call.f.size2_in(0): call for call in with_tail(backend, f"{name}_chunk")}
    columns = [np.shape(x)[1] for x in inputs if np.ndim(x) == 2]
    if not columns:
        raise ValueError(f"{name}: map_columns needs at least one input of shape (rows, M)")
    M = max(columns)
    # a 2-D input with one column is a constant when others vary; any other width is an error
    if any(c not in (1, M) for c in columns):
        raise ValueError(f"{name}: inputs have {sorted(set(columns))} columns; each must have {M} or 1")
    blocks = schedule(M, tuple(calls))
    # zero-copy blocks: each input read in place as the C-order form of its columns (M, rows)
    # (a copy only when it is not already laid out so), the last block from a small copy padded
    # by repeating the last column; the buffer is pointed at one block of inputs and outputs
    # after another through memoryview slices, so nothing is copied per block
    alive, varying = [], []  # alive: arrays the buffers point at; varying: (input, its columns as (M, rows))
    for i, x in enumerate(inputs):
        x = np.asarray(x, dtype=float)
        if np.ndim(x) == 2 and np.shape(x)[1] == M:
            varying.append((i, np.ascontiguousarray(x.T)))
            continue
        for width, call in calls.items():  # one column for every block
            alive.append(np.ascontiguousarray(np.broadcast_to(x.reshape(-1), (width, x.size))))
            call.set_input(i, memoryview(alive[-1].reshape(-1)))
    padded = blocks[-1][0] + blocks[-1][1] if blocks else 0
    f = next(iter(calls.values())).f
    per = [f.size2_out(j) // f.size2_in(0) for j in range(f.n_out())]
    outs = [np.empty((padded * per[j], f.size1_out(j))) for j in range(f.n_out())]
    in_views = [memoryview(x.reshape(-1)) for _, x in varying]
    out_views = [memoryview(o.reshape(-1)) for o in outs]
    try:
        for start, width in blocks:
            call = calls[width]
            for (i, laid), view in zip(varying, in_views):
                call.set_input(i, _block(laid, view, start, width, alive))
            for j, (o, view) in enumerate(zip(outs, out_views)):
                size = per[j] * o.shape[1]
                call.set_output(j, view[start * size : (start + width) * size])
            call.run()
    finally:
        for call in calls.values():
            call.restore()
    return [o[: M * per[j]].T for j, o in enumerate(outs)]


def _block(laid: np.ndarray, view: memoryview, start: int, width: int, alive: list) -> memoryview:
    """Columns ``start : start + width`` of ``laid`` (M, rows), ``view`` its flat memoryview: a slice
    of it, or past the end a copy padded by repeating the last column (held in ``alive``: the
    buffer keeps a pointer, not the array)."""
    rows = laid.shape[1]
    if start + width <= len(laid):
        return view[start * rows : (start + width) * rows]
    out = np.empty((width, rows))
    out[: len(laid) - start] = laid[start:]
    out[len(laid) - start :] = laid[-1]
    alive.append(out)
    return memoryview(out.reshape(-1))
