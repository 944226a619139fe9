"""The glfw window: draws the latest state of a source on the main thread, with mouse and keys.

Sources are plain objects with `latest() -> ViewState`; producers (the engine, an
OSC thread) only swap a reference under a lock, so drawing never blocks them.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, TypeVar

import numpy as np

from dany.viewer.camera import Framer, side_yaw
from dany.viewer.scene import Clip, Scene, ViewState

LAMBDA_STEP = 0.1

T = TypeVar("T")


class WindowError(RuntimeError):
    """No window could be opened (no display, or no OpenGL 3.3 on it)."""


class FileSource:
    """Plays a clip at its frame rate by the wall clock; pause and step frames."""

    live = False

    def __init__(
        self, clip: Clip, *, start: int = 0, loop: bool = True, clock: Callable[[], float] = time.perf_counter
    ):
        self.clip = clip
        self.loop = loop
        self.clock = clock
        self.paused = False
        self._origin = 0.0  # wall time at which frame 0 would have played
        self._frame = 0
        self._seek(min(max(start, 0), len(clip) - 1))

    def frame(self) -> int:
        """The frame due now."""
        if not self.paused:
            i = int((self.clock() - self._origin) * self.clip.fps)
            self._frame = i % len(self.clip) if self.loop else min(i, len(self.clip) - 1)
        return self._frame

    def latest(self) -> ViewState:
        """The state of the frame due now."""
        return self.clip.state(self.frame(), paused=self.paused)

    def toggle_pause(self) -> None:
        """Pause or resume where the playback stands."""
        i = self.frame()
        self.paused = not self.paused
        self._seek(i)

    def step(self, n: int) -> None:
        """Pause and move n frames (negative: back)."""
        i = self.frame()
        self.paused = True
        self._seek(min(max(i + n, 0), len(self.clip) - 1))

    def _seek(self, i: int) -> None:
        self._frame = i
        self._origin = self.clock() - i / self.clip.fps


class LiveSource:
    """The latest lead and partner frames pushed by other threads; the window reads a snapshot."""

    live = True

    def __init__(self):
        self._lock = threading.Lock()
        self._state = ViewState()
        self.paused = False
        self._frozen: ViewState | None = None

    def update(self, **fields) -> None:
        """Replace some fields of the current state (called from producer threads)."""
        with self._lock:
            self._state = replace(self._state, **fields)

    def latest(self) -> ViewState:
        """The newest state, or the one frozen by pause."""
        with self._lock:
            state = self._state
        if self.paused and self._frozen is not None:
            return self._frozen
        return state

    def toggle_pause(self) -> None:
        """Freeze the picture (the stream keeps flowing underneath) or let it run."""
        self.paused = not self.paused
        self._frozen = replace(self.latest(), paused=True) if self.paused else None

    def step(self, n: int) -> None:
        """Live streams cannot be stepped; the keys are ignored."""


@dataclass
class WindowStats:
    """Frame times of a window session, for the fps the user saw."""

    frame_s: list[float] = field(default_factory=list)

    def median_fps(self) -> float:
        """Median frames per second over the drawn frames (0 if none)."""
        return 1.0 / float(np.median(self.frame_s)) if self.frame_s else 0.0


class _Input:
    """Mouse and keyboard state of the window, turned into camera moves and source commands."""

    def __init__(self, scene: Scene, source, on_lambda: Callable[[float], None] | None):
        self.scene, self.source, self.on_lambda = scene, source, on_lambda
        self.follow = True
        self.zoom = 1.0  # the user's zoom on top of the follow framing
        self.buttons: set[int] = set()
        self.last: tuple[float, float] | None = None
        self.lam: float | None = None

    def key(self, window, key, _scancode, action, mods) -> None:
        import glfw

        if action not in (glfw.PRESS, glfw.REPEAT):
            return
        if key in (glfw.KEY_Q, glfw.KEY_ESCAPE):
            glfw.set_window_should_close(window, True)
        elif key == glfw.KEY_SPACE:
            self.source.toggle_pause()
        elif key in (glfw.KEY_RIGHT, glfw.KEY_LEFT):
            self.source.step(1 if key == glfw.KEY_RIGHT else -1)
        elif key in (glfw.KEY_UP, glfw.KEY_DOWN):
            self.source.step(10 if key == glfw.KEY_UP else -10)
        elif key == glfw.KEY_F:
            self.follow = not self.follow
        elif key in (glfw.KEY_LEFT_BRACKET, glfw.KEY_RIGHT_BRACKET) and self.on_lambda and self.source.live:
            lam = self.source.latest().lam if self.lam is None else self.lam
            lam = 0.5 if lam is None else lam
            delta = LAMBDA_STEP if key == glfw.KEY_RIGHT_BRACKET else -LAMBDA_STEP
            self.lam = round(min(max(lam + delta, 0.0), 1.0), 2)
            self.on_lambda(self.lam)

    def button(self, window, button, action, _mods) -> None:
        import glfw

        if action == glfw.PRESS:
            self.buttons.add(button)
            self.last = glfw.get_cursor_pos(window)
        else:
            self.buttons.discard(button)

    def cursor(self, window, x, y) -> None:
        import glfw

        if self.last is None or not self.buttons:
            return
        dx, dy = x - self.last[0], y - self.last[1]
        self.last = (x, y)
        _, h = glfw.get_window_size(window)
        cam = self.scene.camera
        shift = glfw.get_key(window, glfw.KEY_LEFT_SHIFT) == glfw.PRESS
        if glfw.MOUSE_BUTTON_LEFT in self.buttons and not shift:
            cam.orbit(-dx * 0.01, dy * 0.01)
        else:
            # panning moves the target by hand, so stop following
            self.follow = False
            k = 2 * math.tan(cam.fovy / 2) / max(h, 1)
            cam.pan(-dx * k, dy * k)

    def scroll(self, _window, _dx, dy) -> None:
        self.zoom = min(max(self.zoom * 0.9**dy, 0.1), 20.0)
        self.scene.camera.zoom(0.9**dy)


def run_window(
    source,
    *,
    size: tuple[int, int] = (1280, 720),
    title: str = "dany",
    on_lambda: Callable[[float], None] | None = None,
    max_frames: int | None = None,
    vsync: bool = True,
    stop: threading.Event | None = None,
    on_open: Callable[[], None] | None = None,
    max_fps: float | None = None,
) -> WindowStats:
    """Open a window and draw `source.latest()` until the user quits (or max_frames are drawn).

    Setting `stop` (from any thread) closes the window too; `on_open` is called once the
    window is up, before the first frame, so work that needs the window can wait for it.
    `max_fps` caps the frame rate (a software renderer would otherwise draw as fast as it can).
    """
    import glfw
    import moderngl

    # failures come back as return values, read with get_error, rather than as warnings
    glfw.ERROR_REPORTING = "ignore"
    if not glfw.init():
        raise WindowError(f"cannot open a window: {_glfw_error()} (no display? try xvfb-run)")
    stats = WindowStats()
    try:
        glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 3)
        glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
        glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
        glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
        # no multisampling: on a software renderer it costs about 3x the frame time
        glfw.window_hint(glfw.SAMPLES, 0)
        window = glfw.create_window(size[0], size[1], title, None, None)
        if not window:
            raise WindowError(f"cannot open an OpenGL 3.3 window: {_glfw_error()}")
        glfw.make_context_current(window)
        glfw.swap_interval(1 if vsync else 0)
        ctx = moderngl.create_context(require=330)
        scene = Scene(ctx)
        controls = _Input(scene, source, on_lambda)
        glfw.set_key_callback(window, controls.key)
        glfw.set_mouse_button_callback(window, controls.button)
        glfw.set_cursor_pos_callback(window, controls.cursor)
        glfw.set_scroll_callback(window, controls.scroll)
        if on_open is not None:
            on_open()
        _draw_loop(window, ctx, scene, source, controls, stats, max_frames, stop, max_fps)
        scene.release()
    finally:
        glfw.terminate()
    return stats


def run_beside_window(work: Callable[[threading.Event], T], source, **window_options) -> T | None:
    """Run `work(stop)` on a thread while the window draws `source` on the main thread.

    The thread starts once the window is open, so a WindowError (no display) comes
    before any work is done. Closing the window or Ctrl-C sets `stop`, and work should
    return soon after; work returning closes the window. Returns work's result (None if
    it never ran) and re-raises its exception here.
    """
    stop, done = threading.Event(), threading.Event()
    outcome: dict[str, Any] = {}

    def body() -> None:
        try:
            outcome["result"] = work(stop)
        except BaseException as exc:  # handed to the main thread below
            outcome["error"] = exc
        finally:
            done.set()

    thread = threading.Thread(target=body, name="beside-window", daemon=True)
    try:
        run_window(source, stop=done, on_open=thread.start, **window_options)
    except KeyboardInterrupt:
        pass  # the same orderly end as closing the window
    finally:
        stop.set()
        if thread.ident is not None:
            thread.join()
    if "error" in outcome:
        raise outcome["error"]
    return outcome.get("result")


def _glfw_error() -> str:
    import glfw

    _, description = glfw.get_error()
    if isinstance(description, bytes):
        description = description.decode(errors="replace")
    return description or "unknown glfw error"


def _draw_loop(window, ctx, scene, source, controls, stats, max_frames, stop=None, max_fps=None) -> None:
    import glfw

    framer = Framer()
    framed = False
    last = time.perf_counter()
    while not glfw.window_should_close(window) and not (stop is not None and stop.is_set()):
        if max_fps is not None:  # no faster than asked, whatever the swap interval does
            time.sleep(max(0.0, last + 1.0 / max_fps - time.perf_counter()))
        glfw.poll_events()
        state = source.latest()
        w, h = glfw.get_framebuffer_size(window)
        if w == 0 or h == 0:  # minimised
            time.sleep(0.05)
            continue
        now = time.perf_counter()
        dt, last = now - last, now
        framer.update(state.points(), dt)
        if not framed and framer.center is not None and state.lead is not None:
            # first sight of the couple: look from their side
            troupe = np.stack(state.troupe) if state.troupe else None
            scene.camera.yaw = side_yaw(np.asarray(state.lead), state.partner, troupe)
            framed = True
        if controls.follow:
            framer.apply(scene.camera, w / h, fit=True)
            scene.camera.distance *= controls.zoom
            state = replace(state, note=(state.note + "   follow").strip())
        ctx.screen.use()
        scene.render(state, (w, h))
        glfw.swap_buffers(window)
        stats.frame_s.append(dt)
        if max_frames is not None and len(stats.frame_s) >= max_frames:
            break
    # the first interval includes setup, not drawing
    del stats.frame_s[:1]
