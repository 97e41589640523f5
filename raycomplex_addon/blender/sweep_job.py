"""A sweep run off the UI thread: the core's :class:`..core.sweep.Runner` stepped in a worker thread.

The worker touches no Blender data: it only steps ``Runner.steps`` (builds and ray sub-batches) and
puts each :class:`~..core.sweep.Progress` in a queue. The modal operator polls :meth:`SweepJob.poll`
on TIMER events: it drains the queue (cheap), so the UI never waits on a build or a batch. ESC sets
the cancel flag, which the runner checks between steps; the rows of finished cells are kept.
``longest_poll_s`` is the longest time one poll took (the UI's longest block, reported by the
benchmark). Without a UI (background mode), :meth:`run_blocking` steps the same generator inline.
"""

from __future__ import annotations

import queue
import threading
import time

_RUNNER = None


def runner():
    """One runner for the session: its structure cache is reused by the next sweep."""
    global _RUNNER
    if _RUNNER is None:
        from ..core.sweep import Runner

        _RUNNER = Runner()
    return _RUNNER


def load_spec(text: str, name: str = "<spec>"):
    from ..core.sweep import parse_text

    return parse_text(text, name)


class SweepJob:
    def __init__(self, spec, step_s: float = 0.03):
        self.spec = spec
        self.total = len(spec.cells)
        self.rows: list[dict] = []
        self.progress = None
        self.error: BaseException | None = None
        self.longest_poll_s = 0.0
        self.polls = 0
        self._queue: queue.Queue = queue.Queue()
        self._cancel = threading.Event()
        self._thread: threading.Thread | None = None
        self._step_s = step_s
        self.started = None

    # -- worker ----------------------------------------------------------------------------------
    def _work(self):
        try:
            for progress in runner().steps(self.spec.cells, cancel=self._cancel.is_set, step_s=self._step_s):
                self._queue.put(progress)
        except BaseException as exc:  # reported by poll() on the UI thread
            self._queue.put(exc)
        finally:
            self._queue.put(None)

    def start(self) -> "SweepJob":
        self.started = time.perf_counter()
        self._thread = threading.Thread(target=self._work, name="raycomplex-sweep", daemon=True)
        self._thread.start()
        return self

    def cancel(self) -> None:
        self._cancel.set()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    @property
    def finished(self) -> bool:
        return self._thread is not None and not self._thread.is_alive() and self._queue.empty() and self._done

    _done = False

    def poll(self) -> list[dict]:
        """Drain the queue (UI thread); returns the rows finished since the last poll."""
        t0 = time.perf_counter()
        new = []
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if item is None:
                self._done = True
            elif isinstance(item, BaseException):
                self.error = item
            else:
                self.progress = item
                if item.row is not None:
                    new.append(item.row)
        self.rows += new
        self.polls += 1
        self.longest_poll_s = max(self.longest_poll_s, time.perf_counter() - t0)
        return new

    def join(self, timeout=None):
        if self._thread is not None:
            self._thread.join(timeout)

    def run_blocking(self) -> list[dict]:
        """The same sweep, stepped inline (background mode has no event loop)."""
        for progress in runner().steps(self.spec.cells, cancel=self._cancel.is_set, step_s=None):
            self.progress = progress
            if progress.row is not None:
                self.rows.append(progress.row)
        self._done = True
        return self.rows

    def status(self) -> str:
        p = self.progress
        if p is None:
            return f"starting: {self.total} cells"
        eta = f", about {p.eta:.0f} s left" if p.eta is not None else ""
        return f"{p.done}/{p.total} cells ({100 * p.fraction:.0f} %){eta}: {p.label}"
