"""Where numba comes from and how its kernels run: lazy import, cache directory, a thread pool.

Backend rule (:func:`resolve_backend`): ``numpy`` is the vectorised reference; ``numba`` needs numba
and an algorithm that declares kernels; ``auto`` is numba where both hold, else numpy.  Kernels are
serial ``nogil`` functions over a chunk of rays, run on several threads by :func:`parallel_for`
(numba's ``parallel=True`` cost 1 to 3 CPU-s of compilation per kernel, and its ``workqueue`` layer
aborts when two threads launch at once): see docs/backends.md.
"""
from __future__ import annotations

import contextlib
import functools
import glob
import hashlib
import itertools
import os
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from importlib import import_module

BACKENDS = ("auto", "numba", "numpy")
_LOCK = threading.RLock()
_STATE: dict = {"numba": None, "error": None, "announced": set(), "reporter": None, "pool": None}
_LOCAL = threading.local()


def cache_dir() -> str:
    """Where compiled kernels are cached: ``NUMBA_CACHE_DIR`` if set (as it is), else
    ``$RAYCOMPLEX_CACHE_DIR/numba/<sources>``, else ``$XDG_CACHE_HOME/raycomplex/numba/<sources>``
    (``~/.cache/raycomplex/numba/...``); never the package.  ``<sources>`` is :func:`sources_stamp`:
    numba keys a kernel's cache on its own file only, so an edit to a shared helper (sphere.py,
    slab.py) would otherwise load kernels compiled from the old helper."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return os.environ["NUMBA_CACHE_DIR"]
    base = os.environ.get("RAYCOMPLEX_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "raycomplex")
    return os.path.join(base, "numba", sources_stamp())


@functools.lru_cache(maxsize=1)
def sources_stamp() -> str:
    """12 hex digits of SHA-256 over every kernel source file of this package (core/jit/*.py)."""
    h = hashlib.sha256()
    for p in sorted(glob.glob(os.path.join(os.path.dirname(os.path.abspath(__file__)), "*.py"))):
        with open(p, "rb") as f:
            h.update(os.path.basename(p).encode() + b"\0" + f.read() + b"\0")
    return h.hexdigest()[:12]


KEEP_CACHES = 4  # kernel folders of other sources kept beside the current one (other checkouts, versions)


def prune_cache(path: str, keep: int = KEEP_CACHES) -> list[str]:
    """Mark ``path`` (this source's kernel folder) as used now and delete all but the ``keep`` most
    recently used of its siblings: every edit or upgrade of the kernels starts a new folder, which
    would otherwise pile up (a few MB each).  Returns the folders deleted."""
    import shutil
    import time

    os.makedirs(path, exist_ok=True)
    os.utime(path, (time.time(), time.time()))
    parent = os.path.dirname(path)
    others = [e for e in os.scandir(parent) if e.is_dir(follow_symlinks=False) and e.path != path]
    others.sort(key=lambda e: e.stat().st_mtime, reverse=True)
    gone = []
    for e in others[keep:]:
        shutil.rmtree(e.path, ignore_errors=True)
        gone.append(e.path)
    return gone


def numba_module():
    """numba, imported once with its cache directory set; None if it cannot be
    imported (:func:`import_error` says why)."""
    if _STATE["numba"] is None and _STATE["error"] is None:
        with _LOCK:
            if _STATE["numba"] is None and _STATE["error"] is None:
                path = cache_dir()
                if not os.environ.get("NUMBA_CACHE_DIR"):
                    prune_cache(path)
                os.environ.setdefault("NUMBA_CACHE_DIR", path)
                try:
                    numba = import_module("numba")
                except Exception as exc:  # ImportError, or a broken llvmlite
                    _STATE["error"] = f"{type(exc).__name__}: {exc}"
                    return None
                numba.config.CACHE_DIR = path  # numba may have been imported before the variable was set
                _STATE["numba"] = numba
    return _STATE["numba"]


def available() -> bool:
    return numba_module() is not None


def import_error() -> str | None:
    numba_module()
    return _STATE["error"]


def resolve_backend(algorithm: str, requested: str, declared: tuple[str, ...]) -> str:
    """The backend an algorithm runs on: "numba" or "numpy" (see the module docstring); ValueError
    naming the algorithm when ``numba`` is asked for and cannot be had."""
    if requested == "numpy":
        return "numpy"
    if "numba" not in declared:
        if requested == "numba":
            raise ValueError(f"{algorithm} option backend='numba': {algorithm} has no compiled kernels "
                             f"(backends: {', '.join(declared)}); use backend=numpy or auto")
        return "numpy"
    if not available():
        if requested == "numba":
            raise ValueError(f"{algorithm} option backend='numba': numba cannot be imported ({import_error()}); "
                             f"install numba (requirements/core.txt) or use backend=numpy")
        return "numpy"
    return "numba"


def set_reporter(fn) -> None:
    """``fn(text)`` shows compile progress (Blender's status bar); None: one line on stderr."""
    _STATE["reporter"] = fn


def kernels(group: str):
    """The compiled-kernel module ``core.jit.<group>``, imported on first use; the first time in a
    process whose cache lacks the group, one progress line "compiling <group> kernels ..."."""
    numba_module()
    module = import_module(f"{__package__}.{group}")
    if group not in _STATE["announced"]:
        _STATE["announced"].add(group)
        stem = os.path.splitext(os.path.basename(module.__file__))[0]
        if not glob.glob(os.path.join(cache_dir(), "**", f"{stem}.*.nbi"), recursive=True):
            text = f"compiling {group} kernels (once; cached in {cache_dir()}) ..."
            if _STATE["reporter"] is not None:
                _STATE["reporter"](text)
            else:
                print(text, file=sys.stderr, flush=True)
    return module


@contextlib.contextmanager
def launch(workers: int = 0):
    """Run kernels inside on ``workers`` threads (0: ``NUMBA_NUM_THREADS``, numba's own count, which
    caps any request): :func:`parallel_for` in this thread uses that many.  Launches from several
    threads run at once (no kernel uses numba's parallel layer, which would abort)."""
    numba = numba_module()
    cap = numba.config.NUMBA_NUM_THREADS
    before = getattr(_LOCAL, "threads", None)
    _LOCAL.threads = min(int(workers), cap) if workers else cap
    try:
        yield
    finally:
        _LOCAL.threads = before


def threads() -> int:
    """The thread count :func:`parallel_for` uses here: the enclosing :func:`launch`'s, else numba's."""
    n = getattr(_LOCAL, "threads", None)
    return int(n) if n else int(numba_module().config.NUMBA_NUM_THREADS)


def parallel_for(kernel, n: int, *args, grain: int = 1024) -> None:
    """Call ``kernel(lo, hi, *args)`` on the chunks [lo, hi) of ``grain`` items covering [0, n), on
    :func:`threads` threads (the caller's included), each thread taking the next chunk when done.

    ``kernel`` is a serial ``@njit(nogil=True, cache=True)`` function: numba's parallel passes cost
    1 to 3 CPU-s of compilation per kernel and signature, a thread pool none (docs/backends.md).  A
    kernel writes only to its chunk's items, so results never depend on the thread count or on which
    thread ran a chunk.  Safe to call from several threads at once (Blender's UI and a sweep)."""
    n = int(n)
    if n <= 0:
        return
    chunks = -(-n // int(grain))
    workers = min(threads(), chunks)
    if workers <= 1:
        kernel(0, n, *args)
        return
    counter = itertools.count()  # next() on a count is atomic under the GIL

    def work():
        while (c := next(counter)) < chunks:
            kernel(c * grain, min(n, (c + 1) * grain), *args)

    pool = _pool()
    futures = [pool.submit(work) for _ in range(workers - 1)]
    try:
        work()
    finally:
        for f in futures:  # wait for every chunk before returning (or re-raising)
            f.result()


def _pool() -> ThreadPoolExecutor:
    # one pool per process: a forked child (a sweep worker) inherits the parent's pool without its
    # threads, and work submitted to it would never run
    if _STATE["pool"] is None or _STATE.get("pool_pid") != os.getpid():
        with _LOCK:
            if _STATE["pool"] is None or _STATE.get("pool_pid") != os.getpid():
                _STATE["pool"] = ThreadPoolExecutor(max_workers=max(1, os.cpu_count() or 1) * 2,
                                                    thread_name_prefix="raycomplex-kernel")
                _STATE["pool_pid"] = os.getpid()
    return _STATE["pool"]


class DrawBackend:
    """The backend of a model's draws (the ray draws, the unbounded field): ``auto`` (compiled where
    numba imports), ``numba`` or ``numpy``, chosen for a block by :meth:`on`; both give the same bits.
    :meth:`kernels` gives the kernel group, or None for the NumPy path."""

    def __init__(self, what: str, group: str):
        self.what, self.group, self.backend = what, group, "auto"

    @contextlib.contextmanager
    def on(self, backend: str):
        """Draw with ``backend`` inside the block (it is resolved first: a bad name is refused)."""
        if backend not in ("auto", "numba", "numpy"):
            raise ValueError(f"{self.what}: backend {backend!r} is not one of auto, numba, numpy")
        resolved = resolve_backend(self.what, backend, ("numpy", "numba"))
        old, self.backend = self.backend, resolved
        try:
            yield resolved
        finally:
            self.backend = old

    def kernels(self):
        if self.backend == "numpy" or (self.backend == "auto" and not available()):
            return None
        return kernels(self.group)
