"""runtime.parallel_for: the thread pool that runs the serial kernels over chunks of rays (issue 13)."""
from __future__ import annotations

import os
import threading

import numpy as np
import pytest

from raycomplex_addon.core.jit import runtime

pytestmark = pytest.mark.skipif(not runtime.available(), reason=f"numba cannot be imported: {runtime.import_error()}")


def _kernels():
    from numba import njit

    @njit(nogil=True)
    def mark(lo, hi, seen, owner, tag):
        for k in range(lo, hi):
            seen[k] += 1
            owner[k] = tag

    @njit(nogil=True)
    def fail_at(lo, hi, bad):
        for k in range(lo, hi):
            if k == bad:
                raise ValueError("item at bad index")

    @njit(nogil=True)
    def boom(lo, hi):
        raise ValueError("called")

    return mark, fail_at, boom


@pytest.mark.parametrize("n, grain", [(1, 1024), (1023, 1024), (1024, 1024), (1025, 1024), (10_000, 7), (5, 1)])
@pytest.mark.parametrize("workers", [1, 2, 4])
def test_every_item_once(n, grain, workers):
    mark, _, _ = _kernels()
    seen, owner = np.zeros(n, np.int64), np.zeros(n, np.int64)
    with runtime.launch(workers):
        assert runtime.threads() == min(workers, runtime.numba_module().config.NUMBA_NUM_THREADS)
        runtime.parallel_for(mark, n, seen, owner, 7, grain=grain)
    assert (seen == 1).all() and (owner == 7).all()


def test_nothing_to_do_calls_nothing():
    *_, boom = _kernels()
    runtime.parallel_for(boom, 0)
    with pytest.raises(ValueError, match="called"):
        runtime.parallel_for(boom, 1)


def test_callers_in_several_threads_at_once():
    """Blender's UI thread and a sweep worker may both answer rays: every call covers its own items."""
    mark, _, _ = _kernels()
    n = 200_000
    out = [(np.zeros(n, np.int64), np.zeros(n, np.int64)) for _ in range(4)]

    def work(k):
        with runtime.launch(2):
            runtime.parallel_for(mark, n, out[k][0], out[k][1], k, grain=997)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for k, (seen, owner) in enumerate(out):
        assert (seen == 1).all() and (owner == k).all()


def test_a_kernel_error_reaches_the_caller_after_every_chunk_stopped():
    _, fail_at, _ = _kernels()
    with runtime.launch(2), pytest.raises(ValueError, match="bad index"):
        runtime.parallel_for(fail_at, 50_000, 31_337, grain=100)


def _forked_child(q):
    mark, _, _ = _kernels()
    seen, owner = np.zeros(10_000, np.int64), np.zeros(10_000, np.int64)
    with runtime.launch(2):
        runtime.parallel_for(mark, seen.size, seen, owner, 7, grain=100)
    q.put(bool((seen == 1).all() and (owner == 7).all()))


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork on this platform")
def test_a_forked_child_runs_kernels_after_the_parent_did():
    """A sweep's forked worker inherits the parent's pool object but not its threads: the child
    makes its own (before: the parent's chunks waited for threads that do not exist, for ever)."""
    import multiprocessing

    if runtime.numba_module().config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one thread: the pool is never used")
    mark, _, _ = _kernels()
    seen, owner = np.zeros(10_000, np.int64), np.zeros(10_000, np.int64)
    with runtime.launch(2):
        runtime.parallel_for(mark, seen.size, seen, owner, 1, grain=100)  # the parent's pool exists now
    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue()
    child = ctx.Process(target=_forked_child, args=(q,))
    child.start()
    child.join(60)
    alive = child.is_alive()
    if alive:
        child.kill()
    assert not alive, "the forked child hung in parallel_for"
    assert q.get(timeout=10)
