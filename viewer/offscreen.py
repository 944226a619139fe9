"""Offscreen rendering through EGL (no display): one frame to PNG, a clip to MP4 or GIF."""

from __future__ import annotations

import math
import time
from pathlib import Path

import moderngl
import numpy as np

from dany.viewer.camera import Camera, Framer, fit_distance, side_yaw
from dany.viewer.scene import Clip, Scene, ViewState

GIF_MAX_FPS = 50.0  # browsers slow down GIF delays under 2/100 s, so faster takes drop frames


def egl_context() -> moderngl.Context:
    """A standalone OpenGL 3.3 context through EGL; needs no X display."""
    return moderngl.create_standalone_context(require=330, backend="egl")


class Offscreen:
    """A Scene drawn into an offscreen framebuffer of size (w, h), read back as RGB pixels."""

    def __init__(self, size: tuple[int, int], *, ctx: moderngl.Context | None = None, samples: int = 4):
        self.owns_ctx = ctx is None
        self.ctx = ctx or egl_context()
        self.size = size
        samples = min(samples, self.ctx.max_samples)
        # multisampled drawing, resolved into a plain framebuffer for reading
        self._ms = self.ctx.simple_framebuffer(size, samples=samples) if samples > 1 else None
        self._fbo = self.ctx.simple_framebuffer(size)
        self.scene = Scene(self.ctx)

    @property
    def camera(self) -> Camera:
        """The scene's camera."""
        return self.scene.camera

    def render(self, state: ViewState) -> np.ndarray:
        """Draw state and return its pixels, (h, w, 3) uint8, row 0 at the top."""
        target = self._ms or self._fbo
        target.use()
        self.scene.render(state, self.size)
        if self._ms is not None:
            self.ctx.copy_framebuffer(self._fbo, self._ms)
        w, h = self.size
        # RGBA reads are several times faster than RGB ones on Mesa; drop alpha here
        pixels = np.frombuffer(self._fbo.read(components=4), np.uint8).reshape(h, w, 4)
        return np.ascontiguousarray(pixels[::-1, :, :3])  # GL rows start at the bottom

    def release(self) -> None:
        """Free the framebuffers, the scene and, when it made it, the context."""
        self.scene.release()
        for fbo in (self._ms, self._fbo):
            if fbo is not None:
                fbo.release()
        if self.owns_ctx:
            self.ctx.release()

    def __enter__(self) -> Offscreen:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def frame_clip(camera: Camera, clip: Clip, aspect: float) -> bool:
    """Set up the camera for a clip; returns True when it must follow the couple.

    A couple that stays near one spot gets a still camera on the whole take; one
    that travels further than its own size gets followed.
    """
    camera.yaw = side_yaw(clip.lead, clip.partner, clip.troupe)
    points = clip.points()
    if len(points) == 0:
        return False
    camera.frame(points, aspect)
    lo, hi = points.min(axis=0), points.max(axis=0)
    whole = float(np.linalg.norm(hi - lo)) / 2
    step = max(1, len(clip) // 50)
    per_frame = [_radius(clip.state(i).points()) for i in range(0, len(clip), step)]
    if whole <= 2.0 * float(np.median(per_frame)):
        return False
    camera.distance = fit_distance(float(np.max(per_frame)), camera.fovy, aspect, margin=1.25)
    return True


def _radius(points: np.ndarray) -> float:
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0))) / 2 if len(points) else 0.0


def gif_delays_ms(n: int, fps: float) -> list[int]:
    """Per-frame GIF delays: whole 1/100 s each, alternating so the average rate is exactly fps."""
    ticks = np.round(100.0 * np.arange(n + 1) / fps).astype(int)
    return [10 * int(d) for d in np.diff(ticks)]


def write_png(
    path: str | Path, clip: Clip, frame: int, size: tuple[int, int], *, ctx: moderngl.Context | None = None
) -> None:
    """Render frame `frame` of a clip to a PNG, framed on the whole clip."""
    import imageio.v3 as iio

    with Offscreen(size, ctx=ctx) as off:
        frame_clip(off.camera, clip, size[0] / size[1])
        iio.imwrite(path, off.render(clip.state(frame)))


def export(
    path: str | Path,
    clip: Clip,
    size: tuple[int, int],
    *,
    progress: bool = True,
    ctx: moderngl.Context | None = None,
) -> list[float]:
    """Write the clip to .mp4 at its frame rate or .gif (<= 50 fps); returns render seconds per frame."""
    import imageio.v2 as imageio
    from tqdm import tqdm

    path = Path(path)
    if path.suffix.lower() == ".gif":
        frames = range(0, len(clip), max(1, math.ceil(clip.fps / GIF_MAX_FPS)))
        delays = gif_delays_ms(len(frames), clip.fps / frames.step)
        writer = imageio.get_writer(path, mode="I", duration=delays, loop=0)
    else:
        frames = range(len(clip))
        writer = imageio.get_writer(path, fps=clip.fps, codec="libx264", quality=7, macro_block_size=1)
    seconds = []
    with Offscreen(size, ctx=ctx) as off, writer:
        aspect = size[0] / size[1]
        follow = frame_clip(off.camera, clip, aspect)
        framer = Framer()
        for i in tqdm(frames, desc=f"export {path.name}", unit="frame", disable=not progress):
            state = clip.state(i)
            if follow:
                framer.update(state.points(), frames.step / clip.fps)
                framer.apply(off.camera, aspect, fit=False)
            start = time.perf_counter()
            pixels = off.render(state)
            seconds.append(time.perf_counter() - start)
            writer.append_data(pixels)
    return seconds


def contact_sheet(
    path: str | Path,
    rows: list[tuple[str, Clip]],
    frames: list[int],
    tile: tuple[int, int],
    *,
    ctx: moderngl.Context | None = None,
) -> tuple[int, int]:
    """A PNG grid: one row per (label, clip), one column per frame, each tile framed on its couple.

    Each tile looks at its couple from the side (across the line between the two), so
    neither dancer hides the other. Returns the sheet's (width, height).
    """
    import imageio.v3 as iio

    w, h = tile
    sheet = np.zeros((h * len(rows), w * len(frames), 3), np.uint8)
    with Offscreen(tile, ctx=ctx) as off:
        aspect = w / h
        for r, (label, clip) in enumerate(rows):
            for c, i in enumerate(frames):
                state = clip.state(i, note=label)
                partner = None if state.partner is None else state.partner[None]
                troupe = np.stack(state.troupe)[None] if state.troupe else None
                off.camera.yaw = side_yaw(state.lead[None], partner, troupe)
                points = state.points()
                if len(points):
                    off.camera.frame(points, aspect, margin=1.3)
                sheet[r * h : (r + 1) * h, c * w : (c + 1) * w] = off.render(state)
    iio.imwrite(path, sheet)
    return sheet.shape[1], sheet.shape[0]
