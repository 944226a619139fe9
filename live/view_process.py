"""`dany live --view`: the window in a process of its own, so that drawing never takes the engine's time.

The engine's session hands each finished unit to `ViewerProcess.show`, which only puts
it on a queue (dropped when the window falls behind: it draws the newest anyway). The
window process plays the units with `viewer.unit_view.UnitView`; its `[` and `]` come
back as lambda changes, and it says when it could not open or was closed.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import queue
import threading
from collections.abc import Callable
from dataclasses import replace

from dany.engine.runtime.unit import UnitResult

NICE = 10  # the window process's priority below the engine's


def _window_main(units, back, fps: float, unit_frames: int, title: str) -> None:
    """The window process: draw the units that come, until the window closes or None comes.

    It yields to the engine: a lower priority, one thread for a software GL renderer (Mesa's
    llvmpipe would take every core), and no more frames a second than the motion has.
    """
    with contextlib.suppress(OSError):
        os.nice(NICE)
    os.environ.setdefault("LP_NUM_THREADS", "1")
    from dany.viewer.unit_view import UnitView
    from dany.viewer.window import WindowError, run_window

    view = UnitView(fps, unit_frames)
    stop = threading.Event()

    def feed() -> None:
        while (record := units.get()) is not None:
            view.show(record)
        stop.set()

    threading.Thread(target=feed, daemon=True).start()
    try:
        run_window(
            view,
            title=title,
            on_lambda=lambda lam: back.put(("lambda", float(lam))),
            stop=stop,
            on_open=lambda: back.put(("open", None)),
            max_fps=fps,
        )
    except WindowError as exc:
        back.put(("error", str(exc)))
    except Exception as exc:  # the engine goes on; the reason is said once
        back.put(("error", f"the window failed: {exc}"))
    finally:
        back.put(("closed", None))


class ViewerProcess:
    """The live window, in a spawned process; `show` is the session's observer."""

    def __init__(
        self, fps: float, unit_frames: int, *, on_lambda: Callable[[float], None], title: str = "dany: live"
    ):
        ctx = multiprocessing.get_context("spawn")  # no fork of a process with threads
        self._units = ctx.Queue(maxsize=4)
        self._back = ctx.Queue()
        self._process = ctx.Process(
            target=_window_main,
            args=(self._units, self._back, fps, unit_frames, title),
            name="dany-view",
            daemon=True,
        )
        self.on_lambda = on_lambda
        self.error: str | None = None
        self.opened = threading.Event()
        self.closed = threading.Event()
        self.dropped = 0  # units the window was too busy for

    def start(self) -> ViewerProcess:
        self._process.start()
        threading.Thread(target=self._listen, name="view-back", daemon=True).start()
        return self

    def _listen(self) -> None:
        while True:
            try:
                kind, value = self._back.get(timeout=0.5)
            except queue.Empty:
                if not self._process.is_alive():
                    self.closed.set()
                    return
                continue
            if kind == "lambda":
                self.on_lambda(value)
            elif kind == "open":
                self.opened.set()
            elif kind == "error":
                self.error = value
            elif kind == "closed":
                self.closed.set()
                return

    def show(self, record: UnitResult) -> None:
        """Hand a unit to the window; never blocks the engine."""
        if self.closed.is_set():
            return
        try:
            self._units.put_nowait(replace(record, music=None))  # the window draws no music features
        except queue.Full:
            self.dropped += 1

    @property
    def alive(self) -> bool:
        return not self.closed.is_set()

    def close(self, timeout: float = 3.0) -> None:
        """Close the window and end its process."""
        with contextlib.suppress(queue.Full, ValueError, OSError):
            self._units.put(None, timeout=0.5)
        self._process.join(timeout)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(1.0)
        self.closed.set()
