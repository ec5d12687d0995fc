"""Fast calls of CasADi functions from NumPy: the buffer interface and fixed-size column maps.

An ordinary call converts every argument to a CasADi matrix and back (tens of microseconds);
``Buffered`` binds preallocated column-major arrays to ``Function.buffer()`` once, so a call
costs about a microsecond plus the function itself. ``map_columns`` evaluates a function over
any number of columns through its generated fixed-size map (``<name>_chunk``), block by block.
"""

from __future__ import annotations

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
            self._buffer.set_arg(i, memoryview(x.reshape(-1)))
        for j, x in enumerate(outputs):
            self._buffer.set_res(j, memoryview(x.reshape(-1)))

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


def buffered(backend, name: str) -> Buffered:
    """The backend's cached ``Buffered`` wrapper of function ``name``."""
    cache = backend.calls
    try:
        return cache[name]  # a cache may build missing entries itself (the benchmarks' timed one does)
    except KeyError:
        cache[name] = Buffered(backend[name])
        return cache[name]


def map_columns(backend, name: str, *inputs) -> list[np.ndarray]:
    """``name`` evaluated column by column: each input is (rows, M) or one constant column.

    Uses the generated map ``<name>_chunk`` over blocks of its width (the last block padded by
    repeating its final column, the padding discarded). Outputs are (rows, M).
    """
    call = buffered(backend, f"{name}_chunk")
    width = call.f.size2_in(0)
    columns = [np.shape(x)[1] for x in inputs if np.ndim(x) == 2]
    if not columns:
        raise ValueError(f"{name}: map_columns needs at least one input of shape (rows, M)")
    M = max(columns)
    # a 2-D input with one column is a constant when others vary; any other width is an error
    if any(c not in (1, M) for c in columns):
        raise ValueError(f"{name}: inputs have {sorted(set(columns))} columns; each must have {M} or 1")
    # zero-copy blocks: each input laid out once as the C-order form of its columns (M, rows),
    # padded to whole blocks by repeating its last column; the buffer is pointed at one block of
    # inputs and outputs after another, so nothing is copied per block
    blocks = -(-M // width)
    laid_out = []
    for x in inputs:
        x = np.asarray(x, dtype=float)
        if np.ndim(x) == 2 and np.shape(x)[1] == M:
            full = np.empty((blocks * width, x.shape[0]))
            full[:M] = x.T
            full[M:] = x[:, -1]
            laid_out.append((full, True))
        else:
            laid_out.append((np.ascontiguousarray(np.broadcast_to(x.reshape(-1), (width, x.size))), False))
    per = [call.f.size2_out(j) // width for j in range(call.f.n_out())]
    outs = [np.empty((blocks * width * per[j], call.f.size1_out(j))) for j in range(call.f.n_out())]
    try:
        for b in range(blocks):
            rows = slice(b * width, (b + 1) * width)
            call.bind([full[rows] if varies else full for full, varies in laid_out],
                      [o[b * width * per[j] : (b + 1) * width * per[j]] for j, o in enumerate(outs)])
            call.run()
    finally:
        call.restore()
    return [o[: M * per[j]].T for j, o in enumerate(outs)]
