"""Symbolic builds made once per process, safe to ask for from several threads.

``functools.lru_cache`` alone keeps its table consistent, but two threads that miss at once
both run the build, and CasADi's symbolic nodes are reference-counted without atomics, so two
graphs built at once may share and corrupt nodes. Every build here therefore runs under one
lock (reentrant: builds call one another). Asking for a build that is made costs a lock and a
table lookup.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable
from typing import TypeVar

_BUILDS = threading.RLock()

Build = TypeVar("Build", bound=Callable)


def built_once(maxsize: int | None) -> Callable[[Build], Build]:
    """``lru_cache(maxsize)`` whose misses are built under this module's lock."""

    def wrap(build: Build) -> Build:
        cached = functools.lru_cache(maxsize=maxsize)(build)

        @functools.wraps(build)
        def locked(*args, **kwargs):
            with _BUILDS:
                return cached(*args, **kwargs)

        locked.cache_clear = cached.cache_clear
        locked.cache_info = cached.cache_info
        return locked

    return wrap
