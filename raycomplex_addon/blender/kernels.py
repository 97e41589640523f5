"""Compiled kernels inside Blender: where numba's cache goes, and the first compile in the status bar.

The cache goes to the extension's user directory (``bpy.utils.extension_path_user``; Blender keeps it
across upgrades, while the extension's own folder is replaced and may be read-only): register() puts
it in ``RAYCOMPLEX_CACHE_DIR`` before anything is built, so the core (core/jit/runtime.py, which
reads the variable when it first imports numba) caches there, never beside ``__file__``. A
``NUMBA_CACHE_DIR`` or ``RAYCOMPLEX_CACHE_DIR`` the user set wins.

The core announces a first compile through ``runtime.set_reporter`` from whichever thread compiles:
the sweep's worker thread too, where no bpy call is allowed. So :func:`report` only queues the text
(and prints it, the command line's line); a timer on the UI thread shows it in the status bar of
every window for ``SHOW_S`` seconds. On the UI thread the text is shown at once, with one forced
redraw, since the compile then blocks the UI. Timers do not run in background mode: there the
stderr line is all.
"""

from __future__ import annotations

import os
import queue
import sys
import threading
import time

import bpy

from ..core.jit import runtime

ADDON = __package__.rpartition(".")[0]  # the extension's package, bl_ext.<repository>.raycomplex
SHOW_S = 6.0  # seconds a compile message stays in the status bar
INTERVAL = 0.2
_QUEUE: queue.SimpleQueue = queue.SimpleQueue()
_SHOWN = {"text": None, "until": 0.0}
messages: list[str] = []  # every compile message of the session, in order (the tests read it)


def user_dir() -> str | None:
    """The extension's user directory (created), or None outside an installed extension."""
    try:
        return bpy.utils.extension_path_user(ADDON, create=True)
    except (AttributeError, ValueError):  # Blender before 4.2, or not loaded as bl_ext.<repo>.<id>
        return None


def current() -> str | None:
    """The compile message on show, if any (the sweep operator keeps it in its status line)."""
    return _SHOWN["text"] if time.monotonic() < _SHOWN["until"] else None


def _status(text: str | None, redraw: bool = False) -> None:
    """Set (None: clear) the status bar text of every window; UI thread only."""
    wm = bpy.context.window_manager
    for window in getattr(wm, "windows", ()):
        try:
            with bpy.context.temp_override(window=window, screen=window.screen):
                window.workspace.status_text_set(text)
                if redraw:
                    bpy.ops.wm.redraw_timer(type="DRAW_WIN_SWAP", iterations=1)
        except (RuntimeError, TypeError, AttributeError):  # a window closing, or no workspace yet
            pass


def _show(text: str, redraw: bool = False) -> None:
    _SHOWN["text"], _SHOWN["until"] = text, time.monotonic() + SHOW_S
    if not bpy.app.background:
        _status(f"RayComplex: {text}", redraw)


def report(text: str) -> None:
    """runtime's reporter: any thread. Queue for the timer; show at once on the UI thread."""
    messages.append(text)
    print(text, file=sys.stderr, flush=True)
    if threading.current_thread() is threading.main_thread():
        _show(text, redraw=True)
    else:
        _QUEUE.put(text)


def notify(text: str) -> None:
    """A structure about to be built on the UI thread (a first shot): stderr and the status bar."""
    print(text, file=sys.stderr, flush=True)
    if threading.current_thread() is threading.main_thread():
        _show(text, redraw=True)
    else:
        _QUEUE.put(text)


def tick():
    """The UI-thread timer: show queued messages, clear an expired one."""
    text = None
    while True:
        try:
            text = _QUEUE.get_nowait()
        except queue.Empty:
            break
    if text is not None:
        _show(text)
    elif _SHOWN["text"] is not None and current() is None:
        _SHOWN["text"] = None
        _status(None)
    return INTERVAL


def register():
    path = user_dir()
    if path is not None and not os.environ.get("NUMBA_CACHE_DIR"):
        os.environ.setdefault("RAYCOMPLEX_CACHE_DIR", path)
    runtime.set_reporter(report)
    from . import engine

    engine.NOTIFY = notify  # a first shot's structure build, in the status bar too
    if not bpy.app.timers.is_registered(tick):
        bpy.app.timers.register(tick, first_interval=INTERVAL, persistent=True)


def unregister():
    from . import engine

    engine.NOTIFY = None
    runtime.set_reporter(None)
    if bpy.app.timers.is_registered(tick):
        bpy.app.timers.unregister(tick)
    if _SHOWN["text"] is not None:
        _SHOWN["text"] = None
        if not bpy.app.background:
            _status(None)
