"""The text overlay: lines of text drawn from a glyph atlas at the top left of the viewport."""

from __future__ import annotations

import math
import os

import moderngl
import numpy as np

TEXT_COLOR = (235, 235, 235)

_TEXT_VERT = """
#version 330
uniform vec2 u_size;  // viewport in pixels
in vec2 in_pos;  // pixels from the top left
in vec2 in_uv;
in vec4 in_color;
out vec2 v_uv;
out vec4 v_color;
void main() {
    v_uv = in_uv;
    v_color = in_color;
    gl_Position = vec4(2.0 * in_pos.x / u_size.x - 1.0, 1.0 - 2.0 * in_pos.y / u_size.y, 0.0, 1.0);
}
"""

_TEXT_FRAG = """
#version 330
uniform sampler2D u_atlas;  // glyph coverage in the red channel
in vec2 v_uv;
in vec4 v_color;
out vec4 f_color;
void main() {
    f_color = vec4(v_color.rgb, v_color.a * texture(u_atlas, v_uv).r);
}
"""

GLYPHS = "".join(chr(c) for c in range(32, 127)) + "λ·"
MAX_TEXT_CHARS = 256


def _quad(x0, y0, x1, y1, u0, u1, color) -> list[tuple]:
    """Two triangles of a screen rectangle with its atlas columns u0..u1."""
    a, b, c, d = (x0, y0, u0, 0), (x1, y0, u1, 0), (x1, y1, u1, 1), (x0, y1, u0, 1)
    return [(*corner, *color) for corner in (a, b, c, a, c, d)]


class TextOverlay:
    """Text from a glyph atlas (matplotlib's DejaVu Sans rasterised by PIL once per size).

    Rasterising a whole string each frame costs milliseconds on a software renderer;
    an atlas makes a changing frame counter one small buffer write.
    """

    def __init__(self, ctx: moderngl.Context):
        self.ctx = ctx
        self.prog = ctx.program(vertex_shader=_TEXT_VERT, fragment_shader=_TEXT_FRAG)
        # two triangles per glyph plus the backdrop, 8 floats per vertex
        self.vbo = ctx.buffer(reserve=(MAX_TEXT_CHARS + 1) * 6 * 8 * 4, dynamic=True)
        self.vao = ctx.vertex_array(self.prog, [(self.vbo, "2f 2f 4f", "in_pos", "in_uv", "in_color")])
        self.atlas: moderngl.Texture | None = None
        self._px = 0
        self._glyphs: dict[str, tuple[float, float, float]] = {}  # char -> (u0, u1, advance px)
        self._line_px = 0

    def release(self) -> None:
        """Free the overlay's GPU resources."""
        for obj in (self.vao, self.vbo, self.prog, self.atlas):
            if obj is not None:
                obj.release()
        self.atlas = None

    def _build_atlas(self, px: int) -> None:
        import matplotlib
        from PIL import Image, ImageDraw, ImageFont

        path = os.path.join(matplotlib.get_data_path(), "fonts", "ttf", "DejaVuSans.ttf")
        font = ImageFont.truetype(path, px)
        ascent, descent = font.getmetrics()
        height = ascent + descent
        advances = [font.getlength(c) for c in GLYPHS]
        cells = [int(math.ceil(a)) + 2 for a in advances]
        # a solid block at the start serves the backdrop
        width = 4 + sum(cells)
        image = Image.new("L", (width, height), 0)
        draw = ImageDraw.Draw(image)
        draw.rectangle((0, 0, 3, height - 1), fill=255)
        x = 4
        self._glyphs = {"\0": (0.5 / width, 3.5 / width, 0.0)}
        for c, adv, cell in zip(GLYPHS, advances, cells, strict=True):
            draw.text((x, 0), c, font=font, fill=255)
            self._glyphs[c] = (x / width, (x + adv) / width, adv)
            x += cell
        if self.atlas is not None:
            self.atlas.release()
        self.atlas = self.ctx.texture(image.size, 1, image.tobytes(), alignment=1)
        self.atlas.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self._px, self._line_px = px, height

    def _quads(self, lines: list[str]) -> np.ndarray:
        """Vertex rows (x, y, u, v, r, g, b, a): the backdrop first, then every glyph."""
        pad = self._px // 2
        step = int(self._line_px * 1.15)
        fg = (*(c / 255 for c in TEXT_COLOR), 1.0)
        glyphs, right = [], 0.0
        for k, line in enumerate(lines):
            x, y = 2.0 * pad, pad + k * step + pad / 2
            for c in line[:MAX_TEXT_CHARS]:
                u0, u1, adv = self._glyphs.get(c, self._glyphs["?"])
                glyphs += _quad(round(x), y, round(x) + adv, y + self._line_px, u0, u1, fg)
                x += adv
            right = max(right, x)
        u0, u1, _ = self._glyphs["\0"]
        bottom = pad + len(lines) * step + pad
        backdrop = _quad(pad, pad, right + pad, bottom, u0, u1, (0.0, 0.0, 0.0, 0.45))
        return np.asarray(backdrop + glyphs[: MAX_TEXT_CHARS * 6], np.float32)

    def draw(self, lines: list[str], size: tuple[int, int]) -> None:
        """Draw lines of text at the top left of a viewport of size (w, h)."""
        if not lines:
            return
        px = max(10, size[1] // 36)
        if px != self._px:
            self._build_atlas(px)
        verts = self._quads(lines)
        self.vbo.write(verts.tobytes())
        self.prog["u_size"].value = tuple(float(v) for v in size)
        self.atlas.use(0)
        self.ctx.enable(moderngl.BLEND)
        self.ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        self.ctx.disable(moderngl.DEPTH_TEST)
        self.vao.render(moderngl.TRIANGLES, vertices=len(verts))
        self.ctx.disable(moderngl.BLEND)
