"""Symbolic builds made once per process, safe to ask for from several threads.

``functools.lru_cache`` keeps its table consistent, but two threads that miss at once both run
the build: seconds of work (the optimal planner's derivatives take 5-7 s, a compiled backend
about as long), done twice. So a miss builds under one lock (reentrant: builds call one
another), and a hit reads the table without it, so a thread whose functions are made never
waits behind another's build. The CasADi wheel measured here (3.8.2) counts its symbolic
references atomically (it is built with CASADI_WITH_THREADSAFE_SYMBOLICS); a build without that
option would need the lock for safety too.

A process forked while another thread builds (a process pool started from a threaded program)
would inherit the lock held, and its first build would wait for ever: the child makes a new one.
"""

from __future__ import annotations

import functools
import os
import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import TypeVar

_BUILDS = threading.RLock()


def _new_lock() -> None:
    global _BUILDS
    _BUILDS = threading.RLock()


os.register_at_fork(after_in_child=_new_lock)

Build = TypeVar("Build", bound=Callable)


def built_once(maxsize: int | None) -> Callable[[Build], Build]:
    """A cache of ``build``'s results by its arguments (hashable, as for ``lru_cache``), at most
    ``maxsize`` (the oldest made is dropped first); misses are built under this module's lock."""

    def wrap(build: Build) -> Build:
        table: OrderedDict = OrderedDict()

        @functools.wraps(build)
        def cached(*args, **kwargs):
            key = (args, tuple(sorted(kwargs.items())))
            try:
                return table[key]  # one dictionary read: atomic, no lock needed
            except KeyError:
                pass
            with _BUILDS:
                if key not in table:  # another thread may have built it while this one waited
                    table[key] = build(*args, **kwargs)
                    while maxsize is not None and len(table) > maxsize:
                        table.popitem(last=False)
                return table[key]

        def cache_clear() -> None:
            with _BUILDS:
                table.clear()

        cached.cache_clear = cache_clear
        return cached

    return wrap
