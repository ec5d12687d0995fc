"""Symbolic builds made once (rlplan.cache.built_once): a hit never waits behind another
thread's build, two threads that miss at once build once, and a forked child can build."""

from __future__ import annotations

import multiprocessing
import threading
import time

from rlplan import cache
from rlplan.cache import built_once


def test_a_made_result_is_read_while_another_thread_builds():
    started, release, calls = threading.Event(), threading.Event(), []

    @built_once(maxsize=4)
    def build(key):
        calls.append(key)
        if key == "slow":
            started.set()
            release.wait(10)
        return key.upper()

    assert build("fast") == "FAST"
    slow = threading.Thread(target=build, args=("slow",))
    slow.start()
    assert started.wait(10)
    began = time.perf_counter()
    assert build("fast") == "FAST" and time.perf_counter() - began < 0.5  # not behind "slow"'s build
    release.set()
    slow.join(10)
    assert calls == ["fast", "slow"]


def test_two_threads_that_miss_at_once_build_once_and_the_oldest_is_dropped():
    calls, barrier = [], threading.Barrier(2)

    @built_once(maxsize=2)
    def build(key):
        calls.append(key)
        time.sleep(0.2)
        return [key]

    def ask():
        barrier.wait(10)
        return build("a")

    threads = [threading.Thread(target=ask) for _ in range(2)]
    [t.start() for t in threads]
    [t.join(10) for t in threads]
    assert calls == ["a"]
    first = build("a")
    assert build("a") is first  # the same object: made once
    build("b"), build("c")  # "a", the oldest, is dropped
    assert build("a") is not first and calls == ["a", "b", "c", "a"]


def _build_in_child(queue):
    @built_once(maxsize=1)
    def build():
        return "built"

    queue.put(build())


def test_a_process_forked_while_another_thread_builds_can_build():
    """The child inherits the lock held by a thread it does not have: without a new lock its
    first build would wait for ever."""
    holding, release = threading.Event(), threading.Event()

    def hold():
        with cache._BUILDS:
            holding.set()
            release.wait(20)

    holder = threading.Thread(target=hold)
    holder.start()
    try:
        assert holding.wait(10)
        context = multiprocessing.get_context("fork")
        queue = context.Queue()
        child = context.Process(target=_build_in_child, args=(queue,))
        child.start()
        child.join(20)
        if child.is_alive():  # waiting for the lock its parent's other thread holds
            child.kill()
        assert child.exitcode == 0 and queue.get(timeout=5) == "built"
    finally:
        release.set()
        holder.join(10)
